"""Granular materials: the h_stop law, the velocity law, the Froude number and the friction law.

All quantities are SI inside (m, s, rad); angles enter in degrees at the boundary (``theta_deg``).

The velocity law of steady uniform flows (Forterre & Pouliquen 2003, eq. 4.17 and 6.1) is

    u / sqrt(g h) = -gamma + beta h / h_stop(theta)                    ("paper" convention)

or, as Pouliquen & Forterre (2002) and Gray & Edwards (2014) write it,

    u / sqrt(g h cos theta) = -gamma + beta h / h_stop(theta)          ("gray-edwards" convention).

The paper's convention is the default everywhere. The Froude number is always
F = u / sqrt(g h cos theta) (eq. 4.5), whatever the velocity-law convention.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.errors import PhysicsDomainError

__all__ = [
    "GLASS_BEADS",
    "GRAVITY_M_S2",
    "MATERIALS",
    "SAND",
    "Material",
    "VelocityConvention",
    "get_material",
    "material_from_mapping",
    "material_from_toml",
]

GRAVITY_M_S2 = 9.81
"""Gravitational acceleration g [m/s^2]."""

VelocityConvention = Literal["paper", "gray-edwards"]
"""``"paper"``: u/sqrt(g h) (Forterre & Pouliquen 2003); ``"gray-edwards"``: u/sqrt(g h cos theta)."""

_CONVENTIONS = ("paper", "gray-edwards")


def _as_float_array(x: ArrayLike) -> NDArray[np.float64]:
    return np.asarray(x, dtype=np.float64)


@dataclass(frozen=True)
class Material:
    """A granular material, as characterised by Forterre & Pouliquen (2003), figure 3.

    Parameters
    ----------
    name : str
        Name used in files and messages, e.g. ``"glass-beads"``.
    d_m : float
        Grain diameter d [m].
    L_over_d : float
        Length L of the h_stop law, in grain diameters.
    delta1_deg, delta2_deg : float
        Friction angles of the h_stop law [deg]: nothing flows below delta1, and no steady
        uniform flow exists above delta2.
    beta, gamma : float
        Coefficients of the velocity law u/sqrt(gh) = -gamma + beta h/h_stop (eq. 6.1).
    la_over_d : float
        Light attenuation length L_a in grain diameters (figure 4): 7.40 for beads, 1.82 for sand.
    delta3_deg : float or None
        Static-branch friction angle of mu_start(h) = tan delta3 + (tan delta2 - tan delta1) exp(-h/L)
        (Pouliquen & Forterre 2002, JFM 453). ``None`` when not set; the nonlinear solver documents
        the default it takes.
    kappa : float
        Exponent of the interpolation between the static and dynamic branches for Fr < beta
        (Pouliquen & Forterre 2002).
    fr_min : float or None
        Smallest Froude number u/sqrt(g h) of a steady flow, where the nonlinear solver's flowing
        branch ends when it lies above beta - gamma (the velocity law at h_stop). ``None``: the
        branch ends at beta - gamma (or at u = 0 when that is negative).
    nu_factor : float
        Multiplier of Gray & Edwards' (2014) depth-averaged viscosity nu (docs/physics.md, "Viscous
        term"; docs/rheology.md): 1 is their value. The theory and the virtual chute both use it, so
        a virtual campaign can plant a rheology that :mod:`granchute.rheology` must find.
    """

    name: str
    d_m: float
    L_over_d: float
    delta1_deg: float
    delta2_deg: float
    beta: float
    gamma: float
    la_over_d: float
    delta3_deg: float | None = None
    kappa: float = 1.0e-3
    fr_min: float | None = None
    nu_factor: float = 1.0

    def __post_init__(self) -> None:
        for f in ("d_m", "L_over_d", "beta", "la_over_d", "nu_factor"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v > 0):
                raise PhysicsDomainError(f"material {self.name!r}: {f}={v!r} must be a positive finite number")
        if not (0.0 < self.delta1_deg < self.delta2_deg < 90.0):
            raise PhysicsDomainError(
                f"material {self.name!r}: need 0 < delta1_deg < delta2_deg < 90, "
                f"got delta1_deg={self.delta1_deg}, delta2_deg={self.delta2_deg}"
            )
        if not (math.isfinite(self.gamma) and self.gamma >= 0):
            raise PhysicsDomainError(f"material {self.name!r}: gamma={self.gamma!r} must be >= 0")
        if self.fr_min is not None and not (math.isfinite(self.fr_min) and 0.0 <= self.fr_min < 10.0):
            raise PhysicsDomainError(f"material {self.name!r}: fr_min={self.fr_min!r} must lie in [0, 10)")
        if self.delta3_deg is not None and not (self.delta1_deg < self.delta3_deg < self.delta2_deg):
            raise PhysicsDomainError(
                f"material {self.name!r}: delta3_deg={self.delta3_deg} must lie in "
                f"(delta1_deg, delta2_deg) = ({self.delta1_deg}, {self.delta2_deg})"
            )

    # ------------------------------------------------------------------ scales
    @property
    def L_m(self) -> float:
        """Length L of the h_stop law [m]."""
        return self.L_over_d * self.d_m

    @property
    def la_m(self) -> float:
        """Light attenuation length L_a [m] (Forterre & Pouliquen 2003, figure 4)."""
        return self.la_over_d * self.d_m

    # ------------------------------------------------------------------ domain
    def check_angle(self, theta_deg: ArrayLike) -> NDArray[np.float64]:
        """Return ``theta_deg`` as an array after checking delta1 < theta < delta2.

        Raises
        ------
        PhysicsDomainError
            For theta <= delta1 (no flow: the layer stops) or theta >= delta2 (the flow
            accelerates: no steady uniform flow), naming the value and the valid range.
        """
        th = _as_float_array(theta_deg)
        if not np.all(np.isfinite(th)):
            raise PhysicsDomainError(f"theta_deg={theta_deg!r} is not finite")
        lo, hi = th.min(initial=np.inf), th.max(initial=-np.inf)
        if lo <= self.delta1_deg:
            raise PhysicsDomainError(
                f"theta_deg={lo:g} is at or below delta1={self.delta1_deg:.2f} deg for {self.name}: "
                f"no steady flow exists, the flow stops; choose theta_deg in "
                f"({self.delta1_deg:.2f}, {self.delta2_deg:.2f})"
            )
        if hi >= self.delta2_deg:
            raise PhysicsDomainError(
                f"theta_deg={hi:g} is at or above delta2={self.delta2_deg:.2f} deg for {self.name}: "
                f"the flow accelerates and no steady uniform flow exists; choose theta_deg in "
                f"({self.delta1_deg:.2f}, {self.delta2_deg:.2f})"
            )
        return th

    def hstop_m(self, theta_deg: ArrayLike) -> NDArray[np.float64]:
        """Deposit thickness h_stop(theta) [m] (Forterre & Pouliquen 2003, figure 3 caption).

        h_stop = L ((tan delta2 - tan delta1) / (tan theta - tan delta1) - 1), for delta1 < theta < delta2.
        """
        th = np.radians(self.check_angle(theta_deg))
        t1, t2 = math.tan(math.radians(self.delta1_deg)), math.tan(math.radians(self.delta2_deg))
        return self.L_m * ((t2 - t1) / (np.tan(th) - t1) - 1.0)

    def dhstop_dtheta_m(self, theta_deg: ArrayLike) -> NDArray[np.float64]:
        """Derivative dh_stop/dtheta [m/rad] of :meth:`hstop_m` (enters eq. 4.19)."""
        th = np.radians(self.check_angle(theta_deg))
        t1, t2 = math.tan(math.radians(self.delta1_deg)), math.tan(math.radians(self.delta2_deg))
        return -self.L_m * (t2 - t1) / (np.tan(th) - t1) ** 2 / np.cos(th) ** 2

    def min_flowing_thickness_m(self, theta_deg: ArrayLike) -> NDArray[np.float64]:
        """Smallest thickness with a flowing steady state [m]: max(h_stop, gamma h_stop / beta).

        For sand (gamma/beta = 1.18) the velocity law gives u <= 0 below gamma h_stop / beta.
        """
        return self.hstop_m(theta_deg) * max(1.0, self.gamma / self.beta)

    def check_thickness(self, h_m: ArrayLike, theta_deg: ArrayLike) -> NDArray[np.float64]:
        """Return ``h_m`` as an array after checking that it flows at ``theta_deg``."""
        h = _as_float_array(h_m)
        hmin = self.min_flowing_thickness_m(theta_deg)
        bad = ~(np.isfinite(h) & (h > hmin))
        if np.any(bad):
            hb_arr, hm_arr, bad_arr = np.broadcast_arrays(h, hmin, bad)
            i = np.flatnonzero(bad_arr)[0]
            hb, hm = float(hb_arr.flat[i]), float(hm_arr.flat[i])
            raise PhysicsDomainError(
                f"h_m={hb:.6g} is at or below the thinnest flowing layer {hm:.6g} m "
                f"(max(h_stop, gamma h_stop/beta)) for {self.name} at theta_deg={np.asarray(theta_deg).tolist()}: "
                f"the layer is at rest; use a thicker layer or a steeper slope"
            )
        return h

    # ------------------------------------------------------------------ laws
    @staticmethod
    def _velocity_scale(h_m: NDArray[np.float64], theta_rad: NDArray[np.float64],
                        convention: VelocityConvention) -> NDArray[np.float64]:
        if convention == "paper":
            return np.sqrt(GRAVITY_M_S2 * h_m)
        if convention == "gray-edwards":
            return np.sqrt(GRAVITY_M_S2 * h_m * np.cos(theta_rad))
        raise PhysicsDomainError(f"convention={convention!r} is not one of {_CONVENTIONS}")

    def velocity_m_s(self, h_m: ArrayLike, theta_deg: ArrayLike, *,
                     convention: VelocityConvention = "paper") -> NDArray[np.float64]:
        """Depth-averaged velocity u(h, theta) [m/s] of a steady uniform flow (eq. 4.17, 6.1).

        u = sqrt(g h) (-gamma + beta h / h_stop(theta)) in the paper's convention.

        Raises
        ------
        PhysicsDomainError
            If theta is outside (delta1, delta2) or h is not above the flowing threshold.
        """
        h = self.check_thickness(h_m, theta_deg)
        th = np.radians(self.check_angle(theta_deg))
        return self._velocity_scale(h, th, convention) * (-self.gamma + self.beta * h / self.hstop_m(theta_deg))

    def froude(self, h_m: ArrayLike, theta_deg: ArrayLike, *,
               convention: VelocityConvention = "paper") -> NDArray[np.float64]:
        """Froude number F = u / sqrt(g h cos theta) of the steady flow of thickness h (eq. 4.5)."""
        h = self.check_thickness(h_m, theta_deg)
        th = np.radians(theta_deg)
        return self.velocity_m_s(h, theta_deg, convention=convention) / np.sqrt(GRAVITY_M_S2 * h * np.cos(th))

    def thickness_from_froude_m(self, froude: ArrayLike, theta_deg: ArrayLike, *,
                                convention: VelocityConvention = "paper") -> NDArray[np.float64]:
        """Thickness h(F, theta) [m] of the steady flow with Froude number F: the inverse of :meth:`froude`.

        h = h_stop (F sqrt(cos theta) + gamma) / beta (paper convention) or h_stop (F + gamma) / beta
        (Gray & Edwards convention).
        """
        F = _as_float_array(froude)
        if not np.all(np.isfinite(F) & (F > 0)):
            raise PhysicsDomainError(f"froude={froude!r} must be positive and finite (F > 0 flows)")
        th = np.radians(self.check_angle(theta_deg))
        scale = np.sqrt(np.cos(th)) if convention == "paper" else np.ones_like(th)
        if convention not in _CONVENTIONS:
            raise PhysicsDomainError(f"convention={convention!r} is not one of {_CONVENTIONS}")
        return self.hstop_m(theta_deg) * (F * scale + self.gamma) / self.beta

    def friction(self, h_m: ArrayLike, u_m_s: ArrayLike, theta_deg: float, *,
                 convention: VelocityConvention = "paper") -> NDArray[Any]:
        """Effective friction coefficient mu(h, u) implied by the velocity law
        (Forterre & Pouliquen 2003, eq. 4.17 and 6.1; docs/physics.md).

        mu = tan delta1 + (tan delta2 - tan delta1) / (1 + beta h / (L (Fr + gamma))),
        with Fr = u / sqrt(g h) (paper) or u / sqrt(g h cos theta) (Gray & Edwards). The slope angle
        enters only through cos theta in the Gray & Edwards convention. Accepts complex input, so
        that complex-step derivatives work (:func:`granchute.theory.friction_coefficients`).
        Steady uniform flows satisfy mu(h, u(h, theta)) = tan theta.
        """
        h = np.asarray(h_m)
        u = np.asarray(u_m_s)
        cos_t = math.cos(math.radians(theta_deg))
        if convention == "paper":
            fr = u / np.sqrt(GRAVITY_M_S2 * h)
        elif convention == "gray-edwards":
            fr = u / np.sqrt(GRAVITY_M_S2 * h * cos_t)
        else:
            raise PhysicsDomainError(f"convention={convention!r} is not one of {_CONVENTIONS}")
        t1, t2 = math.tan(math.radians(self.delta1_deg)), math.tan(math.radians(self.delta2_deg))
        return t1 + (t2 - t1) / (1.0 + self.beta * h / (self.L_m * (fr + self.gamma)))

    def to_dict(self) -> dict[str, Any]:
        """The material as a plain dict (the keys of a ``[flow.material]`` TOML table)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


