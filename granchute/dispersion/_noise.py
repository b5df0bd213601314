"""Errors of σ and v_φ when the probes' noises are correlated (docs/signal.md).

Broadband natural noise propagates downstream, so that two probes see nearly the same relative
noise at a harmonic; it cancels in the ratio c_j/c_i that σ and v_φ come from. :func:`pair_error_factor`
measures by how much the variance of a pair shrinks, from the residual spectra next to each harmonic.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.signal import DeltaH, Harmonics, NoiseSpectra, noise_spectra

__all__ = ["pair_error_factor", "pair_error_factors"]


class _DelayFit(NamedTuple):
    """Fit of q_j = g e^{−2πiντ} q_i: delay τ [s], gain g, coherence |⟨q_i* q_j⟩|²/(⟨|q_i|²⟩⟨|q_j|²⟩), bins N."""

    delay_s: float
    gain: complex
    coherence: float
    n_bins: int


def _delay_fit(q_i: NDArray[np.complex128], q_j: NDArray[np.complex128], nu: NDArray[np.float64], *,
               max_delay_s: float) -> _DelayFit:
    """Fit q_j = g e^{−2πiντ} q_i on a uniform grid of bins ``nu`` [Hz] (0 where unused), τ ≤ ``max_delay_s``."""
    used = (q_i != 0) & (q_j != 0)
    N = int(used.sum())
    qi = np.where(used, q_i, 0)
    Si = float(np.sum(np.abs(qi) ** 2))
    Sj = float(np.sum(np.abs(np.where(used, q_j, 0)) ** 2))
    if N < 2 or not (Si > 0 and Sj > 0):
        return _DelayFit(0.0, 0j, 0.0, N)
    C = np.conj(qi) * np.where(used, q_j, 0)
    bin_hz = float(nu[1] - nu[0])
    L = 8 * int(2 ** math.ceil(math.log2(C.size)))
    a = np.abs(np.fft.ifft(C, L))  # Σ_m C_m e^{2πi m t/L}: delay τ = t / (L bin_hz)
    tmax = min(L - 1, int(max_delay_s * L * bin_hz))
    t = int(np.argmax(a[: tmax + 1]))
    tt = float(t)
    if 0 < t < L - 1:
        den = a[t - 1] - 2 * a[t] + a[t + 1]
        if den < 0:
            tt = t + 0.5 * (a[t - 1] - a[t + 1]) / den
    tau = tt / (L * bin_hz)
    zt = complex(np.sum(C * np.exp(2j * np.pi * nu * tau)))
    return _DelayFit(tau, zt / Si, abs(zt) ** 2 / (Si * Sj), N)


def pair_error_factor(ns: NoiseSpectra, i: int, j: int, k: int, *, max_delay_fraction: float = 0.5,
                      false_alarm: float = 1e-3) -> float:
    """Variance of ln(c_j/c_i) at harmonic k over its value for independent probe noises.

    Noise that propagates from probe i to probe j (broadband natural noise) gives both harmonic
    estimates nearly the same relative error, which cancels in the ratio c_j/c_i that σ and v_φ
    come from (Forterre & Pouliquen 2003, eqs. 3.1–3.2; docs/signal.md). What is left is (a) the noise not common
    to the probes (detector noise, a gain g ≠ 1 of common content such as lamp flicker) and (b) the
    noise that enters probe j's record, or leaves probe i's, during the group delay τ: two
    independent segments of length τ, of variance 2 (τ/T) v_coh for a record of length T and a
    coherent relative variance v_coh per probe.

    Next to the harmonic the residual spectra relative to the harmonics obey
    q_j(ν) = g e^{−2πiντ} q_i(ν) + w(ν) (:class:`granchute.signal.NoiseSpectra`). τ is the peak of
    the phase transform of conj(q_i) q_j (between 0 and ``max_delay_fraction`` of the record). The
    incoherent part (a) is measured on windows shifted by τ, which hold the same propagated noise
    and so no edge terms:

        v_inc = ⟨|q′_j − ĝ e^{−2πiντ} q′_i|²⟩ + |ĝ − 1|² ⟨|q′_i|²⟩,   v_coh = (⟨|q_i|²⟩ + ⟨|q_j|²⟩ − v_inc)/2,

    and f = (v_inc + 2 (τ/T) v_coh) / (⟨|q_i|²⟩ + ⟨|q_j|²⟩). The edge term enters through its
    expectation: in one record it is a single random draw, which neighbouring bins do not sample
    independently. When the coherence is not significant (a chance peak at ``false_alarm`` among
    the delays searched), f is exactly 1: the probes' noises are treated as independent.

    Parameters
    ----------
    ns : NoiseSpectra
        From :func:`granchute.signal.noise_spectra` (with residuals).
    i, j : int
        Upstream and downstream probe.
    k : int
        Harmonic index (0 for the fundamental).
    max_delay_fraction : float, keyword-only
        Largest delay searched, as a fraction of the record.
    false_alarm : float, keyword-only
        Probability that independent noises pass the coherence test.

    Returns
    -------
    float
        f ≥ 0 (1 for independent noise), by which var(σ) and var(Δφ) of the pair scale.
    """
    nu = ns.offset_hz[k]
    q_i, q_j = ns.ratio[i, k], ns.ratio[j, k]
    T = 1.0 / ns.bin_hz
    tau, _, coh, N = _delay_fit(q_i, q_j, nu, max_delay_s=max_delay_fraction * T)
    if N < 6:
        return 1.0
    trials = max(1.0, max_delay_fraction * N)
    if coh < 1.0 - (false_alarm / trials) ** (1.0 / (N - 1)):
        return 1.0
    used = (q_i != 0) & (q_j != 0)
    v_tot = float(np.sum(np.abs(q_i[used]) ** 2) + np.sum(np.abs(q_j[used]) ** 2)) / N
    lag = round(tau * ns.fs_hz)
    a_i, a_j, nu2, frac = ns.aligned(i, j, lag, k)
    u2 = (a_i != 0) & (a_j != 0)
    N2 = int(u2.sum())
    if N2 < 6:
        return 1.0
    Si2 = float(np.sum(np.abs(a_i[u2]) ** 2))
    zt = complex(np.sum((np.conj(a_i) * a_j * np.exp(2j * np.pi * nu2 * tau))[u2]))
    g = zt / Si2
    resid = float(np.sum(np.abs(a_j - g * np.exp(-2j * np.pi * nu2 * tau) * a_i)[u2] ** 2))
    dof = N2 - 1.0
    v_inc = (resid / dof + max(abs(g - 1.0) ** 2 * Si2 / N2 - resid / (dof * N2), 0.0)) * frac
    v_coh = max(v_tot - v_inc, 0.0) / 2.0
    return float(min((v_inc + 2.0 * (tau / T) * v_coh) / v_tot, 1e3))


def pair_error_factors(dh: DeltaH | ArrayLike, harmonics: Harmonics, x_m: NDArray[np.float64],
                       fs_hz: float | None = None) -> NDArray[np.float64]:
    """:func:`pair_error_factor` of every probe pair at every harmonic.

    Parameters
    ----------
    dh : DeltaH or array_like, shape (n_probes, n)
        δh the harmonics were extracted from.
    harmonics : Harmonics
        Harmonics of every probe.
    x_m : ndarray, shape (n_probes,)
        Probe positions [m]; each pair is measured upstream probe first.
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz] (ignored for a DeltaH).

    Returns
    -------
    ndarray, shape (K, n_probes, n_probes)
        Symmetric factors f_ij (1 on the diagonal).
    """
    P, K = harmonics.complex_amplitude.shape
    factor = np.ones((K, P, P))
    ns = noise_spectra(dh, harmonics, fs_hz if not isinstance(dh, DeltaH) else None)
    for k in range(K):
        for i in range(P):
            for j in range(i + 1, P):
                up, down = (i, j) if x_m[i] <= x_m[j] else (j, i)
                factor[k, i, j] = factor[k, j, i] = pair_error_factor(ns, up, down, k)
    return factor
