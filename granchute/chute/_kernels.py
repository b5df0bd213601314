# ruff: noqa: PLR0917 - kernels take their operands positionally, as numba loops call them
"""The elemental kernels of the finite-volume scheme, written once for both steppers.

Each kernel is a plain function of one cell or one face that works on numpy arrays and on scalars: the
numpy stepper (:mod:`granchute.chute._numpy_step`) calls it on whole arrays, the numba stepper
(:mod:`granchute.chute._numba`) registers it with ``numba.extending.register_jitable`` and calls it
per cell inside its loops. The kernels use arithmetic, ``abs``, ``**`` and the six primitives below
(:func:`select`, :func:`minimum`, :func:`maximum`, :func:`sqrt`, :func:`exp`, :func:`copysign`):
on arrays they are numpy's ufuncs; inside numba, :mod:`granchute.chute._numba` gives them scalar
implementations (``a if c else b``, ``min``, ``max``, :mod:`math`). Kernels are branch-free in the
data (both sides of a :func:`select` are evaluated), so that numba vectorises the loops and numpy
needs no masks; a numpy caller wraps divisions that may be 0/0 on the discarded side in
``np.errstate``.

Friction kernels take the law's coefficients as one object ``f`` with the attributes ``tan1, tan2,
tan3, L_m, beta, gamma, kappa, froude_join, static`` (a :class:`~granchute.chute.friction.FrictionLaw`,
:class:`~granchute.chute._scheme.FrictionParameters`, or the numba stepper's record). The equations
are those of ``docs/solver.md`` ("The finite-volume scheme", "Friction step") and ``docs/physics.md``
("Friction").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from granchute.materials import GRAVITY_M_S2

__all__ = [
    "KERNELS", "KOREN", "MC", "MINMOD", "NONE", "PRIMITIVES", "VANLEER",
    "bracketed_newton_step", "copysign", "euler_stage", "exp", "flowing_mu_and_slope", "flux_difference",
    "hll_flux", "interpolated_mu_and_slope", "koren_slope", "limited_slopes", "maximum", "mc_slope",
    "minimum", "minmod_slope", "mu_end", "mu_start", "mu_static", "newton_start", "reconstruct", "relax",
    "select", "sqrt", "ssp_rk2_final", "ssp_rk2_mass", "ssp_rk3_final", "ssp_rk3_mass", "ssp_rk3_second",
    "trapezoidal_speed", "vanleer_slope", "velocity", "viscous_flux", "wave_speed",
]

Value = Any
"""A float, or an ndarray of float64 (or of bool for conditions)."""

MC, MINMOD, VANLEER, NONE, KOREN = 0, 1, 2, 3, 4
"""Limiter codes of :func:`limited_slopes`."""


# =============================================================================== primitives
def select(cond: Value, a: Value, b: Value) -> Value:
    """``a`` where ``cond``, else ``b`` (np.where; ``a if cond else b`` in numba)."""
    return np.where(cond, a, b)


def minimum(a: Value, b: Value) -> Value:
    """Elementwise minimum (np.minimum; ``min`` in numba)."""
    return np.minimum(a, b)


def maximum(a: Value, b: Value) -> Value:
    """Elementwise maximum (np.maximum; ``max`` in numba)."""
    return np.maximum(a, b)


def sqrt(x: Value) -> Value:
    """Square root (np.sqrt; math.sqrt in numba)."""
    return np.sqrt(x)


def exp(x: Value) -> Value:
    """Exponential (np.exp; math.exp in numba)."""
    return np.exp(x)


def copysign(x: Value, y: Value) -> Value:
    """|x| with the sign of y (np.copysign; math.copysign in numba)."""
    return np.copysign(x, y)


PRIMITIVES = (select, minimum, maximum, sqrt, exp, copysign)
"""The functions numba replaces by scalar implementations."""


# =============================================================================== reconstruction
def koren_slope(a: Value, b: Value) -> Value:
    """Slope toward the ``b`` side: the kappa = 1/3 reconstruction limited by Koren's phi.

    With a = u_i - u_{i-1} and b = u_{i+1} - u_i, the right face value is u_i + s/2 with
    s = sgn(a) min(2|b|, (|a| + 2|b|)/3, 2|a|) where a b > 0, else 0, i.e. phi(r) = max(0, min(2r,
    (1 + 2r)/3, 2)) (``docs/solver.md``); ``koren_slope(b, a)`` gives the left face's.
    """
    m = minimum(minimum(2.0 * abs(b), (abs(a) + 2.0 * abs(b)) / 3.0), 2.0 * abs(a))
    return select(a * b > 0.0, copysign(m, a), 0.0)


def minmod_slope(a: Value, b: Value) -> Value:
    """Minmod slope: the smaller of a and b in magnitude where they agree in sign, else 0."""
    return select(a * b > 0.0, select(abs(a) < abs(b), a, b), 0.0)


def vanleer_slope(a: Value, b: Value) -> Value:
    """Van Leer's harmonic slope 2 a b / (a + b) where a b > 0, else 0 (0/0 on the discarded side)."""
    prod = a * b
    return select(prod > 0.0, 2.0 * prod / (a + b), 0.0)


