"""Exact linear propagation of the inlet perturbation to the probes.

Each Fourier component of the nozzle signal dh(0, t) = sum Re[c(w) exp(-i w t)] is carried downstream by
exp(i k(w) x), with k(w) the theory's followed downstream branch (:func:`granchute.theory.spatial_branch`,
inviscid or viscous; Forterre & Pouliquen 2003, eq. 4.12 with the Gray & Edwards term):

    dh(x, t) = sum_w Re[c(w) exp(i (k(w) x - w t))].

Only the requested positions are evaluated: the cost is n_probes x n_times x n_components, and no
spatial grid is ever built. The same transfer gives the discharge perturbation of the mode,
dq = (w / k) dh (mass balance -i w dh + i k dq = 0), which the finite-volume solver imposes at its inlet.

Band limit. Components above ``max_frequency_hz`` (by default the last frequency at which the branch is
followed reliably, w~ = w h0/u0 <= 1e4, and below the Nyquist frequency of the output grid) are dropped,
as are components whose gain |exp(i k x)| falls below 1e-12 (they have decayed to nothing). A gain above
``gain_limit`` means the linear propagation is meaningless there and raises NumericalError. The third
root of the viscous cubic, which grows upstream, is never used: the branch is the continuation of the
kinematic root k = w/c0, and every propagated component is checked to travel downstream (Re k > 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.chute.forcing import InletSignal
from granchute.errors import NumericalError, PhysicsDomainError
from granchute.theory import FlowState, spatial_branch

__all__ = ["BRANCH_OMEGA_MAX", "Transfer", "discharge_ratio_m_s", "propagate", "transfer"]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

BRANCH_OMEGA_MAX = 1.0e4
"""Largest dimensionless frequency w~ = w h0/u0 at which the followed branch is trusted."""


@dataclass(frozen=True, eq=False)
class Transfer:
    """Complex wavenumbers and band mask of a set of frequencies.

    Attributes
    ----------
    frequency_hz : ndarray, shape (n,)
        Frequencies f [Hz].
    k_per_m : ndarray of complex, shape (n,)
        k(f) [1/m] on the downstream branch (0 for dropped components).
    kept : ndarray of bool, shape (n,)
        Whether each component is propagated.
    """

    frequency_hz: FloatArray
    k_per_m: ComplexArray
    kept: NDArray[np.bool_]


def transfer(state: FlowState, frequency_hz: ArrayLike, *, max_frequency_hz: float | None = None) -> Transfer:
    """k(f) [1/m] of the theory's downstream branch, with the band limit applied.

    Parameters
    ----------
    state : FlowState
        Base state (material, theta, h0, u0, alpha, model) from :func:`granchute.theory.flow_state`.
    frequency_hz : array_like
        Frequencies f >= 0 [Hz].
    max_frequency_hz : float, optional
        Band limit [Hz]; the default is the frequency where w~ = 1e4.
    """
    f = np.atleast_1d(np.asarray(frequency_hz, dtype=np.float64))
    if np.any(~np.isfinite(f)) or np.any(f < 0):
        raise PhysicsDomainError("frequency_hz must be finite and >= 0")
    f_branch = BRANCH_OMEGA_MAX / (2.0 * math.pi * state.time_scale_s)
    fmax = f_branch if max_frequency_hz is None else min(float(max_frequency_hz), f_branch)
    kept = f <= fmax
    k = np.zeros(f.shape, dtype=np.complex128)
    if np.any(kept):
        kd = spatial_branch(state.omega_dimless(f[kept]), froude=state.froude, a=state.coeffs.a,
                            b=state.coeffs.b, alpha=state.alpha, inv_re=state.inv_reynolds) / state.h_m
        pos = f[kept] > 0
        if np.any(kd[pos].real <= 0):
            raise NumericalError(
                "the followed branch has Re k <= 0 (a wave that does not travel downstream) at "
                f"f = {float(f[kept][pos][kd[pos].real <= 0][0]):g} Hz; lower max_frequency_hz"
            )
        k[kept] = kd
    return Transfer(frequency_hz=f, k_per_m=k, kept=kept)


def discharge_ratio_m_s(state: FlowState, frequency_hz: ArrayLike, *,
                        max_frequency_hz: float | None = None) -> ComplexArray:
    """dq/dh = w / k(w) [m/s] of the downstream mode at each frequency (c0 u0 at f = 0).

    From the linearised mass balance -i w dh + i k dq = 0 (Forterre & Pouliquen 2003, eq. 4.1).
    Dropped (out-of-band) components get 0.
    """
    tr = transfer(state, frequency_hz, max_frequency_hz=max_frequency_hz)
    w = 2.0 * math.pi * tr.frequency_hz
    out = np.zeros(w.shape, dtype=np.complex128)
    nz = tr.kept & (tr.frequency_hz > 0)
    out[nz] = w[nz] / tr.k_per_m[nz]
    out[tr.kept & (tr.frequency_hz == 0)] = state.kinematic_wave_speed_m_s
    return out


def _gains(tr: Transfer, x: FloatArray, gain_limit: float) -> ComplexArray:
    """exp(i k x), shape (n_x, n_f), with decayed components zeroed and growth checked."""
    phase = 1j * np.multiply.outer(x, tr.k_per_m)
    logmag = phase.real
    if np.any(logmag[:, tr.kept] > math.log(gain_limit)):
        j = int(np.argmax(logmag.max(axis=0)))
        raise NumericalError(
            f"linear gain exp(sigma x) = {math.exp(min(float(logmag[:, j].max()), 700.0)):.3g} exceeds "
            f"gain_limit={gain_limit:g} at f = {tr.frequency_hz[j]:g} Hz: the perturbation is not linear there; "
            f"use the nonlinear solver (solver = \"nonlinear\") or a smaller amplitude"
        )
    g = np.zeros(phase.shape, dtype=np.complex128)
    keep = tr.kept[np.newaxis, :] & (logmag > math.log(1e-12))
    g[keep] = np.exp(phase[keep])
    return g


def propagate(inlet: InletSignal, state: FlowState, x_m: ArrayLike, t_s: ArrayLike, *,
              max_frequency_hz: float | None = None, gain_limit: float = 1.0e6) -> FloatArray:
    """dh(x_p, t) [m] at the probes, by exact linear propagation of the nozzle signal.

    Parameters
    ----------
    inlet : InletSignal
        Periodic forcing and/or natural noise at x = 0 (:mod:`granchute.chute.forcing`).
    state : FlowState
        Base state (the theory's branch and model).
    x_m : array_like, shape (n_probes,)
        Probe positions downstream of the nozzle [m] (x = 0 returns the inlet signal, band-limited).
    t_s : array_like, shape (n_t,)
        Times [s]. Noise is exact on its own sample grid and linearly interpolated between samples.
    max_frequency_hz : float, keyword-only, optional
        Band limit [Hz] (see the module notes).
    gain_limit : float, keyword-only
        Largest allowed |exp(i k x)|; beyond it NumericalError says to use the nonlinear solver.

    Returns
    -------
    ndarray, shape (n_probes, n_t)
        dh = sum_w Re[c(w) exp(i (k(w) x - w t))] [m] (Forterre & Pouliquen 2003, eq. 4.12 branch).
    """
    x = np.atleast_1d(np.asarray(x_m, dtype=np.float64))
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    if x.ndim != 1 or t.ndim != 1:
        raise PhysicsDomainError("x_m and t_s must be 1-D")
    if np.any(x < 0):
        raise PhysicsDomainError(f"x_m={x.tolist()} must be >= 0 (downstream of the nozzle)")
    out = np.zeros((x.size, t.size))
    per = inlet.periodic
    if per is not None:
        tr = transfer(state, per.frequencies_hz, max_frequency_hz=max_frequency_hz)
        amp = _gains(tr, x, gain_limit) * per.coefficients_m[np.newaxis, :]  # (n_x, n_h)
        w0 = 2.0 * math.pi * per.frequency_hz
        base = np.exp(-1j * w0 * t)  # harmonic n: base**n, built by products (cheap, exact to ~1e-15)
        ph = np.ones(t.size, dtype=np.complex128)
        for j in range(per.coefficients_m.size):
            ph = ph * base
            if np.any(amp[:, j] != 0):
                out += np.real(np.multiply.outer(amp[:, j], ph))
    if inlet.noise is not None:
        freqs, spec = inlet.noise.spectrum()
        tr = transfer(state, freqs, max_frequency_hz=max_frequency_hz)
        g = _gains(tr, x, gain_limit) * spec[np.newaxis, :]
        n = inlet.noise.samples_m.size
        # back to samples: x_j = sum_m Re[c_m exp(-i w_m t_j)] = irfft of conj(c) scaled
        full = np.conj(g) * (n / 2.0)
        full[:, 0] *= 2.0
        if n % 2 == 0:
            full[:, -1] *= 2.0
        series = np.fft.irfft(full, n, axis=1)
        pos = np.mod(t * inlet.noise.fs_hz, n)
        i0 = np.floor(pos).astype(np.int64) % n
        wgt = pos - np.floor(pos)
        out += series[:, i0] * (1.0 - wgt) + series[:, (i0 + 1) % n] * wgt
    return out
