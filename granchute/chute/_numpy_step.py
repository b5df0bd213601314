"""The numpy stepper of the nonlinear solver: the vectorised reference implementation of the scheme.

MUSCL reconstruction (Koren's kappa = 1/3 or a slope limiter), HLL fluxes, central viscous face fluxes,
SSP-RK3 or SSP-RK2, the sponge layer, and the Strang-split implicit friction with its static branch
(``docs/solver.md``). :mod:`granchute.chute._numba` implements the same scheme cell by cell; both
agree to round-off.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from granchute.chute._scheme import LIMITER_CODES, NG, SchemeParameters, StepResult, max_wave_speed, velocity
from granchute.chute.boundaries import Inflow, fill_ghosts
from granchute.chute.friction import FrictionLaw
from granchute.materials import GRAVITY_M_S2

__all__ = ["NumpyStepper", "friction_step"]

FloatArray = NDArray[np.float64]
_LIMITER_NAMES = {code: name for name, code in LIMITER_CODES.items()}


def _koren(a: FloatArray, b: FloatArray) -> FloatArray:
    """Slope toward the b side: kappa = 1/3 (third order) where smooth, limited by Koren's phi."""
    m = np.minimum(np.minimum(2.0 * np.abs(b), (np.abs(a) + 2.0 * np.abs(b)) / 3.0), 2.0 * np.abs(a))
    return np.where(a * b > 0, np.sign(a) * m, 0.0)


def _slopes(d_left: FloatArray, d_right: FloatArray, limiter: str) -> tuple[FloatArray, FloatArray]:
    """Slopes (s, m) per cell: face values h + s/2 (right face) and h - m/2 (left face)."""
    if limiter == "koren":
        return _koren(d_left, d_right), _koren(d_right, d_left)
    s = _symmetric_slope(d_left, d_right, limiter)
    return s, s


def _symmetric_slope(d_left: FloatArray, d_right: FloatArray, limiter: str) -> FloatArray:
    if limiter == "none":
        return 0.5 * (d_left + d_right)
    prod = d_left * d_right
    if limiter == "minmod":
        s = np.sign(d_left) * np.minimum(np.abs(d_left), np.abs(d_right))
    elif limiter == "vanleer":
        with np.errstate(divide="ignore", invalid="ignore"):
            s = 2.0 * prod / (d_left + d_right)
    else:  # mc
        c = 0.5 * (d_left + d_right)
        s = np.sign(c) * np.minimum(np.minimum(2.0 * np.abs(d_left), 2.0 * np.abs(d_right)), np.abs(c))
    return np.where(prod > 0, s, 0.0)


def transport_rhs(H: FloatArray, Q: FloatArray, p: SchemeParameters,
                  limiter: str) -> tuple[FloatArray, FloatArray, float, float]:
    """dh/dt, dq/dt of the interior from the padded fields (n + 4 cells), and the mass fluxes through the
    first and last faces [m^2/s]."""
    n = H.size - 2 * NG
    dx, gp, al, h_dry = p.dx, p.gp, p.alpha, p.h_dry
    a2 = al * (al - 1.0)
    dH = np.diff(H)
    dQ = np.diff(Q)
    sH, mH = _slopes(dH[:-1], dH[1:], limiter)  # padded cells 1..n+2
    sQ, mQ = _slopes(dQ[:-1], dQ[1:], limiter)
    hL = H[1:n + 2] + 0.5 * sH[:n + 1]
    hR = H[2:n + 3] - 0.5 * mH[1:n + 2]
    qL = Q[1:n + 2] + 0.5 * sQ[:n + 1]
    qR = Q[2:n + 3] - 0.5 * mQ[1:n + 2]
    uL = velocity(hL, qL, h_dry)
    uR = velocity(hR, qR, h_dry)
    cL = np.sqrt(a2 * uL * uL + gp * hL)
    cR = np.sqrt(a2 * uR * uR + gp * hR)
    sl = np.minimum(np.minimum(al * uL - cL, al * uR - cR), 0.0)
    sr = np.maximum(np.maximum(al * uL + cL, al * uR + cR), 0.0)
    den = sr - sl
    den = np.where(den > 0, den, 1.0)
    FqL = al * qL * uL + 0.5 * gp * hL * hL
    FqR = al * qR * uR + 0.5 * gp * hR * hR
    ss = sl * sr
    Fh = (sr * qL - sl * qR + ss * (hR - hL)) / den
    Fq = (sr * FqL - sl * FqR + ss * (qR - qL)) / den
    dh = (Fh[:-1] - Fh[1:]) / dx
    dq = (Fq[:-1] - Fq[1:]) / dx
    if p.nu > 0:
        U = velocity(H[1:n + 3], Q[1:n + 3], h_dry)
        hf = 0.5 * (H[1:n + 2] + H[2:n + 3])
        G = p.nu * hf * np.sqrt(hf) * np.diff(U) / dx
        dq += (G[1:] - G[:-1]) / dx
    return dh, dq, float(Fh[0]), float(Fh[-1])


