"""FFT backend of the signal chain: pyfftw with reused plans and cached wisdom, scipy.fft as fallback.

Nothing happens at import: pyfftw is imported, wisdom is read and plans are built on the first
transform that needs them. Plans (``pyfftw.FFTW`` objects) are kept per (shape, dtype) for the
life of the process and reused; their output buffer is overwritten on each call, so every
function here returns a copy. Wisdom is process-global in FFTW; granchute reads it once from
``<cache>/fftw-wisdom-<version>.txt`` and writes it back (atomically) when a new ``FFTW_MEASURE``
plan was made. ``<cache>`` is ``$GRANCHUTE_CACHE_DIR``, else ``$XDG_CACHE_HOME/granchute``, else
``~/.cache/granchute``.

The backend is pyfftw when it imports, else ``scipy.fft``; ``GRANCHUTE_FFT_BACKEND=scipy`` forces
the fallback (REFERENCE §7: threads > 1 can hang under multiprocessing, so plans use one thread
unless ``GRANCHUTE_FFT_THREADS`` says otherwise).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

__all__ = ["backend", "cache_dir", "fast_length_below", "rfft"]

_PLANS: dict[tuple[tuple[int, ...], str], Any] = {}
_STATE: dict[str, Any] = {"pyfftw": None, "wisdom_loaded": False, "new_measure_plans": 0}
_LOCK = threading.Lock()
_MEASURE_MAX = 1 << 16
"""Transforms up to this length are planned with FFTW_MEASURE (cheap there, cached as wisdom)."""


def cache_dir() -> Path:
    """The user cache folder of granchute (created on first write, never at import)."""
    env = os.environ.get("GRANCHUTE_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "granchute"


def backend() -> Literal["pyfftw", "scipy"]:
    """The FFT backend in use: ``"pyfftw"`` if it imports (and is not disabled), else ``"scipy"``."""
    return "pyfftw" if _pyfftw() is not None else "scipy"


def _pyfftw() -> Any:
    if _STATE["pyfftw"] is None:
        mod: Any = False
        if os.environ.get("GRANCHUTE_FFT_BACKEND", "").lower() != "scipy":
            try:
                mod = _import_pyfftw_core()
            except ImportError:  # pragma: no cover - pyfftw is a core dependency
                mod = False
        _STATE["pyfftw"] = mod
    return _STATE["pyfftw"] or None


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

    if "pyfftw" in sys.modules:
        return sys.modules["pyfftw"]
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
    pyfftw = _pyfftw()
    key = (shape, dtype.str)
    with _LOCK:
        plan = _PLANS.get(key)
        if plan is None:
            _load_wisdom(pyfftw)
            n = shape[-1]
            flag = "FFTW_MEASURE" if n <= _MEASURE_MAX else "FFTW_ESTIMATE"
            a = pyfftw.empty_aligned(shape, dtype=dtype)
            cdt = np.complex64 if dtype == np.float32 else np.complex128
            b = pyfftw.empty_aligned((*shape[:-1], n // 2 + 1), dtype=cdt)
            threads = int(os.environ.get("GRANCHUTE_FFT_THREADS", "1"))
            plan = pyfftw.FFTW(a, b, axes=(-1,), flags=(flag,), threads=threads)
            _PLANS[key] = plan
            if flag == "FFTW_MEASURE":
                _save_wisdom(pyfftw)
    return plan


def rfft(x: NDArray[Any]) -> NDArray[np.complexfloating[Any, Any]]:
    """Real FFT along the last axis, unnormalised (as ``numpy.fft.rfft``).

    Parameters
    ----------
    x : ndarray, shape (..., n), float32 or float64
        Real input (float32 stays float32: complex64 output).

    Returns
    -------
    ndarray, shape (..., n // 2 + 1), complex
        X_m = sum_n x_n exp(-2 pi i m n / n_total); a fresh array (never the plan's buffer).
    """
    x = np.asarray(x)
    if x.dtype not in (np.float32, np.float64):
        x = x.astype(np.float64)
    if _pyfftw() is None:
        import scipy.fft

        return scipy.fft.rfft(x, axis=-1)
    x2 = x.reshape(-1, x.shape[-1]) if x.ndim != 1 else x
    plan = _plan(tuple(x2.shape), x2.dtype)
    out = plan(x2, ortho=False, normalise_idft=True).copy()
    return out.reshape((*x.shape[:-1], out.shape[-1]))


def fast_length_below(n: int) -> int:
    """The largest 5-smooth length (2^a 3^b 5^c) not above ``n`` (n >= 1).

    A length with a large prime factor makes an FFT 20-60 times slower (REFERENCE §6).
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
