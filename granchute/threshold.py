"""Stability threshold from measured dispersion relations: cutoff frequency, neutral curves, extrapolation.

The paper's procedure (Forterre & Pouliquen 2003, §5.2):

1. at each thickness h (Froude number F), the cutoff frequency f_c is where the measured spatial
   growth rate sigma(f) changes sign (figure 11);
2. the neutral curve f_c(h) (figure 12) or f_c(F) (figure 14) is fitted by a polynomial in f_c:
   h = a + b f_c + c f_c^2 (``"quadratic"``) or h = a + c f_c^2 (``"even"``, figure 12 dashed);
   F = a + b f_c^2 (``"even"``, figure 14);
3. the fit is extrapolated to f_c -> 0: the intercept a is the threshold h_c (or F_c).

Near the threshold f_c^2 grows linearly with F - F_c (the viscous cutoff of the linear theory,
docs/physics.md), which is why the even form extrapolates best; the campaign reports it as
``critical_froude`` / ``critical_thickness_m`` and the others beside it.

This module is on the analysis side: it works on measured numbers (arrays or the columns
``frequency_hz``, ``sigma_per_m``, ``sigma_err_per_m`` of a dispersion table) and never imports
the simulator. Theory curves are handed in by the caller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from granchute._numerics import LinearFit, weighted_least_squares
from granchute.errors import OptionError, ThresholdError

__all__ = [
    "NEUTRAL_FORMS",
    "Cutoff",
    "NeutralFit",
    "NeutralForm",
    "Threshold",
    "ThresholdError",
    "cutoff_frequency",
    "extrapolate_threshold",
    "fit_neutral_curve",
    "thresholds_frame",
]

NeutralForm = Literal["quadratic", "even", "even-quartic"]
NEUTRAL_FORMS: tuple[NeutralForm, ...] = ("even", "quadratic", "even-quartic")
"""``"even"``: y = a + c f_c^2 (figures 12 dashed and 14); ``"quadratic"``: y = a + b f_c + c f_c^2 (figure 12);
``"even-quartic"``: y = a + c f_c^2 + e f_c^4, the next term of the even series, used to estimate the
truncation error of the even fit."""

CutoffMethod = Literal["local-quadratic", "linear"]
CUTOFF_METHODS: tuple[CutoffMethod, ...] = ("local-quadratic", "linear")


# ============================================================================ weighted least squares
def _linear_fit(design: NDArray[np.float64], y: NDArray[np.float64], sigma: NDArray[np.float64] | None) -> LinearFit:
    """Weighted linear least squares with the threshold's error model.

    With errors given, the covariance is (A^T W A)^-1 (errors taken as absolute), inflated by the
    Birge ratio chi^2/dof only when chi^2 is improbably large (p < 0.01): the scatter then says the
    errors were underestimated or the model misfits. Without errors, the covariance is estimated
    from the residual scatter.
    """
    return weighted_least_squares(design, y, sigma=sigma,
                                  scale="residual" if sigma is None else "birge-if-improbable")


# ============================================================================ cutoff frequency
@dataclass(frozen=True)
class Cutoff:
    """Cutoff frequency where the measured sigma(f) crosses zero.

    Attributes
    ----------
    frequency_hz : float or None
        f_c [Hz]; None when sigma does not cross zero from positive to negative in the data.
    frequency_err_hz : float or None
        1-sigma uncertainty of f_c [Hz], propagated from the errors of sigma.
    method : str
        ``"local-quadratic"`` or ``"linear"``.
    n_points : int
        Number of (f, sigma) points used.
    reason : str or None
        Why f_c is None (stable at every frequency, or unstable up to the highest frequency).
    """

    frequency_hz: float | None
    frequency_err_hz: float | None
    method: str
    n_points: int
    reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain dict with unit-suffixed keys."""
        return {"cutoff_frequency_hz": self.frequency_hz, "cutoff_frequency_err_hz": self.frequency_err_hz,
                "cutoff_method": self.method, "cutoff_n_points": self.n_points, "cutoff_reason": self.reason}


