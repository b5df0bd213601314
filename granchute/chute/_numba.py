# mypy: ignore-errors
# ruff: noqa: PLR0917
"""The numba stepper of :mod:`granchute.chute.solver`: one fused, compiled time step.

Imported only when the solver's ``backend`` is ``"numba"`` (or ``"auto"`` with numba installed). The
scheme's formulas are the kernels of :mod:`granchute.chute._kernels`, the same functions the numpy
stepper calls on whole arrays: this module gives their primitives (``select``, ``minimum``, ...) scalar
implementations, compiles the kernels with ``register_jitable``, and calls them cell by cell in fused
loops (``docs/solver.md``). What is written here is only the control flow: the loops, the in-place
Runge-Kutta stages, and the friction step's per-cell branching (dry, at rest, trapezoidal, or a
bracketed backward-Euler solve that stops when the cell has converged), so both backends agree to
round-off. Every function takes the scheme's parameters as one record, the fields of
:class:`~granchute.chute._scheme.SchemeParameters` in a one-element structured array
(:func:`~granchute.chute._scheme.scheme_record`): numba reads its fields by name, and an array
dispatches in under 1 us where the NamedTuple takes several. Install with ``pip install 'granchute[fast]'``.
"""

from __future__ import annotations

import math
import os

import numba as nb
import numpy as np
from numba.extending import overload, register_jitable

from granchute.chute import _kernels as K
from granchute.chute._scheme import FrictionParameters, SchemeParameters, StepResult, scheme_record, stage_times

_JIT: dict = {"cache": True, "nogil": True, "error_model": "numpy"}

# rows of the work array W (n + 4 columns): face fluxes and viscous fluxes (n + 1), tendencies and the
# Runge-Kutta stage (n), slopes and padded fields (n + 4)
_FH, _FQ, _GV, _DH, _DQ, _H1, _Q1, _SH, _SQ, _MH, _MQ, _H, _Q = range(13)
N_WORK_ROWS = 13

__all__ = ["N_WORK_ROWS", "NumbaStepper", "SchemeParameters", "step"]


# --------------------------------------------------------------------------- the kernels, compiled
def _select(cond, a, b):
    return a if cond else b


def _minimum(a, b):
    return min(a, b)


def _maximum(a, b):
    return max(a, b)


def _sqrt(x):
    return math.sqrt(x)


def _exp(x):
    return math.exp(x)


def _copysign(x, y):
    return math.copysign(x, y)


def _register_scalar(primitive, impl) -> None:
    """Compile calls of ``primitive`` inside numba as ``impl`` (scalars)."""
    def typer(*args):
        return impl
    overload(primitive, jit_options={"error_model": "numpy"}, strict=False)(typer)


for _primitive, _impl in zip(K.PRIMITIVES, (_select, _minimum, _maximum, _sqrt, _exp, _copysign), strict=True):
    _register_scalar(_primitive, _impl)
for _kernel in K.KERNELS:
    register_jitable(error_model="numpy")(_kernel)


def _jit(fn):
    """``numba.njit(**_JIT)``, its on-disk cache also keyed on ``_kernels.py``.

    numba invalidates a cached function when the file that defines it changes, not when a function it
    calls from another file does; the kernels are compiled into these functions, so the cache's source
    stamp is extended with that of ``_kernels.py`` (when numba's cache has the expected layout).
    """
    dispatcher = nb.njit(**_JIT)(fn)
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    if cache_file is not None and hasattr(cache_file, "_source_stamp"):
        st = os.stat(K.__file__)
        cache_file._source_stamp = (cache_file._source_stamp, (st.st_mtime, st.st_size))
    return dispatcher


# --------------------------------------------------------------------------- friction
@_jit
def _friction_parameters(p):
    """The friction fields of the scheme record as a FrictionParameters (held in registers)."""
    return FrictionParameters(p.tan1, p.tan2, p.tan3, p.L_m, p.beta, p.gamma, p.kappa, p.froude_join, p.static)


