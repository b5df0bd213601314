# mypy: ignore-errors
# ruff: noqa: PLR0917
"""The numba stepper of :mod:`granchute.chute.solver`: one fused, compiled time step.

Imported only when the solver's ``backend`` is ``"numba"`` (or ``"auto"`` with numba installed). It
implements exactly the numpy stepper's scheme (:mod:`granchute.chute._numpy_step`: same limiters, HLL
fluxes, viscous face fluxes, SSP-RK3 / SSP-RK2, Strang-split implicit friction with the static branch,
sponge), cell by cell, so that both backends agree to round-off; the tests check that. Every kernel
takes the scheme's parameters as one record, the fields of
:class:`~granchute.chute._scheme.SchemeParameters` (``docs/solver.md``) in a one-element structured
array (:func:`~granchute.chute._scheme.scheme_record`): numba reads its fields by name, and an array
dispatches in under 1 us where the NamedTuple takes several. Install with ``pip install 'granchute[fast]'``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from granchute.chute._scheme import SchemeParameters, StepResult, scheme_record, stage_times

G = 9.81  # must equal granchute.materials.GRAVITY_M_S2 (checked by the solver)

_JIT: dict = {"cache": True, "nogil": True, "error_model": "numpy"}

# rows of the work array W (n + 4 columns): face fluxes and viscous fluxes (n + 1), tendencies and the
# Runge-Kutta stage (n), slopes and padded fields (n + 4)
_FH, _FQ, _GV, _DH, _DQ, _H1, _Q1, _SH, _SQ, _MH, _MQ, _H, _Q = range(13)
N_WORK_ROWS = 13

__all__ = ["N_WORK_ROWS", "NumbaStepper", "SchemeParameters", "step"]


@nb.njit(**_JIT)
def _mu(h, w, p):
    """mu(h, w) and d mu / d w on the flowing law and its static interpolation (p: the scheme record)."""
    tan1, tan2, L, beta, gamma, kappa, fj = p.tan1, p.tan2, p.L_m, p.beta, p.gamma, p.kappa, p.froude_join
    sq = math.sqrt(G * h)
    fr = w / sq
    B = beta * h / L
    D = tan2 - tan1
    s = fr + gamma
    if fj > 0.0 and fr < fj:
        ms = _mu_static(h, p)
        mend = tan1 + D * (fj + gamma) / (fj + gamma + B)
        r = max(fr / fj, 1e-300)
        rk = r ** kappa
        return ms + rk * (mend - ms), kappa * rk / r * (mend - ms) / (fj * sq)
    return tan1 + D * s / (s + B), D * B / ((s + B) * (s + B)) / sq


@nb.njit(**_JIT)
def _mu_static(h, p):
    """mu_s(h), the largest friction a layer at rest sustains."""
    tan1, tan2, L, gamma, fj = p.tan1, p.tan2, p.L_m, p.gamma, p.froude_join
    mend = tan1 + (tan2 - tan1) * (fj + gamma) / (fj + gamma + p.beta * h / L)
    if not p.static:
        return mend
    return max(p.tan3 + (tan2 - tan1) * math.exp(-h / L), mend)


@nb.njit(**_JIT)
def _trapezoidal_speeds(h, q, tau, tan_t, p, h_dry, w):
    """Closed-form trapezoidal speeds (FrictionLaw.trapezoidal_speed) for every cell, branch-free so that
    it vectorises; w = -1 where it leaves the cell to backward Euler (the same cases as there)."""
    tan1, tan2, L, beta, gamma, fj = p.tan1, p.tan2, p.L_m, p.beta, p.gamma, p.froude_join
    D = tan2 - tan1
    for i in range(h.size):
        hi_ = max(h[i], h_dry)
        u = q[i] / hi_
        sq = math.sqrt(G * hi_)
        B = beta * hi_ / L
        s0 = u / sq + gamma
        rhs0 = u + tau * (tan_t - 0.5 * (tan1 + D * s0 / (s0 + B)))
        c = rhs0 - 0.5 * tau * tan1 + sq * gamma
        b = sq * B - c + 0.5 * tau * D
        disc = math.sqrt(b * b + 4.0 * sq * max(c, 0.0) * B)
        sw = 2.0 * c * B / (b + disc) if b >= 0.0 else (disc - b) / (2.0 * sq)
        wi = sq * (sw - gamma) if sw >= 2.0 * gamma else rhs0 - 0.5 * tau * (tan1 + D * sw / (sw + B))
        stiff = 0.5 * tau * D * B > (s0 + B) * (s0 + B) * sq  # tau dmu/dw(u) > 2
        w[i] = wi if (c > 0.0 and u > 0.0 and u >= fj * sq and wi > fj * sq and not stiff) else -1.0


@nb.njit(**_JIT)
def _friction(h, q, s, p, wk):
    """Friction sub-step of length s in place (p: the scheme record); wk is scratch of h.size."""
    tan_t, h_dry, cn = p.tan_t, p.h_dry, p.trapezoidal
    tau = s * p.gp
    D = p.tan2 - p.tan1
    mu_s_bound = max(p.tan3 + D, p.tan2)  # mu_static(h) <= this for every h
    if cn:
        _trapezoidal_speeds(h, q, tau, tan_t, p, h_dry, wk)
    for i in range(h.size):
        hi_ = h[i]
        if hi_ <= h_dry:
            q[i] = 0.0
            continue
        u = q[i] / hi_
        V = u + tau * tan_t
        if abs(V) <= tau * mu_s_bound and abs(V) <= tau * _mu_static(hi_, p):
            q[i] = 0.0
            continue
        if cn and wk[i] > 0.0:  # trapezoidal rule on the flowing branch
            q[i] = hi_ * wk[i]
            continue
        target = abs(V)
        lo = 0.0
        hi = target
        w = min(max(abs(u), 0.5 * target), target)
        for _it in range(80):
            m1, d1 = _mu(hi_, max(w, 1e-300), p)
            Gv = w - target + tau * m1
            if Gv > 0:
                hi = w
            else:
                lo = w
            wn = w - Gv / (1.0 + tau * d1)
            if not (wn > lo and wn < hi):
                wn = 0.5 * (lo + hi)
            done = abs(wn - w) <= 1e-15 * target
            w = wn
            if done:
                break
        q[i] = hi_ * (w if V > 0 else -w)


@nb.njit(**_JIT)
def _koren(a, b):
    """Slope for the face on the b side: third order (kappa = 1/3) where smooth, limited by Koren's phi."""
    m = min(2.0 * abs(b), (abs(a) + 2.0 * abs(b)) / 3.0, 2.0 * abs(a))
    return math.copysign(m, a) if a * b > 0.0 else 0.0  # branch-free, so that the slope loop vectorises