def mc_slope(a: Value, b: Value) -> Value:
    """Monotonised central slope: sgn(c) min(2|a|, 2|b|, |c|), c = (a + b)/2, where a b > 0, else 0."""
    c = 0.5 * (a + b)
    m = minimum(minimum(2.0 * abs(a), 2.0 * abs(b)), abs(c))
    return select(a * b > 0.0, copysign(m, c), 0.0)


def limited_slopes(a: Value, b: Value, limiter: int) -> tuple[Value, Value]:
    """Slopes (s, m) of a cell from its left and right differences a, b: faces u + s/2 and u - m/2.

    ``limiter`` is one of :data:`KOREN` (upwind-biased, s != m), :data:`MC`, :data:`MINMOD`,
    :data:`VANLEER` or :data:`NONE` (the unlimited central slope (a + b)/2).
    """
    if limiter == KOREN:
        return koren_slope(a, b), koren_slope(b, a)
    if limiter == NONE:
        s = 0.5 * (a + b)
    elif limiter == MINMOD:
        s = minmod_slope(a, b)
    elif limiter == VANLEER:
        s = vanleer_slope(a, b)
    else:
        s = mc_slope(a, b)
    return s, s


def reconstruct(u_left: Value, s_left: Value, u_right: Value, m_right: Value) -> tuple[Value, Value]:
    """States on either side of the face between two cells: u_left + s_left/2 and u_right - m_right/2."""
    return u_left + 0.5 * s_left, u_right - 0.5 * m_right


# =============================================================================== fluxes
def velocity(h: Value, q: Value, h_dry: float) -> Value:
    """u = q / h [m/s], 0 in an empty cell (h <= h_dry)."""
    return select(h > h_dry, q / maximum(h, h_dry), 0.0)


def wave_speed(h: Value, q: Value, alpha: float, gp: float, h_dry: float) -> Value:
    """Largest characteristic speed |alpha u| + sqrt(alpha (alpha - 1) u^2 + g cos(theta) h) [m/s]."""
    u = velocity(h, q, h_dry)
    a2 = alpha * (alpha - 1.0)
    return abs(alpha * u) + sqrt(a2 * u * u + gp * h)


def hll_flux(hL: Value, qL: Value, hR: Value, qR: Value, alpha: float, gp: float,
             h_dry: float) -> tuple[Value, Value]:
    """HLL flux (F_h, F_q) of one face from its left and right states [m^2/s], [m^3/s^2].

    Physical flux F = (q, alpha q u + g cos(theta) h^2 / 2); wave speeds s_l = min(alpha u - c, 0),
    s_r = max(alpha u + c, 0) over both states, c = sqrt(alpha (alpha - 1) u^2 + g cos(theta) h);
    F_HLL = (s_r F_L - s_l F_R + s_l s_r (U_R - U_L)) / (s_r - s_l) (``docs/solver.md``, "Fluxes").
    """
    uL = velocity(hL, qL, h_dry)
    uR = velocity(hR, qR, h_dry)
    a2 = alpha * (alpha - 1.0)
    cL = sqrt(a2 * uL * uL + gp * hL)
    cR = sqrt(a2 * uR * uR + gp * hR)
    sl = minimum(minimum(alpha * uL - cL, alpha * uR - cR), 0.0)
    sr = maximum(maximum(alpha * uL + cL, alpha * uR + cR), 0.0)
    den = sr - sl
    den = select(den > 0.0, den, 1.0)
    FqL = alpha * qL * uL + 0.5 * gp * hL * hL
    FqR = alpha * qR * uR + 0.5 * gp * hR * hR
    ss = sl * sr
    Fh = (sr * qL - sl * qR + ss * (hR - hL)) / den
    Fq = (sr * FqL - sl * FqR + ss * (qR - qL)) / den
    return Fh, Fq


