"""The weighted fit of the model's nu factor, alpha and beta to measured cutoffs and dispersion rows.

The fit minimises chi^2 = r^T C^-1 r, r the data minus the viscous model (:mod:`._model`), C the
data's own errors plus the flow's errors propagated through the model (effective variance, re-evaluated
at the fit until it settles). It reports the covariance from the Jacobian at the minimum, chi^2 and
its p-value, the defaults' goodness of fit, a likelihood-ratio test of each parameter's default, and a
chi^2 profile per parameter (docs/rheology.md).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy import optimize, stats

from granchute._numerics import weighted_least_squares
from granchute.errors import DataQualityWarning, OptionError
from granchute.materials import Material, get_material
from granchute.rheology._data import Observations
from granchute.rheology._model import BOUNDS, DEFAULTS, PARAMETERS, ObservationModel, finite_or_none, whitener

__all__ = ["ParameterProfile", "RheologyFit", "fit_rheology"]

FloatArray = NDArray[np.float64]

CORRELATION_WARN = 0.95
"""|correlation| above which two parameters are reported as nearly degenerate on the data."""

_SEPARATE = {
    frozenset(("nu_factor", "alpha")): "flows closer to the threshold (a wider range of F) or ",
}
"""What separates a pair besides sigma(f) and v_phi(f) (docs/rheology.md, "Degeneracy"). For gamma = 0
the relative change of f_c with alpha depends on F alone and with nu is -1/2 at every angle, so a
second angle at the same F does not separate them. Cutoffs alone fix only beta/nu_factor."""


@dataclass(frozen=True, eq=False)
class ParameterProfile:
    """chi^2 profile of one parameter: the others re-fitted at each value.

    Attributes
    ----------
    name : str
        The parameter.
    values : ndarray, shape (n,)
        Values scanned.
    delta_chi2 : ndarray, shape (n,)
        chi^2 - chi^2_min at each value.
    interval : (float or None, float or None)
        Where delta chi^2 <= 1 (the profile's 1-sigma interval); None on a side where the scan ends
        below 1 (not constrained there).
    """

    name: str
    values: FloatArray
    delta_chi2: FloatArray
    interval: tuple[float | None, float | None]

    @property
    def constrained(self) -> bool:
        """Whether delta chi^2 passes 1 on both sides of the minimum within the scan."""
        return self.interval[0] is not None and self.interval[1] is not None

    def to_dict(self) -> dict[str, Any]:
        """``values``, ``delta_chi2``, ``interval`` and ``constrained``."""
        return {"values": self.values.tolist(), "delta_chi2": self.delta_chi2.tolist(),
                "interval": list(self.interval), "constrained": self.constrained}


@dataclass(frozen=True, eq=False)
class RheologyFit:
    """Result of :func:`fit_rheology`.

    Attributes
    ----------
    names : tuple of str
        The fitted parameters, in order.
    values, errors : dict
        Best value and 1-sigma error of each fitted parameter (None where the data do not fix it).
    fixed : dict
        The values of the parameters held fixed.
    defaults : dict
        The defaults tested: nu_factor 1 (Gray & Edwards), alpha 1, the material's beta.
    covariance, correlation : ndarray, shape (p, p)
        Parameter covariance (errors as given) and correlation matrix.
    chi2 : float
        chi^2 at the minimum.
    dof : int
        Number of data minus number of fitted parameters.
    p_value : float or None
        P(chi^2_dof >= chi2): the fit's goodness (None for dof <= 0).
    chi2_defaults, p_value_defaults : float, float
        chi^2 of the defaults (nothing fitted) and P(chi^2_n >= it): how well the defaults describe
        the data.
    default_tests : dict
        Per fitted parameter: ``delta_chi2`` of its default with the others re-fitted, and the
        likelihood-ratio ``p_value`` P(chi^2_1 >= delta_chi2).
    profiles : dict of ParameterProfile
        chi^2 profile per fitted parameter.
    data : pandas.DataFrame
        The observations with ``model`` (at the fit), ``total_err`` (with the flow's errors) and ``pull``.
    material : Material
        The material with the fitted nu_factor and beta.
    warnings : tuple of str
        What the data do not fix, and what would fix it.
    """

    names: tuple[str, ...]
    values: dict[str, float | None]
    errors: dict[str, float | None]
    fixed: dict[str, float]
    defaults: dict[str, float]
    covariance: FloatArray
    correlation: FloatArray
    chi2: float
    dof: int
    p_value: float | None
    chi2_defaults: float
    p_value_defaults: float
    default_tests: dict[str, dict[str, float]]
    profiles: dict[str, ParameterProfile]
    data: pd.DataFrame
    material: Material
    warnings: tuple[str, ...] = field(default=())

    @property
    def err_scaled(self) -> dict[str, float | None]:
        """Errors scaled by sqrt(chi2/dof) when that exceeds 1 (the scatter says the errors are too small)."""
        s = math.sqrt(self.chi2 / self.dof) if self.dof > 0 else math.nan
        k = max(1.0, s) if math.isfinite(s) else math.nan
        return {n: (None if e is None else finite_or_none(e * k)) for n, e in self.errors.items()}

    def to_dict(self) -> dict[str, Any]:
        """The ``granchute fit-rheology --json`` document (docs/cli.md)."""
        scaled = self.err_scaled
        params = {n: {"value": self.values[n], "err": self.errors[n], "err_scaled": scaled[n],
                      "default": self.defaults[n], **self.default_tests.get(n, {})} for n in self.names}
        corr = {a: {b: finite_or_none(float(self.correlation[i, j])) for j, b in enumerate(self.names)}
                for i, a in enumerate(self.names)}
        data = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}
                for row in self.data.to_dict(orient="records")]
        return {"material": self.material.name, "parameters": params, "fixed": dict(self.fixed),
                "correlation": corr, "chi2": self.chi2, "dof": self.dof, "p_value": self.p_value,
                "chi2_defaults": self.chi2_defaults, "p_value_defaults": self.p_value_defaults,
                "n_data": int(self.data.shape[0]), "n_angles": int(self.data["theta_deg"].nunique()),
                "profile": {n: p.to_dict() for n, p in self.profiles.items()},
                "warnings": list(self.warnings), "data": data}

    def to_frame(self) -> pd.DataFrame:
        """One row per fitted parameter: value, err, err_scaled, default, p_value_default, constrained."""
        scaled = self.err_scaled
        return pd.DataFrame({
            "parameter": list(self.names),
            "value": [self.values[n] for n in self.names],
            "err": [self.errors[n] for n in self.names],
            "err_scaled": [scaled[n] for n in self.names],
            "default": [self.defaults[n] for n in self.names],
            "p_value_default": [self.default_tests.get(n, {}).get("p_value_default") for n in self.names],
            "constrained": [self.profiles[n].constrained for n in self.names],
        })


class _Objective:
    """Whitened residuals as a function of the free parameters, the others fixed."""

    def __init__(self, model: ObservationModel, free: Sequence[str], fixed: Mapping[str, float],
                 W: FloatArray) -> None:
        self.model, self.free, self.fixed, self.W = model, tuple(free), dict(fixed), W

    def values(self, x: FloatArray) -> dict[str, float]:
        return {**self.fixed, **{n: float(v) for n, v in zip(self.free, x, strict=True)}}

    def __call__(self, x: FloatArray) -> FloatArray:
        return np.asarray(self.W @ (self.model.value - self.model.predict(self.values(x))), dtype=np.float64)

    def minimise(self, x0: Sequence[float] | FloatArray) -> tuple[FloatArray, float, FloatArray]:
        """Best free values, chi^2 and the Jacobian of the whitened residuals there."""
        if not self.free:
            r = self(np.zeros(0))
            return np.zeros(0), float(r @ r), np.zeros((r.size, 0))
        lo = np.array([BOUNDS[n][0] for n in self.free])
        hi = np.array([BOUNDS[n][1] for n in self.free])
        x0a = np.clip(np.asarray(x0, dtype=float), lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
        res = optimize.least_squares(self, x0a, bounds=(lo, hi), jac="3-point", x_scale="jac",
                                     xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400)
        return np.asarray(res.x, dtype=float), float(res.fun @ res.fun), np.asarray(res.jac, dtype=float)


def _check_names(fit: Sequence[str]) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(str(n).strip() for n in fit if str(n).strip()))
    bad = [n for n in names if n not in PARAMETERS]
    if bad or not names:
        raise OptionError(f"fit={list(fit)!r}: choose one or more of {list(PARAMETERS)} (e.g. nu_factor,alpha)")
    return names


def _degeneracy(names: tuple[str, ...], J: FloatArray, x: FloatArray) -> tuple[set[str], list[str]]:
    """Parameters the data leave undetermined (a null direction of the scaled Jacobian), with notes."""
    if not names:
        return set(), []
    Js = J * np.where(x != 0, x, 1.0)[None, :]
    _, s, vt = np.linalg.svd(Js, full_matrices=True)
    s_full = np.zeros(len(names))
    s_full[: s.size] = s
    null = s_full <= 1e-7 * max(float(s_full.max(initial=0.0)), 1e-300)
    undetermined = {names[j] for k in np.flatnonzero(null) for j in range(len(names)) if abs(vt[k, j]) > 0.1}
    notes = []
    if undetermined:
        notes.append(f"the data fix only a combination of {sorted(undetermined)}: those values are null; add "
                     f"flows at other Froude numbers, sigma(f) or v_phi(f) rows, or fit fewer parameters")
    return undetermined, notes


def _profile(obj_fit: _Objective, name: str, best: dict[str, float], *, err: float | None,
             chi2_min: float, n_points: int) -> ParameterProfile:
    lo_b, hi_b = BOUNDS[name]
    v0 = best[name]
    if err is not None and math.isfinite(err) and err > 0:
        grid = v0 + err * np.linspace(-3.0, 3.0, n_points)
    else:  # undetermined: a wide scan shows how flat chi^2 is
        grid = v0 * np.geomspace(0.5, 2.0, n_points) if name != "alpha" else np.linspace(1.0, 1.5, n_points)
    grid = np.unique(np.clip(grid, lo_b, hi_b))
    others = [n for n in obj_fit.free if n != name]
    dchi = np.empty(grid.size)
    for i, g in enumerate(grid):
        sub = _Objective(obj_fit.model, others, {**obj_fit.fixed, name: float(g)}, obj_fit.W)
        _, c2, _ = sub.minimise([best[n] for n in others])
        dchi[i] = c2 - chi2_min
    dchi = np.maximum(dchi, 0.0)
    inside = dchi <= 1.0
    lo_v = None if inside[0] and grid[0] > lo_b else _crossing(grid, dchi, left=True)
    hi_v = None if inside[-1] and grid[-1] < hi_b else _crossing(grid, dchi, left=False)
    return ParameterProfile(name=name, values=grid, delta_chi2=dchi, interval=(lo_v, hi_v))


def _crossing(grid: FloatArray, dchi: FloatArray, *, left: bool) -> float | None:
    """Where delta chi^2 crosses 1 on one side of the minimum (linear interpolation)."""
    i_min = int(np.argmin(dchi))
    idx = range(i_min, 0, -1) if left else range(i_min, grid.size - 1)
    for i in idx:
        j = i - 1 if left else i + 1
        if dchi[j] > 1.0 >= dchi[i]:
            return float(grid[i] + (1.0 - dchi[i]) * (grid[j] - grid[i]) / (dchi[j] - dchi[i]))
    return float(grid[0] if left else grid[-1]) if (dchi[0] if left else dchi[-1]) <= 1.0 else None


def _settle(model: ObservationModel, names: tuple[str, ...], fixed: dict[str, float],
            start: dict[str, float], max_iter: int = 6) -> tuple[_Objective, FloatArray, float, FloatArray]:
    """Fit, re-evaluate the effective covariance at the fit, and fit again until the values settle."""
    x = np.array([start[n] for n in names])
    obj = _Objective(model, names, fixed, whitener(model.covariance({**fixed, **start})))
    for _ in range(max_iter):
        x_new, chi2, J = obj.minimise(x)
        step = np.abs(x_new - x)
        x = x_new
        obj = _Objective(model, names, fixed, whitener(model.covariance(obj.values(x))))
        if np.all(step <= 1e-6 * np.maximum(np.abs(x), 1e-3)):
            break
    x, chi2, J = obj.minimise(x)
    return obj, x, chi2, J


def fit_rheology(obs: Observations, *, fit: Sequence[str] = ("nu_factor", "alpha"),
                 material: Material | str | None = None, fixed: Mapping[str, float] | None = None,
                 profile_points: int = 13) -> RheologyFit:
    """Fit nu_factor, alpha and optionally beta of the viscous depth-averaged model to measured data.

    Parameters
    ----------
    obs : Observations
        Measured cutoffs f_c(theta, F) [Hz] and optionally sigma(f) [1/m], v_phi(f) [m/s]
        (:func:`granchute.rheology.read_sources`, :func:`granchute.rheology.paper_29deg`).
    fit : sequence of {"nu_factor", "alpha", "beta"}, keyword-only
        The parameters to fit: ``nu_factor`` multiplies Gray & Edwards' (2014) nu
        (:func:`granchute.theory.viscosity_m32_s`), ``alpha`` is the shape factor <u^2>/<u>^2 of eq. 4.12,
        ``beta`` the velocity law's coefficient (eq. 4.17).
    material : Material or str, optional
        The material (default: the one the data name, else glass beads).
    fixed : mapping, optional
        Values of the parameters not fitted (default: the material's nu_factor and beta, alpha = 1).
    profile_points : int
        Points of each chi^2 profile (+-3 sigma around the minimum).

    Returns
    -------
    RheologyFit

    Notes
    -----
    Each fitted parameter's error is from the covariance (J^T J)^-1 of the whitened residuals at the
    minimum, with the errors as given; :attr:`RheologyFit.err_scaled` scales it when chi^2/dof > 1.
    Parameters the data cannot separate (e.g. alpha and nu_factor from cutoffs at one angle when
    they are degenerate) are reported with a warning, and null where the data fix only a combination.
    """
    names = _check_names(fit)
    if not isinstance(obs, Observations):
        raise OptionError(f"obs={type(obs).__name__} is not Observations: read it with read_sources or paper_29deg")
    mat = get_material(material) if material is not None else (obs.material or get_material("glass-beads"))
    if profile_points < 3:
        raise OptionError(f"profile_points={profile_points} must be >= 3")
    model = ObservationModel(obs, mat)
    defaults = {**DEFAULTS, "beta": mat.beta}
    base = {"nu_factor": mat.nu_factor, "alpha": 1.0, "beta": mat.beta, **dict(fixed or {})}
    bad = sorted(set(base) - set(PARAMETERS))
    if bad:
        raise OptionError(f"fixed has unknown parameters {bad}: use {list(PARAMETERS)}")
    fixed_vals = {n: float(v) for n, v in base.items() if n not in names}
    start = {**base, **{n: defaults[n] for n in names}}
    start["alpha"] = max(start["alpha"], 1.02) if "alpha" in names else start["alpha"]

    C_def = model.covariance(defaults)
    r_def = whitener(C_def) @ (model.value - model.predict(defaults))
    chi2_def = float(r_def @ r_def)
    obj, x, chi2, J = _settle(model, names, fixed_vals, start)
    best = obj.values(x)
    cov = weighted_least_squares(J, np.zeros(J.shape[0])).covariance if names else np.zeros((0, 0))
    undetermined, notes = _degeneracy(names, J, x)
    errs = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(errs, errs)
    values = {n: (None if n in undetermined else float(best[n])) for n in names}
    errors = {n: (None if n in undetermined else float(e)) for n, e in zip(names, errs, strict=True)}
    notes += _notes(names, best, errs=errs, corr=corr, obs=obs, chi2=chi2, dof=len(obs) - len(names),
                    undetermined=undetermined)

    profiles = {n: _profile(obj, n, best, err=errors[n], chi2_min=chi2, n_points=profile_points) for n in names}
    tests = {}
    for n in names:
        others = [m for m in names if m != n]
        sub = _Objective(model, others, {**fixed_vals, n: defaults[n]}, obj.W)
        _, c2, _ = sub.minimise([best[m] for m in others])
        d = max(c2 - chi2, 0.0)
        tests[n] = {"delta_chi2_default": d, "p_value_default": float(stats.chi2.sf(d, 1))}
        if not profiles[n].constrained and n not in undetermined:
            notes.append(f"{n}: chi^2 rises by less than 1 on one side within +-3 sigma: the data hardly "
                         f"constrain it; its error is a local estimate only")
    dof = len(obs) - len(names)
    C_fit = model.covariance(best)
    pred = model.predict(best)
    total = np.sqrt(np.diag(C_fit))
    data = obs.table.assign(model=pred, total_err=total, pull=(model.value - pred) / total)
    for msg in notes:
        warnings.warn(msg, DataQualityWarning, stacklevel=2)
    return RheologyFit(
        names=names, values=values, errors=errors, fixed=fixed_vals, defaults={n: defaults[n] for n in PARAMETERS},
        covariance=cov, correlation=corr, chi2=chi2, dof=dof,
        p_value=float(stats.chi2.sf(chi2, dof)) if dof > 0 else None, chi2_defaults=chi2_def,
        p_value_defaults=float(stats.chi2.sf(chi2_def, len(obs))), default_tests=tests, profiles=profiles,
        data=data, material=model.material_for(best), warnings=tuple(notes + list(obs.notes)),
    )


def _notes(names: tuple[str, ...], best: Mapping[str, float], *, errs: FloatArray, corr: FloatArray,
           obs: Observations, chi2: float, dof: int, undetermined: set[str]) -> list[str]:
    """Warnings a reader needs: near-degenerate pairs, parameters at a bound, a poor fit, too few data."""
    out = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            c = corr[i, j]
            if math.isfinite(c) and abs(c) > CORRELATION_WARN and not ({names[i], names[j]} <= undetermined):
                where = f"at {obs.n_angles} angle" + ("s" if obs.n_angles > 1 else "")
                sep = _SEPARATE.get(frozenset((names[i], names[j])), "")
                out.append(f"{names[i]} and {names[j]} are nearly degenerate {where} (correlation {c:+.3f}): the "
                           f"data fix mainly a combination of them; {sep}sigma(f) and v_phi(f) rows separate them")
    for k, n in enumerate(names):
        lo, hi = BOUNDS[n]
        e = errs[k] if math.isfinite(errs[k]) else 0.0
        tol = max(e, 1e-6 * max(1.0, abs(lo)))
        if n not in undetermined and (best[n] - lo <= tol or hi - best[n] <= tol):
            out.append(f"{n}={best[n]:g} lies within 1 sigma of its physical bound [{lo:g}, {hi:g}]: its error "
                       f"is one-sided; read its chi^2 profile (or fix it: leave it out of --fit)")
    if dof <= 0:
        out.append(f"{len(obs)} data for {len(names)} parameters: no test of the fit (dof={dof}); "
                   f"add measurements or fit fewer parameters")
    elif stats.chi2.sf(chi2, dof) < 0.01:
        out.append(f"chi2={chi2:.3g} for dof={dof} (p < 0.01): the model does not describe the data within their "
                   f"errors; err_scaled (x sqrt(chi2/dof) = {math.sqrt(chi2 / dof):.2f}) is the honest error")
    return out

