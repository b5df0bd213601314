"""Process state of granchute: environment variables and BLAS thread limits, in one place.

Every ``GRANCHUTE_*`` environment variable is read here and nowhere else, each by one accessor,
at the moment it is needed (never at import), so that a test or a worker may set it before the
first use:

==========================  ===============================  ============================================
Variable                    Default                          Effect
==========================  ===============================  ============================================
``GRANCHUTE_CACHE_DIR``     ``$XDG_CACHE_HOME/granchute``,   User cache folder (FFTW wisdom); created on
                            else ``~/.cache/granchute``      first write, never at import.
                                                             Accessor: :func:`cache_dir`.
``GRANCHUTE_FFT_BACKEND``   empty (pyfftw when it imports)   ``scipy`` forces the ``scipy.fft`` fallback
                                                             of :mod:`granchute.fft`.
                                                             Accessor: :func:`fft_backend_forced_scipy`.
``GRANCHUTE_FFT_THREADS``   ``1``                            Threads of each FFTW plan; more than one can
                                                             hang under multiprocessing.
                                                             Accessor: :func:`fft_threads`.
==========================  ===============================  ============================================

BLAS threads: :func:`single_thread_blas` runs the enclosed matrix products on one BLAS thread
through ``threadpoolctl`` (imported on first use) and restores the previous counts on exit. The
signal chain's products are memory-bound, and a second BLAS thread only adds synchronisation and
spin-waiting on a shared machine (docs/performance.md, "BLAS threads"). The controller, which
lists the BLAS libraries loaded in the process, is built once (about 1 ms) and reused: entering
and leaving a limit then costs about 5 µs, against about 130 µs for a fresh
``threadpoolctl.threadpool_limits``.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["cache_dir", "fft_backend_forced_scipy", "fft_threads", "single_thread_blas"]


# ============================================================================ environment
def cache_dir() -> Path:
    """The user cache folder of granchute (``GRANCHUTE_CACHE_DIR``; not created here).

    Returns
    -------
    pathlib.Path
        ``$GRANCHUTE_CACHE_DIR``, else ``$XDG_CACHE_HOME/granchute``, else ``~/.cache/granchute``.
    """
    env = os.environ.get("GRANCHUTE_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "granchute"


def fft_backend_forced_scipy() -> bool:
    """Whether ``GRANCHUTE_FFT_BACKEND=scipy`` (any case) disables pyfftw."""
    return os.environ.get("GRANCHUTE_FFT_BACKEND", "").lower() == "scipy"


def fft_threads() -> int:
    """Threads per FFTW plan, ``GRANCHUTE_FFT_THREADS`` (default 1).

    Raises
    ------
    ValueError
        When the variable is not an integer.
    """
    return int(os.environ.get("GRANCHUTE_FFT_THREADS", "1"))


# ============================================================================ BLAS threads
_BLAS: dict[str, Any] = {"controller": None, "depth": 0, "limiter": None}
_BLAS_LOCK = threading.Lock()


def blas_controller() -> Any:
    """The ``threadpoolctl.ThreadpoolController`` of this process, restricted to BLAS (built once).

    Libraries loaded after the first call are not seen; numpy's BLAS is loaded with numpy.
    """
    if _BLAS["controller"] is None:
        from threadpoolctl import ThreadpoolController

        _BLAS["controller"] = ThreadpoolController().select(user_api="blas")
    return _BLAS["controller"]


@contextlib.contextmanager
def single_thread_blas() -> Iterator[None]:
    """Run the enclosed BLAS calls on one thread, then restore the previous thread counts.

    Nested and concurrent uses share one limit: the first to enter sets it, the last to leave
    restores it. The number of threads only changes the order of additions inside the products,
    i.e. results within float rounding.
    """
    with _BLAS_LOCK:
        if _BLAS["depth"] == 0:
            _BLAS["limiter"] = blas_controller().limit(limits=1)
        _BLAS["depth"] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            _BLAS["depth"] -= 1
            if _BLAS["depth"] == 0:
                _BLAS["limiter"].restore_original_limits()
                _BLAS["limiter"] = None