def viscous_flux(h_left: Value, q_left: Value, h_right: Value, q_right: Value, nu: float, dx: float,
                 h_dry: float) -> Value:
    """Central viscous face flux nu h_f^{3/2} (u_right - u_left) / dx, h_f the mean of both cells."""
    hf = 0.5 * (h_left + h_right)
    return nu * hf * sqrt(hf) * (velocity(h_right, q_right, h_dry) - velocity(h_left, q_left, h_dry)) / dx


def flux_difference(f_in: Value, f_out: Value, dx: float) -> Value:
    """(f_in - f_out) / dx: a cell's tendency from its left (in) and right (out) face fluxes."""
    return (f_in - f_out) / dx


# =============================================================================== Runge-Kutta
def euler_stage(u: Value, du: Value, dt: float) -> Value:
    """Forward-Euler stage u + dt du."""
    return u + dt * du


def ssp_rk3_second(u0: Value, u1: Value, du1: Value, dt: float) -> Value:
    """Second stage of Shu-Osher SSP-RK3: 3/4 u0 + 1/4 (u1 + dt L(u1))."""
    return 0.75 * u0 + 0.25 * euler_stage(u1, du1, dt)


def ssp_rk3_final(u0: Value, u2: Value, du2: Value, dt: float) -> Value:
    """Last stage of SSP-RK3: u0 / 3 + 2/3 (u2 + dt L(u2))."""
    return u0 / 3.0 + (2.0 / 3.0) * euler_stage(u2, du2, dt)


def ssp_rk2_final(u0: Value, u1: Value, du1: Value, dt: float) -> Value:
    """Last stage of SSP-RK2 (Heun): (u0 + (u1 + dt L(u1))) / 2."""
    return 0.5 * (u0 + euler_stage(u1, du1, dt))


def ssp_rk3_mass(f1: float, f2: float, f3: float, dt: float) -> float:
    """Mass through a face over an SSP-RK3 step from the stage fluxes: dt (f1/6 + f2/6 + 2 f3/3) [m^2]."""
    return dt * (f1 / 6.0 + f2 / 6.0 + f3 * (2.0 / 3.0))


def ssp_rk2_mass(f1: float, f2: float, dt: float) -> float:
    """Mass through a face over an SSP-RK2 step: dt (f1 + f2) / 2 [m^2]."""
    return 0.5 * dt * (f1 + f2)


def relax(u: Value, target: float, factor: Value) -> Value:
    """Sponge relaxation target + (u - target) factor, factor = exp(-rate dt)."""
    return target + (u - target) * factor


# =============================================================================== friction
def mu_end(h: Value, f: Any) -> Value:
    """mu_dyn(h, Fr*) = tan d1 + (tan d2 - tan d1) s / (s + beta h / L), s = Fr* + gamma."""
    s = f.froude_join + f.gamma
    return f.tan1 + (f.tan2 - f.tan1) * s / (s + f.beta * h / f.L_m)


def mu_start(h: Value, f: Any) -> Value:
    """mu_start(h) = tan d3 + (tan d2 - tan d1) exp(-h / L) (Pouliquen & Forterre 2002)."""
    return f.tan3 + (f.tan2 - f.tan1) * exp(-h / f.L_m)


def mu_static(h: Value, f: Any) -> Value:
    """mu_s(h) = max(mu_start(h), mu_end(h)), the largest friction a layer at rest sustains (mu_end alone
    without the static branch)."""
    mend = mu_end(h, f)
    if not f.static:
        return mend
    return maximum(mu_start(h, f), mend)


def flowing_mu_and_slope(h: Value, fr: Value, sq: Value, f: Any) -> tuple[Value, Value]:
    """mu and d mu / d w [s/m] on the flowing law at Froude number fr = w / sq, sq = sqrt(g h).

    mu = tan d1 + D s / (s + B), s = fr + gamma, B = beta h / L, D = tan d2 - tan d1 (Forterre &
    Pouliquen 2003, eq. 6.1 inverted; ``docs/physics.md``, "Friction").
    """
    B = f.beta * h / f.L_m
    D = f.tan2 - f.tan1
    s = fr + f.gamma
    return f.tan1 + D * s / (s + B), D * B / ((s + B) * (s + B)) / sq