@_jit
def _mu_and_slope(h, w, f):
    """mu(h, w) and d mu / d w: the flowing law, below Fr* the static interpolation."""
    sq = math.sqrt(K.GRAVITY_M_S2 * h)
    fr = w / sq
    if f.froude_join > 0.0 and fr < f.froude_join:
        return K.interpolated_mu_and_slope(h, fr, sq, f)
    return K.flowing_mu_and_slope(h, fr, sq, f)


@_jit
def _trapezoidal_speeds(h, q, tau, tan_t, f, h_dry, w):
    """Closed-form trapezoidal speeds of every cell into w (-1: backward Euler), in a loop that vectorises."""
    for i in range(h.size):
        hc = max(h[i], h_dry)
        w[i] = K.trapezoidal_speed(hc, q[i] / hc, tau, tan_t, f)


@_jit
def _backward_euler_speed(h, u, V, tau, f):
    """|u_new| of a flowing cell by the bracketed Newton solve of w = |V| - tau mu(h, w), stopped at convergence."""
    target = abs(V)
    lo = 0.0
    hi = target
    w = K.newton_start(u, target)
    for _it in range(80):
        mu, dmu = _mu_and_slope(h, max(w, 1e-300), f)
        w, lo, hi, done = K.bracketed_newton_step(w, lo, hi, target, tau, mu, dmu)
        if done:
            break
    return w


@_jit
def _friction(h, q, s, p, wk):
    """Friction sub-step of length s in place (p: the scheme record); wk is scratch of h.size."""
    tan_t, h_dry, cn = p.tan_t, p.h_dry, p.trapezoidal
    f = _friction_parameters(p)
    tau = s * p.gp
    mu_s_bound = max(f.tan3 + (f.tan2 - f.tan1), f.tan2)  # mu_static(h) <= this for every h
    if cn:
        _trapezoidal_speeds(h, q, tau, tan_t, f, h_dry, wk)
    for i in range(h.size):
        hc = h[i]
        if hc <= h_dry:
            q[i] = 0.0
            continue
        u = q[i] / hc
        V = u + tau * tan_t
        if abs(V) <= tau * mu_s_bound and abs(V) <= tau * K.mu_static(hc, f):  # at rest: the Coulomb test
            q[i] = 0.0
        elif cn and wk[i] > 0.0:  # trapezoidal rule on the flowing branch
            q[i] = hc * wk[i]
        else:
            w = _backward_euler_speed(hc, u, V, tau, f)
            q[i] = hc * (w if V > 0 else -w)


# --------------------------------------------------------------------------- transport
@_jit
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




@_jit
def _slopes(U, s, m, lim):
    """Limited slopes of the padded cells 1 .. n+2 of U into s (right face) and m (left face).

    One loop per limiter, the limiter chosen outside, so that each loop is branch-free and vectorises.
    """
    if lim == K.KOREN:
        for j in range(1, U.size - 1):
            s[j] = K.koren_slope(U[j] - U[j - 1], U[j + 1] - U[j])
            m[j] = K.koren_slope(U[j + 1] - U[j], U[j] - U[j - 1])
        return
    if lim == K.MC:
        for j in range(1, U.size - 1):
            s[j] = K.mc_slope(U[j] - U[j - 1], U[j + 1] - U[j])
    elif lim == K.MINMOD:
        for j in range(1, U.size - 1):
            s[j] = K.minmod_slope(U[j] - U[j - 1], U[j + 1] - U[j])
    elif lim == K.VANLEER:
        for j in range(1, U.size - 1):
            s[j] = K.vanleer_slope(U[j] - U[j - 1], U[j + 1] - U[j])
    else:
        for j in range(1, U.size - 1):
            s[j] = K.limited_slopes(U[j] - U[j - 1], U[j + 1] - U[j], K.NONE)[0]
    m[:] = s