@nb.njit(**_JIT)
def _slope(a, b, lim):
    """Symmetric limited slope of limiter code lim (mc, minmod, van Leer, none)."""
    if lim == 3:  # none
        return 0.5 * (a + b)
    if a * b <= 0.0:
        return 0.0
    if lim == 1:  # minmod
        return a if abs(a) < abs(b) else b
    if lim == 2:  # van Leer
        return 2.0 * a * b / (a + b)
    c = 0.5 * (a + b)  # mc
    m = min(2.0 * abs(a), 2.0 * abs(b), abs(c))
    return m if c > 0 else -m


@nb.njit(**_JIT)
def _vel(h, q, h_dry):
    """u = q / h, 0 in an empty cell."""
    return q / h if h > h_dry else 0.0


@nb.njit(**_JIT)
def _fill(H, Q, h, q, gh, gq, rel, periodic):
    """Padded fields with two ghost cells per side: periodic, or the inlet ghosts (gh, gq) and outflow."""
    n = h.size
    for i in range(n):
        H[i + 2] = h[i]
        Q[i + 2] = q[i]
    if periodic:
        H[0], H[1], Q[0], Q[1] = h[n - 2], h[n - 1], q[n - 2], q[n - 1]
        H[n + 2], H[n + 3], Q[n + 2], Q[n + 3] = h[0], h[1], q[0], q[1]
    else:
        for j in range(2):
            H[j] = gh[j] + h[0] if rel else gh[j]
            Q[j] = gq[j]
        H[n + 2] = H[n + 3] = h[n - 1]
        Q[n + 2] = Q[n + 3] = q[n - 1]


