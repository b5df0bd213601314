"""FFT backend of the signal chain: pyfftw with reused plans and cached wisdom, scipy.fft as fallback.

Nothing happens at import: pyfftw is imported and plans are built on the first transform that
needs them. Plans are made with ``FFTW_ESTIMATE`` (:data:`_PLANNER`): chosen without timing, they
are the same in every process, so the same campaign gives the same bits on the same machine.
Only with ``_PLANNER = "FFTW_MEASURE"`` is wisdom used: process-global in FFTW, read once from
``<cache>/fftw-wisdom-<version>.txt`` and written back (atomically) when a new measured plan was
made (``<cache>`` is :func:`granchute._runtime.cache_dir`).

A transform whose shape will not recur (an overlap whose length follows a measured delay) is
asked for with ``rfft(x, recurring=False)``: ``numpy.fft``'s pocketfft (scipy.fft's own code,
without importing scipy.fft), no plan.

Threads: the first import of pyfftw, the planning and the wisdom files are serialised by one
lock (FFTW's planner is not thread-safe). Plans (``pyfftw.FFTW`` objects, with their input and
output buffers) are kept per thread and per (shape, dtype) for the life of the thread, so that
threads transforming the same shape at once (Dask workers, a thread pool) never share a buffer;
every function here returns a copy of the plan's output.

The backend is pyfftw when it imports, else ``scipy.fft``; ``GRANCHUTE_FFT_BACKEND=scipy`` forces
the fallback, and plans use one thread unless ``GRANCHUTE_FFT_THREADS`` says otherwise (threads
> 1 can hang under multiprocessing; docs/performance.md, "FFT backend").
"""

from __future__ import annotations

import functools
import threading
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from granchute import _runtime

__all__ = ["backend", "cache_dir", "fast_length_below", "rfft"]

_STATE: dict[str, Any] = {"pyfftw": None, "wisdom_loaded": False}
_LOCK = threading.RLock()
"""Serialises the first import of pyfftw, planning and the wisdom file."""
_LOCAL = threading.local()
"""``_LOCAL.plans``: this thread's plans, keyed by (shape, dtype string)."""
_MEASURE_MAX = 1 << 16
"""With ``_PLANNER = "FFTW_MEASURE"``, transforms up to this length are measured (and cached as wisdom)."""
_PLANNER = "FFTW_ESTIMATE"
"""FFTW's planner flag. ``FFTW_ESTIMATE`` picks the plan by heuristics, without timing and without
wisdom, so that a transform gives the same bits in every process and every run: with
``FFTW_MEASURE`` the plan is chosen by timing candidates, so two runs of the README's campaign gave
F_c differing by 6e-14 relative and its error by 1e-11 (docs/performance.md, "FFT backend")."""


def cache_dir() -> Path:
    """The user cache folder of granchute (created on first write, never at import).

    See :func:`granchute._runtime.cache_dir` (``GRANCHUTE_CACHE_DIR``).
    """
    return _runtime.cache_dir()


def backend() -> Literal["pyfftw", "scipy"]:
    """The FFT backend in use: ``"pyfftw"`` if it imports (and is not disabled), else ``"scipy"``."""
    return "pyfftw" if _pyfftw() is not None else "scipy"


def _pyfftw() -> Any:
    """The pyfftw module, or None for the scipy fallback; imported once, under the lock."""
    mod = _STATE["pyfftw"]
    if mod is None:
        with _LOCK:
            mod = _STATE["pyfftw"]
            if mod is None:
                mod = False
                if not _runtime.fft_backend_forced_scipy():
                    try:
                        mod = _import_pyfftw_core()
                    except ImportError:  # pragma: no cover - pyfftw is a core dependency
                        mod = False
                _STATE["pyfftw"] = mod
    return mod or None


def _import_pyfftw_core() -> Any:
    """``import pyfftw`` without running ``pyfftw.interfaces`` (about 0.5 s saved per process).

    ``pyfftw/__init__.py`` imports its ``interfaces`` subpackage, which imports ``scipy.fftpack``
    and, when dask is installed, ``dask.array``: about 0.55 s of a ``granchute analyze`` start-up,
    for wrappers granchute never uses (it needs only ``FFTW``, ``empty_aligned`` and the wisdom
    functions). A placeholder module stands in for ``pyfftw.interfaces`` while pyfftw's package
    runs and is removed at once, so that a later ``import pyfftw.interfaces`` (by anyone) imports
    the real one. When pyfftw is already imported, it is returned as it is; when its package fails
    with the placeholder (another pyfftw version), it is imported plainly.

    Returns
    -------
    module
        ``pyfftw``.

    Raises
    ------
    ImportError
        When pyfftw is not installed.
    """
    import sys
    import types

    if "pyfftw" in sys.modules:  # a plain import waits while another thread initialises it
        import pyfftw

        return pyfftw
    name = "pyfftw.interfaces"
    placeholder = None
    if name not in sys.modules:
        placeholder = types.ModuleType(name)
        sys.modules[name] = placeholder
    try:
        import pyfftw
    except ImportError:
        if placeholder is None:
            raise
        pyfftw = None  # a pyfftw whose package needs more of its interfaces: import it plainly
    finally:
        if placeholder is not None and sys.modules.get(name) is placeholder:
            del sys.modules[name]
    if pyfftw is None:
        sys.modules.pop("pyfftw", None)
        import pyfftw
    elif placeholder is not None and getattr(pyfftw, "interfaces", None) is placeholder:
        delattr(pyfftw, "interfaces")
    return pyfftw


