"""Linear stability of depth-averaged granular flows: dispersion relations, thresholds and the cutoff.

Dimensionless variables follow Forterre & Pouliquen (2003) §4.2: lengths scale with h0, velocities
with u0, time with h0/u0, and F = u0 / sqrt(g h0 cos theta). Perturbations go as exp i(k x - omega t).

Two models are offered:

``"inviscid"``
    The paper's Saint-Venant equations. The dispersion relation (eq. 4.12)

        -w^2 + 2 alpha w k + (i/F^2)((a - b) k - a w) + (1/F^2 - alpha) k^2 = 0

    is quadratic in k. It has no cutoff frequency: sigma grows to sigma_max as w -> infinity.
``"viscous"``
    The same with the depth-averaged viscous term d/dx(nu h^{3/2} du/dx) of Gray & Edwards (2014,
    JFM 755). Dimensionless, it adds (F^2/Re) d/dx(h^{3/2} du/dx) to the momentum balance, with
    Re = u0 sqrt(h0) / nu, and the dispersion relation gains -(i/Re) k^2 (w - k): a cubic in k.
    **Convention:** nu = (2/9) (h_stop(theta)/beta) sqrt(g) sin(theta)/sqrt(cos(theta)), Gray &
    Edwards' formula evaluated with the material's own beta and h_stop in the paper's sqrt(g h)
    velocity-law convention (docs/physics.md, "Viscous term"), times the material's ``nu_factor``
    (default 1; docs/rheology.md). This gives f_c = 8.37 Hz for glass beads at 29 deg, F = 1.02.

The branch of the spatial problem k(w) is *defined* as the continuation of k = w/c0 from w -> 0
(the kinematic wave). :func:`spatial_branch` follows it for any real w >= 0 with a vectorised
Newton iteration seeded from a continuation on an internal log-spaced grid, and checks after every
solve that the root it returns is unambiguously the nearest root to the continuation; otherwise it
raises :class:`~granchute.errors.BranchError` rather than return a root of another branch.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray
from scipy import optimize

from granchute._theory_branches import (
    FROUDE_MAX,
    Coefficients,
    _check_alpha,
    _check_froude,
    _check_nonneg,
    friction_coefficients,
    pouliquen_coefficients,
    spatial_branch,
    spatial_polynomial,
    temporal_branch,
)
from granchute.errors import PhysicsDomainError
from granchute.materials import GRAVITY_M_S2, Material, VelocityConvention, get_material

__all__ = [
    "MODELS",
    "Coefficients",
    "DispersionCurve",
    "FlowState",
    "Model",
    "NeutralCurve",
    "StabilitySummary",
    "critical_froude",
    "critical_froude_root",
    "critical_thickness_m",
    "cutoff_frequency_hz",
    "cutoff_frequency_root_hz",
    "dispersion",
    "flow_state",
    "friction_coefficients",
    "gravity_wave_speeds",
    "neutral_curve",
    "pouliquen_coefficients",
    "sigma_max_dimless",
    "sigma_max_per_m",
    "spatial_branch",
    "spatial_polynomial",
    "stability_diagram",
    "stability_summary",
    "temporal_branch",
    "viscosity_m32_s",
]

Model = Literal["inviscid", "viscous"]
MODELS: tuple[Model, ...] = ("inviscid", "viscous")
"""Registered flow models; ``"viscous"`` (the one with a cutoff) is the default everywhere."""

FREQUENCY_MIN_HZ = 1e-9
"""Smallest non-zero frequency :func:`dispersion` takes [Hz]: below about 1e-25 Hz the branch's
dimensionless wavenumbers underflow; 1e-9 Hz (a period of 32 years) leaves a wide margin."""

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


# =============================================================================== thresholds
def gravity_wave_speeds(froude: ArrayLike, alpha: float = 1.0) -> tuple[FloatArray, FloatArray]:
    """Dimensionless gravity-wave speeds c+~, c-~ = alpha +/- sqrt(alpha(alpha-1) + 1/F^2) (eq. 4.15, B.2)."""
    F = np.asarray(froude, dtype=np.float64)
    al = _check_alpha(alpha)
    root = np.sqrt(al * (al - 1.0) + 1.0 / F**2)
    return al + root, al - root


def critical_froude(*, alpha: float = 1.0, gamma: float = 0.0, theta_deg: float = 0.0,
                    convention: VelocityConvention = "paper") -> float:
    """Critical Froude number F_c of the Pouliquen law, in closed form (eq. 4.13 with 4.20).

    Solves c0~ = 5/2 + G/F = alpha + sqrt(alpha(alpha - 1) + 1/F^2), G = gamma/sqrt(cos theta) in the
    paper's velocity-law convention and G = gamma in Gray & Edwards' (eq. 4.19-4.20).
    With alpha = 1 this is F_c = (2/3)(1 - G) (eq. 4.21); F_c = 2/3 for glass beads. Returns 0.0
    when the flow is unstable at every F > 0 (G >= 1).

    Examples
    --------
    Glass beads (gamma = 0): 2/3 for a plug flow, 0.894 for a Bagnold profile (the paper prints
    0.89); sand at 35 deg (gamma = 0.77) is unstable almost from the onset of flow:

    >>> round(critical_froude(), 4)
    0.6667
    >>> round(critical_froude(alpha=1.25), 3)
    0.894
    >>> round(critical_froude(gamma=0.77, theta_deg=35.0), 3)
    0.099

    With s = 1/F the criterion is the quadratic (G^2 - 1) s^2 + 2 (5/2 - alpha) G s
    + (5/2 - alpha)^2 - alpha (alpha - 1) = 0; the root with 5/2 - alpha + G s >= 0 is kept.
    """
    al = _check_alpha(alpha)
    if convention not in ("paper", "gray-edwards"):
        raise PhysicsDomainError(f"convention={convention!r} is not 'paper' or 'gray-edwards'")
    G = gamma / math.sqrt(math.cos(math.radians(theta_deg))) if convention == "paper" else gamma
    p = 2.5 - al
    A, B, C = G * G - 1.0, 2.0 * p * G, p * p - al * (al - 1.0)
    if C <= 0:
        raise PhysicsDomainError(
            f"alpha={alpha} leaves the kinematic wave slower than gravity waves at every F: no threshold"
        )
    if abs(A) < 1e-14:
        roots = [-C / B] if B != 0 else []
    else:
        disc = B * B - 4 * A * C
        if disc < 0:
            return 0.0
        q = -0.5 * (B + math.copysign(math.sqrt(disc), B if B != 0 else 1.0))
        roots = [q / A, C / q] if q != 0 else []
    valid = [s for s in roots if s > 0 and p + G * s >= 0]
    if not valid:
        return 0.0
    return 1.0 / min(valid)


def _base_state_from_friction(mu: Callable[[Any, Any], Any], theta_deg: float,
                              froude: float) -> tuple[float, float]:
    """Thickness and velocity with mu(F sqrt(g h cos theta), h) = tan theta, by root finding in log h."""
    th = math.radians(theta_deg)
    target = math.tan(th)

    def resid(logh: float) -> float:
        h = math.exp(logh)
        return float(np.real(mu(froude * math.sqrt(GRAVITY_M_S2 * h * math.cos(th)), h))) - target

    grid = np.linspace(math.log(1e-7), math.log(10.0), 200)
    vals = np.array([resid(g) for g in grid])
    sign = np.flatnonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)
    if sign.size == 0:
        raise PhysicsDomainError(
            f"no steady uniform flow with F={froude:g} at theta_deg={theta_deg:g} for this friction law "
            f"in 1e-7 m < h < 10 m; for scale-free laws (Chezy, Manning) pass base_state=..."
        )
    i = int(sign[0])
    logh = optimize.brentq(resid, grid[i], grid[i + 1], xtol=1e-14)
    h = math.exp(logh)
    return h, froude * math.sqrt(GRAVITY_M_S2 * h * math.cos(th))


def critical_froude_root(mu: Callable[[Any, Any], Any], theta_deg: float, *, alpha: float = 1.0,
                         base_state: Callable[[float], tuple[float, float]] | None = None,
                         bracket: tuple[float, float] = (1e-3, 1e3)) -> float:
    """Critical Froude number of a generic friction law mu(u, h), by root finding of c0~(F) = c+~(F).

    Parameters
    ----------
    mu : callable ``mu(u_m_s, h_m)``
        Friction law, complex-step differentiable (see :func:`friction_coefficients`).
    theta_deg : float
        Inclination [deg].
    alpha : float, keyword-only
        Shape factor <u^2>/<u>^2.
    base_state : callable ``F -> (h0_m, u0_m_s)``, optional
        Steady state at Froude number F. By default, solved from mu = tan(theta) along
        u = F sqrt(g h cos theta); scale-free laws need it given.
    bracket : (float, float)
        Froude interval searched for the sign change.

    Notes
    -----
    Implements the criterion 1 - b/a > alpha + sqrt(alpha(alpha-1) + 1/F^2) (eq. 4.13). Classical
    checks: Chezy friction gives F_c = 2, Manning 3/2 (docs/physics.md, "Classical checks").

    Examples
    --------
    Chezy friction, a wall stress C_f u^2 (scale-free, so the base state is given), is unstable
    above F = 2 (Jeffreys 1925):

    >>> import math
    >>> cos_t = math.cos(math.radians(3.0))
    >>> def chezy(u, h):
    ...     return 0.01 * u**2 / (9.81 * h * cos_t)
    >>> def base_state(F):
    ...     return 1e-2, F * math.sqrt(9.81 * 1e-2 * cos_t)
    >>> round(critical_froude_root(chezy, 3.0, base_state=base_state), 9)
    2.0
    """
    al = _check_alpha(alpha)
    state = base_state or (lambda F: _base_state_from_friction(mu, theta_deg, F))

    def excess(logF: float) -> float:
        F = math.exp(logF)
        h0, u0 = state(F)
        c = friction_coefficients(mu, h0, u0)
        cplus = al + math.sqrt(al * (al - 1.0) + 1.0 / F**2)
        return c.c0 - cplus

    def excess_or_nan(logF: float) -> float:
        try:
            return excess(logF)
        except PhysicsDomainError:  # no steady state at this F: skip the grid point
            return math.nan

    grid = np.linspace(math.log(bracket[0]), math.log(bracket[1]), 121)
    vals = np.array([excess_or_nan(g) for g in grid])
    ok = np.isfinite(vals)
    grid, vals = grid[ok], vals[ok]
    idx = np.flatnonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)
    if idx.size == 0:
        raise PhysicsDomainError(
            f"c0 - c+ does not change sign for F in {bracket}: the law is stable or unstable throughout"
        )
    i = int(idx[0])
    return math.exp(optimize.brentq(excess, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-14))


def sigma_max_dimless(coeffs: Coefficients, froude: float, alpha: float = 1.0) -> float:
    """Dimensionless spatial growth rate -k_i~ of the inviscid (+) mode as omega -> infinity.

    -k_i(+inf) = a (c0 - alpha - S) / (2 F^2 (alpha + S) S), S = sqrt(alpha(alpha-1) + 1/F^2)
    (Forterre & Pouliquen 2003, eq. A.5); with alpha = 1 it is a (c0 - 1 - 1/F) / (2 (F + 1))
    (eq. 6.3). Divide by h0 for sigma_max [1/m].
    """
    F = _check_froude(froude)
    al = _check_alpha(alpha)
    S = math.sqrt(al * (al - 1.0) + 1.0 / F**2)
    return coeffs.a * (coeffs.c0 - al - S) / (2.0 * F**2 * (al + S) * S)


def critical_thickness_m(material: Material | str, theta_deg: float, *, alpha: float = 1.0,
                         convention: VelocityConvention = "paper") -> float | None:
    """Critical thickness h_c(theta) [m] = h(F_c, theta) from the velocity law (eq. 5.2).

    For glass beads with alpha = 1, h_c = (2/3)(sqrt(cos theta)/beta) h_stop(theta): 1.955 mm at
    29 deg and 5.64 mm at 26 deg. Returns ``None`` where every flowing layer is unstable (F_c = 0).

    Examples
    --------
    >>> round(critical_thickness_m("glass-beads", 29.0) * 1e3, 3)
    1.955
    >>> round(critical_thickness_m("glass-beads", 26.0) * 1e3, 2)
    5.64
    """
    mat = get_material(material)
    Fc = critical_froude(alpha=alpha, gamma=mat.gamma, theta_deg=theta_deg, convention=convention)
    if Fc <= 0:
        return None
    return float(mat.thickness_from_froude_m(Fc, theta_deg, convention=convention))


def viscosity_m32_s(material: Material | str, theta_deg: float) -> float:
    """Depth-averaged viscosity nu [m^{3/2}/s] of Gray & Edwards (2014, eq. 4.12), granchute's convention.

    nu = nu_factor (2/9) (h_stop(theta) / beta) sqrt(g) sin(theta) / sqrt(cos(theta)), with the
    material's own beta, h_stop (paper's sqrt(g h) convention) and ``nu_factor`` (1: Gray & Edwards'
    value; docs/rheology.md). The theory and the virtual chute both take nu from here. Defined only
    for delta1 < theta < delta2, where it is positive; outside, the equations are ill-posed and this
    raises PhysicsDomainError.
    """
    mat = get_material(material)
    th = math.radians(float(mat.check_angle(theta_deg)))
    hs = float(mat.hstop_m(theta_deg))
    nu = (2.0 / 9.0) * (hs / mat.beta) * math.sqrt(GRAVITY_M_S2) * math.sin(th) / math.sqrt(math.cos(th))
    return nu if mat.nu_factor == 1.0 else mat.nu_factor * nu


# =============================================================================== base state
@dataclass(frozen=True)
class FlowState:
    """A steady uniform base state with everything the linear theory needs.

    Attributes
    ----------
    theta_deg : float
        Inclination [deg].
    h_m, u_m_s : float
        Base thickness [m] and depth-averaged velocity [m/s].
    froude : float
        F = u0 / sqrt(g h0 cos theta).
    coeffs : Coefficients
        Friction derivatives a, b.
    alpha : float
        Shape factor <u^2>/<u>^2.
    model : {"inviscid", "viscous"}
        Flow model.
    nu_m32_s : float
        Depth-averaged viscosity [m^{3/2}/s] (0 for the inviscid model).
    material : str
        Material name.
    """

    theta_deg: float
    h_m: float
    u_m_s: float
    froude: float
    coeffs: Coefficients
    alpha: float
    model: Model
    nu_m32_s: float
    material: str

    @property
    def inv_reynolds(self) -> float:
        """1/Re = nu / (u0 sqrt(h0)); 0 for the inviscid model."""
        return self.nu_m32_s / (self.u_m_s * math.sqrt(self.h_m))

    @property
    def time_scale_s(self) -> float:
        """h0/u0 [s]."""
        return self.h_m / self.u_m_s

    @property
    def kinematic_wave_speed_m_s(self) -> float:
        """c0 u0 [m/s]."""
        return self.coeffs.c0 * self.u_m_s

    @property
    def gravity_wave_speed_m_s(self) -> float:
        """c+ u0 [m/s], the downstream gravity-wave speed."""
        return float(gravity_wave_speeds(self.froude, self.alpha)[0]) * self.u_m_s

    @property
    def unstable(self) -> bool:
        """Whether the inviscid long-wave criterion c0 > c+ holds (eq. 4.13)."""
        return self.coeffs.c0 > float(gravity_wave_speeds(self.froude, self.alpha)[0])

    def omega_dimless(self, frequency_hz: ArrayLike) -> FloatArray:
        """omega~ = 2 pi f h0 / u0."""
        return 2.0 * math.pi * np.asarray(frequency_hz, dtype=np.float64) * self.time_scale_s


def flow_state(material: Material | str, theta_deg: float, *, froude: float | None = None,
               h_m: float | None = None, u_m_s: float | None = None, alpha: float = 1.0,
               model: Model = "viscous", convention: VelocityConvention = "paper") -> FlowState:
    """Build the base state from the material, theta, and one of F, h, or a measured (h, u) pair.

    Parameters
    ----------
    material : Material or str
        The material.
    theta_deg : float
        Inclination [deg], in (delta1, delta2).
    froude : float, optional
        Froude number; h and u then follow from the velocity law.
    h_m : float, optional
        Thickness [m]; u follows from the velocity law unless ``u_m_s`` is given.
    u_m_s : float, optional
        Measured velocity [m/s], with ``h_m``: a measured base state. a and b are then the closed
        forms of eq. 4.19 at the measured F (the paper's comparison, §5.3).
    alpha : float
        Shape factor (>= 1).
    model : {"inviscid", "viscous"}
        Flow model.
    convention : {"paper", "gray-edwards"}
        Velocity-law convention.
    """
    mat = get_material(material)
    al = _check_alpha(alpha)
    if model not in MODELS:
        raise PhysicsDomainError(f"model={model!r} is not one of {MODELS}")
    th = float(mat.check_angle(theta_deg))
    cos_t = math.cos(math.radians(th))
    if (froude is None) == (h_m is None):
        raise PhysicsDomainError("give exactly one of froude or h_m (with u_m_s for a measured base state)")
    if froude is not None:
        if u_m_s is not None:
            raise PhysicsDomainError("u_m_s goes with h_m, not with froude")
        F = _check_froude(froude)
        h = float(mat.thickness_from_froude_m(F, th, convention=convention))
        u = F * math.sqrt(GRAVITY_M_S2 * h * cos_t)
    else:
        assert h_m is not None
        if u_m_s is None:
            h = float(mat.check_thickness(h_m, th))
            u = float(mat.velocity_m_s(h, th, convention=convention))
        else:
            h, u = float(h_m), float(u_m_s)
            if not (math.isfinite(h) and h > 0):
                raise PhysicsDomainError(f"h_m={h_m!r} must be a positive thickness")
            if not (math.isfinite(u) and u > 0):
                raise PhysicsDomainError(f"u_m_s={u_m_s!r} must be a positive velocity (the flow goes downhill)")
        F = u / math.sqrt(GRAVITY_M_S2 * h * cos_t)
        if not (math.isfinite(F) and 0 < F <= FROUDE_MAX):
            given = f"h_m={h_m!r}" + ("" if u_m_s is None else f", u_m_s={u_m_s!r}")
            raise PhysicsDomainError(f"{given} gives a Froude number F = {F:g}, outside (0, {FROUDE_MAX:g}] where "
                                     f"the theory holds (the paper's flows have 0.4 < F < 2); give a thickness "
                                     f"[m] and velocity [m/s] of a dense granular flow")
    coeffs = pouliquen_coefficients(mat, th, F, convention=convention)
    nu = viscosity_m32_s(mat, th) if model == "viscous" else 0.0
    return FlowState(theta_deg=th, h_m=h, u_m_s=u, froude=F, coeffs=coeffs, alpha=al, model=model,
                     nu_m32_s=nu, material=mat.name)


# =============================================================================== dimensional
@dataclass(frozen=True, eq=False)
class DispersionCurve:
    """The theory's dispersion relation at real frequencies.

    Attributes
    ----------
    frequency_hz : ndarray, shape (n,)
        Forcing frequencies f [Hz].
    k_per_m : ndarray of complex, shape (n,)
        Complex wavenumber k [1/m] of the downstream branch; perturbations go as exp i(k x - 2 pi f t).
    state : FlowState
        The base state.
    """

    frequency_hz: FloatArray
    k_per_m: ComplexArray
    state: FlowState

    @property
    def sigma_per_m(self) -> FloatArray:
        """Spatial growth rate sigma = -Im k [1/m]."""
        return -self.k_per_m.imag

    @property
    def phase_velocity_m_s(self) -> FloatArray:
        """Phase velocity v_phi = 2 pi f / Re k [m/s] (c0 u0 at f = 0)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            v = 2.0 * math.pi * self.frequency_hz / self.k_per_m.real
        return np.where(self.frequency_hz > 0, v, self.state.kinematic_wave_speed_m_s)

    def to_frame(self) -> pd.DataFrame:
        """Columns ``frequency_hz, sigma_per_m, phase_velocity_m_s``."""
        return pd.DataFrame({"frequency_hz": self.frequency_hz, "sigma_per_m": self.sigma_per_m,
                             "phase_velocity_m_s": self.phase_velocity_m_s})

    def to_dict(self) -> list[dict[str, float]]:
        """One dict per frequency (the ``dispersion`` entries of ``granchute theory --json``)."""
        return [{"frequency_hz": float(f), "sigma_per_m": float(s), "phase_velocity_m_s": float(v)}
                for f, s, v in zip(self.frequency_hz, self.sigma_per_m, self.phase_velocity_m_s, strict=True)]


def dispersion(state: FlowState, frequency_hz: ArrayLike) -> DispersionCurve:
    """Dimensional sigma(f) [1/m] and v_phi(f) [m/s] of the base state (eq. 4.12, viscous or not).

    Parameters
    ----------
    state : FlowState
        From :func:`flow_state`.
    frequency_hz : array_like
        Frequencies f >= 0 [Hz].
    """
    f = np.atleast_1d(np.asarray(frequency_hz, dtype=np.float64))
    _check_nonneg("frequency_hz", f)
    tiny = (f > 0) & (f < FREQUENCY_MIN_HZ)
    if np.any(tiny):
        raise PhysicsDomainError(f"frequency_hz={float(f[tiny][0]):g} is below {FREQUENCY_MIN_HZ:g} Hz (a period of "
                                 f"{1 / FREQUENCY_MIN_HZ / 3.156e7:.0f} years), where the branch cannot be followed "
                                 f"in floating point; give 0 or frequencies >= {FREQUENCY_MIN_HZ:g} Hz")
    k = spatial_branch(state.omega_dimless(f), froude=state.froude, a=state.coeffs.a, b=state.coeffs.b,
                       alpha=state.alpha, inv_re=state.inv_reynolds)
    return DispersionCurve(frequency_hz=f, k_per_m=k / state.h_m, state=state)


def cutoff_frequency_hz(state: FlowState) -> float | None:
    """Viscous cutoff frequency f_c [Hz] where sigma = 0, in closed form (docs/physics.md, "Cutoff").

    Neutral waves travel at c+~; k~_c^2 = a (c0 - c+) Re / (F^2 (c+ - 1)) and omega~_c = c+ k~_c.
    Returns ``None`` for the inviscid model (no cutoff) and for a stable flow (c0 <= c+).

    Examples
    --------
    Glass beads at 29 deg, F = 1.02 (the paper measured about 7 Hz):

    >>> state = flow_state("glass-beads", 29.0, froude=1.02)
    >>> round(cutoff_frequency_hz(state), 2)
    8.37
    >>> cutoff_frequency_hz(flow_state("glass-beads", 29.0, froude=1.02, model="inviscid")) is None
    True
    """
    if state.model == "inviscid" or not state.unstable:
        return None
    cplus = float(gravity_wave_speeds(state.froude, state.alpha)[0])
    c = state.coeffs
    k2 = c.a * (c.c0 - cplus) / (state.inv_reynolds * state.froude**2 * (cplus - 1.0))
    return cplus * math.sqrt(k2) / (2.0 * math.pi * state.time_scale_s)


def cutoff_frequency_root_hz(state: FlowState, *, f_max_hz: float = 1e5) -> float | None:
    """f_c [Hz] as the root of sigma(f) on the followed branch (checks :func:`cutoff_frequency_hz`).

    Returns ``None`` for the inviscid model and when sigma does not change sign below ``f_max_hz``.
    """
    if state.model == "inviscid":
        return None
    f = np.geomspace(1e-4, f_max_hz, 400)
    s = dispersion(state, f).sigma_per_m
    idx = np.flatnonzero((s[:-1] > 0) & (s[1:] <= 0))
    if idx.size == 0:
        return None
    i = int(idx[0])

    def sig(fr: float) -> float:
        return float(dispersion(state, np.array([fr])).sigma_per_m[0])

    return float(optimize.brentq(sig, f[i], f[i + 1], xtol=1e-14, rtol=1e-13))


@dataclass(frozen=True, eq=False)
class NeutralCurve:
    """Cutoff frequency against thickness at fixed theta.

    Attributes
    ----------
    theta_deg : float
        Inclination [deg].
    h_m, froude : ndarray, shape (n,)
        Thicknesses [m] and their Froude numbers.
    cutoff_frequency_hz : ndarray, shape (n,)
        f_c [Hz]; NaN where the flow is stable (``has_cutoff`` False). ``to_dict`` writes null there.
    has_cutoff : ndarray of bool, shape (n,)
        Whether the flow is unstable with a cutoff.
    """

    theta_deg: float
    h_m: FloatArray
    froude: FloatArray
    cutoff_frequency_hz: FloatArray
    has_cutoff: NDArray[np.bool_]

    def to_frame(self) -> pd.DataFrame:
        """Columns ``h_m, froude, cutoff_frequency_hz`` (NaN where stable)."""
        return pd.DataFrame({"h_m": self.h_m, "froude": self.froude,
                             "cutoff_frequency_hz": self.cutoff_frequency_hz})

    def to_dict(self) -> list[dict[str, float | None]]:
        """One dict per thickness; stable flows have ``cutoff_frequency_hz`` None."""
        return [{"h_m": float(h), "froude": float(F), "cutoff_frequency_hz": float(fc) if ok else None}
                for h, F, fc, ok in zip(self.h_m, self.froude, self.cutoff_frequency_hz,
                                        self.has_cutoff, strict=True)]


def neutral_curve(material: Material | str, theta_deg: float, h_m: ArrayLike, *, alpha: float = 1.0,
                  convention: VelocityConvention = "paper") -> NeutralCurve:
    """Neutral curve f_c(h) of the viscous model at fixed theta (paper figure 12, theory).

    Each thickness gives F from the velocity law and f_c from :func:`cutoff_frequency_hz`.
    """
    mat = get_material(material)
    hs = np.atleast_1d(np.asarray(h_m, dtype=np.float64))
    F = np.empty_like(hs)
    fc = np.full_like(hs, np.nan)
    ok = np.zeros(hs.shape, dtype=bool)
    for i, h in enumerate(hs):
        st = flow_state(mat, theta_deg, h_m=float(h), alpha=alpha, model="viscous", convention=convention)
        F[i] = st.froude
        c = cutoff_frequency_hz(st)
        if c is not None:
            fc[i], ok[i] = c, True
    return NeutralCurve(theta_deg=float(theta_deg), h_m=hs, froude=F, cutoff_frequency_hz=fc, has_cutoff=ok)


def sigma_max_per_m(material: Material | str, theta_deg: float, froude: ArrayLike, *,
                    alpha: float = 1.0) -> FloatArray:
    """Inviscid maximum spatial growth rate sigma_max(F, theta) [1/m] (Forterre & Pouliquen 2003, eq. 6.3).

    sigma_max = (a/h) (c0 - 1 - 1/F) / (2 (F + 1)) for alpha = 1 (general alpha: eq. A.5), with a and
    c0 from eq. 4.19-4.20 and h = h(F, theta) from the velocity law. For sand the paper's text says it
    decreases with F for F >~ 0.25, but the equation itself peaks near F ~ 0.6 at 32-36 deg: granchute
    evaluates the equation.
    """
    mat = get_material(material)
    Fs = np.atleast_1d(np.asarray(froude, dtype=np.float64))
    out = np.empty_like(Fs)
    for i, F in enumerate(Fs):
        st = flow_state(mat, theta_deg, froude=float(F), alpha=alpha, model="inviscid")
        out[i] = sigma_max_dimless(st.coeffs, st.froude, alpha) / st.h_m
    return out


def stability_diagram(material: Material | str, theta_deg: ArrayLike, *, alpha: float = 1.0,
                      convention: VelocityConvention = "paper") -> pd.DataFrame:
    """The theory's stability boundary F_c(theta) and h_c(theta) (paper figure 15).

    The viscous term only damps short waves, so both models share this long-wave threshold
    (eq. 4.13); the viscous model adds the cutoff above it. Columns ``theta_deg, critical_froude,
    critical_thickness_m`` (NaN where every flowing layer is unstable).
    """
    mat = get_material(material)
    th = np.atleast_1d(np.asarray(theta_deg, dtype=np.float64))
    Fc = [critical_froude(alpha=alpha, gamma=mat.gamma, theta_deg=float(t), convention=convention) for t in th]
    hc = [critical_thickness_m(mat, float(t), alpha=alpha, convention=convention) for t in th]
    return pd.DataFrame({"theta_deg": th, "critical_froude": Fc,
                         "critical_thickness_m": [np.nan if h is None else h for h in hc]})


# =============================================================================== one base state, summarised
@dataclass(frozen=True, eq=False)
class StabilitySummary:
    """What the linear theory says about one base state: threshold, cutoff and dispersion relation.

    Attributes
    ----------
    state : FlowState
        The base state.
    convention : {"paper", "gray-edwards"}
        Velocity-law convention the state was built with.
    hstop_m : float
        h_stop(theta) [m] of the material.
    critical_froude : float
        F_c of the long-wave criterion c0 = c+ (Forterre & Pouliquen 2003, eq. 4.13).
    critical_thickness_m : float or None
        h_c(theta) [m]; None where every flowing layer is unstable.
    cutoff_frequency_hz : float or None
        Viscous cutoff f_c [Hz]; None for the inviscid model and for a stable flow.
    inviscid_sigma_max_per_m : float
        sigma_max [1/m] of the inviscid model as omega -> infinity (eq. A.5).
    curve : DispersionCurve
        sigma(f) and v_phi(f) at the requested frequencies.
    """

    state: FlowState
    convention: VelocityConvention
    hstop_m: float
    critical_froude: float
    critical_thickness_m: float | None
    cutoff_frequency_hz: float | None
    inviscid_sigma_max_per_m: float
    curve: DispersionCurve

    @property
    def reynolds(self) -> float | None:
        """Re = u0 sqrt(h0) / nu; None for the inviscid model."""
        return None if self.state.model == "inviscid" else 1.0 / self.state.inv_reynolds

    def to_dict(self) -> dict[str, Any]:
        """The ``granchute theory --json`` document (docs/cli.md): SI units, None where undefined."""
        st = self.state
        return {
            "material": st.material,
            "theta_deg": st.theta_deg,
            "model": st.model,
            "alpha": st.alpha,
            "velocity_convention": self.convention,
            "froude": st.froude,
            "h_m": st.h_m,
            "velocity_m_s": st.u_m_s,
            "hstop_m": self.hstop_m,
            "a": st.coeffs.a,
            "b": st.coeffs.b,
            "reynolds": self.reynolds,
            "nu_m32_s": st.nu_m32_s if st.model == "viscous" else None,
            "critical_froude": self.critical_froude,
            "critical_thickness_m": self.critical_thickness_m,
            "unstable": st.unstable,
            "cutoff_frequency_hz": self.cutoff_frequency_hz,
            "kinematic_wave_speed_m_s": st.kinematic_wave_speed_m_s,
            "gravity_wave_speed_m_s": st.gravity_wave_speed_m_s,
            "inviscid_sigma_max_per_m": self.inviscid_sigma_max_per_m,
            "dispersion": self.curve.to_dict(),
        }


def stability_summary(state: FlowState, frequency_hz: ArrayLike, *, material: Material | str | None = None,
                      convention: VelocityConvention = "paper") -> StabilitySummary:
    """Threshold, cutoff and dispersion relation of one base state (what ``granchute theory`` prints).

    Parameters
    ----------
    state : FlowState
        From :func:`flow_state`.
    frequency_hz : array_like
        Frequencies f >= 0 [Hz] of the dispersion relation.
    material : Material or str, optional
        The state's material (default: looked up by ``state.material``); give it for a material that
        is not in the table.
    convention : {"paper", "gray-edwards"}
        The velocity-law convention ``state`` was built with; the threshold uses the same.

    Returns
    -------
    StabilitySummary
        Its :meth:`~StabilitySummary.to_dict` is the ``theory --json`` document.
    """
    mat = get_material(state.material if material is None else material)
    th = state.theta_deg
    return StabilitySummary(
        state=state, convention=convention, hstop_m=float(mat.hstop_m(th)),
        critical_froude=critical_froude(alpha=state.alpha, gamma=mat.gamma, theta_deg=th, convention=convention),
        critical_thickness_m=critical_thickness_m(mat, th, alpha=state.alpha, convention=convention),
        cutoff_frequency_hz=cutoff_frequency_hz(state),
        inviscid_sigma_max_per_m=sigma_max_dimless(state.coeffs, state.froude, state.alpha) / state.h_m,
        curve=dispersion(state, frequency_hz),
    )