@nb.njit(**_JIT)
def _rhs(H, Q, p, W):
    """dh/dt, dq/dt of the interior into W[DH], W[DQ]; returns the mass fluxes of the first and last faces."""
    n = H.size - 4
    dx, gp, alpha, nu, lim, h_dry = p.dx, p.gp, p.alpha, p.nu, p.limiter, p.h_dry
    Fh, Fq, Gv, dh, dq = W[_FH, :n + 1], W[_FQ, :n + 1], W[_GV, :n + 1], W[_DH, :n], W[_DQ, :n]
    sH, sQ, mH, mQ = W[_SH], W[_SQ], W[_MH], W[_MQ]
    a2 = alpha * (alpha - 1.0)
    for j in range(1, n + 3):  # slopes of padded cells 1 .. n+2: s for the right face, m for the left
        aH, bH = H[j] - H[j - 1], H[j + 1] - H[j]
        aQ, bQ = Q[j] - Q[j - 1], Q[j + 1] - Q[j]
        if lim == 4:
            sH[j] = _koren(aH, bH)
            mH[j] = _koren(bH, aH)
            sQ[j] = _koren(aQ, bQ)
            mQ[j] = _koren(bQ, aQ)
        else:
            sH[j] = mH[j] = _slope(aH, bH, lim)
            sQ[j] = mQ[j] = _slope(aQ, bQ, lim)
    for f in range(n + 1):
        j = f + 1  # left cell (padded index); right cell j + 1
        hL = H[j] + 0.5 * sH[j]
        hR = H[j + 1] - 0.5 * mH[j + 1]
        qL = Q[j] + 0.5 * sQ[j]
        qR = Q[j + 1] - 0.5 * mQ[j + 1]
        uL = qL / max(hL, h_dry) if hL > h_dry else 0.0
        uR = qR / max(hR, h_dry) if hR > h_dry else 0.0
        cL = math.sqrt(a2 * uL * uL + gp * hL)
        cR = math.sqrt(a2 * uR * uR + gp * hR)
        sl = min(alpha * uL - cL, alpha * uR - cR, 0.0)
        sr = max(alpha * uL + cL, alpha * uR + cR, 0.0)
        den = sr - sl
        if not den > 0:
            den = 1.0
        FqL = alpha * qL * uL + 0.5 * gp * hL * hL
        FqR = alpha * qR * uR + 0.5 * gp * hR * hR
        ss = sl * sr
        Fh[f] = (sr * qL - sl * qR + ss * (hR - hL)) / den
        Fq[f] = (sr * FqL - sl * FqR + ss * (qR - qL)) / den
        if nu > 0:
            hf = 0.5 * (H[j] + H[j + 1])
            Gv[f] = nu * hf * math.sqrt(hf) * (_vel(H[j + 1], Q[j + 1], h_dry) - _vel(H[j], Q[j], h_dry)) / dx
        else:
            Gv[f] = 0.0
    for i in range(n):
        dh[i] = (Fh[i] - Fh[i + 1]) / dx
        dq[i] = (Fq[i] - Fq[i + 1]) / dx + (Gv[i + 1] - Gv[i]) / dx
    return Fh[0], Fh[n]


