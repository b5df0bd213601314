"""Cross-spectral phase of broadband content between two probes, integrated up from f = 0.

Used by :mod:`granchute.dispersion` to fix the integer cycle counts of the harmonics' phase
differences (docs/signal.md, "Cross-spectral phase"; docs/cycles.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute._numerics import cached_while_small
from granchute.errors import RecordingError
from granchute.signal._common import fast_len, legendre_design, legendre_fit

__all__ = ["CrossPhase", "cross_spectral_phase"]


@dataclass(frozen=True, eq=False)
class CrossPhase:
    """Cross-spectral phase between two probes, integrated up from f = 0 (docs/signal.md, "Cross-spectral phase").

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
    min_delay_s: float = 0.0,
) -> CrossPhase:
    """Phase of the cross-spectrum X_a X_b* of broadband content, unwrapped robustly from f = 0.

    The bin-to-bin increments arg(S_{m+1} S_m*) are averaged (as unit-weighted phasors) over a
    window of 2·``smooth_bins`` + 1 bins and summed up from θ(0) = 0. Bins near the forced lines
    (``exclude_hz``: harmonics, mains flicker), below ``f_low_hz`` (drift) and windows whose
    increments are inconsistent (mean resultant length below ``min_consistency``) are bridged by
    interpolating the increment: a plain ``np.unwrap`` would slip by 2π at one incoherent bin and
    every higher frequency would inherit the slip (docs/signal.md, "Cross-spectral phase").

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
    min_delay_s : float, keyword-only
        Shortest delay [s] the bulk-delay search considers, beside the main lobe of a zero-delay
        peak (1.5 over the band's width), which is always left out: content common to the probes
        (lamp noise, samples masked in both) is coherent at zero delay and would otherwise win the
        search over a weaker wave (give the probe spacing over the fastest wave speed).

    Returns
    -------
    CrossPhase
    """
    a, b = _two_records(dh_a, dh_b, mask)
    band = _band(a.size, fs_hz, exclude_hz=exclude_hz, exclude_halfwidth_hz=exclude_halfwidth_hz,
                 smooth_bins=smooth_bins, f_low_hz=f_low_hz, f_max_hz=f_max_hz)
    lag, significance = _bulk_delay(a, b, band, min_delay_s=min_delay_s)
    # align b on a by that delay, so that what is left to unwrap is a small residual phase
    S, f, good = _cross_spectrum(a[: a.size - lag], b[lag:], band, "tukey")  # the overlap's length follows the delay
    bulk = 2 * np.pi * f * lag / fs_hz
    return _integrate_phase(S, f, good, bulk, smooth_bins=smooth_bins, min_consistency=min_consistency,
                            delay_s=lag / fs_hz, significance=significance)


class _Band(NamedTuple):
    """Which bins of a cross-spectrum :func:`cross_spectral_phase` uses."""

    fs_hz: float
    low_hz: float
    """Bins below are left out (slow drift)."""
    exclude_hz: NDArray[np.float64]
    """Forced lines whose neighbourhood is left out [Hz]."""
    halfwidth_hz: float
    """Half-width of each left-out band [Hz]."""
    top_hz: float | None
    """Bins above are dropped (None: keep all)."""