def _wisdom_path(pyfftw: Any) -> Path:
    return cache_dir() / f"fftw-wisdom-{pyfftw.__version__}.txt"


def _load_wisdom(pyfftw: Any) -> None:
    if _STATE["wisdom_loaded"]:
        return
    _STATE["wisdom_loaded"] = True
    path = _wisdom_path(pyfftw)
    try:
        parts = path.read_bytes().split(b"\n--granchute--\n")
    except OSError:
        return
    if len(parts) == 3:
        pyfftw.import_wisdom(tuple(parts))  # returns booleans; stale wisdom is simply ignored


def _save_wisdom(pyfftw: Any) -> None:
    from granchute._fileio import atomic_path

    try:
        with atomic_path(_wisdom_path(pyfftw)) as tmp:
            tmp.write_bytes(b"\n--granchute--\n".join(pyfftw.export_wisdom()))
    except OSError:  # a read-only home is not an error: planning just repeats next time
        pass


def _plan(shape: tuple[int, ...], dtype: np.dtype[Any]) -> Any:
    """This thread's ``pyfftw.FFTW`` plan for a real transform of ``shape`` along its last axis."""
    plans: dict[tuple[tuple[int, ...], str], Any] | None = getattr(_LOCAL, "plans", None)
    if plans is None:
        plans = _LOCAL.plans = {}
    key = (shape, dtype.str)
    plan = plans.get(key)
    if plan is None:
        plan = plans[key] = _new_plan(shape, dtype)
    return plan


def _new_plan(shape: tuple[int, ...], dtype: np.dtype[Any]) -> Any:
    pyfftw = _pyfftw()
    with _LOCK:
        n = shape[-1]
        flag = "FFTW_MEASURE" if _PLANNER == "FFTW_MEASURE" and n <= _MEASURE_MAX else "FFTW_ESTIMATE"
        if flag == "FFTW_MEASURE":  # wisdom would hand measured plans to ESTIMATE too: read only when measuring
            _load_wisdom(pyfftw)
        a = pyfftw.empty_aligned(shape, dtype=dtype)
        cdt = np.complex64 if dtype == np.float32 else np.complex128
        b = pyfftw.empty_aligned((*shape[:-1], n // 2 + 1), dtype=cdt)
        plan = pyfftw.FFTW(a, b, axes=(-1,), flags=(flag,), threads=_runtime.fft_threads())
        if flag == "FFTW_MEASURE":
            _save_wisdom(pyfftw)
    return plan


def rfft(x: NDArray[Any], *, recurring: bool = True) -> NDArray[np.complexfloating[Any, Any]]:
    """Real FFT along the last axis, unnormalised (as ``numpy.fft.rfft``); safe from any thread.

    Parameters
    ----------
    x : ndarray, shape (..., n), float32 or float64
        Real input (float32 stays float32: complex64 output).
    recurring : bool, keyword-only
        Whether transforms of this shape recur (the records of a campaign, the blocks of a file):
        they get a pyfftw plan. A shape that will not (an overlap set by a measured delay) is
        transformed by ``numpy.fft`` without one: planning costs 1–5 ms, 3–30 such transforms.

    Returns
    -------
    ndarray, shape (..., n // 2 + 1), complex
        X_m = sum_n x_n exp(-2 pi i m n / n_total); a fresh array (never the plan's buffer).
    """
    x = np.asarray(x)
    if x.dtype not in (np.float32, np.float64):
        x = x.astype(np.float64)
    if not recurring:
        out = np.fft.rfft(x, axis=-1)
        return out.astype(np.complex64) if x.dtype == np.float32 else out
    if _pyfftw() is None:
        import scipy.fft

        return scipy.fft.rfft(x, axis=-1)
    x2 = x.reshape(-1, x.shape[-1]) if x.ndim != 1 else x
    plan = _plan(tuple(x2.shape), x2.dtype)
    out = plan(x2, ortho=False, normalise_idft=True).copy()
    return out.reshape((*x.shape[:-1], out.shape[-1]))


@functools.lru_cache(maxsize=1024)
def fast_length_below(n: int) -> int:
    """The largest 5-smooth length (2^a 3^b 5^c) not above ``n`` (n >= 1).

    A length with a large prime factor makes an FFT 20-60 times slower (docs/performance.md,
    "FFT backend"). The same as ``scipy.fft.prev_fast_len(n, real=True)`` (checked for every n up
    to 20000 in the tests), kept because importing ``scipy.fft`` costs about 0.18 s, which the
    analysis chain otherwise never pays.
    """
    if n < 1:
        raise ValueError(f"n={n} must be at least 1")
    best = 1
    p5 = 1
    while p5 <= n:
        p3 = p5
        while p3 <= n:
            m = p3
            while m * 2 <= n:
                m *= 2
            best = max(best, m)
            p3 *= 3
        p5 *= 5
    return best
