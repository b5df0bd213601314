"""The paper's FFT extraction of the harmonics (Forterre & Pouliquen 2003, §3.3); docs/signal.md,
"Harmonic extraction"."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from granchute.errors import RecordingError
from granchute.signal._common import HarmonicFit

__all__ = ["fft_bins"]


def fft_bins(y: NDArray[Any], fs: float, f0: float, *, K: int, D: int,
              mask: NDArray[np.bool_] | None) -> HarmonicFit:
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
    return HarmonicFit(c.astype(np.complex128), cov, per, noise, 2.0 * noise / pp, 1.0 / f0, warns)

