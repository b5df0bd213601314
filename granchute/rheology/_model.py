"""The viscous depth-averaged model evaluated at the observations, and the covariance of their errors.

The model is granchute's linear theory (:mod:`granchute.theory`): the cutoff f_c in closed form
(docs/physics.md, "Cutoff"), sigma(f) and v_phi(f) on the followed branch of the viscous dispersion
relation (Forterre & Pouliquen 2003, eq. 4.12, with Gray & Edwards' 2014 term), for a material whose
``nu_factor`` and ``beta`` and a flow whose ``alpha`` are the fit's parameters.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from granchute import theory
from granchute.materials import Material
from granchute.rheology._data import Observations

__all__ = ["DEFAULTS", "PARAMETERS", "ObservationModel"]

FloatArray = NDArray[np.float64]

PARAMETERS = ("nu_factor", "alpha", "beta")
"""The parameters :func:`granchute.rheology.fit_rheology` can fit."""

DEFAULTS = {"nu_factor": 1.0, "alpha": 1.0}
"""The model's defaults: Gray & Edwards' nu (factor 1) and a plug flow (alpha = 1); beta is the material's."""

BOUNDS = {"nu_factor": (1e-3, 1e3), "alpha": (1.0, 3.0), "beta": (1e-3, 10.0)}
"""Physical ranges: nu > 0, alpha = <u^2>/<u>^2 >= 1, beta > 0."""


class ObservationModel:
    """The model's prediction of every observed number, grouped by flow (one base state per flow).

    Parameters
    ----------
    obs : Observations
        The data.
    material : Material
        The material; ``nu_factor`` and ``beta`` are replaced by the parameters' values.
    """

    def __init__(self, obs: Observations, material: Material) -> None:
        t = obs.table
        self.material = material
        self.kind = t["kind"].to_numpy(str)
        self.theta = t["theta_deg"].to_numpy(float)
        self.froude = t["froude"].to_numpy(float)
        self.h = t["h_m"].to_numpy(float)
        self.u = t["velocity_m_s"].to_numpy(float)
        self.freq = t["frequency_hz"].to_numpy(float)
        self.value = t["value"].to_numpy(float)
        self.err = t["err"].to_numpy(float)
        self.measured_state = ~np.isfinite(self.froude)
        keys = [(th, F, h, u) if ms else (th, F) for th, F, h, u, ms in
                zip(self.theta, self.froude, self.h, self.u, self.measured_state, strict=True)]
        groups: dict[tuple[float, ...], list[int]] = {}
        for i, k in enumerate(keys):
            groups.setdefault(k, []).append(i)
        self.groups = [np.asarray(g) for g in groups.values()]
        # the flow's input errors: froude (velocity-law rows) or h and u (measured base states)
        self.x_err = {"froude": t["froude_err"].to_numpy(float), "h_m": t["h_err_m"].to_numpy(float),
                      "velocity_m_s": t["velocity_err_m_s"].to_numpy(float)}

    def _state(self, i: int, mat: Material, alpha: float, shift: Mapping[str, float]) -> theory.FlowState:
        th = float(self.theta[i])
        if self.measured_state[i]:
            return theory.flow_state(mat, th, h_m=float(self.h[i]) + shift.get("h_m", 0.0),
                                     u_m_s=float(self.u[i]) + shift.get("velocity_m_s", 0.0), alpha=alpha)
        return theory.flow_state(mat, th, froude=float(self.froude[i]) + shift.get("froude", 0.0), alpha=alpha)

    def material_for(self, values: Mapping[str, float]) -> Material:
        """The material with the parameters' ``nu_factor`` and ``beta``."""
        return dataclasses.replace(self.material, nu_factor=float(values["nu_factor"]), beta=float(values["beta"]))

    def _predict_group(self, g: NDArray[np.intp], mat: Material, alpha: float,
                       shift: Mapping[str, float]) -> FloatArray:
        st = self._state(int(g[0]), mat, alpha, shift)
        out = np.empty(g.size)
        is_cut = self.kind[g] == "cutoff"
        if np.any(is_cut):
            fc = theory.cutoff_frequency_hz(st)
            out[is_cut] = 0.0 if fc is None else fc  # a stable flow: the neutral curve is at f_c = 0
        if not np.all(is_cut):
            rest = g[~is_cut]
            curve = theory.dispersion(st, self.freq[rest])
            out[~is_cut] = np.where(self.kind[rest] == "sigma", curve.sigma_per_m, curve.phase_velocity_m_s)
        return out

    def predict(self, values: Mapping[str, float]) -> FloatArray:
        """The model's value of every observation [Hz, 1/m or m/s] for parameter ``values``."""
        mat = self.material_for(values)
        out = np.empty(self.value.size)
        for g in self.groups:
            out[g] = self._predict_group(g, mat, float(values["alpha"]), {})
        return out

    def covariance(self, values: Mapping[str, float]) -> FloatArray:
        """Covariance of the observations: their own errors plus the flow's, propagated (effective variance).

        A flow's error in F (or in h and u) moves every number measured on that flow together, so
        C = diag(err^2) + sum over flows and inputs x of g g^T err_x^2, with g = d(model)/dx by central
        differences (docs/rheology.md, "Error model").
        """
        C = np.diag(self.err**2)
        mat = self.material_for(values)
        alpha = float(values["alpha"])
        for g in self.groups:
            i0 = int(g[0])
            names = ("h_m", "velocity_m_s") if self.measured_state[i0] else ("froude",)
            for name in names:
                ex = float(self.x_err[name][i0])
                if ex <= 0:
                    continue
                x0 = {"h_m": self.h, "velocity_m_s": self.u, "froude": self.froude}[name][i0]
                step = 1e-4 * abs(float(x0))
                hi = self._predict_group(g, mat, alpha, {name: step})
                lo = self._predict_group(g, mat, alpha, {name: -step})
                grad = (hi - lo) / (2.0 * step)
                C[np.ix_(g, g)] += np.outer(grad, grad) * ex * ex
        return C

    def flow_error_share(self, C: FloatArray) -> FloatArray:
        """Fraction of each observation's variance that comes from the flow's input errors."""
        own = self.err**2
        tot = np.diag(C)
        return np.where(tot > 0, 1.0 - own / tot, 0.0)


def whitener(C: FloatArray) -> FloatArray:
    """L^-1 with C = L L^T (Cholesky): r_w = L^-1 r has unit covariance."""
    L = np.linalg.cholesky(C)
    return np.asarray(np.linalg.inv(L), dtype=np.float64)


def finite_or_none(x: float) -> float | None:
    """A float, or None where it is not finite."""
    return float(x) if math.isfinite(x) else None
