"""Forcing frequency f0 from the data: the spectral peak, refined by the phase progression across cycles.

docs/signal.md, "Forcing estimate".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.errors import RecordingError
from granchute.signal._common import as_input, fast_len
from granchute.signal._counts import DeltaH
from granchute.signal._harmonics import extract_harmonics

__all__ = ["ForcingEstimate", "estimate_forcing_hz"]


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
    iterations : int, keyword-only
        Refinement passes at most.

    Returns
    -------
    ForcingEstimate

    Raises
    ------
    RecordingError
        When the record is too short to resolve a line in [f_min, f_max].
    """
    y, fs, _, _, m, _, _, _ = as_input(dh, fs_hz, None, None)
    coarse, df = _spectral_peak_hz(y, fs, harmonics=harmonics, f_min_hz=f_min_hz, f_max_hz=f_max_hz)
    f0, err = _refine_by_phase(y, fs, m, coarse, df, harmonics=harmonics, iterations=iterations)
    return ForcingEstimate(frequency_hz=float(f0), frequency_err_hz=float(err), coarse_hz=float(coarse))


def _spectral_peak_hz(y: NDArray[Any], fs: float, *, harmonics: int, f_min_hz: float,
                      f_max_hz: float | None) -> tuple[float, float]:
    """Coarse f0 [Hz] and the bin spacing [Hz]: the strongest line in range, taken down to its lowest
    significant sub-multiple (Hann window, parabolic interpolation of the log power)."""
    from granchute import fft as _fft

    n = y.shape[1]
    nf = fast_len(n)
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
    return coarse, df


def _refine_by_phase(y: NDArray[Any], fs: float, m: NDArray[np.bool_] | None, coarse: float, df: float, *,
                     harmonics: int, iterations: int) -> tuple[float, float]:
    """f0 [Hz] and its 1σ error [Hz]: the SNR²k²-weighted mean of the per-harmonic phase slopes across
    blocks, 2π k δf per second, applied ``iterations`` times (or until δf < 1e-6 f0)."""
    n = y.shape[1]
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
    return f0, err
