"""Where a campaign's runs execute: a local process pool, or a Dask distributed cluster.

Both offer ``submit(fn, *args) -> future``, ``wait(futures) -> finished futures`` and ``close()``.
Dask is imported only when a scheduler address is given (optional extra ``distributed``), and
tasks are submitted with ``pure=False``. Dask workers run whatever code the scheduler sends: a
cluster granchute starts itself binds to 127.0.0.1; a remote cluster is the user's, and should use
distributed's TLS security settings.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

from granchute.errors import CampaignError, OptionError

__all__ = ["DaskExecutor", "LocalExecutor", "make_executor"]


class LocalExecutor:
    """A process pool of ``workers`` processes; with one worker, runs execute in this process."""

    def __init__(self, workers: int | None) -> None:
        n = workers or os.cpu_count() or 1
        self.pool: ProcessPoolExecutor | None = ProcessPoolExecutor(max_workers=n) if n > 1 else None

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

    def close(self) -> None:
        """Shut the pool down, cancelling what has not started."""
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor:
    """A client of the Dask scheduler at ``address`` (``tcp://host:port``)."""

    def __init__(self, address: str, timeout_s: float) -> None:
        from granchute.errors import require

        require("distributed", extra="distributed", feature="--scheduler (Dask distributed campaigns)")
        from distributed import Client

        try:
            self.client = Client(address, timeout=f"{timeout_s}s")
        except (OSError, TimeoutError) as exc:
            raise CampaignError(
                f"cannot reach the Dask scheduler at {address!r} within {timeout_s:g} s ({exc}); start one "
                f"(`dask scheduler`) or drop --scheduler to run on this machine's cores"
            ) from exc

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Start ``fn(*args)`` on the cluster (``pure=False``: every run executes)."""
        return self.client.submit(fn, *args, pure=False)

    def wait(self, futures: Iterable[Any]) -> set[Any]:
        """The futures that have finished (at least one)."""
        from distributed import wait as dwait

        return set(dwait(list(futures), return_when="FIRST_COMPLETED").done)

    def close(self) -> None:
        """Close the client (the cluster keeps running)."""
        self.client.close()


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
