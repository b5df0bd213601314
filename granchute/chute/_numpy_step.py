"""The numpy stepper of the nonlinear solver: the vectorised reference implementation of the scheme.

MUSCL reconstruction (Koren's kappa = 1/3 or a slope limiter), HLL fluxes, central viscous face fluxes,
SSP-RK3 or SSP-RK2, the sponge layer, and the Strang-split implicit friction with its static branch
(``docs/solver.md``). :mod:`granchute.chute._numba` implements the same scheme cell by cell; both
agree to round-off.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from granchute.chute import _kernels as K
from granchute.chute._scheme import NG, SchemeParameters, StepResult, max_wave_speed
from granchute.chute.boundaries import Inflow, fill_ghosts
from granchute.chute.friction import FrictionLaw
from granchute.materials import GRAVITY_M_S2

__all__ = ["NumpyStepper", "friction_step"]

FloatArray = NDArray[np.float64]


def transport_rhs(H: FloatArray, Q: FloatArray, p: SchemeParameters) -> tuple[FloatArray, FloatArray, float, float]:
    """dh/dt, dq/dt of the interior from the padded fields (n + 4 cells), and the mass fluxes through the
    first and last faces [m^2/s]."""
    n = H.size - 2 * NG
    dx, h_dry = p.dx, p.h_dry
    dH = np.diff(H)
    dQ = np.diff(Q)
    with np.errstate(divide="ignore", invalid="ignore"):  # van Leer's 0/0 on the discarded side
        sH, mH = K.limited_slopes(dH[:-1], dH[1:], p.limiter)  # padded cells 1..n+2
        sQ, mQ = K.limited_slopes(dQ[:-1], dQ[1:], p.limiter)
    hL, hR = K.reconstruct(H[1:n + 2], sH[:n + 1], H[2:n + 3], mH[1:n + 2])
    qL, qR = K.reconstruct(Q[1:n + 2], sQ[:n + 1], Q[2:n + 3], mQ[1:n + 2])
    Fh, Fq = K.hll_flux(hL, qL, hR, qR, p.alpha, p.gp, h_dry)
    dh = K.flux_difference(Fh[:-1], Fh[1:], dx)
    dq = K.flux_difference(Fq[:-1], Fq[1:], dx)
    if p.nu > 0:
        G = K.viscous_flux(H[1:n + 2], Q[1:n + 2], H[2:n + 3], Q[2:n + 3], p.nu, dx, h_dry)
        dq += K.flux_difference(G[1:], G[:-1], dx)  # the viscous flux enters with the opposite sign
    return dh, dq, float(Fh[0]), float(Fh[-1])


def friction_step(h: FloatArray, q: FloatArray, s: float, law: FrictionLaw, *, gp: float, tan_t: float,
                   scheme: str, h_dry: float) -> FloatArray:
    """New discharge after a friction+gravity sub-step of length s, solved implicitly per cell."""
    hs = np.maximum(h, h_dry)
    u = K.velocity(h, q, h_dry)
    tau = s * gp
    V = u + tau * tan_t
    rest = (np.abs(V) <= tau * law.mu_static(hs)) | (h <= h_dry)
    fj = law.froude_join
    cn_ok = (~rest) & (u > 0)
    if fj > 0:
        cn_ok &= u >= fj * np.sqrt(GRAVITY_M_S2 * hs)
    u_new = np.zeros_like(u)
    if scheme == "trapezoidal" and np.any(cn_ok):
        all_cn = bool(np.all(cn_ok))
        hc = hs if all_cn else hs[cn_ok]
        us = u if all_cn else u[cn_ok]
        w = law.trapezoidal_speed(hc, us, tau, tan_t)
        good = w > 0.0
        if all_cn and bool(np.all(good)):
            return h * w
        idx = np.flatnonzero(cn_ok)
        u_new[idx[good]] = w[good]
        be = (~rest).copy()
        be[idx[good]] = False
    else:
        be = ~rest
    if np.any(be):
        hb = hs[be]
        Vb = V[be]
        target = np.abs(Vb)
        lo = np.zeros_like(target)
        hi = target.copy()
        w = K.newton_start(u[be], target)
        for _ in range(80):  # every cell iterates until all have converged
            mu, dmu = law.mu_and_slope(hb, np.maximum(w, 1e-300))
            w, lo, hi, done = K.bracketed_newton_step(w, lo, hi, target, tau, mu, dmu)
            if bool(np.all(done)):
                break
        u_new[be] = np.sign(Vb) * w
    return h * u_new


class NumpyStepper:
    """The scheme on whole arrays (:class:`~granchute.chute._scheme.Stepper`).

    Parameters
    ----------
    params : SchemeParameters
        Grid, slope, base state and options.
    law : FrictionLaw
        The friction law (the same as ``params.friction``).
    inflow : Inflow or None
        Inlet ghosts (None: periodic).
    n_cells : int
        Interior cells.
    """

    def __init__(self, params: SchemeParameters, law: FrictionLaw, inflow: Inflow | None, n_cells: int):
        self.p = params
        self.law = law
        self.inflow = inflow
        self.scheme = "trapezoidal" if params.trapezoidal else "backward-euler"
        self.H = np.empty(n_cells + 2 * NG)
        self.Q = np.empty(n_cells + 2 * NG)

    def _rhs(self, h: FloatArray, q: FloatArray, t: float) -> tuple[FloatArray, FloatArray, float, float]:
        fill_ghosts(self.H, self.Q, h, q, t_s=t, inflow=self.inflow)
        return transport_rhs(self.H, self.Q, self.p)

    def _friction(self, h: FloatArray, q: FloatArray, s: float) -> FloatArray:
        p = self.p
        return friction_step(h, q, s, self.law, gp=p.gp, tan_t=p.tan_t, scheme=self.scheme, h_dry=p.h_dry)

    def step(self, h: FloatArray, q: FloatArray, t: float, dt: float) -> StepResult:
        """Friction half step, SSP Runge-Kutta transport, sponge, friction half step."""
        p = self.p
        q = self._friction(h, q, 0.5 * dt)
        dh1, dq1, fin1, fout1 = self._rhs(h, q, t)
        h1 = K.euler_stage(h, dh1, dt)
        q1 = K.euler_stage(q, dq1, dt)
        dh2, dq2, fin2, fout2 = self._rhs(h1, q1, t + dt)
        if p.rk3:
            h2 = K.ssp_rk3_second(h, h1, dh2, dt)
            q2 = K.ssp_rk3_second(q, q1, dq2, dt)
            dh3, dq3, fin3, fout3 = self._rhs(h2, q2, t + 0.5 * dt)
            h = K.ssp_rk3_final(h, h2, dh3, dt)
            q = K.ssp_rk3_final(q, q2, dq3, dt)
            m_in = K.ssp_rk3_mass(fin1, fin2, fin3, dt)
            m_out = K.ssp_rk3_mass(fout1, fout2, fout3, dt)
        else:
            h = K.ssp_rk2_final(h, h1, dh2, dt)
            q = K.ssp_rk2_final(q, q1, dq2, dt)
            m_in = K.ssp_rk2_mass(fin1, fin2, dt)
            m_out = K.ssp_rk2_mass(fout1, fout2, dt)
        m_sponge = 0.0
        idx = p.sponge_idx
        if idx.size:
            f = np.exp(-p.sponge_rate * dt)
            hs_old = h[idx]
            hs_new = K.relax(hs_old, p.base_h, f)
            m_sponge = float((hs_new - hs_old).sum() * p.dx)
            h[idx] = hs_new
            q[idx] = K.relax(q[idx], p.base_q, f)
        q = self._friction(h, q, 0.5 * dt)
        return StepResult(h, q, m_in, m_out, m_sponge, float(h.min()), float(h.max()), max_wave_speed(h, q, p))
