"""Signal chain: photodetector counts → surface deformation δh → harmonics of the forcing, spectra.

Forterre & Pouliquen (2003, §3.2–3.3) measure the free-surface deformation from the transmitted
light, δh(t) = −L_a (ln I(t) − ⟨ln I⟩), then take the amplitude a_f and phase φ_f of each harmonic
of the forcing, δh_f = a_f cos(2π f t − φ_f) (their §3.3). This module does that chain:

* :func:`counts_to_dh` / :func:`recording_to_dh`: dark offset removed, non-positive and saturated
  samples masked and counted, optional block averaging before the log (gain and delay corrected at
  the harmonics), float32 log where precision allows, read in bounded-memory chunks.
* :func:`extract_harmonics`: amplitudes and phases of f0 … K·f0 by least squares at the known
  frequency (``"lsq"``, the default, exact for any number of cycles and samples per period) or by
  the paper's FFT over an integer number of cycles (``"fft"``), with cycle-by-cycle complex
  amplitudes, calibrated 1σ errors from the noise around each harmonic and the cycle-to-cycle
  scatter, and slow drift fitted jointly (``"lsq"``) so that it does not leak into the harmonics.
* :func:`estimate_forcing_hz`: f0 from the spectrum, refined by the phase progression across cycles.
* :func:`power_spectrum`: power spectra averaged over segments of whole cycles (paper fig. 6b, d).
* :func:`cross_spectral_phase`: the cross-spectral phase of broadband content between two probes,
  integrated up from f = 0 (used by :mod:`granchute.dispersion` to fix integer cycle counts).

Phase convention (DESIGN.md): δh_f(t) = a cos(2π f (t − t0_s) − φ), i.e. φ is the phase at the first
sample time ``t0_s`` of the recording; complex amplitudes are c = a e^{−iφ}, so that
δh_f = Re(c e^{2πi f (t − t0_s)}).

Log bias (REFERENCE §5): with relative (multiplicative) intensity noise r, ln I has noise r and the
amplitudes are unbiased; with additive noise of relative size r the amplitude is biased upward by
about r² (+1.2 % at r = 0.1). Averaging B counts before the log divides the noise variance, and so
this bias, by B (r² → r²/B); the block mean's own gain H_B(f) = sin(π f B/fs)/(B sin(π f/fs)) and
delay (B − 1)/(2 fs) are corrected exactly at each harmonic. The second-order difference between
ln(mean I) and mean(ln I) inside a block is (a_lnI²/4)(π f B/fs)²/3 for a harmonic of log amplitude
a_lnI, i.e. below 1e-4 a_lnI² at the default block length: negligible.
"""

from __future__ import annotations

import contextlib
import math
import threading
import warnings
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.errors import DataQualityWarning, RecordingError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from granchute.recording import Recording

__all__ = [
    "CrossPhase",
    "DeltaH",
    "ForcingEstimate",
    "Harmonics",
    "NoiseSpectra",
    "Spectrum",
    "averaged_spectrum_for_report",
    "block_response",
    "counts_to_dh",
    "cross_spectral_phase",
    "estimate_forcing_hz",
    "extract_harmonics",
    "noise_spectra",
    "power_spectrum",
    "recording_to_dh",
]

Method = Literal["lsq", "fft"]
DEFAULT_METHOD: Method = "lsq"
"""Default extraction: least squares, the better of the two in benchmarks/harmonic_methods.py."""

_CHUNK_SAMPLES = 1 << 20
_SUB_SAMPLES = 1 << 16
"""Samples per probe converted and block-summed at a time: the float copy stays in the L2 cache."""


# ============================================================================ BLAS threads
_BLAS: dict[str, Any] = {"funcs": None, "depth": 0, "saved": []}
_BLAS_LOCK = threading.Lock()
_BLAS_SYMBOLS = (
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
    ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
    ("openblas_get_num_threads", "openblas_set_num_threads"),
)


def _openblas_thread_controls() -> list[tuple[Any, Any]]:
    """(get, set) thread-count functions of every OpenBLAS loaded in this process (found once).

    Found through ``/proc/self/maps`` (Linux), so it covers numpy's bundled ``scipy_openblas`` and
    a system or conda ``libopenblas``; elsewhere, or for another BLAS, the list is empty and
    :func:`_single_thread_blas` does nothing.
    """
    if _BLAS["funcs"] is None:
        import ctypes

        funcs: list[tuple[Any, Any]] = []
        try:
            with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
                paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and "/" in ln})
        except OSError:
            paths = []
        for path in paths:
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for get_name, set_name in _BLAS_SYMBOLS:
                get_f, set_f = getattr(lib, get_name, None), getattr(lib, set_name, None)
                if get_f is not None and set_f is not None:
                    get_f.restype = ctypes.c_int
                    set_f.argtypes = [ctypes.c_int]
                    set_f.restype = None
                    funcs.append((get_f, set_f))
                    break
        _BLAS["funcs"] = funcs
    return list(_BLAS["funcs"])


@contextlib.contextmanager
def _single_thread_blas() -> Iterator[None]:
    """Run the enclosed BLAS calls on one thread, then restore OpenBLAS's thread count.

    The signal chain's matrix products (block sums, the block GEMM of the least squares) are
    memory-bound: a second BLAS thread does not speed them up, and on a shared machine its
    synchronisation and spin-waiting slow every step down, the next passes over memory included
    (2–3× on the 2-core machine of REFERENCE §6). Nested and concurrent uses share one saved value.
    The number of threads only changes the order of float32 additions inside the products, i.e.
    results within float rounding.
    """
    with _BLAS_LOCK:
        if _BLAS["depth"] == 0:
            funcs = _openblas_thread_controls()
            _BLAS["saved"] = [(set_f, int(get_f())) for get_f, set_f in funcs]
            for set_f, nt in _BLAS["saved"]:
                if nt != 1:
                    set_f(1)
        _BLAS["depth"] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            _BLAS["depth"] -= 1
            if _BLAS["depth"] == 0:
                for set_f, nt in _BLAS["saved"]:
                    if nt != 1:
                        set_f(nt)
                _BLAS["saved"] = []


# ============================================================================ counts → δh
@dataclass(frozen=True, eq=False)
class DeltaH:
    """Surface deformation δh of every probe, from :func:`counts_to_dh`.

    Attributes
    ----------
    dh : ndarray, shape (n_probes, n)
        δh = −L_a (ln I − ⟨ln I⟩) [m]; in units of L_a (i.e. −δ ln I) when ``la_m`` is None.
        Masked samples hold 0.
    fs_hz : float
        Sampling rate of ``dh`` [Hz]: the recording's rate divided by ``block``.
    t0_s : float
        Time of the recording's first sample [s]; phases are referred to it.
    delay_s : float
        Time of ``dh[:, 0]`` after ``t0_s`` [s]: (block − 1)/(2 fs_source), the block mean's delay.
    block : int
        Number of counts averaged before the log.
    source_fs_hz : float
        Sampling rate of the counts [Hz].
    la_m : float or None
        Attenuation length used [m]; None means ``dh`` is in units of L_a.
    mask : ndarray of bool, shape (n_probes, n), or None
        True where a sample of ``dh`` is unusable (every count in its block non-positive or
        saturated); None when nothing is masked.
    n_nonpositive : ndarray of int, shape (n_probes,)
        Counts at or below the dark level (after removing ``dark_counts``), per probe.
    n_saturated : ndarray of int, shape (n_probes,)
        Counts at or beyond the ADC range (``adc_max_counts`` / ``adc_min_counts``), per probe.
    n_source_samples : int
        Number of counts per probe that were read.
    warnings : tuple of str
        Data-quality messages (also issued as :class:`DataQualityWarning`).
    """

    dh: NDArray[np.floating[Any]]
    fs_hz: float
    t0_s: float
    delay_s: float
    block: int
    source_fs_hz: float
    la_m: float | None
    mask: NDArray[np.bool_] | None
    n_nonpositive: NDArray[np.int64]
    n_saturated: NDArray[np.int64]
    n_source_samples: int
    warnings: tuple[str, ...] = ()

    @property
    def unit(self) -> str:
        """``"m"`` when ``la_m`` is known, else ``"L_a"``."""
        return "m" if self.la_m is not None else "L_a"

    @property
    def n_probes(self) -> int:
        """Number of probes."""
        return int(self.dh.shape[0])


def block_response(f_hz: ArrayLike, block: int, fs_hz: float) -> NDArray[np.float64]:
    """Gain of the mean of ``block`` consecutive samples at frequency f, delay removed.

    H_B(f) = sin(π f B / fs) / (B sin(π f / fs)); the delay (B − 1)/(2 fs) is pure and is
    corrected by the time stamp :attr:`DeltaH.delay_s`.

    Parameters
    ----------
    f_hz : array_like
        Frequencies [Hz].
    block : int
        Block length B [samples].
    fs_hz : float
        Rate of the averaged samples [Hz].
    """
    f = np.asarray(f_hz, dtype=np.float64)
    if block == 1:
        return np.ones_like(f)
    x = np.pi * f / fs_hz
    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.sin(block * x) / (block * np.sin(x))
    return np.where(x == 0, 1.0, h)


def _auto_block(fs_hz: float) -> int:
    """Default block: the longest ≤ 100 samples that keeps at least 2 kHz after averaging."""
    return int(max(1, min(100, math.floor(fs_hz / 2000.0))))


def _iter_chunks(intensity: Any, chunk: int) -> Iterator[NDArray[Any]]:
    n = intensity.shape[1]
    for s in range(0, n, chunk):
        yield np.asarray(intensity[:, s:s + chunk])