@_jit
def _rhs(H, Q, p, W):
    """dh/dt, dq/dt of the interior into W[DH], W[DQ]; returns the mass fluxes of the first and last faces."""
    n = H.size - 4
    dx, gp, alpha, nu, lim, h_dry = p.dx, p.gp, p.alpha, p.nu, p.limiter, p.h_dry
    Fh, Fq, Gv, dh, dq = W[_FH, :n + 1], W[_FQ, :n + 1], W[_GV, :n + 1], W[_DH, :n], W[_DQ, :n]
    sH, sQ, mH, mQ = W[_SH], W[_SQ], W[_MH], W[_MQ]
    _slopes(H, sH, mH, lim)  # slopes of padded cells 1 .. n+2: s for the right face, m for the left
    _slopes(Q, sQ, mQ, lim)
    for f in range(n + 1):
        j = f + 1  # left cell (padded index); right cell j + 1
        hL, hR = K.reconstruct(H[j], sH[j], H[j + 1], mH[j + 1])
        qL, qR = K.reconstruct(Q[j], sQ[j], Q[j + 1], mQ[j + 1])
        Fh[f], Fq[f] = K.hll_flux(hL, qL, hR, qR, alpha, gp, h_dry)
        Gv[f] = K.viscous_flux(H[j], Q[j], H[j + 1], Q[j + 1], nu, dx, h_dry) if nu > 0 else 0.0
    for i in range(n):
        dh[i] = K.flux_difference(Fh[i], Fh[i + 1], dx)
        dq[i] = K.flux_difference(Fq[i], Fq[i + 1], dx) + K.flux_difference(Gv[i + 1], Gv[i], dx)
    return Fh[0], Fh[n]


@_jit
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
        h1[i] = K.euler_stage(h[i], dh[i], dt)
        q1[i] = K.euler_stage(q[i], dq[i], dt)
    _fill(H, Q, h1, q1, ghosts[1, 0], ghosts[1, 1], relative[1] != 0, periodic)
    fin2, fout2 = _rhs(H, Q, p, W)
    if p.rk3:
        for i in range(n):
            h1[i] = K.ssp_rk3_second(h[i], h1[i], dh[i], dt)
            q1[i] = K.ssp_rk3_second(q[i], q1[i], dq[i], dt)
        _fill(H, Q, h1, q1, ghosts[2, 0], ghosts[2, 1], relative[2] != 0, periodic)
        fin3, fout3 = _rhs(H, Q, p, W)
        for i in range(n):
            h[i] = K.ssp_rk3_final(h[i], h1[i], dh[i], dt)
            q[i] = K.ssp_rk3_final(q[i], q1[i], dq[i], dt)
        m_in = K.ssp_rk3_mass(fin1, fin2, fin3, dt)
        m_out = K.ssp_rk3_mass(fout1, fout2, fout3, dt)
    else:
        for i in range(n):
            h[i] = K.ssp_rk2_final(h[i], h1[i], dh[i], dt)
            q[i] = K.ssp_rk2_final(q[i], q1[i], dq[i], dt)
        m_in = K.ssp_rk2_mass(fin1, fin2, dt)
        m_out = K.ssp_rk2_mass(fout1, fout2, dt)
    msp = 0.0
    for k in range(sponge_idx.size):
        i = sponge_idx[k]
        f = math.exp(-sponge_rate[k] * dt)
        hn = K.relax(h[i], hb, f)
        msp += hn - h[i]
        h[i] = hn
        q[i] = K.relax(q[i], qb, f)
    _friction(h, q, 0.5 * dt, p, dh)
    hmin = np.inf
    hmax = -np.inf
    smax = 0.0
    for i in range(n):
        hmin = min(hmin, h[i])
        hmax = max(hmax, h[i])
        smax = max(smax, K.wave_speed(h[i], q[i], alpha, gp, h_dry))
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
