"""Basal friction of the nonlinear solver: the flowing law of the material plus a static branch.

Flowing branch (REFERENCE §1, derived from the velocity law of Forterre & Pouliquen 2003, eq. 6.1):

    mu_dyn(h, Fr) = tan d1 + (tan d2 - tan d1) / (1 + beta h / (L (Fr + gamma))),   Fr = |u| / sqrt(g h),

in the paper's sqrt(g h) convention, so that steady uniform flows satisfy mu_dyn = tan theta exactly as
:meth:`granchute.materials.Material.friction` does.

Static branch (Pouliquen & Forterre 2002, JFM 453, the "flow/no-flow" extension):

    mu_start(h) = tan d3 + (tan d2 - tan d1) exp(-h / L),

the friction a layer at rest can sustain. The flowing law ends where the steady flow of thickness h_stop
would have its Froude number, Fr* = beta - gamma (the velocity law at h = h_stop), clipped at 0. There
mu_dyn(h, Fr*) = mu_stop(h) = tan d1 + (tan d2 - tan d1)/(1 + h/L), the inverse of the h_stop law. Below
Fr* the friction interpolates between the two branches (Pouliquen & Forterre 2002):

    mu(h, Fr) = mu_start(h) + (Fr / Fr*)^kappa (mu_stop(h) - mu_start(h)),   0 < Fr < Fr*.

* Glass beads (gamma = 0): Fr* = beta; a layer thinner than h_stop decelerates and stops; a layer at rest
  starts again only above h_start (mu_start < tan theta): the hysteresis of the paper's §2.
* Sand (gamma = 0.77 > beta = 0.65): Fr* = 0, the flowing branch reaches u = 0 at h = gamma h_stop/beta
  (mu_dyn(h, 0) = tan theta there), and the static threshold is joined there instead:
  mu_s(h) = max(mu_start(h), mu_dyn(h, 0)), so that a layer at rest never needs less friction than the
  flowing law gives at vanishing speed.

At rest (u = 0) the friction is a Coulomb threshold: the layer stays at rest while |tan theta| <= mu_s(h)
(Bouchut et al. 2003 / Mangeney et al. 2007 treatment, REFERENCE §4). The angle d3 and exponent kappa are
material parameters (:class:`granchute.materials.Material` ``delta3_deg``, ``kappa``); when a material
leaves ``delta3_deg`` unset, d3 = d1 + 0.11 (d2 - d1) is taken (the beads' offset).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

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

    @classmethod
    def from_material(cls, material: Material, *, static: bool = True) -> FrictionLaw:
        """The law of ``material`` (d3 defaults to d1 + 0.11 (d2 - d1) when unset)."""
        d3 = material.delta3_deg
        if d3 is None:
            d3 = material.delta1_deg + DEFAULT_DELTA3_FRACTION * (material.delta2_deg - material.delta1_deg)
        return cls(math.tan(math.radians(material.delta1_deg)), math.tan(math.radians(material.delta2_deg)),
                   math.tan(math.radians(d3)), material.L_m, material.beta, material.gamma, material.kappa,
                   static)

    @property
    def froude_join(self) -> float:
        """Fr* = max(beta - gamma, 0), where the flowing law meets the static interpolation."""
        return max(self.beta - self.gamma, 0.0) if self.static else 0.0

    def mu_start(self, h: FloatArray) -> FloatArray:
        """mu_start(h) = tan d3 + (tan d2 - tan d1) exp(-h/L) (Pouliquen & Forterre 2002)."""
        return self.tan3 + (self.tan2 - self.tan1) * np.exp(-h / self.L_m)

    def mu_static(self, h: FloatArray) -> FloatArray:
        """Largest friction a layer at rest sustains, mu_s(h) (see the module notes)."""
        dyn0 = self.tan1 + (self.tan2 - self.tan1) * self.gamma / (self.gamma + self.beta * h / self.L_m)
        if not self.static:
            return dyn0
        ms = self.mu_start(h)
        return ms if self.froude_join > 0 else np.maximum(ms, dyn0)

    def mu_and_slope(self, h: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
        """mu(h, w) and d mu / d w [s/m] for speeds w = |u| > 0 [m/s]."""
        sq = np.sqrt(GRAVITY_M_S2 * h)
        fr = w / sq
        B = self.beta * h / self.L_m
        D = self.tan2 - self.tan1
        s = fr + self.gamma
        mu = self.tan1 + D * s / (s + B)
        dmu = D * B / (s + B) ** 2 / sq
        fj = self.froude_join
        if fj > 0:
            low = fr < fj
            if np.any(low):
                hl = h[low]
                ms = self.mu_start(hl)
                mstop = self.tan1 + D / (1.0 + hl / self.L_m)
                r = np.maximum(fr[low] / fj, 1e-300)
                rk = r ** self.kappa
                mu[low] = ms + rk * (mstop - ms)
                dmu[low] = self.kappa * rk / r * (mstop - ms) / (fj * sq[low])
        return mu, dmu
