# mypy: ignore-errors
# ruff: noqa: PLR0917
"""Optional compiled kernel of :mod:`granchute.chute.solver` (numba): one fused time step.

Imported only when the solver's ``backend`` is ``"numba"`` (or ``"auto"`` with numba installed). It
implements exactly the numpy path's scheme (same limiters, HLL fluxes, viscous face fluxes, SSP-RK2,
Strang-split implicit friction with the static branch, sponge), cell by cell, so that both backends
agree to round-off; the tests check that. Install with ``pip install 'granchute[fast]'``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

G = 9.81  # must equal granchute.materials.GRAVITY_M_S2 (checked by the solver)

_JIT: dict = {"cache": True, "nogil": True, "error_model": "numpy"}


@nb.njit(**_JIT)
def _mu(h, w, prm):
    tan1, tan2, L, beta, gamma, kappa, fj = prm[0], prm[1], prm[3], prm[4], prm[5], prm[6], prm[7]
    sq = math.sqrt(G * h)
    fr = w / sq
    B = beta * h / L
    D = tan2 - tan1
    s = fr + gamma
    if fj > 0.0 and fr < fj:
        ms = _mu_static(h, prm)
        mend = tan1 + D * (fj + gamma) / (fj + gamma + B)
        r = max(fr / fj, 1e-300)
        rk = r ** kappa
        return ms + rk * (mend - ms), kappa * rk / r * (mend - ms) / (fj * sq)
    return tan1 + D * s / (s + B), D * B / ((s + B) * (s + B)) / sq


@nb.njit(**_JIT)
def _mu_static(h, prm):
    tan1, tan2, tan3, L, beta, gamma, fj, static = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[7], prm[8]
    mend = tan1 + (tan2 - tan1) * (fj + gamma) / (fj + gamma + beta * h / L)
    if static == 0.0:
        return mend
    return max(tan3 + (tan2 - tan1) * math.exp(-h / L), mend)


@nb.njit(**_JIT)
def _trapezoidal_speeds(h, q, tau, tan_t, prm, h_dry, w):
    """Closed-form trapezoidal speeds (FrictionLaw.trapezoidal_speed) for every cell, branch-free so that
    it vectorises; w = -1 where it leaves the cell to backward Euler (the same cases as there)."""
    tan1, tan2, L, beta, gamma, fj = prm[0], prm[1], prm[3], prm[4], prm[5], prm[7]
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
def _friction(h, q, s, gp, tan_t, prm, cn, h_dry, wk):
    """Friction half step in place; wk is scratch of h.size."""
    tau = s * gp
    tan1, tan2, tan3 = prm[0], prm[1], prm[2]
    D = tan2 - tan1
    mu_s_bound = max(tan3 + D, tan2)  # mu_static(h) <= this for every h
    if cn:
        _trapezoidal_speeds(h, q, tau, tan_t, prm, h_dry, wk)
    for i in range(h.size):
        hi_ = h[i]
        if hi_ <= h_dry:
            q[i] = 0.0
            continue
        u = q[i] / hi_
        V = u + tau * tan_t
        if abs(V) <= tau * mu_s_bound and abs(V) <= tau * _mu_static(hi_, prm):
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
            m1, d1 = _mu(hi_, max(w, 1e-300), prm)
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
    return q / h if h > h_dry else 0.0


@nb.njit(**_JIT)
def _fill(H, Q, h, q, gh, gq, rel, periodic):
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
def _rhs(H, Q, dx, gp, alpha, nu, lim, h_dry, Fh, Fq, Gv, dh, dq, sH, sQ, mH, mQ):
    n = dh.size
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
def step(h, q, dt, gh1, gq1, rel1, gh2, gq2, rel2, gh3, gq3, rel3, periodic, rk3, dx, gp, tan_t, alpha, nu, lim,
         h_dry, prm, cn, sponge_idx, sponge_rate, hb, qb, H, Q, Fh, Fq, Gv, dh, dq, h1, q1, sH, sQ, mH, mQ):
    """One Strang step in place; returns (mass in, mass out, sponge mass, hmin, hmax, smax).

    Ghost values (gh, gq, rel) are given at the stage times: t, t + dt, and t + dt/2 (SSP-RK3 only).
    """
    n = h.size
    _friction(h, q, 0.5 * dt, gp, tan_t, prm, cn, h_dry, dh)
    _fill(H, Q, h, q, gh1, gq1, rel1, periodic)
    fin1, fout1 = _rhs(H, Q, dx, gp, alpha, nu, lim, h_dry, Fh, Fq, Gv, dh, dq, sH, sQ, mH, mQ)
    for i in range(n):
        h1[i] = h[i] + dt * dh[i]
        q1[i] = q[i] + dt * dq[i]
    _fill(H, Q, h1, q1, gh2, gq2, rel2, periodic)
    fin2, fout2 = _rhs(H, Q, dx, gp, alpha, nu, lim, h_dry, Fh, Fq, Gv, dh, dq, sH, sQ, mH, mQ)
    if rk3:
        for i in range(n):
            h1[i] = 0.75 * h[i] + 0.25 * (h1[i] + dt * dh[i])
            q1[i] = 0.75 * q[i] + 0.25 * (q1[i] + dt * dq[i])
        _fill(H, Q, h1, q1, gh3, gq3, rel3, periodic)
        fin3, fout3 = _rhs(H, Q, dx, gp, alpha, nu, lim, h_dry, Fh, Fq, Gv, dh, dq, sH, sQ, mH, mQ)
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
    _friction(h, q, 0.5 * dt, gp, tan_t, prm, cn, h_dry, dh)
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


@nb.njit(**_JIT)
def step_packed(h, q, G, fsc, isc, prm, sponge_idx, sponge_rate, W):
    """:func:`step` with its arguments packed, so that a call costs a few dispatches, not forty.

    G: (3, 2, 2) ghost (h, q) at the three stage times; fsc = [dt, dx, gp, tan_t, alpha, nu, h_dry, hb, qb];
    isc = [rel1, rel2, rel3, periodic, rk3, limiter code, trapezoidal]; W: (13, n + 4) work rows.
    """
    n = h.size
    return step(h, q, fsc[0], G[0, 0], G[0, 1], isc[0] != 0, G[1, 0], G[1, 1], isc[1] != 0, G[2, 0], G[2, 1],
                isc[2] != 0, isc[3] != 0, isc[4] != 0, fsc[1], fsc[2], fsc[3], fsc[4], fsc[5], isc[5], fsc[6],
                prm, isc[6] != 0, sponge_idx, sponge_rate, fsc[7], fsc[8], W[11], W[12], W[0, :n + 1],
                W[1, :n + 1], W[2, :n + 1], W[3, :n], W[4, :n], W[5, :n], W[6, :n], W[7], W[8], W[9], W[10])