def _two_records(dh_a: ArrayLike, dh_b: ArrayLike,
                 mask: ArrayLike | None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Both records as float64, 0 at masked samples; raises unless 1-D and of equal length."""
    a = np.asarray(dh_a, dtype=np.float64)
    b = np.asarray(dh_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise RecordingError(f"dh_a {a.shape} and dh_b {b.shape} must be 1-D and of equal length")
    if mask is not None:
        mm = np.asarray(mask, dtype=bool)
        a = np.where(mm.any(axis=0) if mm.ndim == 2 else mm, 0.0, a)
        b = np.where(mm.any(axis=0) if mm.ndim == 2 else mm, 0.0, b)
    return a, b


def _band(n: int, fs_hz: float, *, exclude_hz: ArrayLike, exclude_halfwidth_hz: float | None, smooth_bins: int,
          f_low_hz: float | None, f_max_hz: float | None) -> _Band:
    """The band of :func:`cross_spectral_phase`'s arguments, with its defaults in bins of the record."""
    df0 = fs_hz / fast_len(n)
    ex = np.atleast_1d(np.asarray(exclude_hz, dtype=np.float64))
    if exclude_halfwidth_hz is None:
        hw = 20 * df0
        if ex.size > 1:
            hw = min(hw, float(np.min(np.diff(np.sort(ex)))) / 4.0)
        hw = max(hw, 3 * df0)
    else:
        hw = exclude_halfwidth_hz
    f_top = None if f_max_hz is None else f_max_hz + (4 * smooth_bins + 2) * df0
    return _Band(fs_hz=fs_hz, low_hz=max(10 * df0, f_low_hz or 0.0), exclude_hz=ex, halfwidth_hz=hw, top_hz=f_top)


def _cross_spectrum(xa: NDArray[np.float64], xb: NDArray[np.float64], band: _Band,
                    window: Literal["hann", "tukey"], *, recurring: bool = False) -> tuple[
                        NDArray[np.complex128], NDArray[np.float64], NDArray[np.bool_]]:
    """X_a X_b* of the cubic-detrended, windowed records, its frequencies and the usable bins
    (``recurring``: the records' length recurs, as a whole record's does, and gets an FFTW plan)."""
    from granchute import fft as _fft

    n = fast_len(xa.size)
    V = legendre_design(n)
    ab = np.stack([xa[:n], xb[:n]], axis=1)
    X = _fft.rfft((ab - V @ legendre_fit(V, ab)).T * _window(n, window), recurring=recurring)
    S = X[0] * np.conj(X[1])
    f = np.arange(S.size) * (band.fs_hz / n)
    if band.top_hz is not None:
        keep = f <= band.top_hz
        S, f = S[keep], f[keep]
    good = f >= band.low_hz
    for fe in band.exclude_hz:
        good &= ~((f >= fe - band.halfwidth_hz) & (f <= fe + band.halfwidth_hz))
    return S, f, good


def _bulk_delay(a: NDArray[np.float64], b: NDArray[np.float64], band: _Band, *,
                min_delay_s: float = 0.0) -> tuple[int, float]:
    """Delay of b on a [samples] from the phase-transform cross-correlation of the broadband content
    only, and the height of its peak in units of the correlation's RMS.

    Lags inside the main lobe at zero delay (1.5 / band width) and below ``min_delay_s`` are not
    searched: content common to the probes (lamp noise, flicker) is coherent at zero delay and won
    the search over a wave half as strong. (The correlation's odd part r(τ) − r(−τ), from which
    the even common-mode peak drops out exactly, was tried: its noise is √2 larger and it found the
    wave less often, 4 in 6 records against 6 in 6 with lamp noise 1.5x the wave's.)"""
    S0, freq, g0 = _cross_spectrum(a, b, band, "hann", recurring=True)
    nfull = fast_len(a.size)
    G = np.zeros(nfull // 2 + 1, dtype=np.complex128)
    with np.errstate(invalid="ignore", divide="ignore"):
        G[: S0.size] = np.where(g0, np.conj(S0) / np.abs(S0), 0)
    G = np.nan_to_num(G)
    r = np.fft.irfft(G, nfull)
    used = freq[g0]
    width = float(used[-1] - used[0]) if used.size > 1 else band.fs_hz / 2
    first = min(max(math.ceil(max(1.5 / max(width, 1e-12), min_delay_s) * band.fs_hz), 0), nfull // 2 - 1)
    lag = first + int(np.argmax(r[first: nfull // 2]))  # waves travel downstream: b lags a by lag samples
    r_rms = float(np.sqrt(np.mean(r * r)))
    return lag, (float(r[lag] / r_rms) if r_rms > 0 else 0.0)


def _integrate_phase(S: NDArray[np.complex128], f: NDArray[np.float64], good: NDArray[np.bool_],
                     bulk: NDArray[np.float64], *, smooth_bins: int, min_consistency: float, delay_s: float,
                     significance: float) -> CrossPhase:
    """Sum the window-averaged bin-to-bin increments of S from θ(0) = 0, bridging incoherent windows."""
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
    consistency = np.concatenate([[0.0], cons])
    if idx.size == 0:
        return CrossPhase(frequency_hz=f, phase_rad=bulk, reliable=np.zeros(f.size, dtype=bool),
                          consistency=consistency, delay_s=delay_s, significance=significance)
    inc_f = np.interp(np.arange(inc.size), idx, inc[idx])  # bridges gaps; constant below the first
    theta = np.concatenate([[0.0], np.cumsum(inc_f)]) + bulk
    return CrossPhase(frequency_hz=f, phase_rad=theta, reliable=np.concatenate([[False], rel]),
                      consistency=consistency, delay_s=delay_s, significance=significance)


@cached_while_small(lambda n, window: n)
def _window(n: int, window: Literal["hann", "tukey"]) -> NDArray[np.float64]:
    """The window over ``n`` samples, read-only (the pairs of one recording, and the records of one
    length, share it)."""
    w = np.hanning(n) if window == "hann" else _tukey(n, 0.1)
    w.flags.writeable = False
    return w


def _tukey(n: int, alpha: float) -> NDArray[np.float64]:
    """Tukey window: flat, with cosine tapers over ``alpha``/2 of the length at each end.

    Its bins are nearly uncorrelated (unlike Hann's, whose neighbouring bins correlate by −1/2 and
    would bias bin-to-bin phase increments towards 0 or π).

    Kept rather than ``scipy.signal.windows.tukey``: scipy's tapers span ⌊α (n − 1)/2⌋ + 1 samples
    with a different phase (values differ by up to 1e-3 at n = 1000), and importing
    ``scipy.signal`` costs about 0.8 s, which the analysis chain otherwise never pays.
    """
    w = np.ones(n)
    m = int(alpha * n / 2)
    if m > 0:
        ramp = 0.5 * (1 - np.cos(np.pi * np.arange(m) / m))
        w[:m] = ramp
        w[n - m:] = ramp[::-1]
    return w