GLASS_BEADS = Material(
    name="glass-beads", d_m=0.5e-3, L_over_d=1.65, delta1_deg=20.90, delta2_deg=32.76,
    beta=0.136, gamma=0.0, la_over_d=7.40, delta3_deg=22.2,
)
"""Glass beads, d = 0.5 mm (Forterre & Pouliquen 2003, figures 3-4 and eq. 4.18).

``delta3_deg = 22.2``: the static-branch angle of mu_start(h) (the h_start curve), taken 1.3 deg above
delta1 as Pouliquen & Forterre (2002, JFM 453) report for their 0.5 mm glass beads (delta3 = 22.2 deg
with delta1 = 21 deg; value as recalled, not re-checked against that paper here). ``kappa = 1e-3`` is
their interpolation exponent.
"""

SAND = Material(
    name="sand", d_m=0.8e-3, L_over_d=2.03, delta1_deg=27.0, delta2_deg=43.4,
    beta=0.65, gamma=0.77, la_over_d=1.82, delta3_deg=28.8,
    fr_min=0.25 * math.sqrt(math.cos(math.radians(35.0))),
)
"""Sand, d = 0.8 mm (Forterre & Pouliquen 2003, figures 3-4 and eq. 6.1).

``fr_min = 0.22627``: the slowest steady flow of this sand, F_min = u/sqrt(g h cos theta) ~ 0.25 at
35 deg ("the smallest Froude number F_min ~ 0.25 that can be achieved in the experiment", §6.1; the
thinnest flow of figure 16 is 3.3 mm, and the velocity law gives 3.20 mm at F = 0.25), written in the
friction law's u/sqrt(g h): 0.25 sqrt(cos 35 deg). The solver's flowing branch ends there, well above
the velocity law's own end at u = 0 (h = gamma h_stop/beta): a slower sand layer decelerates and stops.
The paper gives F_min at 35 deg only; the same u/sqrt(g h) is used at every angle.

``delta3_deg = 28.8``: no measurement exists for this sand; it is an assumption, the beads' offset
scaled by the friction range, delta3 = delta1 + 0.11 (delta2 - delta1). For every h above 0.47 mm
(every sand layer that flows) its mu_start(h) lies below the flowing law's end value, which then sets
the static threshold (a layer at rest starts above the thinnest steady flow): see
:mod:`granchute.chute.friction`. The linear theory (:mod:`granchute.theory`) has no static branch and
accepts sand down to gamma h_stop/beta; the nonlinear solver refuses base flows below F_min.
"""

