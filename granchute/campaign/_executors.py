"""Where a campaign's runs execute: a local process pool, or a Dask distributed cluster.

Both offer ``submit(fn, *args) -> future``, ``wait(futures) -> finished futures`` and ``close()``.
Dask is imported only when a scheduler address is given (optional extra ``distributed``), and
tasks are submitted with ``pure=False``. Dask workers run whatever code the scheduler sends: a
cluster granchute starts itself binds to 127.0.0.1; a remote cluster is the user's, and should use
distributed's TLS security settings.

**Signals and orphans.** While a campaign runs, SIGTERM raises :class:`Interrupted` in the main
thread (as SIGINT raises ``KeyboardInterrupt``); either ends the pool's workers at once
(:meth:`LocalExecutor.abort`) and the finished runs stay stored for ``--resume``. Each pool worker
ignores SIGINT (its parent handles it) and watches its parent: on Linux the kernel kills it when
the parent dies (``prctl(PR_SET_PDEATHSIG, SIGKILL)``), and on every platform a daemon thread polls
``os.getppid()`` twice a second and exits when the parent has gone, so a SIGKILLed campaign leaves
no worker behind.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

from granchute.errors import CampaignError, OptionError

__all__ = ["DaskExecutor", "Interrupted", "LocalExecutor", "make_executor", "sigterm_interrupts"]

_PR_SET_PDEATHSIG = 1
"""``prctl`` option of Linux: the signal a process gets when its parent dies."""


class Interrupted(KeyboardInterrupt):
    """The campaign received SIGTERM (raised in the main thread, as SIGINT raises KeyboardInterrupt)."""

    signum = signal.SIGTERM


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Interrupted` in the main thread (elsewhere: no change)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: object) -> None:
        raise Interrupted(f"signal {signal.Signals(signum).name}")

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _watch_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Initializer of a pool worker: ignore SIGINT, default SIGTERM, and die with the parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the watch was set
        os._exit(1)

    def poll() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=poll, name="granchute-parent-watch", daemon=True).start()


class LocalExecutor:
    """A process pool of ``workers`` processes; with one worker, runs execute in this process."""

    def __init__(self, workers: int | None) -> None:
        n = workers or os.cpu_count() or 1
        self.pool: ProcessPoolExecutor | None = None
        if n > 1:
            self.pool = ProcessPoolExecutor(max_workers=n, initializer=_watch_parent, initargs=(os.getpid(),))

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        """Start ``fn(*args)``."""
        if self.pool is None:
            fut: Future[Any] = Future()
            try:
                fut.set_result(fn(*args))
            except BaseException as exc:
                fut.set_exception(exc)
            return fut
        return self.pool.submit(fn, *args)

    def wait(self, futures: Iterable[Any]) -> set[Any]:
        """The futures that have finished (at least one)."""
        done, _ = wait(list(futures), return_when=FIRST_COMPLETED)
        return done

    @staticmethod
    def result(fut: Future[Any]) -> Any:
        """The result of a finished future (its exception raised)."""
        return fut.result()

    def close(self) -> None:
        """Shut the pool down, cancelling what has not started (again: nothing)."""
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None

    def abort(self) -> None:
        """End the workers now (SIGTERM, then SIGKILL after 5 s), dropping the runs in flight."""
        pool, self.pool = self.pool, None
        if pool is None:
            return
        procs = list(getattr(pool, "_processes", {}).values())  # the pool keeps its processes there
        for p in procs:
            with contextlib.suppress(OSError, ValueError):
                p.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.join(5.0)
            if p.is_alive():
                p.kill()
                p.join(1.0)
        # let the pool's manager thread finish now: if it closes its wake-up pipe while the
        # interpreter's exit hook writes to it, Python prints an OSError traceback after our line
        manager = getattr(pool, "_executor_manager_thread", None)
        if manager is not None:
            manager.join(5.0)


class DaskExecutor:
    """A client of the Dask scheduler at ``address`` (``tcp://host:port``)."""

    def __init__(self, address: str, timeout_s: float) -> None:
        from granchute.errors import require

        require("distributed", extra="distributed", feature="--scheduler (Dask distributed campaigns)")
        from distributed import Client

        self.address = address
        self.client: Any = None
        self._levels = _quiet_distributed()
        try:
            self.client = Client(address, timeout=f"{timeout_s}s")
        except Exception as exc:  # OSError, TimeoutError, ValueError (a malformed address), TLS setup
            _restore_levels(self._levels)
            tls = ("; a tls:// scheduler needs Dask's TLS settings (DASK_DISTRIBUTED__COMM__TLS__CA_FILE, "
                   "..._TLS__CLIENT__CERT, ..._TLS__CLIENT__KEY)" if address.startswith("tls://") else "")
            raise CampaignError(
                f"cannot reach the Dask scheduler at {address!r} within {timeout_s:g} s ({exc}); start one "
                f"(`dask scheduler`) or drop --scheduler to run on this machine's cores{tls}"
            ) from exc

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Start ``fn(*args)`` on the cluster (``pure=False``: every run executes)."""
        return self.client.submit(fn, *args, pure=False)

    def wait(self, futures: Iterable[Any]) -> set[Any]:
        """The futures that have finished (at least one)."""
        from distributed import wait as dwait

        try:
            return set(dwait(list(futures), return_when="FIRST_COMPLETED").done)
        except Exception as exc:
            raise self._lost(exc) from exc

    def result(self, fut: Any) -> Any:
        """The result of a finished future; a lost scheduler is a :class:`CampaignError`."""
        from asyncio import CancelledError

        from distributed.client import FutureCancelledError, FuturesCancelledError
        from distributed.comm.core import CommClosedError

        try:
            return fut.result()
        except (FutureCancelledError, FuturesCancelledError, CommClosedError, CancelledError, OSError,
                TimeoutError) as exc:
            raise self._lost(exc) from exc

    def _lost(self, exc: BaseException) -> CampaignError:
        msg = " ".join(str(exc).split())[:200]
        return CampaignError(f"lost the Dask scheduler at {self.address!r} mid-campaign ({type(exc).__name__}: "
                             f"{msg}); the finished runs are stored: finish with --resume (drop --scheduler to "
                             f"run on this machine)")

    def close(self) -> None:
        """Close the client (the cluster keeps running); again: nothing."""
        if self.client is not None:
            with contextlib.suppress(Exception):  # a scheduler already gone: nothing left to close
                self.client.close(timeout=5)
            self.client = None
            _restore_levels(self._levels)

    def abort(self) -> None:
        """Close the client: the cluster drops this client's tasks."""
        self.close()


def _quiet_distributed() -> dict[str, int]:
    """Silence distributed's client-side loggers (a lost scheduler is reported once, by the campaign).

    Left as they are when granchute logs at DEBUG (``--debug``). Returns the levels to restore.
    """
    if logging.getLogger("granchute").isEnabledFor(logging.DEBUG):
        return {}
    import distributed  # noqa: F401  (its logging configuration first)

    names = ["distributed", *(n for n, lg in logging.root.manager.loggerDict.items()
                              if n.startswith("distributed.") and isinstance(lg, logging.Logger))]
    levels = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(logging.CRITICAL + 1)
    return levels


def _restore_levels(levels: dict[str, int]) -> None:
    for n, level in levels.items():
        logging.getLogger(n).setLevel(level)
    levels.clear()


def make_executor(scheduler: str | None, workers: int | None, n_chains: int,
                  timeout_s: float) -> LocalExecutor | DaskExecutor:
    """Dask when a scheduler address is given, else a pool of at most ``n_chains`` processes.

    At most one run per flow is in flight (runs on a flow are chained in frequency), so more local
    workers than flows would idle.
    """
    if workers is not None and workers < 1:
        raise OptionError(f"workers={workers!r} must be a positive number of processes")
    if scheduler:
        return DaskExecutor(scheduler, timeout_s)
    return LocalExecutor(min(workers or os.cpu_count() or 1, max(n_chains, 1)))