@nb.njit(**_JIT)
def step(h, q, dt, ghosts, relative, P, sponge_idx, sponge_rate, W):
    """One Strang step in place; returns (mass in, mass out, sponge mass, hmin, hmax, smax).

    ghosts: (3, 2, 2) inlet ghost (h, q) at the stage times t, t + dt and t + dt/2 (the last for SSP-RK3
    only), ``relative[j]``: ghost h of stage j is relative to the first cell; P: the one-element
    :func:`~granchute.chute._scheme.scheme_record` of the SchemeParameters, whose ``sponge_idx`` and
    ``sponge_rate`` are the next two arguments; W: (N_WORK_ROWS, n + 4) work rows.
    """
    p = P[0]
    n = h.size
    dx, gp, alpha, h_dry, periodic, hb, qb = p.dx, p.gp, p.alpha, p.h_dry, p.periodic, p.base_h, p.base_q
    H, Q, h1, q1, dh, dq = W[_H], W[_Q], W[_H1, :n], W[_Q1, :n], W[_DH, :n], W[_DQ, :n]
    _friction(h, q, 0.5 * dt, p, dh)
    _fill(H, Q, h, q, ghosts[0, 0], ghosts[0, 1], relative[0] != 0, periodic)
    fin1, fout1 = _rhs(H, Q, p, W)
    for i in range(n):
        h1[i] = h[i] + dt * dh[i]
        q1[i] = q[i] + dt * dq[i]
    _fill(H, Q, h1, q1, ghosts[1, 0], ghosts[1, 1], relative[1] != 0, periodic)
    fin2, fout2 = _rhs(H, Q, p, W)
    if p.rk3:
        for i in range(n):
            h1[i] = 0.75 * h[i] + 0.25 * (h1[i] + dt * dh[i])
            q1[i] = 0.75 * q[i] + 0.25 * (q1[i] + dt * dq[i])
        _fill(H, Q, h1, q1, ghosts[2, 0], ghosts[2, 1], relative[2] != 0, periodic)
        fin3, fout3 = _rhs(H, Q, p, W)
        for i in range(n):
            h[i] = h[i] / 3.0 + (2.0 / 3.0) * (h1[i] + dt * dh[i])
            q[i] = q[i] / 3.0 + (2.0 / 3.0) * (q1[i] + dt * dq[i])
        m_in = dt * (fin1 / 6.0 + fin2 / 6.0 + fin3 * (2.0 / 3.0))
        m_out = dt * (fout1 / 6.0 + fout2 / 6.0 + fout3 * (2.0 / 3.0))
    else:
        for i in range(n):
            h[i] = 0.5 * (h[i] + (h1[i] + dt * dh[i]))
            q[i] = 0.5 * (q[i] + (q1[i] + dt * dq[i]))
        m_in = 0.5 * dt * (fin1 + fin2)
        m_out = 0.5 * dt * (fout1 + fout2)
    msp = 0.0
    for k in range(sponge_idx.size):
        i = sponge_idx[k]
        f = math.exp(-sponge_rate[k] * dt)
        hn = hb + (h[i] - hb) * f
        msp += hn - h[i]
        h[i] = hn
        q[i] = qb + (q[i] - qb) * f
    _friction(h, q, 0.5 * dt, p, dh)
    hmin = np.inf
    hmax = -np.inf
    smax = 0.0
    a2 = alpha * (alpha - 1.0)
    for i in range(n):
        hi_ = h[i]
        hmin = min(hmin, hi_)
        hmax = max(hmax, hi_)
        u = q[i] / hi_ if hi_ > h_dry else 0.0
        c = abs(alpha * u) + math.sqrt(max(a2 * u * u + gp * hi_, 0.0))
        smax = max(smax, c)
    return m_in, m_out, msp * dx, hmin, hmax, smax


class NumbaStepper:
    """The compiled scheme (:class:`~granchute.chute._scheme.Stepper`): updates (h, q) in place.

    Parameters
    ----------
    params : SchemeParameters
        Grid, slope, base state and options.
    inflow : Inflow or None
        Inlet ghosts (None: periodic).
    n_cells : int
        Interior cells.
    """

    def __init__(self, params: SchemeParameters, inflow, n_cells: int):
        self.p = params
        self.record = scheme_record(params)
        self.inflow = inflow
        self.work = np.zeros((N_WORK_ROWS, n_cells + 4))
        self.ghosts = np.zeros((3, 2, 2))
        self.relative = np.zeros(3, dtype=np.int64)

    def step(self, h, q, t: float, dt: float) -> StepResult:
        """Advance (h, q) in place from t to t + dt."""
        if self.inflow is not None:
            for j, ts in enumerate(stage_times(t, dt, self.p.rk3)):
                gh, gq, rel = self.inflow.ghost_values(ts)
                self.ghosts[j, 0] = gh
                self.ghosts[j, 1] = gq
                self.relative[j] = int(rel)
        m_in, m_out, m_sponge, h_min, h_max, s_max = step(
            h, q, dt, self.ghosts, self.relative, self.record, self.p.sponge_idx, self.p.sponge_rate, self.work)
        return StepResult(h, q, m_in, m_out, m_sponge, h_min, h_max, s_max)