def interpolated_mu_and_slope(h: Value, fr: Value, sq: Value, f: Any) -> tuple[Value, Value]:
    """mu and d mu / d w [s/m] below Fr*: mu_s + (Fr/Fr*)^kappa (mu_end - mu_s) (``docs/solver.md``)."""
    fj = f.froude_join
    ms = mu_static(h, f)
    mend = mu_end(h, f)
    r = maximum(fr / fj, 1e-300)
    rk = r ** f.kappa
    return ms + rk * (mend - ms), f.kappa * rk / r * (mend - ms) / (fj * sq)


def trapezoidal_speed(h: Value, u: Value, tau: float, tan_t: float, f: Any) -> Value:
    """Speed after a trapezoidal friction sub-step on the flowing branch, in closed form [m/s].

    Solves w = u + tau (tan theta - (mu(h, u) + mu(h, w)) / 2) with the flowing law; multiplied by
    s + B it is the quadratic sqrt(gh) s^2 + (sqrt(gh) B - c + tau D/2) s - c B = 0,
    c = rhs0 - tau tan d1 / 2 + sqrt(gh) gamma, with one positive root when c > 0 (see
    :meth:`granchute.chute.friction.FrictionLaw.trapezoidal_speed`). Returns -1 where the cell is left
    to backward Euler: u <= 0, u < Fr* sqrt(gh), no root above Fr* sqrt(gh), or a stiff sub-step
    tau dmu/dw(u) > 2. ``h`` > 0 [m]; ``tau`` = s g cos(theta) [m/s].
    """
    sq = sqrt(GRAVITY_M_S2 * h)
    B = f.beta * h / f.L_m
    D = f.tan2 - f.tan1
    g = f.gamma
    s0 = u / sq + g
    rhs0 = u + tau * (tan_t - 0.5 * (f.tan1 + D * s0 / (s0 + B)))
    c = rhs0 - 0.5 * tau * f.tan1 + sq * g
    b = sq * B - c + 0.5 * tau * D
    disc = sqrt(b * b + 4.0 * sq * maximum(c, 0.0) * B)
    s = select(b >= 0.0, 2.0 * c * B / (b + disc), (disc - b) / (2.0 * sq))
    # w = sqrt(gh)(s - gamma) has no cancellation when s >= 2 gamma; else w = rhs0 - tau mu(w)/2
    w = select(s >= 2.0 * g, sq * (s - g), rhs0 - 0.5 * tau * (f.tan1 + D * s / (s + B)))
    fj_sq = f.froude_join * sq
    not_stiff = 0.5 * tau * D * B <= (s0 + B) * (s0 + B) * sq  # tau dmu/dw(u) <= 2
    ok = (c > 0.0) & (u > 0.0) & (u >= fj_sq) & (w > fj_sq) & not_stiff
    return select(ok, w, -1.0)


def newton_start(u: Value, target: Value) -> Value:
    """First guess of the backward-Euler speed: |u| clipped to [target / 2, target]."""
    return minimum(maximum(abs(u), 0.5 * target), target)


def bracketed_newton_step(w: Value, lo: Value, hi: Value, target: Value, tau: float, mu: Value,
                          dmu: Value) -> tuple[Value, Value, Value, Value]:
    """One safeguarded Newton step on G(w) = w - |V| + tau mu(h, w) = 0, 0 <= w <= |V| = target.

    Returns the new (w, lo, hi) and whether |w_new - w| <= 1e-15 target; a Newton iterate outside the
    bracket (lo, hi) is replaced by the bisection point.
    """
    G = w - target + tau * mu
    pos = G > 0
    hi = select(pos, w, hi)
    lo = select(pos, lo, w)
    wn = w - G / (1.0 + tau * dmu)
    wn = select((wn > lo) & (wn < hi), wn, 0.5 * (lo + hi))
    return wn, lo, hi, abs(wn - w) <= 1e-15 * target


KERNELS = (koren_slope, minmod_slope, vanleer_slope, mc_slope, limited_slopes, reconstruct, velocity,
           wave_speed, hll_flux, viscous_flux, flux_difference, euler_stage, ssp_rk3_second, ssp_rk3_final,
           ssp_rk2_final, ssp_rk3_mass, ssp_rk2_mass, relax, mu_end, mu_start, mu_static, flowing_mu_and_slope,
           interpolated_mu_and_slope, trapezoidal_speed, newton_start, bracketed_newton_step)
"""The kernels numba compiles as they are (``register_jitable``)."""