def friction_step(h: FloatArray, q: FloatArray, s: float, law: FrictionLaw, *, gp: float, tan_t: float,
                   scheme: str, h_dry: float) -> FloatArray:
    """New discharge after a friction+gravity sub-step of length s, solved implicitly per cell."""
    hs = np.maximum(h, h_dry)
    u = np.where(h > h_dry, q / hs, 0.0)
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
        w = np.clip(np.abs(u[be]), 0.5 * target, target)
        for _ in range(80):
            mu, dmu = law.mu_and_slope(hb, np.maximum(w, 1e-300))
            G = w - target + tau * mu
            pos = G > 0
            hi = np.where(pos, w, hi)
            lo = np.where(pos, lo, w)
            wn = w - G / (1.0 + tau * dmu)
            bad = ~((wn > lo) & (wn < hi))
            wn = np.where(bad, 0.5 * (lo + hi), wn)
            done = np.abs(wn - w) <= 1e-15 * target
            w = wn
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
        self.limiter = _LIMITER_NAMES[params.limiter]
        self.scheme = "trapezoidal" if params.trapezoidal else "backward-euler"
        self.H = np.empty(n_cells + 2 * NG)
        self.Q = np.empty(n_cells + 2 * NG)

    def _rhs(self, h: FloatArray, q: FloatArray, t: float) -> tuple[FloatArray, FloatArray, float, float]:
        fill_ghosts(self.H, self.Q, h, q, t_s=t, inflow=self.inflow)
        return transport_rhs(self.H, self.Q, self.p, self.limiter)

    def _friction(self, h: FloatArray, q: FloatArray, s: float) -> FloatArray:
        p = self.p
        return friction_step(h, q, s, self.law, gp=p.gp, tan_t=p.tan_t, scheme=self.scheme, h_dry=p.h_dry)

    def step(self, h: FloatArray, q: FloatArray, t: float, dt: float) -> StepResult:
        """Friction half step, SSP Runge-Kutta transport, sponge, friction half step."""
        p = self.p
        q = self._friction(h, q, 0.5 * dt)
        dh1, dq1, fin1, fout1 = self._rhs(h, q, t)
        h1 = h + dt * dh1
        q1 = q + dt * dq1
        dh2, dq2, fin2, fout2 = self._rhs(h1, q1, t + dt)
        if p.rk3:
            h2 = 0.75 * h + 0.25 * (h1 + dt * dh2)
            q2 = 0.75 * q + 0.25 * (q1 + dt * dq2)
            dh3, dq3, fin3, fout3 = self._rhs(h2, q2, t + 0.5 * dt)
            h = h / 3.0 + (2.0 / 3.0) * (h2 + dt * dh3)
            q = q / 3.0 + (2.0 / 3.0) * (q2 + dt * dq3)
            m_in = dt * (fin1 / 6.0 + fin2 / 6.0 + fin3 * (2.0 / 3.0))
            m_out = dt * (fout1 / 6.0 + fout2 / 6.0 + fout3 * (2.0 / 3.0))
        else:
            h = 0.5 * (h + (h1 + dt * dh2))
            q = 0.5 * (q + (q1 + dt * dq2))
            m_in = 0.5 * dt * (fin1 + fin2)
            m_out = 0.5 * dt * (fout1 + fout2)
        m_sponge = 0.0
        idx = p.sponge_idx
        if idx.size:
            f = np.exp(-p.sponge_rate * dt)
            hs_old = h[idx]
            hs_new = p.base_h + (hs_old - p.base_h) * f
            m_sponge = float((hs_new - hs_old).sum() * p.dx)
            h[idx] = hs_new
            q[idx] = p.base_q + (q[idx] - p.base_q) * f
        q = self._friction(h, q, 0.5 * dt)
        return StepResult(h, q, m_in, m_out, m_sponge, float(h.min()), float(h.max()), max_wave_speed(h, q, p))
