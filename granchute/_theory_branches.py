"""The dimensionless dispersion relation of the linear theory: its coefficients, polynomials, roots and branches.

Perturbations go as exp i(k x - omega t) in the variables of Forterre & Pouliquen (2003) §4.2. The spatial
problem k~(omega~) is a quadratic (inviscid, eq. 4.12) or a cubic (with the viscous term of Gray & Edwards
2014); the temporal problem omega~(k~) is a quadratic. A branch is *defined* as the continuation of the
kinematic wave from omega~ -> 0 and followed unambiguously, else :class:`~granchute.errors.BranchError`.
The public functions are re-exported by :mod:`granchute.theory` (see docs/physics.md, "Linear theory").
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.errors import BranchError, PhysicsDomainError
from granchute.materials import Material, VelocityConvention, get_material

__all__ = ["Coefficients", "friction_coefficients", "pouliquen_coefficients", "spatial_branch", "spatial_polynomial",
           "temporal_branch"]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


# =============================================================================== argument checks
FROUDE_MAX = 1e4
"""Largest Froude number the theory takes: dense granular flows have F of order 1 (the paper's lie in
0.4-2, Forterre & Pouliquen 2003, fig. 14); far above, the depth-averaged model does not hold and its
branches lose their floating-point resolution."""


ALPHA_MAX = 10.0
"""Largest shape factor <u^2>/<u>^2 taken: granular velocity profiles give 1 (plug) to 4/3 (linear)."""


def _check_froude(froude: ArrayLike) -> float:
    F = float(froude)  # type: ignore[arg-type]
    if not (math.isfinite(F) and F > 0):
        raise PhysicsDomainError(f"froude={froude!r} must be positive and finite (F > 0)")
    if F > FROUDE_MAX:
        raise PhysicsDomainError(f"froude={F:g} is above {FROUDE_MAX:g}, far outside dense granular flows (the "
                                 f"paper's have 0.4 < F < 2) and the depth-averaged theory; give 0 < F <= "
                                 f"{FROUDE_MAX:g}")
    return F


def _check_alpha(alpha: float) -> float:
    a = float(alpha)
    if not (math.isfinite(a) and 1.0 <= a <= ALPHA_MAX):
        raise PhysicsDomainError(
            f"alpha={alpha!r} must be >= 1 and <= {ALPHA_MAX:g} (alpha = <u^2>/<u>^2: 1 plug flow, 5/4 Bagnold, "
            f"4/3 linear)"
        )
    return a


# =============================================================================== coefficients
@dataclass(frozen=True)
class Coefficients:
    """Dimensionless friction derivatives at the base state (Forterre & Pouliquen 2003, eq. 4.10).

    Attributes
    ----------
    a : float
        (d mu / d u~) at the base state.
    b : float
        (d mu / d h~) at the base state.
    """

    a: float
    b: float

    @property
    def c0(self) -> float:
        """Kinematic wave speed c0~ = 1 - b/a (eq. 4.14)."""
        return 1.0 - self.b / self.a


def friction_coefficients(mu: Callable[[Any, Any], Any], h0_m: float, u0_m_s: float, *,
                          dmu_du: Callable[[float, float], float] | None = None,
                          dmu_dh: Callable[[float, float], float] | None = None) -> Coefficients:
    """Coefficients a = u0 dmu/du and b = h0 dmu/dh of any friction law mu(u, h) (eq. 4.10).

    Parameters
    ----------
    mu : callable ``mu(u_m_s, h_m)``
        Friction coefficient of the law, dimensional arguments. Unless both exact derivatives are
        given, it must accept complex arguments: the derivatives are then taken by complex step
        (exact to round-off, no subtractive cancellation).
    h0_m, u0_m_s : float
        Base state [m], [m/s].
    dmu_du, dmu_dh : callable ``(u_m_s, h_m) -> float``, optional
        Exact derivatives [s/m], [1/m], if known.
    """
    step = 1e-30
    if dmu_du is not None:
        du = float(dmu_du(u0_m_s, h0_m))
    else:
        du = float(np.imag(mu(u0_m_s + 1j * step * u0_m_s, h0_m))) / (step * u0_m_s)
    if dmu_dh is not None:
        dh = float(dmu_dh(u0_m_s, h0_m))
    else:
        dh = float(np.imag(mu(u0_m_s, h0_m + 1j * step * h0_m))) / (step * h0_m)
    return Coefficients(a=u0_m_s * du, b=h0_m * dh)


def pouliquen_coefficients(material: Material | str, theta_deg: float, froude: float, *,
                           convention: VelocityConvention = "paper") -> Coefficients:
    """Closed-form a and b of the Pouliquen velocity law (Forterre & Pouliquen 2003, eq. 4.19).

    a = -h_stop / (cos^{3/2}(theta) h_stop'(theta)) F / (F sqrt(cos theta) + gamma) and
    b/a = -(3/2 + gamma / (F sqrt(cos theta))) in the paper's convention; the Gray & Edwards
    convention replaces F sqrt(cos theta) by F.
    """
    mat = get_material(material)
    F = _check_froude(froude)
    th = math.radians(float(mat.check_angle(theta_deg)))
    cos_t = math.cos(th)
    fr = F * math.sqrt(cos_t) if convention == "paper" else F
    hs = float(mat.hstop_m(theta_deg))
    dhs = float(mat.dhstop_dtheta_m(theta_deg))
    # a = (1/cos^2 theta) dtheta/du~ (eq. 4.16); along the velocity law at fixed h.
    a = -hs / (cos_t**2 * dhs) * fr / (fr + mat.gamma)
    b = -a * (1.5 + mat.gamma / fr)
    return Coefficients(a=a, b=b)


# =============================================================================== polynomials
def spatial_polynomial(omega: ArrayLike, *, froude: float, a: float, b: float, alpha: float = 1.0,
                       inv_re: float = 0.0) -> ComplexArray:
    """Coefficients (highest power first) of the spatial dispersion relation P(k~; omega~) = 0.

    (i/Re) k^3 + (1/F^2 - alpha - i w/Re) k^2 + (2 alpha w + i (a - b)/F^2) k - (w^2 + i a w / F^2) = 0,
    eq. 4.12 plus the viscous term -(i/Re) k^2 (w - k) (docs/physics.md, "Linear theory"). Shape (..., 4).
    """
    w = np.asarray(omega, dtype=np.float64)
    F2 = froude * froude
    out = np.zeros((*w.shape, 4), dtype=np.complex128)
    out[..., 0].imag = inv_re
    out[..., 1].real = 1.0 / F2 - alpha
    out[..., 1].imag = -w * inv_re
    out[..., 2].real = 2.0 * alpha * w
    out[..., 2].imag = (a - b) / F2
    out[..., 3].real = -(w * w)
    out[..., 3].imag = -(a / F2) * w
    return out


def _temporal_polynomial(k: ArrayLike, *, froude: float, a: float, b: float, alpha: float = 1.0,
                         inv_re: float = 0.0) -> ComplexArray:
    """Coefficients in omega~ (highest first) of the same relation for real k~: a quadratic, shape (..., 3)."""
    kk = np.asarray(k, dtype=np.float64)
    F2 = froude * froude
    out = np.empty((*kk.shape, 3), dtype=np.complex128)
    out[..., 0] = -1.0
    out[..., 1] = 2.0 * alpha * kk - 1j * a / F2 - 1j * inv_re * kk * kk
    out[..., 2] = (1.0 / F2 - alpha) * kk * kk + 1j * (a - b) * kk / F2 + 1j * inv_re * kk**3
    return out


# =============================================================================== root machinery
def _csqrt(z: ComplexArray) -> ComplexArray:
    """Principal complex square root from real square roots (several times faster than np.sqrt)."""
    x, y = z.real, z.imag
    t = np.sqrt(0.5 * (np.hypot(x, y) + np.abs(x)))
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(t > 0, 0.5 * y / t, 0.0)
    out = np.empty(z.shape, dtype=np.complex128)
    neg = x < 0
    out.real = np.where(neg, np.abs(s), t)
    out.imag = np.where(neg, np.copysign(t, y), s)
    return out


def _quadratic_roots(A: ComplexArray, B: ComplexArray, C: ComplexArray) -> tuple[ComplexArray, ComplexArray]:
    """Both roots of A z^2 + B z + C = 0 without cancellation: q = -(B + sgn sqrt(D))/2, z = q/A, C/q.

    A = 0 gives an infinite first root and the exact linear root second (e.g. F = 1, alpha = 1).
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        sq = _csqrt(np.asarray(B * B - 4.0 * A * C, dtype=np.complex128))
        sgn = np.where(np.real(np.conj(B) * sq) >= 0, 1.0, -1.0)
        q = -0.5 * (B + sgn * sq)
        z1 = np.where(A != 0, q / A, np.inf + 0j)
        z2 = np.where(q != 0, C / q, 0j)
    return z1, z2


def _polyval(c: list[ComplexArray], z: ComplexArray) -> tuple[ComplexArray, ComplexArray]:
    """Horner evaluation of p(z) and p'(z) for coefficients given as contiguous arrays, highest first."""
    p = c[0] * np.ones_like(z)
    dp = np.zeros_like(z)
    for cj in c[1:]:
        dp *= z
        dp += p
        p *= z
        p += cj
    return p, dp


def _roots_near(c: ComplexArray, guess: ComplexArray) -> tuple[ComplexArray, FloatArray]:
    """The root of each polynomial nearest to ``guess``, and its ambiguity ratio.

    Quadratics are solved in closed form. Cubics are solved by Newton's method from the guess,
    then deflated to a quadratic for the two other roots. The ratio is |root - guess| divided by
    the distance from the guess to the nearest other root: below 1 means the returned root is the
    nearest, and small means unambiguous.
    """
    cols = [np.ascontiguousarray(c[..., j]) for j in range(c.shape[-1])]
    if len(cols) == 4 and np.all(cols[0] == 0):
        cols = cols[1:]
    deg = len(cols) - 1
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if deg == 2:
            r1, r2 = _quadratic_roots(*cols)
            d1, d2 = np.abs(r1 - guess), np.abs(r2 - guess)
            first = ~(d2 < d1)
            best = np.where(first, r1, r2)
            num, den = np.where(first, d1, d2), np.where(first, d2, d1)
        elif deg == 3:
            z = guess.astype(np.complex128, copy=True)
            for _ in range(60):
                p, dp = _polyval(cols, z)
                dz = np.where(dp != 0, p / dp, 0.0)
                z -= dz
                if np.all(np.abs(dz) <= 1e-14 * np.abs(z)):
                    break
            q1 = cols[1] + cols[0] * z
            q0 = cols[2] + q1 * z
            r1, r2 = _quadratic_roots(cols[0], q1, q0)
            best = z
            num = np.abs(z - guess)
            den = np.minimum(np.abs(r1 - guess), np.abs(r2 - guess))
        else:  # pragma: no cover - only quadratics and cubics occur
            raise ValueError(f"degree {deg} not supported")
        den = np.where(np.isfinite(den), den, np.inf)
        ratio = np.where(den > 0, num / den, np.inf)
    return best, ratio


_PER_DECADE = 20  # continuation steps per decade of x
_AMBIGUOUS = 0.25  # a root is accepted only if it is at least 4x nearer the prediction than any other


def _all_roots(c: ComplexArray) -> ComplexArray:
    """All roots of each polynomial (rows of c, highest power first), shape (n, degree).

    Quadratics in closed form; cubics as eigenvalues of the batched companion matrices.
    A vanishing leading coefficient gives an infinite root.
    """
    deg = c.shape[-1] - 1
    if deg == 2:
        return np.stack(_quadratic_roots(c[:, 0], c[:, 1], c[:, 2]), axis=-1)
    lead = c[:, 0]
    cubic = lead != 0
    out = np.full((c.shape[0], 3), np.inf + 0j)
    if np.any(cubic):
        cc = c[cubic]
        comp = np.zeros((cc.shape[0], 3, 3), dtype=np.complex128)
        comp[:, 0, :] = -cc[:, 1:] / cc[:, :1]
        comp[:, 1, 0] = 1.0
        comp[:, 2, 1] = 1.0
        out[cubic] = np.linalg.eigvals(comp)
    if np.any(~cubic):
        out[~cubic, :2] = np.stack(_quadratic_roots(c[~cubic, 1], c[~cubic, 2], c[~cubic, 3]), axis=-1)
    return out


def _nearest(roots: list[complex], pred: complex) -> tuple[complex, float]:
    """The root in a short list nearest to ``pred``, and the ambiguity ratio d1/d2."""
    d = sorted((abs(r - pred) if math.isfinite(abs(r)) else math.inf, i) for i, r in enumerate(roots))
    (d1, i1), (d2, _) = d[0], d[1]
    return roots[i1], (d1 / d2 if d2 > 0 else math.inf)


def _follow_branch(x: FloatArray, poly: Callable[[FloatArray], ComplexArray], slope0: complex,
                   x_start: float, *, what: str) -> ComplexArray:
    """Follow the root z(x) of poly(x) that behaves as slope0 * x for x -> 0, for x >= 0.

    A continuation on a log-spaced grid (``_PER_DECADE`` points per decade) from ``x_start``, where z = slope0 x
    is accurate, to max(x) picks at each step the root nearest a power-law prediction from the two
    previous steps, halving the step where that choice is ambiguous. It supplies a guess at each
    requested x by interpolating log z in log x; the guess is polished by :func:`_roots_near` and
    accepted only if unambiguous. Raises BranchError rather than jump to another branch.
    """
    x = np.asarray(x, dtype=np.float64)
    out = np.zeros(x.shape, dtype=np.complex128)
    pos = x > 0
    if not np.any(pos):
        return out
    xp = x[pos]
    lo = min(x_start, float(xp.min()))
    hi = max(float(xp.max()), lo * 1.0001)
    n = max(math.ceil(_PER_DECADE * math.log10(hi / lo)), 2)
    grid = np.geomspace(lo, hi, n + 1)
    roots = _all_roots(poly(grid)).tolist()
    z0, r0 = _nearest(roots[0], complex(slope0 * lo))
    if not r0 < _AMBIGUOUS:
        raise BranchError(f"{what}: the kinematic root z = {slope0:.6g} x is not isolated at x = {lo:g}")
    xs, zs = [float(lo)], [z0]
    pending = list(zip(grid[1:].tolist(), roots[1:], strict=True))[::-1]
    refinements = 0
    while pending:
        xn, rts = pending.pop()
        if len(xs) >= 2:
            p_exp = cmath.log(zs[-1] / zs[-2]) / math.log(xs[-1] / xs[-2])
            pred = zs[-1] * cmath.exp(p_exp * math.log(xn / xs[-1]))
        else:
            pred = zs[-1] * (xn / xs[-1])
        zn, rn = _nearest(rts, pred)
        if rn < _AMBIGUOUS and math.isfinite(abs(zn)):
            xs.append(xn)
            zs.append(zn)
            continue
        refinements += 1
        if refinements > 2000 or xn / xs[-1] < 1 + 1e-9:
            raise BranchError(
                f"{what}: the branch cannot be followed unambiguously near x = {xn:.6g} "
                f"(roots coalesce); report these parameters"
            )
        xm = math.sqrt(xs[-1] * xn)
        pending.append((xn, rts))
        pending.append((xm, _all_roots(poly(np.array([xm]))).tolist()[0]))
    xs_a = np.log(np.array(xs))
    lz = np.log(np.array(zs))
    lz_imag = np.unwrap(lz.imag)
    lx = np.log(xp)
    guess = np.exp(np.interp(lx, xs_a, lz.real) + 1j * np.interp(lx, xs_a, lz_imag))
    z, ratio = _roots_near(poly(xp), guess)
    bad = ~(ratio < _AMBIGUOUS) | ~np.isfinite(z)
    if np.any(bad):
        raise BranchError(
            f"{what}: ambiguous root at x = {float(xp[bad][0]):.6g}; report these parameters"
        )
    out[pos] = z
    return out


def _check_nonneg(name: str, v: FloatArray) -> FloatArray:
    if not np.all(np.isfinite(v)):
        raise PhysicsDomainError(f"{name} must be finite, got non-finite values")
    if np.any(v < 0):
        raise PhysicsDomainError(
            f"{name}={float(v[v < 0].flat[0]):g} is negative; frequencies and wavenumbers must be >= 0"
        )
    return v


def spatial_branch(omega: ArrayLike, *, froude: float, a: float, b: float, alpha: float = 1.0,
                   inv_re: float = 0.0) -> ComplexArray:
    """Dimensionless complex wavenumber k~(omega~) of the forced, downstream (+) branch.

    Parameters
    ----------
    omega : array_like
        Real dimensionless angular frequencies omega~ = 2 pi f h0/u0 >= 0.
    froude, a, b, alpha : float, keyword-only
        F, friction derivatives (eq. 4.10) and shape factor.
    inv_re : float, keyword-only
        1/Re of the viscous term; 0 gives the inviscid quadratic (eq. 4.12).

    Returns
    -------
    ndarray of complex, same shape as ``omega``
        k~; spatial growth rate sigma h0 = -Im k~, phase velocity v_phi/u0 = omega~/Re k~.

    Notes
    -----
    The branch is the continuation of k~ = omega~/c0 from omega~ -> 0 (docs/physics.md, "Linear theory"). Inviscid roots
    use the cancellation-free formula, regular at F = 1 where Appendix A divides by zero. In the
    viscous model at realistic Re the branch joins the diffusive root ~ sqrt(i Re omega~) at high
    frequency, where v_phi grows without bound.
    """
    F = _check_froude(froude)
    al = _check_alpha(alpha)
    if not (math.isfinite(inv_re) and inv_re >= 0):
        raise PhysicsDomainError(f"inv_re={inv_re!r} must be >= 0")
    if not a > 0:
        raise PhysicsDomainError(f"a={a!r} must be positive (friction must increase with velocity)")
    w = _check_nonneg("omega", np.asarray(omega, dtype=np.float64))
    c0 = 1.0 - b / a
    x_start = 1e-6 * min(1.0, a / F**2) * min(1.0, 1.0 / max(inv_re, 1e-300))

    def poly(x: FloatArray) -> ComplexArray:
        c = spatial_polynomial(x, froude=F, a=a, b=b, alpha=al, inv_re=inv_re)
        return c if inv_re > 0 else c[..., 1:]

    return _follow_branch(w, poly, 1.0 / c0, x_start, what="spatial branch k(omega)")


def temporal_branch(k: ArrayLike, *, froude: float, a: float, b: float, alpha: float = 1.0,
                    inv_re: float = 0.0) -> ComplexArray:
    """Dimensionless complex frequency omega~(k~) of the kinematic branch for real k~ >= 0.

    The temporal problem of the same dispersion relation (eq. 4.12 with the viscous term) is a
    quadratic in omega~; the branch is the continuation of omega~ = c0 k~ from k~ -> 0. The temporal
    growth rate is Im omega~ u0/h0 [1/s].
    """
    F = _check_froude(froude)
    al = _check_alpha(alpha)
    kk = _check_nonneg("k", np.asarray(k, dtype=np.float64))
    c0 = 1.0 - b / a
    x_start = 1e-6 * min(1.0, a / F**2) * min(1.0, 1.0 / max(inv_re, 1e-300))

    def poly(x: FloatArray) -> ComplexArray:
        return _temporal_polynomial(x, froude=F, a=a, b=b, alpha=al, inv_re=inv_re)

    return _follow_branch(kk, poly, complex(c0), x_start, what="temporal branch omega(k)")