def cutoff_frequency(frequency_hz: ArrayLike, sigma_per_m: ArrayLike, sigma_err_per_m: ArrayLike | None = None,
                     *, method: CutoffMethod = "local-quadratic", n_local: int = 4) -> Cutoff:
    """Cutoff frequency f_c: the zero of sigma(f), with its uncertainty (paper figure 11).

    Parameters
    ----------
    frequency_hz : array_like, shape (n,)
        Forcing frequencies [Hz] (any order; NaN sigma entries are dropped).
    sigma_per_m : array_like, shape (n,)
        Measured spatial growth rates [1/m].
    sigma_err_per_m : array_like, shape (n,), optional
        Their 1-sigma errors [1/m]; without them the scatter about the local fit is used.
    method : {"local-quadratic", "linear"}, keyword-only
        ``"local-quadratic"`` fits sigma = p0 + p1 f + p2 f^2 by weighted least squares to the
        ``n_local`` points nearest the sign change (at least two on each side when available) and
        takes its root in the bracket; ``"linear"`` interpolates between the two bracketing points.
    n_local : int, keyword-only
        Points used by the local fit (3 to n).

    Returns
    -------
    Cutoff
        The root and its delta-method 1-sigma error var(f_c) = g^T C g / (dsigma/df)^2, where g is
        the gradient of the fitted sigma(f_c) in its parameters and C their covariance.
    """
    if method not in CUTOFF_METHODS:
        raise OptionError(f"method={method!r} is not one of {CUTOFF_METHODS}")
    f = np.asarray(frequency_hz, dtype=np.float64)
    s = np.asarray(sigma_per_m, dtype=np.float64)
    e = None if sigma_err_per_m is None else np.asarray(sigma_err_per_m, dtype=np.float64)
    ok = np.isfinite(f) & np.isfinite(s) & (np.ones_like(f, dtype=bool) if e is None else np.isfinite(e) & (e > 0))
    f, s = f[ok], s[ok]
    e = None if e is None else e[ok]
    order = np.argsort(f)
    f, s = f[order], s[order]
    e = None if e is None else e[order]
    n = f.size
    if n < 2:
        return Cutoff(None, None, method, n, reason=f"only {n} usable (f, sigma) points")
    down = np.flatnonzero((s[:-1] > 0) & (s[1:] <= 0))
    if down.size == 0:
        why = ("sigma < 0 at every frequency: the flow is stable (below threshold)" if np.all(s <= 0)
               else "sigma > 0 up to the highest frequency: the cutoff lies above the measured range"
               if s[-1] > 0 else "sigma does not cross zero from positive to negative")
        return Cutoff(None, None, method, n, reason=why)
    i = int(down[-1])  # last downward crossing: noise near zero at low f is not the cutoff
    f_lo, f_hi = f[i], f[i + 1]
    if method == "linear" or n < 3:
        t = s[i] / (s[i] - s[i + 1])
        fc = f_lo + t * (f_hi - f_lo)
        if e is None:
            return Cutoff(float(fc), None, "linear", 2)
        dfc_ds0 = (f_hi - f_lo) * (-s[i + 1]) / (s[i] - s[i + 1]) ** 2
        dfc_ds1 = (f_hi - f_lo) * s[i] / (s[i] - s[i + 1]) ** 2
        err = math.hypot(dfc_ds0 * e[i], dfc_ds1 * e[i + 1])
        return Cutoff(float(fc), float(err), "linear", 2)
    m = int(min(max(n_local, 3), n))
    # choose m points around the bracket, balanced on both sides
    lo = max(0, min(i + 1 - m // 2, n - m))
    idx = np.arange(lo, lo + m)
    fl, sl = f[idx], s[idx]
    el = None if e is None else e[idx]
    x0 = 0.5 * (f_lo + f_hi)
    scale = max(f_hi - f_lo, 1e-12)
    u = (fl - x0) / scale
    design = np.vstack([np.ones_like(u), u, u * u]).T
    local = _linear_fit(design, sl, el)
    cov = local.covariance
    p0, p1, p2 = local.coefficients
    roots = np.roots([p2, p1, p0]) if abs(p2) > 1e-14 * (abs(p1) + abs(p0)) else np.array([-p0 / p1])
    roots = roots[np.isreal(roots)].real
    ub = ((f_lo - x0) / scale, (f_hi - x0) / scale)
    inside = roots[(roots >= ub[0] - 1e-9) & (roots <= ub[1] + 1e-9)]
    if inside.size == 0:  # the local fit misses the bracket: fall back to interpolation
        return cutoff_frequency(f, s, e, method="linear")
    ur = float(inside[np.argmin(np.abs(inside))])
    slope = p1 + 2 * p2 * ur
    g = np.array([1.0, ur, ur * ur])
    var_s = float(g @ cov @ g)
    fc_err = float(math.sqrt(var_s) / abs(slope) * scale) if np.isfinite(var_s) and slope != 0 else None
    return Cutoff(float(x0 + ur * scale), fc_err, "local-quadratic", m)


# ============================================================================ neutral curve
@dataclass(frozen=True, eq=False)
class NeutralFit:
    """A fit of the neutral curve y(f_c) and its extrapolation to f_c = 0.

    Attributes
    ----------
    form : {"even", "quadratic"}
        ``"even"``: y = a + c f_c^2; ``"quadratic"``: y = a + b f_c + c f_c^2.
    coefficients : ndarray
        (a, c) or (a, b, c); units of y, y/Hz, y/Hz^2.
    covariance : ndarray
        Their covariance (Birge-inflated when chi^2 is improbably large, p < 0.01).
    intercept, intercept_err : float
        a and its 1-sigma error: the extrapolated threshold (h_c [m] or F_c).
    chi2 : float
        Weighted chi^2 of the fit (effective variance).
    dof : int
        Degrees of freedom.
    """

    form: NeutralForm
    coefficients: NDArray[np.float64]
    covariance: NDArray[np.float64]
    intercept: float
    intercept_err: float
    chi2: float
    dof: int

    def predict(self, cutoff_hz: ArrayLike) -> NDArray[np.float64]:
        """y at the given cutoff frequencies [Hz]."""
        f = np.asarray(cutoff_hz, dtype=np.float64)
        return _design(f, self.form) @ self.coefficients

    def to_dict(self) -> dict[str, Any]:
        """Plain dict: form, coefficients, their errors, intercept, chi2, dof."""
        return {"form": self.form, "coefficients": self.coefficients.tolist(),
                "coefficient_errors": np.sqrt(np.diag(self.covariance)).tolist(),
                "intercept": self.intercept, "intercept_err": self.intercept_err, "chi2": self.chi2, "dof": self.dof}


def _design(f: NDArray[np.float64], form: NeutralForm) -> NDArray[np.float64]:
    if form == "even":
        return np.vstack([np.ones_like(f), f * f]).T
    if form == "quadratic":
        return np.vstack([np.ones_like(f), f, f * f]).T
    if form == "even-quartic":
        return np.vstack([np.ones_like(f), f * f, f**4]).T
    raise OptionError(f"form={form!r} is not one of {NEUTRAL_FORMS}")


def _design_slope(f: NDArray[np.float64], coef: NDArray[np.float64], form: NeutralForm) -> NDArray[np.float64]:
    if form == "even":
        return 2 * coef[1] * f
    if form == "quadratic":
        return coef[1] + 2 * coef[2] * f
    return 2 * coef[1] * f + 4 * coef[2] * f**3


def fit_neutral_curve(cutoff_hz: ArrayLike, y: ArrayLike, *, cutoff_err_hz: ArrayLike | None = None,
                      y_err: ArrayLike | None = None, form: NeutralForm = "even") -> NeutralFit:
    """Fit y = a + [b f_c] + c f_c^2 to a neutral curve, with errors in both variables (paper eq. fig. 12, 14).

    Parameters
    ----------
    cutoff_hz : array_like, shape (n,)
        Measured cutoff frequencies f_c [Hz].
    y : array_like, shape (n,)
        Thickness h [m] or Froude number F of each run.
    cutoff_err_hz : array_like, optional
        1-sigma errors of f_c [Hz]. They enter by the effective-variance method,
        sigma_eff^2 = sigma_y^2 + (dy/df_c)^2 sigma_f^2, iterated to convergence.
    y_err : array_like, optional
        1-sigma errors of y (default 0).
    form : {"even", "quadratic"}, keyword-only
        Polynomial form.

    Returns
    -------
    NeutralFit
        The intercept a is the threshold extrapolated to f_c -> 0.
    """
    f = np.asarray(cutoff_hz, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64)
    ef = None if cutoff_err_hz is None else np.asarray(cutoff_err_hz, dtype=np.float64)
    ey = np.zeros_like(yy) if y_err is None else np.asarray(y_err, dtype=np.float64)
    A = _design(f, form)
    if f.size < A.shape[1]:
        raise ThresholdError(
            f"the {form} neutral-curve fit needs at least {A.shape[1]} runs with a cutoff, got {f.size}; "
            f"add thicknesses (Froude numbers) above the threshold"
        )
    use_errors = ef is not None or np.any(ey > 0)
    fit = _linear_fit(A, yy, None)
    if use_errors:
        for _ in range(20):  # effective variance: the slope at the current fit carries the errors of f_c
            slope = _design_slope(f, fit.coefficients, form)
            sig2 = ey**2 + (0.0 if ef is None else (slope * ef) ** 2)
            new = _linear_fit(A, yy, np.sqrt(np.maximum(sig2, 1e-300)))
            converged = np.allclose(new.coefficients, fit.coefficients, rtol=1e-12, atol=0)
            fit = new
            if converged:
                break
    coef, cov = fit.coefficients, fit.covariance
    return NeutralFit(form=form, coefficients=coef, covariance=cov, intercept=float(coef[0]),
                      intercept_err=float(math.sqrt(cov[0, 0])) if np.isfinite(cov[0, 0]) else math.nan,
                      chi2=fit.chi2, dof=fit.dof)


# ============================================================================ threshold per angle
@dataclass(frozen=True, eq=False)
class Threshold:
    """The stability threshold at one angle, extrapolated from measured neutral curves.

    Attributes
    ----------
    theta_deg : float
        Inclination [deg].
    critical_froude, critical_froude_err : float or None
        F_c from F = a + b f_c^2 (figure 14) and its 1-sigma error against the truth: the intercept
        a_4 of the fit with the next even term e f_c^4 has no truncation bias to that order, so
        a_2 - truth = (a_2 - a_4) + (a_4 - truth) and the error is sqrt((a_2 - a_4)^2 + err(a_4)^2)
        (never below the even fit's statistical error). With fewer than four flows, the statistical
        error alone, with a warning.
    critical_froude_stat_err, critical_froude_sys_err : float or None
        The even fit's statistical error, and the truncation estimate |a_4 - a_2| (None with fewer
        than four flows).
    critical_thickness_m, critical_thickness_err_m : float or None
        h_c [m] from h = a + c f_c^2 (figure 12, dashed) and its 1-sigma error (same two parts).
    critical_thickness_stat_err_m, critical_thickness_sys_err_m : float or None
        The two parts [m].
    n_runs : int
        Runs (virtual or real experiments) at this angle.
    n_flows : int
        Flows (thicknesses) at this angle; ``n_with_cutoff`` of them had a measured cutoff.
    n_with_cutoff : int
        Flows that entered the fits.
    fits : dict
        Every fit, keyed ``"froude_even"``, ``"froude_quadratic"``, ``"froude_even-quartic"``, and the
        same for ``"thickness_..."`` (those the data allow).
    warnings : list of str
        Why a quantity is missing or weak.
    """

    theta_deg: float
    critical_froude: float | None
    critical_froude_err: float | None
    critical_thickness_m: float | None
    critical_thickness_err_m: float | None
    n_runs: int
    n_flows: int
    n_with_cutoff: int
    critical_froude_stat_err: float | None = None
    critical_froude_sys_err: float | None = None
    critical_thickness_stat_err_m: float | None = None
    critical_thickness_sys_err_m: float | None = None
    fits: dict[str, NeutralFit] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """The ``angles`` entry of ``granchute campaign --json``, plus every fit."""
        keys = ("theta_deg", "critical_froude", "critical_froude_err", "critical_froude_stat_err",
                "critical_froude_sys_err", "critical_thickness_m", "critical_thickness_err_m",
                "critical_thickness_stat_err_m", "critical_thickness_sys_err_m", "n_runs", "n_flows", "n_with_cutoff")
        return {**{k: getattr(self, k) for k in keys}, "fits": {k: v.to_dict() for k, v in self.fits.items()},
                "warnings": list(self.warnings)}


def extrapolate_threshold(theta_deg: float, froude: Sequence[float] | ArrayLike, h_m: Sequence[float] | ArrayLike,
                          cutoff_hz: Sequence[float | None] | ArrayLike,
                          cutoff_err_hz: Sequence[float | None] | ArrayLike | None = None, *,
                          n_runs: int | None = None) -> Threshold:
    """Extrapolate the neutral curves of one angle to f_c -> 0: F_c and h_c with uncertainties.

    Parameters
    ----------
    theta_deg : float
        Inclination [deg].
    froude, h_m : array_like, shape (n,)
        Froude number and thickness [m] of each flow.
    cutoff_hz : array_like, shape (n,)
        Measured cutoff of each flow [Hz]; None/NaN for flows without one (stable ones are dropped).
    cutoff_err_hz : array_like, shape (n,), optional
        1-sigma errors of the cutoffs [Hz].
    n_runs : int, keyword-only
        Number of runs (experiments) behind these flows, for the record (default: one per flow).

    Notes
    -----
    The reported error of each threshold holds the truncation of the even series (see
    :class:`Threshold`): at the campaign's Froude numbers the even fit's own bias is 0.001-0.002 on
    F_c (tests/test_threshold.py), larger than the statistics of 10 s records, so an error bar
    without it would not cover the truth.
    """
    F = np.asarray(froude, dtype=np.float64)
    h = np.asarray(h_m, dtype=np.float64)
    fc = np.array([np.nan if v is None else v for v in np.asarray(cutoff_hz, dtype=object)], dtype=np.float64)
    ef = (None if cutoff_err_hz is None else
          np.array([np.nan if v is None else v for v in np.asarray(cutoff_err_hz, dtype=object)], dtype=np.float64))
    ok = np.isfinite(fc) & np.isfinite(F) & np.isfinite(h)
    warnings = []
    if np.count_nonzero(~ok):
        warnings.append(f"{np.count_nonzero(~ok)} of {F.size} flows have no measured cutoff (stable, or cutoff "
                        f"outside the frequency range) and are left out of the fits")
    if ef is not None:
        no_err = ok & ~np.isfinite(ef)
        if np.any(no_err):
            warnings.append(f"flows at F = {', '.join(f'{v:g}' for v in F[no_err])} have a cutoff but no "
                            f"determined error (flat sigma(f) at the crossing) and are left out of the fits")
        ok &= np.isfinite(ef)
    fits: dict[str, NeutralFit] = {}
    for name, yv in (("froude", F), ("thickness", h)):
        for form in NEUTRAL_FORMS:
            try:
                fits[f"{name}_{form}"] = fit_neutral_curve(fc[ok], yv[ok], form=form,
                                                           cutoff_err_hz=None if ef is None else ef[ok])
            except ThresholdError as exc:
                if form != "even-quartic":
                    warnings.append(f"{name} {form} fit: {exc}")

    def pick(name: str) -> tuple[float | None, float | None, float | None, float | None]:
        fit = fits.get(f"{name}_even")
        if fit is None:
            return None, None, None, None
        stat = fit.intercept_err if math.isfinite(fit.intercept_err) else None
        nxt = fits.get(f"{name}_even-quartic")
        sys = None
        total = None if stat is None else stat
        if nxt is not None and nxt.dof >= 1:
            # a4, the intercept of the fit with the next even term, has no truncation bias to that
            # order: a2 - truth = (a2 - a4) + (a4 - truth), the first part known, the second of size
            # err(a4). A noisy a4 - a2 that happens to cancel the bias cannot shrink the error bar.
            sys = abs(nxt.intercept - fit.intercept)
            if stat is not None and math.isfinite(nxt.intercept_err):
                total = max(stat, math.hypot(nxt.intercept_err, sys))
        else:
            warnings.append(f"{name}: fewer than 4 flows with a cutoff, so the even fit's truncation error is "
                            f"not estimated and its error bar is statistical only")
        return fit.intercept, total, stat, sys

    Fc, Fc_err, Fc_stat, Fc_sys = pick("froude")
    hc, hc_err, hc_stat, hc_sys = pick("thickness")
    return Threshold(theta_deg=float(theta_deg), critical_froude=Fc, critical_froude_err=Fc_err,
                     critical_thickness_m=hc, critical_thickness_err_m=hc_err,
                     n_runs=int(F.size if n_runs is None else n_runs), n_flows=int(F.size),
                     n_with_cutoff=int(np.count_nonzero(ok)), critical_froude_stat_err=Fc_stat,
                     critical_froude_sys_err=Fc_sys, critical_thickness_stat_err_m=hc_stat,
                     critical_thickness_sys_err_m=hc_sys, fits=fits, warnings=warnings)


def thresholds_frame(thresholds: Sequence[Threshold]) -> pd.DataFrame:
    """The measured stability diagram: one row per angle (theta_deg, F_c, h_c and their errors)."""
    rows = [{k: v for k, v in t.to_dict().items() if k not in ("fits", "warnings")} for t in thresholds]
    return pd.DataFrame(rows)