MATERIALS: dict[str, Material] = {m.name: m for m in (GLASS_BEADS, SAND)}
"""Registry of named materials."""


def get_material(name_or_material: str | Material | Mapping[str, Any]) -> Material:
    """Resolve a material given by name (``"glass-beads"``, ``"sand"``), table or instance."""
    if isinstance(name_or_material, Material):
        return name_or_material
    if isinstance(name_or_material, Mapping):
        return material_from_mapping(name_or_material)
    key = str(name_or_material).strip().lower().replace("_", "-").replace(" ", "-")
    aliases = {"beads": "glass-beads", "glass": "glass-beads", "glassbeads": "glass-beads"}
    key = aliases.get(key, key)
    if key not in MATERIALS:
        raise PhysicsDomainError(
            f"material={name_or_material!r} is unknown: use one of {sorted(MATERIALS)} "
            f"or give a table with keys d_m, L_over_d, delta1_deg, delta2_deg, beta, gamma, la_over_d"
        )
    return MATERIALS[key]


def material_from_mapping(table: Mapping[str, Any]) -> Material:
    """Build a :class:`Material` from a mapping such as a ``[flow.material]`` TOML table.

    Required keys: ``d_m, L_over_d, delta1_deg, delta2_deg, beta, la_over_d``; optional ``name``,
    ``gamma`` (0), ``delta3_deg``, ``kappa``, ``fr_min``, ``nu_factor`` (1). A ``base = "glass-beads"``
    key starts from a preset.
    """
    data = dict(table)
    base = data.pop("base", None)
    known = {f.name for f in fields(Material)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise PhysicsDomainError(f"material table has unknown keys {unknown}; known keys are {sorted(known)}")
    merged: dict[str, Any] = get_material(base).to_dict() if base is not None else {"name": "custom", "gamma": 0.0}
    merged.update(data)
    missing = sorted(k for k in ("d_m", "L_over_d", "delta1_deg", "delta2_deg", "beta", "la_over_d")
                     if k not in merged)
    if missing:
        raise PhysicsDomainError(f"material table misses keys {missing}")
    try:
        return Material(**merged)
    except TypeError as exc:
        raise PhysicsDomainError(f"material table is invalid: {exc}") from exc


def material_from_toml(path: str | Path, table: str = "material") -> Material:
    """Read a user material from table ``table`` of a TOML file (dotted names allowed, e.g. ``flow.material``)."""
    from granchute._fileio import load_toml

    doc: Any = load_toml(path, what="material")
    for part in table.split("."):
        if part not in doc:
            raise PhysicsDomainError(f"{path}: no [{table}] table")
        doc = doc[part]
    return material_from_mapping(doc)