def counts_to_dh(
    intensity: ArrayLike | Iterable[NDArray[Any]],
    fs_hz: float,
    *,
    la_m: float | None = None,
    dark_counts: float | ArrayLike | None = None,
    adc_min_counts: float | None = None,
    adc_max_counts: float | None = None,
    block: int | Literal["auto"] = "auto",
    precision: Literal["auto", "float32", "float64"] = "auto",
    nonpositive: Literal["mask", "raise"] = "mask",
    t0_s: float = 0.0,
    chunk_samples: int = _CHUNK_SAMPLES,
    source: str = "recording",
) -> DeltaH:
    """Convert transmitted light to surface deformation, δh = −L_a (ln I − ⟨ln I⟩).

    Forterre & Pouliquen (2003), §3.2: I = I0 exp(−h/L_a), so δh is independent of I0 and of the
    detector gain once the dark offset is removed. The counts are read in chunks of
    ``chunk_samples`` per probe, so that a memory-mapped or streamed recording is never loaded
    whole; the block means (and ``dh``) are ``block`` times smaller than the counts.

    Parameters
    ----------
    intensity : array_like, shape (n_probes, n_samples), or iterable of such chunks
        Counts (int16) or float volts/counts. A memmap is read chunk by chunk.
    fs_hz : float
        Sampling rate of the counts [Hz].
    la_m : float, optional
        Attenuation length L_a [m]. Without it ``dh`` is in units of L_a (−δ ln I).
    dark_counts : float or array_like of shape (n_probes,), optional
        Detector output with the light off [same unit as intensity]; subtracted first.
    adc_min_counts, adc_max_counts : float, optional
        ADC range: samples at or beyond it are flagged saturated and masked.
    block : int or "auto", keyword-only
        Counts averaged before the log. ``"auto"`` takes the longest block ≤ 100 that keeps a rate
        ≥ 2 kHz (50 at 100 kHz). Averaging lowers additive noise, hence the log bias, by ``block``;
        its gain and delay are corrected at the harmonics (see :func:`block_response`).
    precision : {"auto", "float32", "float64"}, keyword-only
        Float type of the log. ``"auto"``: float32 for integer counts of ≤ 16 bits and float32
        input (int16 quantisation, σ_lnI ≥ 0.29/I ≥ 9e-6, lies far above float32 resolution of the
        normalised log, ≈ 1e-7), float64 otherwise.
    nonpositive : {"mask", "raise"}, keyword-only
        What to do with counts at or below the dark level (no logarithm exists): mask and count
        them (default), or raise :class:`RecordingError`.
    t0_s : float, keyword-only
        Time of the first sample [s].
    chunk_samples : int, keyword-only
        Samples per probe read at a time (a multiple of ``block`` is used).
    source : str, keyword-only
        Name used in messages.

    Returns
    -------
    DeltaH
        δh with its rate, delay, masks and counts of bad samples.

    Raises
    ------
    RecordingError
        Non-positive counts with ``nonpositive="raise"``, a probe with no usable sample, or
        a bad ``block``/``fs_hz``.
    """
    if not (fs_hz > 0 and math.isfinite(fs_hz)):
        raise RecordingError(f"{source}: fs_hz={fs_hz!r} must be a positive sampling rate")
    b = _auto_block(fs_hz) if block == "auto" else int(block)
    if b < 1:
        raise RecordingError(f"{source}: block={block!r} must be a positive number of samples (or 'auto')")
    if isinstance(intensity, np.ndarray) or not isinstance(intensity, Iterable) or hasattr(intensity, "shape"):
        arr = intensity if hasattr(intensity, "shape") else np.asarray(intensity)
        if arr.ndim == 1:  # type: ignore[union-attr]
            arr = arr[np.newaxis, :]  # type: ignore[index]
        in_dtype = np.dtype(arr.dtype)  # type: ignore[union-attr]
        chunk = max(b, (chunk_samples // b) * b)
        chunks: Iterable[NDArray[Any]] = _iter_chunks(arr, chunk)
    else:
        it = iter(intensity)  # type: ignore[arg-type]
        first = np.atleast_2d(np.asarray(next(it)))
        in_dtype = first.dtype
        chunks = _chain_first(first, it)  # type: ignore[arg-type]
    if precision == "auto":
        ftype: type[np.floating[Any]] = (
            np.float32 if (in_dtype.kind in "iu" and in_dtype.itemsize <= 2) or in_dtype == np.float32
            else np.float64
        )
    else:
        ftype = np.float32 if precision == "float32" else np.float64
    sums: list[NDArray[Any]] = []
    goods: list[NDArray[Any] | None] = []
    any_masked = False
    n_read = 0
    n_probes = -1
    nonpos = sat = np.zeros(0, dtype=np.int64)
    dark = None
    carry: NDArray[Any] | None = None
    ones = np.ones(b, dtype=ftype)
    sub = b * max(1, (_SUB_SAMPLES // b) // 64 * 64)  # whole groups of 64 blocks (same BLAS row tiling)
    scratch: NDArray[Any] | None = None
    for piece in chunks:
        raw = np.atleast_2d(np.asarray(piece))
        if n_probes < 0:
            n_probes = raw.shape[0]
            nonpos = np.zeros(n_probes, dtype=np.int64)
            sat = np.zeros(n_probes, dtype=np.int64)
            if dark_counts is not None:
                dk = np.asarray(dark_counts, dtype=np.float64).reshape(-1, 1)
                dark = np.broadcast_to(dk, (n_probes, 1)).astype(ftype)
            scratch = np.empty(n_probes * sub, dtype=ftype)
        elif raw.shape[0] != n_probes:
            raise RecordingError(f"{source}: a chunk has {raw.shape[0]} probes, expected {n_probes}")
        n_read += raw.shape[1]
        if carry is not None:
            raw = np.concatenate([carry, raw], axis=1)
            carry = None
        usable = (raw.shape[1] // b) * b
        if usable < raw.shape[1]:
            carry = raw[:, usable:]
            raw = raw[:, :usable]
        if usable == 0:
            continue
        assert scratch is not None
        # Work through the chunk in cache-sized pieces: the conversion, the checks and the block
        # sums then read the float copy from cache, and the counts cross memory only once.
        with _single_thread_blas():
            for s0 in range(0, usable, sub):
                r = raw[:, s0:s0 + sub]
                x = scratch[: r.size].reshape(r.shape)
                s, g, masked = _block_sums(r, x, dark=dark, ones=ones, sat=sat, nonpos=nonpos,
                                           adc_min_counts=adc_min_counts, adc_max_counts=adc_max_counts,
                                           nonpositive=nonpositive, dark_counts=dark_counts, source=source)
                any_masked |= masked
                sums.append(s)
                goods.append(g)
    if n_probes < 0 or not sums:
        raise RecordingError(f"{source}: no samples to analyse (fewer than block={b} per probe)")
    total = np.concatenate(sums, axis=1)
    ngood = (np.concatenate([np.full(s.shape, b, dtype=ftype) if g is None else g
                             for s, g in zip(sums, goods, strict=True)], axis=1)
             if any_masked else None)
    mask = None
    if ngood is not None:
        mask = ngood <= 0
        total = np.where(mask, 1.0, total / np.maximum(ngood, 1)).astype(ftype)
    else:
        total /= ftype(b)
    # normalise by a per-probe reference level so the float32 log keeps full resolution
    warns: list[str] = []
    dh = np.empty_like(total)
    for p in range(n_probes):
        row = total[p]
        good = ~mask[p] if mask is not None else None
        vals = row[good] if good is not None else row
        if vals.size == 0:
            raise RecordingError(
                f"{source}: probe {p} has no usable sample (all dark or saturated); "
                f"check the detector, --dark-counts and the ADC range"
            )
        ref = float(np.median(vals[:: max(1, vals.size // 4096)]))
        np.multiply(row, ftype(1.0 / ref), out=dh[p])
        np.log(dh[p], out=dh[p])
        if good is not None:
            dh[p][~good] = 0
            mean = float(np.sum(dh[p], dtype=np.float64) / max(1, good.sum()))
            dh[p] -= ftype(mean)
            dh[p][~good] = 0
        else:
            dh[p] -= ftype(np.mean(dh[p], dtype=np.float64))
    dh *= ftype(-(la_m if la_m is not None else 1.0))
    for p in range(n_probes):
        if nonpos[p]:
            warns.append(f"{source}: probe {p}: {int(nonpos[p])} of {n_read} samples at or below the dark "
                         f"level were masked")
        if sat[p]:
            warns.append(f"{source}: probe {p}: {int(sat[p])} of {n_read} samples saturated the ADC and were "
                         f"masked")
    for w in warns:
        warnings.warn(w, DataQualityWarning, stacklevel=2)
    fs_out = fs_hz / b
    return DeltaH(dh=dh, fs_hz=fs_out, t0_s=float(t0_s), delay_s=(b - 1) / (2.0 * fs_hz), block=b,
                  source_fs_hz=float(fs_hz), la_m=la_m, mask=mask, n_nonpositive=nonpos, n_saturated=sat,
                  n_source_samples=n_read, warnings=tuple(warns))


def _block_sums(
    raw: NDArray[Any],
    x: NDArray[Any],
    *,
    dark: NDArray[Any] | None,
    ones: NDArray[Any],
    sat: NDArray[np.int64],
    nonpos: NDArray[np.int64],
    adc_min_counts: float | None,
    adc_max_counts: float | None,
    nonpositive: str,
    dark_counts: Any,
    source: str,
) -> tuple[NDArray[Any], NDArray[Any] | None, bool]:
    """Sums of ``ones.size`` consecutive counts minus the dark level, bad samples left out.

    Parameters
    ----------
    raw : ndarray, shape (n_probes, m)
        Counts; m is a multiple of the block length.
    x : ndarray, shape (n_probes, m)
        Float scratch buffer of the log's type, overwritten with the dark-corrected counts.
    dark : ndarray, shape (n_probes, 1), or None
        Dark level in the float type.
    ones : ndarray, shape (block,)
        Ones in the float type (the block sum is a matrix-vector product).
    sat, nonpos : ndarray of int, shape (n_probes,)
        Running counts of saturated and non-positive samples, updated in place.
    adc_min_counts, adc_max_counts : float or None
        ADC range.
    nonpositive : {"mask", "raise"}
        Policy for counts at or below the dark level.
    dark_counts : object
        The user's dark level, for messages.
    source : str
        Name used in messages.

    Returns
    -------
    sums : ndarray, shape (n_probes, m // block)
        Block sums of the usable dark-corrected counts.
    good : ndarray, shape (n_probes, m // block), or None
        Number of usable counts in each block; None when all are usable.
    masked : bool
        Whether any sample was left out.
    """
    n_probes = raw.shape[0]
    b = ones.size
    integer = raw.dtype.kind in "iu"
    satmask = None
    if adc_max_counts is not None or adc_min_counts is not None:
        hi = adc_max_counts if adc_max_counts is not None else np.inf
        lo = adc_min_counts if adc_min_counts is not None else -np.inf
        if raw.max() >= hi or raw.min() <= lo:
            satmask = (raw >= hi) | (raw <= lo)
            sat += satmask.sum(axis=1)
    if dark is not None:
        np.subtract(raw, dark, out=x, dtype=x.dtype)
    else:
        np.copyto(x, raw, casting="unsafe")
    if integer:
        # x = fl(raw) - fl(dark) is exact in sign (IEEE subtraction is zero only for equal
        # operands), so x <= 0 exactly where raw <= dark: test the narrow counts instead.
        thr = dark[:, 0] if dark is not None else 0
        any_nonpos = bool(np.any(raw.min(axis=1) <= thr))
    else:
        any_nonpos = bool(x.min() <= 0)
    bad = satmask
    if any_nonpos:
        npmask = x <= 0
        cnt = npmask.sum(axis=1)
        if nonpositive == "raise":
            raise RecordingError(
                f"{source}: {int(cnt.sum())} samples are at or below the dark level "
                f"(dark_counts={dark_counts!r}); no logarithm exists there. Check --dark-counts, "
                f"or let granchute mask them (nonpositive='mask')"
            )
        nonpos += cnt
        bad = npmask if bad is None else (bad | npmask)
    g = None
    masked = False
    if bad is not None and bad.any():
        masked = True
        x[bad] = 0
        g = ((~bad).astype(x.dtype).reshape(-1, b) @ ones).reshape(n_probes, -1)
    s = (x.reshape(-1, b) @ ones).reshape(n_probes, -1)
    return s, g, masked


def _chain_first(first: NDArray[Any], rest: Iterator[NDArray[Any]]) -> Iterator[NDArray[Any]]:
    yield first
    yield from rest


def recording_to_dh(rec: Recording, *, chunks: Iterable[NDArray[Any]] | None = None,
                    block: int | Literal["auto"] = "auto",
                    precision: Literal["auto", "float32", "float64"] = "auto",
                    nonpositive: Literal["mask", "raise"] = "mask",
                    chunk_samples: int = _CHUNK_SAMPLES) -> DeltaH:
    """:func:`counts_to_dh` with the recording's rate, L_a, dark level, ADC range and t0.

    ``rec.intensity`` (an array or a read-only memmap) is sliced chunk by chunk; or give
    ``chunks``, an iterable of (n_probes, m) blocks (e.g. from ``granchute.recording.iter_chunks``),
    and ``rec`` only supplies the metadata: an out-of-core recording is then read in bounded memory.
    """
    src: Any = rec.intensity if chunks is None else chunks
    return counts_to_dh(src, rec.fs_hz, la_m=rec.la_m, dark_counts=rec.dark_counts,
                        adc_min_counts=rec.adc_min_counts, adc_max_counts=rec.adc_max_counts, block=block,
                        precision=precision, nonpositive=nonpositive, t0_s=rec.t0_s,
                        chunk_samples=chunk_samples, source=rec.source or "recording")


# ============================================================================ harmonics
@dataclass(frozen=True, eq=False)
class Harmonics:
    """Amplitudes and phases of the harmonics f0 … K·f0 at every probe.

    Convention: δh_k(t) = a cos(2π f_k (t − t0_s) − φ) = Re(c e^{2πi f_k (t − t0_s)}), c = a e^{−iφ}
    (Forterre & Pouliquen 2003, §3.3). Amplitudes are in ``unit``: metres, or units of L_a when
    L_a is unknown (relative quantities σ and v_φ do not need it).

    Attributes
    ----------
    f0_hz : float
        Forcing frequency [Hz].
    harmonic : ndarray of int, shape (K,)
        1 … K.
    frequency_hz : ndarray, shape (K,)
        k f0 [Hz].
    complex_amplitude : ndarray of complex, shape (n_probes, K)
        c = a e^{−iφ} [unit].
    amplitude : ndarray, shape (n_probes, K)
        a = |c| [unit].
    phase_rad : ndarray, shape (n_probes, K)
        φ = −arg c, wrapped to (−π, π] [rad].
    amplitude_err, phase_err_rad : ndarray, shape (n_probes, K)
        1σ errors [unit], [rad].
    cov : ndarray, shape (n_probes, K, 2, 2)
        Covariance of (Re c, Im c) [unit²].
    per_cycle : ndarray of complex, shape (n_probes, n_blocks, K)
        Complex amplitude fitted on each block of ``cycles_per_block`` cycles, referred to t0_s
        (NaN for blocks with masked samples).
    block_s : float
        Duration of one block [s].
    noise_psd : ndarray, shape (n_probes, K)
        One-sided noise power spectral density around each harmonic [unit²/Hz].
    scatter_ratio : ndarray, shape (n_probes, K)
        Cycle-to-cycle variance of the mean over the noise-based variance (≈ 1 for stationary noise).
    error_source : ndarray of str, shape (n_probes, K)
        ``"noise"``, or ``"scatter"`` where the cycle-to-cycle scatter was significantly larger
        (99 %) and the errors were inflated to it.
    method : str
        ``"lsq"`` or ``"fft"``.
    t0_s : float
        Reference time of the phases [s].
    unit : str
        ``"m"`` or ``"L_a"``.
    n_samples : int
        Samples used per probe.
    fs_hz : float
        Rate of the samples used [Hz].
    """

    f0_hz: float
    harmonic: NDArray[np.int64]
    frequency_hz: NDArray[np.float64]
    complex_amplitude: NDArray[np.complex128]
    amplitude: NDArray[np.float64]
    phase_rad: NDArray[np.float64]
    amplitude_err: NDArray[np.float64]
    phase_err_rad: NDArray[np.float64]
    cov: NDArray[np.float64]
    per_cycle: NDArray[np.complex128]
    block_s: float
    noise_psd: NDArray[np.float64]
    scatter_ratio: NDArray[np.float64]
    error_source: NDArray[np.str_]
    method: str
    t0_s: float
    unit: str
    n_samples: int
    fs_hz: float
    warnings: tuple[str, ...] = field(default=())

    @property
    def n_probes(self) -> int:
        """Number of probes (rows)."""
        return int(self.complex_amplitude.shape[0])

    @property
    def amplitude_m(self) -> NDArray[np.float64]:
        """Amplitudes in metres; raises when L_a was unknown."""
        if self.unit != "m":
            raise RecordingError("amplitudes are in units of L_a: give la_m (--la-mm) to get metres")
        return self.amplitude

    def to_frame(self) -> pd.DataFrame:
        """One row per (probe, harmonic)."""
        import pandas as pd

        p, k = np.meshgrid(np.arange(self.n_probes), np.arange(self.harmonic.size), indexing="ij")
        u = "m" if self.unit == "m" else "la"
        return pd.DataFrame({
            "probe": p.ravel(), "harmonic": self.harmonic[k.ravel()],
            "frequency_hz": self.frequency_hz[k.ravel()],
            f"amplitude_{u}": self.amplitude.ravel(), f"amplitude_err_{u}": self.amplitude_err.ravel(),
            "phase_rad": self.phase_rad.ravel(), "phase_err_rad": self.phase_err_rad.ravel(),
            "error_source": self.error_source.ravel(),
        })

    def to_dict(self) -> dict[str, Any]:
        """Plain lists, for JSON."""
        return {"f0_hz": self.f0_hz, "method": self.method, "unit": self.unit, "t0_s": self.t0_s,
                "frequency_hz": self.frequency_hz.tolist(), "amplitude": self.amplitude.tolist(),
                "amplitude_err": self.amplitude_err.tolist(), "phase_rad": self.phase_rad.tolist(),
                "phase_err_rad": self.phase_err_rad.tolist()}


def _wrap(phi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Wrap to (−π, π]."""
    return np.pi - np.mod(np.pi - phi, 2 * np.pi)


def _chi2_ratio_99(dof: int) -> float:
    """99 % quantile of χ²(dof)/dof (Wilson–Hilferty), for the scatter test."""
    z = 2.3263478740408408
    a = 2.0 / (9.0 * dof)
    return float((1 - a + z * math.sqrt(a)) ** 3)


def _as_input(dh: DeltaH | ArrayLike, fs_hz: float | None, t0_s: float | None,
              mask: ArrayLike | None) -> tuple[NDArray[Any], float, float, float, NDArray[np.bool_] | None,
                                                 int, float, str]:
    """(y, fs, t_first_sample, t_ref, mask, block, source_fs, unit) from a DeltaH or an array."""
    if isinstance(dh, DeltaH):
        ref = dh.t0_s if t0_s is None else float(t0_s)
        m = dh.mask if mask is None else np.asarray(mask, dtype=bool)
        return (dh.dh, dh.fs_hz, dh.t0_s + dh.delay_s, ref, m, dh.block, dh.source_fs_hz, dh.unit)
    y = np.asarray(dh)
    if y.ndim == 1:
        y = y[np.newaxis, :]
    if y.ndim != 2:
        raise RecordingError(f"dh has shape {y.shape}; expected (n_probes, n_samples)")
    if y.dtype not in (np.float32, np.float64):
        y = y.astype(np.float64)
    if fs_hz is None or not (fs_hz > 0):
        raise RecordingError(f"fs_hz={fs_hz!r}: give the sampling rate of dh (a positive number)")
    m = None if mask is None else np.broadcast_to(np.asarray(mask, dtype=bool), y.shape)
    if m is not None and not m.any():
        m = None
    if not np.all(np.isfinite(y if m is None else np.where(m, 0, y))):
        raise RecordingError("dh holds NaN or infinite samples; mask them (mask=~np.isfinite(dh))")
    if m is not None:
        y = np.where(m, 0, y)
    t = 0.0 if t0_s is None else float(t0_s)
    return (y, float(fs_hz), t, t, m, 1, float(fs_hz), "m")


def extract_harmonics(
    dh: DeltaH | ArrayLike,
    fs_hz: float | None = None,
    f0_hz: float | None = None,
    *,
    harmonics: int = 10,
    method: Method = DEFAULT_METHOD,
    t0_s: float | None = None,
    drift_degree: int = 3,
    cycles_per_block: int = 1,
    mask: ArrayLike | None = None,
) -> Harmonics:
    """Amplitude and phase of the harmonics f0 … K·f0 of δh at every probe.

    ``"lsq"`` fits DC, a polynomial drift of degree ``drift_degree`` over the record and the K
    harmonics jointly by least squares at the known frequency (the IEEE 1057 sine fit): unbiased for
    any number of cycles and of samples per period, and at the Cramér–Rao bound var(Â) = 2s²/N,
    var(φ̂) = 2s²/(N A²) for white noise of variance s² (REFERENCE §5). It runs as one block GEMM
    over blocks of ``cycles_per_block`` cycles, whose per-block fits are the cycle-by-cycle
    amplitudes. ``"fft"`` is the paper's way (§3.3): an FFT over the largest integer number of
    cycles, the record trimmed (integer samples per period) or resampled by a cubic spline onto
    an integer number of samples per period, so that each harmonic falls on a bin; drift is
    removed first by a polynomial fitted to the cycle means (which hold no harmonic).

    Errors (1σ) come from the noise around each harmonic — the residual power at (k ± ½) f0 in
    every block, which also holds for coloured noise (var ≈ G(f)/T) — and are inflated to the
    cycle-to-cycle scatter when that is significantly larger (99 %, χ² test).

    Parameters
    ----------
    dh : DeltaH or array_like, shape (n_probes, n)
        δh from :func:`counts_to_dh` (rate, delay, mask and block gain are taken from it), or an
        array [any unit].
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz].
    f0_hz : float
        Forcing frequency [Hz] (see :func:`estimate_forcing_hz`).
    harmonics : int, keyword-only
        K, the number of harmonics.
    method : {"lsq", "fft"}, keyword-only
        Extraction method; ``"lsq"`` by default (see benchmarks/harmonic_methods.py).
    t0_s : float, keyword-only
        Reference time of the phases [s]; by default the recording's t0 (or 0 for an array).
    drift_degree : int, keyword-only
        Degree of the slow-drift polynomial fitted with the harmonics (0 = DC only).
    cycles_per_block : int, keyword-only
        Cycles per block for the cycle-by-cycle values.
    mask : array_like of bool, optional
        True where samples are unusable (excluded from the fit).

    Returns
    -------
    Harmonics
    """
    if f0_hz is None or not (f0_hz > 0 and math.isfinite(f0_hz)):
        raise RecordingError(f"f0_hz={f0_hz!r}: give the forcing frequency (or estimate it with "
                             f"estimate_forcing_hz / --forcing-hz)")
    y, fs, t_first, t_ref, m, block, src_fs, unit = _as_input(dh, fs_hz, t0_s, mask)
    K = int(harmonics)
    if K < 1:
        raise RecordingError(f"harmonics={harmonics!r} must be at least 1")
    if K * f0_hz >= fs / 2:
        raise RecordingError(
            f"harmonic {K} at {K * f0_hz:g} Hz is above the Nyquist frequency {fs / 2:g} Hz of dh; "
            f"lower --harmonics or the block length"
        )
    n = y.shape[1]
    if n * f0_hz / fs < 1.0:
        raise RecordingError(f"the record ({n / fs:g} s) holds less than one cycle of f0={f0_hz:g} Hz; "
                             f"record longer")
    if method == "lsq":
        with _single_thread_blas():
            c, cov, per, noise_var, per_var, block_s, wn = _lsq(y, fs, f0_hz, K=K, D=int(drift_degree),
                                                                cpb=int(cycles_per_block), mask=m)
    elif method == "fft":
        c, cov, per, noise_var, per_var, block_s, wn = _fft_bins(y, fs, f0_hz, K=K, D=int(drift_degree), mask=m)
    else:
        raise RecordingError(f"method={method!r}: choose 'lsq' or 'fft'")
    k = np.arange(1, K + 1)
    freqs = k * f0_hz
    # refer to t_ref: c_ref = c e^{-iω (t_first - t_ref)}; correct the block-mean gain
    rot = np.exp(-2j * np.pi * freqs * (t_first - t_ref))
    gain = block_response(freqs, block, src_fs)
    c = c * rot / gain
    per = per * (rot / gain)[np.newaxis, np.newaxis, :]
    cov = _rotate_cov(cov, rot) / (gain**2)[np.newaxis, :, np.newaxis, np.newaxis]
    # cycle-to-cycle scatter against the noise-based variance
    nb_good = np.sum(np.isfinite(per.real), axis=1)  # (P, K)
    with np.errstate(invalid="ignore", divide="ignore"):
        dev = per - np.nanmean(per, axis=1, keepdims=True)
        scat = np.nansum(dev.real**2 + dev.imag**2, axis=1) / (2 * np.maximum(nb_good - 1, 1))
        ratio = scat / (per_var / gain[np.newaxis, :] ** 2)
    src = np.full(ratio.shape, "noise", dtype="<U7")
    for (p, j), nbg in np.ndenumerate(nb_good):
        if nbg >= 4 and np.isfinite(ratio[p, j]) and ratio[p, j] > _chi2_ratio_99(2 * (int(nbg) - 1)):
            cov[p, j] *= ratio[p, j]
            src[p, j] = "scatter"
    a = np.abs(c)
    phi = _wrap(-np.angle(c))
    A, B = c.real, c.imag
    with np.errstate(invalid="ignore", divide="ignore"):
        var_a = (A**2 * cov[..., 0, 0] + B**2 * cov[..., 1, 1] + 2 * A * B * cov[..., 0, 1]) / a**2
        var_p = (B**2 * cov[..., 0, 0] + A**2 * cov[..., 1, 1] - 2 * A * B * cov[..., 0, 1]) / a**4
    warns = list(wn)
    return Harmonics(
        f0_hz=float(f0_hz), harmonic=k.astype(np.int64), frequency_hz=freqs.astype(np.float64),
        complex_amplitude=c.astype(np.complex128), amplitude=a, phase_rad=phi,
        amplitude_err=np.sqrt(var_a), phase_err_rad=np.sqrt(var_p), cov=cov, per_cycle=per,
        block_s=block_s, noise_psd=2 * noise_var / fs / gain[np.newaxis, :] ** 2, scatter_ratio=ratio,
        error_source=src, method=method, t0_s=t_ref, unit=unit, n_samples=int(n), fs_hz=fs,
        warnings=tuple(warns),
    )


def _rotate_cov(cov: NDArray[np.float64], rot: NDArray[np.complex128]) -> NDArray[np.float64]:
    """Covariance of (Re, Im) of c·rot, from that of c (rot of unit modulus), per harmonic."""
    cr, sr = rot.real, rot.imag
    R = np.zeros((rot.size, 2, 2))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = cr, -sr, sr, cr
    return np.einsum("kij,pkjl,kml->pkim", R, cov, R)


def _lsq(y: NDArray[Any], fs: float, f0: float, *, K: int, D: int, cpb: int,
         mask: NDArray[np.bool_] | None) -> tuple[Any, ...]:
    """Joint least squares of polynomial drift + K harmonics by block GEMM; see extract_harmonics."""
    P_rows, n = y.shape
    if D < 0:
        raise RecordingError(f"drift_degree={D} must be ≥ 0")
    if cpb < 1:
        raise RecordingError(f"cycles_per_block={cpb} must be ≥ 1")
    L = round(cpb * fs / f0)
    L = max(L, 4 * (2 * K + 2))
    L = min(L, n)
    nb = n // L
    r = n - nb * L
    w: NDArray[np.float64] = 2 * np.pi * f0 * np.arange(1, K + 1, dtype=np.float64) / fs  # rad / sample
    ws = 2 * np.pi * f0 * (np.arange(0, K + 1) + 0.5) / fs
    ws = ws[ws < np.pi]
    S = ws.size
    j = np.arange(L, dtype=np.float64)
    delta = 2.0 / max(n - 1, 1)
    npoly = D + 1
    P = npoly + 2 * K
    cols = [(delta * j) ** i for i in range(npoly)]
    cols += [np.cos(wk * j) for wk in w] + [np.sin(wk * j) for wk in w]
    cols += [np.cos(wk * j) for wk in ws] + [np.sin(wk * j) for wk in ws]
    W64 = np.stack(cols, axis=1)  # (L, P + 2S)
    W = W64.astype(y.dtype)
    # per-block projections: one GEMM
    Yb = y[:, : nb * L].reshape(P_rows, nb, L)
    Q = (Yb @ W).astype(np.float64)  # (P_rows, nb, P+2S)
    M = W64[:, :P].T @ W64[:, :P]
    # block -> global maps R_b (local coefs = R_b @ global coefs)
    starts = np.arange(nb + (1 if r else 0)) * L
    R = _block_maps(starts, delta, D, w)  # (nb', P, P)
    Rb = R[:nb]
    G = (np.matmul(Rb.transpose(0, 2, 1), M) @ Rb).sum(axis=0)
    h = np.tensordot(Q[:, :, :P], Rb, axes=([1, 2], [0, 1]))
    if r:
        Wr = W64[:r, :P]
        Qr = y[:, nb * L:].astype(np.float64) @ Wr
        G = G + R[nb].T @ (Wr.T @ Wr) @ R[nb]
        h = h + Qr @ R[nb]
    yy = np.einsum("ij,ij->i", y, y, dtype=np.float64) if y.dtype == np.float64 else np.sum(
        y.astype(np.float64) ** 2, axis=1)
    n_good = np.full(P_rows, n)
    masked_rows = [] if mask is None else [p for p in range(P_rows) if mask[p].any()]

    def inverse(Gp: NDArray[np.float64], p: int) -> NDArray[np.float64]:
        try:
            return np.asarray(np.linalg.inv(Gp), dtype=np.float64)
        except np.linalg.LinAlgError as exc:
            raise RecordingError(f"probe {p}: the least-squares fit is singular (too few usable samples "
                                 f"for {K} harmonics and drift degree {D})") from exc

    Ginv = np.broadcast_to(inverse(G, 0), (P_rows, P, P)).copy()
    for p in masked_rows:
        assert mask is not None
        idx = np.flatnonzero(mask[p])
        X = _global_basis(idx, delta, D, w)
        Ginv[p] = inverse(G - X.T @ X, p)
        n_good[p] = n - idx.size
    beta = np.einsum("rij,rj->ri", Ginv, h)
    white = (yy - np.einsum("rp,rp->r", beta, h)) / np.maximum(n_good - P, 1)
    # local model coefficients of the global fit in each block; residual projections on sidebands
    Lc = np.einsum("bij,rj->rbi", R[:nb], beta, optimize=True)  # (P_rows, nb, P)
    C_sm = W64[:, P:].T @ W64[:, :P]
    res_side = Q[:, :, P:] - Lc @ C_sm.T
    norms = np.sum(W64[:, P:] ** 2, axis=0)
    blk_bad: NDArray[np.bool_] = np.zeros((P_rows, nb), dtype=bool)
    if mask is not None:
        blk_bad = np.asarray(mask[:, : nb * L].reshape(P_rows, nb, L).any(axis=2), dtype=bool)
    pw = res_side**2 / norms  # (P_rows, nb, 2S)
    pw = 0.5 * (pw[..., :S] + pw[..., S:])
    good_blocks = ~blk_bad
    warns: list[str] = []
    if nb >= 1 and S > 0:
        cnt = np.maximum(good_blocks.sum(axis=1), 1)
        side_var = np.einsum("rbs,rb->rs", pw, good_blocks) / cnt[:, None]  # (P_rows, S)
        noise_var = np.empty((P_rows, K))
        for kk in range(K):
            sides = [s for s in (kk, kk + 1) if s < S]
            noise_var[:, kk] = side_var[:, sides].mean(axis=1)
    else:
        noise_var = np.repeat(white[:, None], K, axis=1)
    # covariance of harmonic coefficients: (A_k, B_k) at columns npoly+k, npoly+K+k
    ia = npoly + np.arange(K)
    ib = npoly + K + np.arange(K)
    cov = np.empty((P_rows, K, 2, 2))
    cov[..., 0, 0] = Ginv[:, ia, ia] * noise_var
    cov[..., 1, 1] = Ginv[:, ib, ib] * noise_var
    cov[..., 0, 1] = -Ginv[:, ia, ib] * noise_var  # Im c = -B
    cov[..., 1, 0] = cov[..., 0, 1]
    c = beta[:, ia] - 1j * beta[:, ib]
    # cycle-by-cycle fits: DC + slope + harmonics on each block
    sel: list[int] = [0, 1] if npoly >= 2 else [0]
    sel = sel + list(range(npoly, P))
    Msel = M[np.ix_(sel, sel)]
    loc = np.linalg.solve(Msel, Q[:, :, sel].reshape(-1, len(sel)).T).T.reshape(P_rows, nb, len(sel))
    off = len(sel) - 2 * K
    cl = loc[..., off:off + K] - 1j * loc[..., off + K:]
    per = cl * np.exp(-1j * np.outer(starts[:nb], w))[np.newaxis]
    per[blk_bad] = np.nan
    Minv = np.linalg.inv(Msel)
    per_var = noise_var * 0.5 * (np.diag(Minv)[off:off + K] + np.diag(Minv)[off + K:])[np.newaxis, :]
    return c, cov, per, noise_var, per_var, L / fs, warns


def _block_maps(starts: NDArray[np.int64], delta: float, D: int, w: NDArray[np.float64]) -> NDArray[np.float64]:
    """R_b with local coefficients = R_b @ global ones, for blocks starting at sample ``starts``."""
    from math import comb

    nbk = starts.size
    K = w.size
    npoly = D + 1
    P = npoly + 2 * K
    R = np.zeros((nbk, P, P))
    ub = -1.0 + delta * starts
    for d in range(npoly):
        for i in range(d + 1):
            R[:, i, d] = comb(d, i) * ub ** (d - i)
    th = np.outer(starts, w)
    c, s = np.cos(th), np.sin(th)
    for k in range(K):
        ia, ib = npoly + k, npoly + K + k
        R[:, ia, ia] = c[:, k]
        R[:, ia, ib] = s[:, k]
        R[:, ib, ia] = -s[:, k]
        R[:, ib, ib] = c[:, k]
    return R


def _global_basis(idx: NDArray[np.int64], delta: float, D: int, w: NDArray[np.float64]) -> NDArray[np.float64]:
    u = -1.0 + delta * idx
    cols = [u**d for d in range(D + 1)]
    th = np.outer(idx, w)
    return np.column_stack([*cols, np.cos(th), np.sin(th)])


def _fft_bins(y: NDArray[Any], fs: float, f0: float, *, K: int, D: int,
              mask: NDArray[np.bool_] | None) -> tuple[Any, ...]:
    """The paper's FFT over an integer number of cycles (trim or spline-resample onto whole periods)."""
    from granchute import fft as _fft

    P_rows, n = y.shape
    warns: list[str] = []
    y = np.asarray(y, dtype=np.float64)
    if mask is not None:
        y = y.copy()
        t_idx = np.arange(n)
        for p in range(P_rows):
            if mask[p].any():
                g = ~mask[p]
                y[p, ~g] = np.interp(t_idx[~g], t_idx[g], y[p, g])
    spp = fs / f0
    n_cyc = math.floor(n / spp + 1e-9)
    if abs(spp - round(spp)) < 1e-9 * spp:
        pp = round(spp)
        z = y[:, : n_cyc * pp]
    else:
        from scipy.interpolate import make_interp_spline

        pp = math.floor(spp)
        if pp < 2 * K + 2:
            raise RecordingError(f"{spp:g} samples per period are too few for {K} harmonics by FFT")
        t_new = np.arange(n_cyc * pp) * (spp / pp)  # in input samples
        spl = make_interp_spline(np.arange(n, dtype=np.float64), y, k=3, axis=1)
        z = spl(t_new)
    Mn = z.shape[1]
    if D >= 0:
        # drift from the cycle means, which hold no harmonic at all over whole periods: a polynomial
        # fitted to the samples themselves would absorb part of each harmonic
        u = np.linspace(-1.0, 1.0, Mn)
        means = z.reshape(P_rows, n_cyc, pp).mean(axis=2)
        uc = u.reshape(n_cyc, pp).mean(axis=1)
        deg = min(D, n_cyc - 1)
        coef, *_ = np.linalg.lstsq(np.polynomial.legendre.legvander(uc, deg), means.T, rcond=None)
        z = z - (np.polynomial.legendre.legvander(u, deg) @ coef).T
    X = _fft.rfft(z)
    kb = np.arange(1, K + 1) * n_cyc
    c = 2.0 * X[:, kb] / Mn  # X = M c / 2 for y = Re(c e^{iωt})
    # noise from neighbouring (non-harmonic) bins
    J = max(1, min(8, n_cyc // 2 - 1)) if n_cyc >= 4 else 1
    noise = np.empty((P_rows, K))
    for i, b in enumerate(kb):
        nbins = [b + d for d in range(-J, J + 1) if d != 0 and 0 < b + d < X.shape[1] and (b + d) % n_cyc]
        if not nbins:
            nbins = [b + 1]
        noise[:, i] = np.mean(np.abs(X[:, nbins]) ** 2, axis=1) / Mn  # = s² for white noise
    var_c = 2.0 * noise / Mn
    cov = np.zeros((P_rows, K, 2, 2))
    cov[..., 0, 0] = cov[..., 1, 1] = var_c
    Xc = _fft.rfft(z.reshape(P_rows, n_cyc, pp))
    per = (2.0 * Xc[:, :, 1:K + 1] / pp).astype(np.complex128)
    return c.astype(np.complex128), cov, per, noise, 2.0 * noise / pp, 1.0 / f0, warns


# ============================================================================ noise next to the harmonics
@dataclass(frozen=True, eq=False)
class NoiseSpectra:
    """Spectra of what the harmonic fit leaves, in the bins next to each harmonic, relative to it.

    For probe p and harmonic k, ``ratio[p, k, m]`` = X_p(f_k + ν_m) / (c_p n/2), where X_p is the
    DFT of the record minus its fitted harmonics and drift, and c_p the harmonic's complex
    amplitude: E|ratio|² is the relative variance var(ε_p)/|c_p|² of the harmonic estimate when
    the noise spectrum is flat across the bins. Between two probes, noise that propagates from one
    to the other obeys ratio_j ≈ g e^{−2πiν τ} ratio_i (τ the group delay, g ≈ 1), which is what
    :mod:`granchute.dispersion` uses to calibrate errors of σ and v_φ when the noise is correlated
    between probes.

    Attributes
    ----------
    offset_hz : ndarray, shape (K, M)
        ν_m, bin frequency minus f_k [Hz], on a grid of spacing ``bin_hz``.
    ratio : ndarray of complex, shape (n_probes, K, M)
        X_p(f_k + ν_m) / (c_p n/2) [-].
    usable : ndarray of bool, shape (K, M)
        Bins used: not the harmonic's own bin and its neighbours, not mains lines, inside the band.
    bin_hz : float
        1 / record length [Hz].
    fs_hz : float
        Rate of the residuals [Hz].
    residual : ndarray, shape (n_probes, n)
        δh minus the fitted harmonics and drift (0 at masked samples) [unit].
    reference : ndarray of complex, shape (n_probes, K)
        The harmonics' complex amplitudes in the residual's time frame (first sample at t = 0).
    """

    offset_hz: NDArray[np.float64]
    ratio: NDArray[np.complex128]
    usable: NDArray[np.bool_]
    bin_hz: float
    fs_hz: float = 0.0
    residual: NDArray[np.float64] | None = None
    reference: NDArray[np.complex128] | None = None
    frequency_hz: NDArray[np.float64] | None = None
    exclude_hz: tuple[float, ...] = ()
    _spectra: dict[tuple[int, int], NDArray[np.complex128]] = field(default_factory=dict, repr=False)

    def aligned(self, i: int, j: int, lag: int, k: int) -> tuple[NDArray[np.complex128], NDArray[np.complex128],
                                                                   NDArray[np.float64], float]:
        """Ratios of probe i over samples [0, n − lag) and of probe j over [lag, n), both referred to the
        first sample, next to harmonic k: (q_i, q_j, offset_hz, duration fraction n'/n).

        For noise that reaches j ``lag`` samples after i, the two windows hold the same noise, so
        q_j − g e^{−2πiντ} q_i holds only what is not common to the probes (no record-edge terms).
        """
        if self.residual is None or self.reference is None or self.frequency_hz is None:
            raise RecordingError("these NoiseSpectra hold no residuals; make them with signal.noise_spectra")
        n = self.residual.shape[1]
        nf = _fast_len(max(16, n - lag))
        # a new length per delay: pocketfft, not an FFTW plan per length (planning would dominate);
        # numpy's, which is scipy.fft's own code (bit for bit), without importing scipy.fft (0.25 s).
        # Probe i's window [0, nf) does not depend on the delay: its spectrum is kept per (i, nf).
        key = (i, nf)
        if key not in self._spectra:
            self._spectra[key] = np.asarray(np.fft.rfft(self.residual[i, :nf]), dtype=np.complex128)
        X = np.stack([self._spectra[key],
                      np.asarray(np.fft.rfft(self.residual[j, lag:lag + nf]), dtype=np.complex128)])
        q, off, _ = _bins_near(X, self.frequency_hz[k:k + 1], self.reference[[i, j], k:k + 1], self.fs_hz, nf,
                                 half_hz=float(np.max(np.abs(self.offset_hz[k]))), exclude_hz=self.exclude_hz,
                                 shift=lag)
        return q[0, 0], q[1, 0], off[0], nf / n


def _bins_near(X: NDArray[np.complex128], freqs: NDArray[np.float64], cc: NDArray[np.complex128], fs: float,
               nf: int, *, half_hz: float, exclude_hz: Sequence[float] | NDArray[np.float64],
               shift: int = 0) -> tuple[NDArray[np.complex128], NDArray[np.float64], NDArray[np.bool_]]:
    """Bins of the rfft ``X`` (length ``nf``) next to each frequency, over the harmonic's c n/2.

    ``shift``: row 1 of X started ``shift`` samples later; its bins are referred back to sample 0.
    """
    df = fs / nf
    J = max(2, int(half_hz / df))
    js = np.arange(-J, J + 1)
    b0 = np.rint(freqs / df).astype(np.int64)
    bins = b0[:, None] + js[None, :]
    inside = (bins >= 1) & (bins < X.shape[-1])
    bins_c = np.clip(bins, 0, X.shape[-1] - 1)
    off = bins * df - freqs[:, None]
    usable = inside & (np.abs(off) >= 1.5 * df)
    for fe in np.atleast_1d(np.asarray(exclude_hz, dtype=np.float64)):
        usable &= np.abs(bins * df - fe) > max(3 * df, 0.3)
    Xb = X[:, bins_c]
    if shift:
        Xb[1:] = Xb[1:] * np.exp(-2j * np.pi * bins_c * df * shift / fs)[np.newaxis]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = Xb / (cc[:, :, None] * (nf / 2.0))
    ratio = np.where(usable[None] & np.isfinite(ratio), ratio, 0.0)
    return ratio.astype(np.complex128), off.astype(np.float64), usable


def _legendre_fit(V: NDArray[Any], Y: NDArray[Any]) -> NDArray[np.float64]:
    """Least-squares coefficients of the columns of ``Y`` on a Legendre basis ``V`` (legvander on [−1, 1]).

    By the normal equations: on a uniform grid the Legendre columns are nearly orthogonal (the
    Gram matrix of degree ≤ 3 has a condition number below 10), so this equals an SVD-based
    ``lstsq`` to float64 rounding at a fifth of its cost on long records.

    Parameters
    ----------
    V : ndarray, shape (n, D + 1)
        Legendre–Vandermonde matrix.
    Y : ndarray, shape (n, m)
        Data columns.

    Returns
    -------
    ndarray, shape (D + 1, m)
        Coefficients.
    """
    with _single_thread_blas():
        G = V.T @ V
        h = V.T @ Y
    return np.asarray(np.linalg.solve(G, h), dtype=np.float64)


def _harmonic_model(cc: NDArray[np.complex128], w: NDArray[np.float64], n: int,
                    block: int = 2048) -> NDArray[np.float64]:
    """Σ_k Re(c_pk e^{i w_k s}) for s = 0 … n − 1, every probe, as one complex matrix product.

    Samples are taken in blocks of ``block``: e^{i w (s0 + t)} = e^{i w s0} e^{i w t}, so that only
    K (block + n/block) cosines and sines are evaluated instead of 2 K n (the same values to
    float64 rounding, ~1e-15 of the amplitudes).

    Parameters
    ----------
    cc : ndarray of complex, shape (n_probes, K)
        Complex amplitudes c (first sample at s = 0).
    w : ndarray, shape (K,)
        Angular frequencies [rad/sample].
    n : int
        Number of samples.
    block : int
        Samples per block.

    Returns
    -------
    ndarray, shape (n_probes, n)
        The model [unit of c].
    """
    P = cc.shape[0]
    nb = -(-n // block)
    t = np.arange(block, dtype=np.float64)
    starts = np.arange(nb, dtype=np.float64) * block
    inner = np.exp(1j * np.outer(w, t))  # (K, block)
    outer = np.exp(1j * np.outer(starts, w))  # (nb, K)
    A = cc[:, np.newaxis, :] * outer[np.newaxis]  # (P, nb, K)
    with _single_thread_blas():
        model = (A.reshape(P * nb, -1) @ inner).real  # (P nb, block)
    return np.ascontiguousarray(model.reshape(P, nb * block)[:, :n])


def noise_spectra(
    dh: DeltaH | ArrayLike,
    harmonics: Harmonics,
    fs_hz: float | None = None,
    *,
    half_width: float = 0.4,
    exclude_hz: ArrayLike = (50.0, 60.0, 100.0, 120.0, 150.0, 180.0, 200.0),
) -> NoiseSpectra:
    """Residual spectra of every probe within ± ``half_width`` f0 of each harmonic (see :class:`NoiseSpectra`).

    The fitted harmonics (``harmonics``, block gain and time reference undone) and a cubic drift
    are subtracted from δh, and one FFT per probe of the largest fast length gives the bins.

    Parameters
    ----------
    dh : DeltaH or array_like, shape (n_probes, n)
        The δh the harmonics were extracted from.
    harmonics : Harmonics
        From :func:`extract_harmonics` on ``dh``.
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz].
    half_width : float, keyword-only
        Half-width of the band around each harmonic, in units of f0 (< 0.5).
    exclude_hz : array_like, keyword-only
        Lines to leave out (mains flicker) [Hz]; bins within 3 bins or 0.3 Hz are dropped.

    Returns
    -------
    NoiseSpectra
    """
    from granchute import fft as _fft

    if not 0 < half_width < 0.5:
        raise RecordingError(f"half_width={half_width!r} must lie in (0, 0.5) (units of f0)")
    y, fs, t_first, t_ref, m, block, src_fs, _ = _as_input(dh, fs_hz, harmonics.t0_s, None)
    P, n = y.shape
    if harmonics.n_probes != P:
        raise RecordingError(f"harmonics hold {harmonics.n_probes} probes and dh {P}; pass the dh they came from")
    freqs = harmonics.frequency_hz
    gain = block_response(freqs, block, src_fs)
    cc = harmonics.complex_amplitude * (gain * np.exp(2j * np.pi * freqs * (t_first - t_ref)))[np.newaxis, :]
    nf = _fast_len(n)
    res = y[:, :nf].astype(np.float64)
    res -= _harmonic_model(cc, 2 * np.pi * freqs / fs, nf)
    u = np.linspace(-1.0, 1.0, nf)
    V = np.polynomial.legendre.legvander(u, 3)
    good = None if m is None else ~m[:, :nf]
    whole = [p for p in range(P) if good is None or good[p].all()]
    if whole:  # every unmasked probe at once
        res[whole] -= (V @ _legendre_fit(V, res[whole].T)).T
    for p in range(P):
        if p in whole:
            continue
        assert good is not None
        g = good[p]
        coef1, *_ = np.linalg.lstsq(V[g], res[p, g], rcond=None)
        res[p] -= V @ coef1
        res[p, ~g] = 0.0
    X = np.asarray(_fft.rfft(res), dtype=np.complex128)
    ex = tuple(float(v) for v in np.atleast_1d(np.asarray(exclude_hz, dtype=np.float64)))
    ratio, off, usable = _bins_near(X, freqs, cc, fs, nf, half_hz=half_width * harmonics.f0_hz, exclude_hz=ex)
    return NoiseSpectra(offset_hz=off, ratio=ratio, usable=usable, bin_hz=float(fs / nf), fs_hz=float(fs),
                        residual=res, reference=cc.astype(np.complex128), frequency_hz=freqs.astype(np.float64),
                        exclude_hz=ex)


# ============================================================================ forcing frequency
@dataclass(frozen=True)
class ForcingEstimate:
    """Forcing frequency estimated from the data.

    Attributes
    ----------
    frequency_hz : float
        f0 [Hz].
    frequency_err_hz : float
        1σ error [Hz], from the phase progression across cycles.
    coarse_hz : float
        The spectral-peak estimate before refinement [Hz].
    """

    frequency_hz: float
    frequency_err_hz: float
    coarse_hz: float


def estimate_forcing_hz(
    dh: DeltaH | ArrayLike,
    fs_hz: float | None = None,
    *,
    harmonics: int = 10,
    f_min_hz: float = 0.3,
    f_max_hz: float | None = None,
    iterations: int = 3,
) -> ForcingEstimate:
    """Estimate and refine the forcing frequency f0.

    Coarse: the strongest spectral line in [f_min, f_max] (Hann window, parabolic interpolation),
    taken down to the lowest significant sub-multiple (the air-jet forcing can make a harmonic
    stronger than the fundamental). Refined: the phase of each harmonic, fitted block by block,
    advances by 2π k δf per second when f0 is off by δf; its weighted slope gives δf.

    Parameters
    ----------
    dh : DeltaH or array_like, shape (n_probes, n)
        δh (all probes are used).
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz].
    harmonics : int, keyword-only
        Harmonics used in the refinement.
    f_min_hz, f_max_hz : float, keyword-only
        Search range [Hz]; f_max defaults to min(50 Hz, fs/(2 K)).

    Returns
    -------
    ForcingEstimate
    """
    from granchute import fft as _fft

    y, fs, _, _, m, _, _, _ = _as_input(dh, fs_hz, None, None)
    n = y.shape[1]
    nf = _fast_len(n)
    z = y[:, :nf].astype(np.float64)
    z = z - z.mean(axis=1, keepdims=True)
    z /= np.maximum(z.std(axis=1, keepdims=True), 1e-30)
    win = np.hanning(nf)
    Pw = np.sum(np.abs(_fft.rfft(z * win)) ** 2, axis=0)
    df = fs / nf
    fmax = f_max_hz if f_max_hz is not None else min(50.0, fs / (2.0 * harmonics))
    lo, hi = max(2, int(f_min_hz / df)), min(Pw.size - 2, int(fmax / df))
    if hi <= lo + 2:
        raise RecordingError(f"the record ({n / fs:g} s) is too short to estimate f0 in [{f_min_hz}, {fmax}] Hz; "
                             f"give --forcing-hz")
    pk = lo + int(np.argmax(Pw[lo:hi]))

    def interp(i: int) -> float:
        a, b, c = np.log(Pw[i - 1:i + 2] + 1e-300)
        den = a - 2 * b + c
        return i + (0.5 * (a - c) / den if den != 0 else 0.0)

    def significant(f: float) -> bool:
        i = round(f / df)
        if i < lo or i >= Pw.size - 2:
            return False
        i = i - 1 + int(np.argmax(Pw[i - 1:i + 2]))
        w0, w1 = max(1, i - 40), min(Pw.size, i + 41)
        floor = float(np.median(Pw[w0:w1]))
        return bool(Pw[i] > 30.0 * floor)

    fpk = interp(pk) * df
    coarse = fpk
    for mult in range(6, 1, -1):
        if fpk / mult >= f_min_hz and significant(fpk / mult):
            ii = round(fpk / mult / df)
            ii = ii - 1 + int(np.argmax(Pw[ii - 1:ii + 2]))
            coarse = interp(ii) * df
            break
    f0 = coarse
    err = df
    K = max(1, min(harmonics, int((fs / 2.0) / f0) - 1))
    for _ in range(iterations):
        H = extract_harmonics(y, fs, f0, harmonics=K, drift_degree=1, mask=m)
        per = H.per_cycle  # (P, nb, K)
        nb = per.shape[1]
        if nb < 3:
            break
        tb = (np.arange(nb) + 0.5) * H.block_s
        num = den = 0.0
        for p in range(per.shape[0]):
            for k in range(K):
                ph = np.unwrap(np.angle(per[p, :, k]))
                ok = np.isfinite(ph)
                if ok.sum() < 3:
                    continue
                slope, _ = np.polyfit(tb[ok], ph[ok], 1)
                wgt = (H.amplitude[p, k] / max(H.amplitude_err[p, k], 1e-300)) ** 2 * (k + 1) ** 2
                num += wgt * slope / (2 * np.pi * (k + 1))
                den += wgt
        if den == 0:
            break
        dfh = num / den
        f0 += dfh
        T = n / fs
        err = math.sqrt(6.0 / den) / (2 * np.pi * T) * 2.0 if den > 0 else df
        if abs(dfh) < 1e-6 * f0:
            break
    return ForcingEstimate(frequency_hz=float(f0), frequency_err_hz=float(err), coarse_hz=float(coarse))


def _tukey(n: int, alpha: float) -> NDArray[np.float64]:
    """Tukey window: flat, with cosine tapers over ``alpha``/2 of the length at each end.

    Its bins are nearly uncorrelated (unlike Hann's, whose neighbouring bins correlate by −1/2 and
    would bias bin-to-bin phase increments towards 0 or π).
    """
    w = np.ones(n)
    m = int(alpha * n / 2)
    if m > 0:
        ramp = 0.5 * (1 - np.cos(np.pi * np.arange(m) / m))
        w[:m] = ramp
        w[n - m:] = ramp[::-1]
    return w


def _fast_len(n: int) -> int:
    from granchute.fft import fast_length_below

    return fast_length_below(n)


# ============================================================================ spectra
@dataclass(frozen=True, eq=False)
class Spectrum:
    """Power spectral density averaged over segments (paper fig. 6b, d).

    Attributes
    ----------
    frequency_hz : ndarray, shape (n_freq,)
        [Hz].
    psd : ndarray, shape (n_probes, n_freq)
        One-sided PSD [unit²/Hz].
    n_segments : int
        Segments averaged.
    segment_s : float
        Segment length [s].
    window : str
        ``"hann"`` or ``"boxcar"``.
    unit : str
        Unit of δh (``"m"`` or ``"L_a"``).
    """

    frequency_hz: NDArray[np.float64]
    psd: NDArray[np.float64]
    n_segments: int
    segment_s: float
    window: str
    unit: str

    def to_frame(self) -> pd.DataFrame:
        """Columns ``frequency_hz`` and ``psd_<probe>``."""
        import pandas as pd

        d: dict[str, Any] = {"frequency_hz": self.frequency_hz}
        for p in range(self.psd.shape[0]):
            d[f"psd_{p}"] = self.psd[p]
        return pd.DataFrame(d)


def power_spectrum(
    dh: DeltaH | ArrayLike,
    fs_hz: float | None = None,
    f0_hz: float | None = None,
    *,
    cycles_per_segment: int = 4,
    segment_s: float | None = None,
    window: Literal["hann", "boxcar"] = "hann",
) -> Spectrum:
    """Power spectra averaged over segments of whole forcing cycles (paper fig. 6b, d).

    Segments of ``cycles_per_segment`` cycles of f0 (or ``segment_s`` seconds) are windowed and
    transformed together (one reused FFTW plan), and |X|² is averaged: G(f) = 2⟨|X|²⟩/(fs Σw²).

    Parameters
    ----------
    dh : DeltaH or array_like, shape (n_probes, n)
        δh.
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz].
    f0_hz : float, optional
        Forcing frequency [Hz], to cut segments on whole cycles.
    cycles_per_segment : int, keyword-only
        Cycles per segment (with ``f0_hz``).
    segment_s : float, keyword-only
        Segment length [s] (overrides the cycles).
    window : {"hann", "boxcar"}, keyword-only
        Window of each segment.
    """
    from granchute import fft as _fft

    y, fs, _, _, _, _, _, unit = _as_input(dh, fs_hz, None, None)
    n = y.shape[1]
    if segment_s is not None:
        L = round(segment_s * fs)
    elif f0_hz is not None:
        L = round(cycles_per_segment * fs / f0_hz)
    else:
        L = _fast_len(max(16, n // 8))
    if L < 8 or L > n:
        raise RecordingError(f"segment of {L} samples does not fit the record of {n} samples; "
                             f"choose a shorter segment_s or fewer cycles_per_segment")
    nseg = n // L
    seg = y[:, : nseg * L].reshape(y.shape[0], nseg, L).astype(np.float64)
    seg = seg - seg.mean(axis=2, keepdims=True)
    w = np.hanning(L) if window == "hann" else np.ones(L)
    X = _fft.rfft(seg * w)
    psd = 2.0 * np.mean(np.abs(X) ** 2, axis=1) / (fs * np.sum(w**2))
    psd[:, 0] /= 2.0
    if L % 2 == 0:
        psd[:, -1] /= 2.0
    return Spectrum(frequency_hz=np.arange(X.shape[-1]) * fs / L, psd=psd, n_segments=nseg,
                    segment_s=L / fs, window=window, unit=unit)


def averaged_spectrum_for_report(rec: Recording, *, cycles_per_segment: int = 4,
                                 **_options: Any) -> tuple[Any, ...]:
    """Positional arguments of ``plots.plot_traces_and_spectra`` for a recording (paper fig. 6):
    (t_s, dh, x_m, frequency_hz, psd). δh is in metres (units of L_a when L_a is unknown);
    other keyword options of the analysis are accepted and ignored."""
    dh = recording_to_dh(rec)
    f0 = rec.forcing_hz
    if f0 is None:
        f0 = estimate_forcing_hz(dh).frequency_hz
    spec = power_spectrum(dh, f0_hz=f0, cycles_per_segment=cycles_per_segment)
    t = dh.t0_s + dh.delay_s + np.arange(dh.dh.shape[1]) / dh.fs_hz
    return (t, dh.dh, rec.probe_x_m.tolist(), spec.frequency_hz, spec.psd)


# ============================================================================ cross-spectral phase
@dataclass(frozen=True, eq=False)
class CrossPhase:
    """Cross-spectral phase between two probes, integrated up from f = 0 (REFERENCE §5).

    θ(f) = arg(X_a X_b*) continued from θ(0) = 0 by summing bin-to-bin increments averaged over a
    window of bins; for a wave travelling from a to b it is the phase delay k(f) Δx, i.e.
    2π f Δx / v_φ(f), not the group delay.

    Attributes
    ----------
    frequency_hz : ndarray
        Bin frequencies [Hz].
    phase_rad : ndarray
        Integrated phase θ(f) [rad].
    reliable : ndarray of bool
        Bins whose increment came from a coherent window (the rest were interpolated).
    consistency : ndarray
        Mean resultant length of the normalised increments in each window (0 … 1).
    delay_s : float
        Bulk delay of b on a from the phase-transform cross-correlation [s] (> 0 downstream).
    significance : float
        Height of that correlation peak in units of the correlation's RMS: a propagating broadband
        signal stands far above ~5 (the largest of many noise values); detector noise alone does not.
    """

    frequency_hz: NDArray[np.float64]
    phase_rad: NDArray[np.float64]
    reliable: NDArray[np.bool_]
    consistency: NDArray[np.float64]
    delay_s: float = 0.0
    significance: float = 0.0

    @property
    def propagating(self) -> bool:
        """Whether the broadband content is a wave travelling downstream: a significant (> 8 RMS),
        positive delay. Common-mode content (lamp drift, flicker) has zero delay and fails this."""
        return self.delay_s > 0 and self.significance > 8.0

    def phase_at(self, f_hz: float) -> float | None:
        """θ(f) [rad] by linear interpolation, or None beyond the last reliable bin."""
        idx = np.flatnonzero(self.reliable)
        if idx.size == 0 or f_hz > self.frequency_hz[idx[-1]] or f_hz < 0:
            return None
        return float(np.interp(f_hz, self.frequency_hz, self.phase_rad))

    def gap_fraction(self, f_hz: float) -> float:
        """Fraction of bins below f whose increment was interpolated rather than measured."""
        sel = self.frequency_hz <= f_hz
        return float(1.0 - np.mean(self.reliable[sel])) if sel.any() else 1.0


def cross_spectral_phase(
    dh_a: ArrayLike,
    dh_b: ArrayLike,
    fs_hz: float,
    *,
    exclude_hz: ArrayLike = (),
    exclude_halfwidth_hz: float | None = None,
    smooth_bins: int = 16,
    min_consistency: float = 0.4,
    f_low_hz: float | None = None,
    f_max_hz: float | None = None,
    mask: ArrayLike | None = None,
) -> CrossPhase:
    """Phase of the cross-spectrum X_a X_b* of broadband content, unwrapped robustly from f = 0.

    The bin-to-bin increments arg(S_{m+1} S_m*) are averaged (as unit-weighted phasors) over a
    window of 2·``smooth_bins`` + 1 bins and summed up from θ(0) = 0. Bins near the forced lines
    (``exclude_hz``: harmonics, mains flicker), below ``f_low_hz`` (drift) and windows whose
    increments are inconsistent (mean resultant length below ``min_consistency``) are bridged by
    interpolating the increment: a plain ``np.unwrap`` would slip by 2π at one incoherent bin and
    every higher frequency would inherit the slip (REFERENCE §5).

    Parameters
    ----------
    dh_a, dh_b : array_like, shape (n,)
        δh at the upstream and downstream probe (same rate, simultaneous).
    fs_hz : float
        Rate [Hz].
    exclude_hz : array_like, keyword-only
        Frequencies of forced lines to bridge [Hz].
    exclude_halfwidth_hz : float, keyword-only
        Half-width of each bridged band [Hz]; default 20 bins, at most a quarter of the spacing
        of the excluded lines.
    smooth_bins : int, keyword-only
        Half-width of the averaging window [bins].
    min_consistency : float, keyword-only
        Windows below this mean resultant length are bridged.
    f_low_hz : float, keyword-only
        Below this the increment is extrapolated from the first reliable window (default 10 bins):
        slow lamp drift, common to the probes, has zero delay and would bias the first bins.
    f_max_hz : float, keyword-only
        Highest frequency of interest [Hz] (saves work).
    mask : array_like of bool, optional
        Unusable samples (set to 0 before the transform).

    Returns
    -------
    CrossPhase
    """
    from granchute import fft as _fft

    a = np.asarray(dh_a, dtype=np.float64)
    b = np.asarray(dh_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise RecordingError(f"dh_a {a.shape} and dh_b {b.shape} must be 1-D and of equal length")
    if mask is not None:
        mm = np.asarray(mask, dtype=bool)
        a = np.where(mm.any(axis=0) if mm.ndim == 2 else mm, 0.0, a)
        b = np.where(mm.any(axis=0) if mm.ndim == 2 else mm, 0.0, b)
    df0 = fs_hz / _fast_len(a.size)
    m_low_hz = max(10 * df0, f_low_hz or 0.0)
    ex = np.atleast_1d(np.asarray(exclude_hz, dtype=np.float64))
    if exclude_halfwidth_hz is None:
        hw = 20 * df0
        if ex.size > 1:
            hw = min(hw, float(np.min(np.diff(np.sort(ex)))) / 4.0)
        hw = max(hw, 3 * df0)
    else:
        hw = exclude_halfwidth_hz
    f_top = None if f_max_hz is None else f_max_hz + (4 * smooth_bins + 2) * df0

    def spectrum(xa: NDArray[np.float64], xb: NDArray[np.float64],
                 window: str) -> tuple[NDArray[np.complex128], NDArray[np.float64], NDArray[np.bool_]]:
        n = _fast_len(xa.size)
        u = np.linspace(-1, 1, n)
        V = np.polynomial.legendre.legvander(u, 3)
        ab = np.stack([xa[:n], xb[:n]], axis=1)
        coef = _legendre_fit(V, ab)
        w = np.hanning(n) if window == "hann" else _tukey(n, 0.1)
        X = _fft.rfft((ab - V @ coef).T * w)
        S = X[0] * np.conj(X[1])
        f = np.arange(S.size) * (fs_hz / n)
        if f_top is not None:
            keep = f <= f_top
            S, f = S[keep], f[keep]
        good = f >= m_low_hz
        for fe in ex:
            good &= ~((f >= fe - hw) & (f <= fe + hw))
        return S, f, good

    # 1. bulk delay from the phase-transform cross-correlation of the broadband content only
    S0, _, g0 = spectrum(a, b, "hann")
    nfull = _fast_len(a.size)
    G = np.zeros(nfull // 2 + 1, dtype=np.complex128)
    with np.errstate(invalid="ignore", divide="ignore"):
        G[: S0.size] = np.where(g0, np.conj(S0) / np.abs(S0), 0)
    G = np.nan_to_num(G)
    r = np.fft.irfft(G, nfull)
    lag = int(np.argmax(r[: nfull // 2]))  # waves travel downstream: b lags a by lag samples
    r_rms = float(np.sqrt(np.mean(r * r)))
    significance = float(r[lag] / r_rms) if r_rms > 0 else 0.0
    # 2. align b on a by that delay, so that what is left to unwrap is a small residual phase
    S, f, good = spectrum(a[: a.size - lag], b[lag:], "tukey")
    bulk = 2 * np.pi * f * lag / fs_hz
    mag = np.abs(S)
    with np.errstate(invalid="ignore", divide="ignore"):
        prod = S[1:] * np.conj(S[:-1]) / np.sqrt(mag[1:] * mag[:-1])
    ok = good[1:] & good[:-1] & np.isfinite(prod)
    prod = np.where(ok, prod, 0)
    kern = np.ones(2 * smooth_bins + 1)
    D = np.convolve(prod, kern, mode="same")
    A = np.convolve(np.abs(prod), kern, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        cons = np.where(A > 0, np.abs(D) / A, 0.0)
    rel = ok & (cons >= min_consistency)
    inc = np.angle(D)
    idx = np.flatnonzero(rel)
    if idx.size == 0:
        return CrossPhase(frequency_hz=f, phase_rad=bulk, reliable=np.zeros(f.size, dtype=bool),
                          consistency=np.concatenate([[0.0], cons]), delay_s=lag / fs_hz, significance=significance)
    inc_f = np.interp(np.arange(inc.size), idx, inc[idx])  # bridges gaps; constant below the first
    theta = np.concatenate([[0.0], np.cumsum(inc_f)]) + bulk
    reliable = np.concatenate([[False], rel])
    return CrossPhase(frequency_hz=f, phase_rad=theta, reliable=reliable,
                      consistency=np.concatenate([[0.0], cons]), delay_s=lag / fs_hz, significance=significance)
