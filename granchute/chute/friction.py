"""Basal friction of the nonlinear solver: the flowing law of the material plus a static branch.

Flowing branch (``docs/physics.md``, "Friction"; derived from the velocity law of Forterre & Pouliquen 2003, eq. 6.1):

    mu_dyn(h, Fr) = tan d1 + (tan d2 - tan d1) / (1 + beta h / (L (Fr + gamma))),   Fr = |u| / sqrt(g h),

in the paper's sqrt(g h) convention, so that steady uniform flows satisfy mu_dyn = tan theta exactly as
:meth:`granchute.materials.Material.friction` does.

Static branch (Pouliquen & Forterre 2002, JFM 453, the "flow/no-flow" extension):

    mu_start(h) = tan d3 + (tan d2 - tan d1) exp(-h / L),

the friction a layer at rest can sustain. The flowing law ends at a Froude number Fr*: where the steady
flow of thickness h_stop would have its Froude number, beta - gamma (the velocity law at h = h_stop), or
at the material's slowest steady flow ``fr_min`` when that is larger (clipped at 0). There the flowing
law takes its end value mu_end(h) = mu_dyn(h, Fr*), which is mu_stop(h) = tan d1 + (tan d2 - tan d1)/(1 + h/L),
the inverse of the h_stop law, for beads. A layer at rest holds up to

    mu_s(h) = max(mu_start(h), mu_end(h)),

so that it never needs less friction to stay at rest than the flowing law gives at its slowest. Below
Fr* the friction interpolates between the two (Pouliquen & Forterre 2002):

    mu(h, Fr) = mu_s(h) + (Fr / Fr*)^kappa (mu_end(h) - mu_s(h)),   0 < Fr < Fr*,

nearly flat at mu_end for their kappa = 1e-3: a layer thinner than the one whose steady flow has Fr*
decelerates at fixed friction and stops.

* Glass beads (gamma = 0): Fr* = beta; a layer thinner than h_stop decelerates and stops; a layer at rest
  starts again only above max(h_start, h_stop): the hysteresis of the paper's §2. With d3 = 22.2 deg,
  h_start > h_stop above about 28 deg (29 deg: 0.48 against 0.43 mm); below it h_start < h_stop and
  the layer starts again at h_stop (no hysteresis).
* Sand (gamma = 0.77 > beta = 0.65): the velocity law itself reaches u = 0 at h = gamma h_stop/beta,
  but the paper's sand never flows steadily below F_min ~ 0.25 (§6.1), so Fr* = ``fr_min`` = 0.226
  (h = 3.20 mm at 35 deg, against h_stop = 2.09 mm). Troughs of roll waves thin below that layer and
  stop: surges separated by material at rest (§7). Without ``fr_min`` (a user material), Fr* = 0 and
  the static threshold joins the flowing law at u = 0.

At rest (u = 0) the friction is a Coulomb threshold: the layer stays at rest while |tan theta| <= mu_s(h)
(Bouchut et al. 2003 / Mangeney et al. 2007 treatment; ``docs/solver.md``). The angle d3, exponent kappa and
``fr_min`` are material parameters (:class:`granchute.materials.Material`); when a material leaves
``delta3_deg`` unset, d3 = d1 + 0.11 (d2 - d1) is taken (the beads' offset).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from granchute.chute import _kernels as K
from granchute.errors import PhysicsDomainError
from granchute.materials import GRAVITY_M_S2, Material

__all__ = ["DEFAULT_DELTA3_FRACTION", "FrictionLaw"]

FloatArray = NDArray[np.float64]

DEFAULT_DELTA3_FRACTION = 0.11
"""d3 = d1 + fraction (d2 - d1) when a material has no ``delta3_deg`` (beads: 22.2 deg)."""


@dataclass(frozen=True)
class FrictionLaw:
    """Friction mu(h, |u|) with a static branch, built from a :class:`~granchute.materials.Material`.

    Attributes
    ----------
    tan1, tan2, tan3 : float
        tan d1, tan d2, tan d3.
    fr_min : float
        Smallest Froude number u/sqrt(g h) of a steady flow, when the material has one beyond
        beta - gamma (:attr:`granchute.materials.Material.fr_min`; 0: none).
    L_m : float
        Length L of the h_stop law [m].
    beta, gamma, kappa : float
        Velocity-law coefficients and interpolation exponent.
    static : bool
        Whether the static branch is used (False: the flowing law alone, for comparisons with the
        linear theory and with PyClaw).
    """

    tan1: float
    tan2: float
    tan3: float
    L_m: float
    beta: float
    gamma: float
    kappa: float
    static: bool = True
    fr_min: float = 0.0

    @classmethod
    def from_material(cls, material: Material, *, static: bool = True) -> FrictionLaw:
        """The law of ``material`` (d3 defaults to d1 + 0.11 (d2 - d1) when unset)."""
        d3 = material.delta3_deg
        if d3 is None:
            d3 = material.delta1_deg + DEFAULT_DELTA3_FRACTION * (material.delta2_deg - material.delta1_deg)
        return cls(math.tan(math.radians(material.delta1_deg)), math.tan(math.radians(material.delta2_deg)),
                   math.tan(math.radians(d3)), material.L_m, material.beta, material.gamma, material.kappa,
                   static, material.fr_min or 0.0)

    @property
    def froude_join(self) -> float:
        """Fr* = max(beta - gamma, fr_min, 0), where the flowing law meets the static interpolation."""
        return max(self.beta - self.gamma, self.fr_min, 0.0) if self.static else 0.0

    def check_base_flow(self, h_m: float, u_m_s: float, theta_deg: float, *, material_name: str = "") -> None:
        """Refuse a steady base flow slower than the flowing branch's end Fr* (it would stop).

        Parameters
        ----------
        h_m, u_m_s : float
            Thickness [m] and depth-averaged velocity [m/s] of the base flow.
        theta_deg : float
            Slope [deg], for the Froude number u / sqrt(g h cos theta) the message reports.

        Raises
        ------
        PhysicsDomainError
            If u / sqrt(g h) < Fr* with the static branch on; the message names F, F_min and the way out.
        """
        fr = u_m_s / math.sqrt(GRAVITY_M_S2 * h_m)
        if self.static and fr < self.froude_join * (1.0 - 1e-9):
            c = math.sqrt(math.cos(math.radians(theta_deg)))
            raise PhysicsDomainError(
                f"base flow h={h_m * 1e3:.5g} mm, F={fr / c:.5g} is slower than the slowest steady flow of "
                f"{material_name or 'this material'} (F_min={self.froude_join / c:.5g} at theta={theta_deg:g} deg): "
                f"on the static branch it decelerates and stops; raise F above F_min, or set "
                f"static_branch = false to run the flowing law alone"
            )

    def mu_end(self, h: FloatArray) -> FloatArray:
        """mu_dyn(h, Fr*), the flowing law where it ends (mu_stop(h) for beads; at u = 0 when Fr* = 0)."""
        return K.mu_end(h, self)

    def mu_start(self, h: FloatArray) -> FloatArray:
        """mu_start(h) = tan d3 + (tan d2 - tan d1) exp(-h/L) (Pouliquen & Forterre 2002)."""
        return K.mu_start(h, self)

    def mu_static(self, h: FloatArray) -> FloatArray:
        """Largest friction a layer at rest sustains, mu_s(h) (see the module notes)."""
        return K.mu_static(h, self)

    def trapezoidal_speed(self, h: FloatArray, u: FloatArray, tau: float, tan_t: float) -> FloatArray:
        """Speed after a trapezoidal friction sub-step on the flowing branch, in closed form.

        Solves w = u + tau (tan theta - (mu(h, u) + mu(h, w)) / 2) with the flowing law
        mu = tan d1 + D s / (s + B), s = w / sqrt(g h) + gamma, B = beta h / L, D = tan d2 - tan d1.
        Multiplied by s + B it is the quadratic sqrt(gh) s^2 + (sqrt(gh) B - c + tau D/2) s - c B = 0,
        c = rhs0 - tau tan d1 / 2 + sqrt(gh) gamma, which has exactly one positive root when c > 0
        (:func:`granchute.chute._kernels.trapezoidal_speed`).

        Parameters
        ----------
        h, u : ndarray
            Thickness [m] and speed before the sub-step [m/s] (u > 0 on the flowing branch).
        tau : float
            Sub-step length times g cos theta [m/s].
        tan_t : float
            tan theta.

        Returns
        -------
        ndarray
            The new speed [m/s]; -1 for the caller's bracketed backward-Euler solve where u is not on the
            flowing branch (u <= 0 or u < Fr* sqrt(g h)), where no root is (w <= Fr* sqrt(g h)), or where
            the sub-step is stiff, tau dmu/dw(u) > 2: there the trapezoidal rule's amplification
            (1 - z/2)/(1 + z/2) turns negative and the speed would oscillate; backward Euler is L-stable.
        """
        with np.errstate(divide="ignore", invalid="ignore"):
            return K.trapezoidal_speed(h, u, tau, tan_t, self)

    def mu_and_slope(self, h: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
        """mu(h, w) and d mu / d w [s/m] for speeds w = |u| > 0 [m/s]: the flowing law, and below Fr* the
        static interpolation."""
        sq = np.sqrt(GRAVITY_M_S2 * h)
        fr = w / sq
        mu, dmu = K.flowing_mu_and_slope(h, fr, sq, self)
        if self.froude_join > 0:
            low = fr < self.froude_join
            if np.any(low):
                mu[low], dmu[low] = K.interpolated_mu_and_slope(h[low], fr[low], sq[low], self)
        return mu, dmu
