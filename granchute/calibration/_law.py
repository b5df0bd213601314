"""Beer–Lambert's law I = I0 exp(-h/L_a), its inverse, and the calibration fit of figure 4.

Forterre & Pouliquen (2003), §3.2 and figure 4. Re-exported by :mod:`granchute.calibration`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute._numerics import weighted_least_squares
from granchute.errors import GranchuteError, OptionError, PhysicsDomainError

__all__ = [
    "CALIBRATION_METHODS",
    "Calibration",
    "CalibrationError",
    "CalibrationMethod",
    "fit_calibration",
    "thickness_from_intensity",
    "transmitted_intensity",
]

FloatArray = NDArray[np.float64]

CalibrationMethod = Literal["nonlinear", "log-linear"]
"""Fit of I = I0 exp(-h/L_a): weighted nonlinear least squares, or weighted least squares on ln I."""
CALIBRATION_METHODS: tuple[CalibrationMethod, ...] = ("nonlinear", "log-linear")
_SCATTER_MODELS = ("relative", "none")


class CalibrationError(GranchuteError, ValueError):
    """A calibration cannot be made or used: a bad table, too few layers, a file of another bench."""


# =============================================================================== Beer–Lambert
def _positive(name: str, value: float) -> float:
    """``value`` as a float, or PhysicsDomainError naming ``name`` when it is not positive and finite."""
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise PhysicsDomainError(f"{name}={value!r} must be a positive finite number")
    return v


def transmitted_intensity(h_m: ArrayLike, *, i0: float, la_m: float) -> FloatArray:
    """Light transmitted through a layer of thickness h: I = I0 exp(-h/L_a).

    Forterre & Pouliquen (2003), §3.2 and figure 4.

    Parameters
    ----------
    h_m : array_like
        Layer thickness h >= 0 [m].
    i0 : float, keyword-only
        Intensity with no layer, I0 [any unit: counts, V, ...; the result has the same unit].
    la_m : float, keyword-only
        Attenuation length L_a [m].

    Returns
    -------
    ndarray
        I, same shape as ``h_m``, same unit as ``i0``.

    Examples
    --------
    >>> float(transmitted_intensity(3.7e-3, i0=1000.0, la_m=3.7e-3))  # one attenuation length: I0 / e
    367.87944117144235
    """
    h = np.asarray(h_m, dtype=np.float64)
    if np.any(h < 0) or not np.all(np.isfinite(h)):
        raise PhysicsDomainError("h_m must be finite and >= 0: a layer thickness cannot be negative")
    return _positive("i0", i0) * np.exp(-h / _positive("la_m", la_m))


def thickness_from_intensity(intensity: ArrayLike, *, i0: float, la_m: float) -> FloatArray:
    """Invert Beer–Lambert: h = -L_a ln(I / I0) [m].

    Forterre & Pouliquen (2003), §3.2. The dark offset must be removed from ``intensity`` first.
    For the thickness *variation* δh = -L_a (ln I - <ln I>), which needs neither I0 nor the gain,
    see the signal chain (docs/signal.md).

    Parameters
    ----------
    intensity : array_like
        Transmitted intensity I > 0, dark-subtracted, in the unit of ``i0``.
    i0 : float, keyword-only
        Intensity with no layer.
    la_m : float, keyword-only
        Attenuation length L_a [m].

    Returns
    -------
    ndarray
        h [m]; negative where I > I0 (noise on a bare plate).

    Examples
    --------
    >>> float(thickness_from_intensity(1000.0 / math.e, i0=1000.0, la_m=3.7e-3))
    0.0037
    """
    i = np.asarray(intensity, dtype=np.float64)
    if np.any(~(i > 0)):
        raise PhysicsDomainError("intensity must be > 0 (dark-subtracted) to take its logarithm; "
                                 "check the dark offset and drop dark-clipped samples")
    return -_positive("la_m", la_m) * np.log(i / _positive("i0", i0))


# =============================================================================== calibration
@dataclass(frozen=True, eq=False)
class Calibration:
    """Result of the Beer–Lambert calibration fit (Forterre & Pouliquen 2003, figure 4).

    Attributes
    ----------
    i0 : float
        Fitted intensity with no layer, I0 [unit of the input intensities].
    la_m : float
        Fitted attenuation length L_a [m].
    i0_err, la_err_m : float
        1σ uncertainties of I0 and L_a [same units].
    covariance : ndarray, shape (2, 2)
        Covariance of (I0, L_a), in that order.
    chi2 : float
        Weighted sum of squared residuals.
    dof : int
        Degrees of freedom, n_points - 2.
    n_points : int
        Number of (h, I) pairs.
    method : {"nonlinear", "log-linear"}
        Fit used.
    absolute_sigma : bool
        Whether the final weights were taken as absolute errors (True: given so, or completed by
        the fitted relative scatter) or the covariance was scaled by the reduced chi² (False).
    relative_scatter : float
        The relative scatter r of the points beyond their given errors (``scatter="relative"``),
        or, without errors, the rms relative residual sqrt(chi²/dof).
    by_layer : dict
        When layer labels were given: label -> (L_a, L_a error) [m] of a separate fit of that
        label's points (the paper's static vs flowing collapse check). Labels with fewer than three
        points are left out.
    """

    i0: float
    la_m: float
    i0_err: float
    la_err_m: float
    covariance: FloatArray
    chi2: float
    dof: int
    n_points: int
    method: CalibrationMethod
    absolute_sigma: bool
    relative_scatter: float = 0.0
    by_layer: dict[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def reduced_chi2(self) -> float:
        """chi² / dof (NaN when dof = 0)."""
        return self.chi2 / self.dof if self.dof > 0 else math.nan

    @property
    def correlation(self) -> float:
        """Correlation coefficient of I0 and L_a."""
        return float(self.covariance[0, 1] / math.sqrt(self.covariance[0, 0] * self.covariance[1, 1]))

    def predict(self, h_m: ArrayLike) -> FloatArray:
        """Intensity I0 exp(-h/L_a) of the fitted law at thickness ``h_m`` [m]."""
        return transmitted_intensity(h_m, i0=self.i0, la_m=self.la_m)

    def thickness_m(self, intensity: ArrayLike) -> FloatArray:
        """Thickness -L_a ln(I/I0) [m] of the fitted law (dark-subtracted ``intensity``)."""
        return thickness_from_intensity(intensity, i0=self.i0, la_m=self.la_m)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict (JSON-ready): ``i0, i0_err, la_m, la_err_m, la_mm, covariance, ...``."""
        return {
            "i0": self.i0, "i0_err": self.i0_err, "la_m": self.la_m, "la_err_m": self.la_err_m,
            "la_mm": self.la_m * 1e3, "la_err_mm": self.la_err_m * 1e3,
            "covariance": self.covariance.tolist(), "correlation": self.correlation,
            "chi2": self.chi2, "dof": self.dof, "reduced_chi2": None if self.dof == 0 else self.reduced_chi2,
            "n_points": self.n_points, "method": self.method, "absolute_sigma": self.absolute_sigma,
            "relative_scatter": self.relative_scatter,
            "by_layer": {k: {"la_m": v[0], "la_err_m": v[1]} for k, v in self.by_layer.items()},
        }


class _Points(NamedTuple):
    """Checked calibration points: thickness [m], dark-subtracted intensity, its 1σ errors (or None)."""

    h: FloatArray
    intensity: FloatArray
    sigma: FloatArray | None


class _LawFit(NamedTuple):
    """(I0, L_a), their covariance (unscaled: the weights as absolute errors) and the weighted chi²."""

    i0: float
    la_m: float
    covariance: FloatArray
    chi2: float


def _checked_points(h_m: ArrayLike, intensity: ArrayLike, intensity_err: ArrayLike | None, *, dark: float,
                    method: str, scatter: str, absolute_sigma: bool) -> _Points:
    """The (h, I, σ_I) points with the dark removed, or the first problem of the input as an error."""
    h = np.asarray(h_m, dtype=np.float64).ravel()
    i = np.asarray(intensity, dtype=np.float64).ravel() - float(dark)
    if h.shape != i.shape:
        raise PhysicsDomainError(f"h_m has {h.size} values but intensity has {i.size}; give one intensity per layer")
    if h.size < 3:
        raise PhysicsDomainError(f"{h.size} calibration points: need at least 3 (h, I) pairs to fit I0, L_a "
                                 f"and estimate their errors")
    if not (np.all(np.isfinite(h)) and np.all(np.isfinite(i))):
        raise PhysicsDomainError("h_m and intensity must be finite; drop the NaN points")
    if np.any(i <= 0):
        k = int(np.flatnonzero(i <= 0)[0])
        raise PhysicsDomainError(f"intensity[{k}]={i[k] + dark:g} is <= dark={dark:g}: the layer h_m={h[k]:g} "
                                 f"is too thick for this gain, or the dark offset is wrong; drop the point")
    if np.ptp(h) <= 0:
        raise PhysicsDomainError("all calibration layers have the same thickness; use several thicknesses")
    sig: FloatArray | None = None
    if intensity_err is None:
        if absolute_sigma:
            raise OptionError("absolute_sigma=True needs intensity_err: give the 1-sigma errors of the intensities")
    else:
        sig = np.broadcast_to(np.asarray(intensity_err, dtype=np.float64), i.shape).astype(np.float64)
        if not np.all(np.isfinite(sig) & (sig > 0)):
            raise PhysicsDomainError("intensity_err must be finite and > 0")
    if method not in CALIBRATION_METHODS:
        raise OptionError(f"method={method!r} is not one of {CALIBRATION_METHODS}")
    if scatter not in _SCATTER_MODELS:
        raise OptionError(f"scatter={scatter!r} is not one of {_SCATTER_MODELS}")
    return _Points(h, i, sig)


def _log_line(h: FloatArray, log_i: FloatArray, rel: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """Weighted line ln I = a + b h with 1σ errors ``rel`` of ln I: (a, b), their unscaled covariance, chi²."""
    fit = weighted_least_squares(np.column_stack([np.ones_like(h), h]), log_i, sigma=rel, scale="absolute")
    return fit.coefficients, fit.covariance, fit.chi2


def _relative_scatter(h: FloatArray, i: FloatArray, rel: FloatArray, dof: int) -> float:
    """Extra relative scatter r, added to ``rel`` in quadrature, that makes the log-linear chi² equal dof.

    Lamp drift between points and errors of the thickness measurement both scatter I in proportion
    to I. Zero when the given errors already explain the scatter.
    """
    log_i = np.log(i)

    return _root_of_excess(lambda r: _log_line(h, log_i, np.sqrt(rel**2 + r * r))[2] - dof)


def _root_of_excess(excess: Callable[[float], float]) -> float:
    """The extra scatter r >= 0 where ``excess(r)`` (chi² minus its degrees of freedom, falling in r) is 0.

    Zero when the given errors already explain the scatter; else bracketed from 1e-3 upwards (to 10,
    a relative scatter no calibration has) and found by Brent's method.
    """
    if excess(0.0) <= 0:
        return 0.0
    from scipy.optimize import brentq

    hi_r = 1e-3
    while excess(hi_r) > 0 and hi_r < 10:
        hi_r *= 4
    return float(brentq(excess, 0.0, hi_r, xtol=1e-12, rtol=1e-10))


def _log_linear_fit(h: FloatArray, i: FloatArray, rel: FloatArray) -> _LawFit:
    """Weighted least squares on ln I = ln I0 - h / L_a, weights 1 / (σ_I / I)², propagated to (I0, L_a)."""
    coef, cov_ab, chi2 = _log_line(h, np.log(i), rel)
    a, b = float(coef[0]), float(coef[1])
    if not b < 0:
        raise PhysicsDomainError(f"the fitted slope d ln I / dh = {b:g} /m is not negative: the light does not "
                                 f"decrease with thickness; check the h_m and intensity pairing")
    i0, la = math.exp(a), -1.0 / b
    jacobian = np.array([[i0, 0.0], [0.0, 1.0 / b**2]])  # d(I0, L_a) / d(a, b)
    return _LawFit(i0, la, jacobian @ cov_ab @ jacobian.T, chi2)


def _nonlinear_fit(h: FloatArray, i: FloatArray, sigma: FloatArray, start: _LawFit) -> _LawFit:
    """Levenberg–Marquardt fit of I = I0 exp(-h/L_a) with 1σ errors ``sigma``, started at ``start``."""
    from scipy.optimize import curve_fit

    def model(hh: FloatArray, i0_: float, la_: float) -> FloatArray:
        return i0_ * np.exp(-hh / la_)

    popt, pcov, info, _msg, ier = curve_fit(model, h, i, p0=[start.i0, start.la_m], sigma=sigma,
                                            absolute_sigma=True, full_output=True)
    if ier not in (1, 2, 3, 4) or not np.all(np.isfinite(pcov)):
        raise PhysicsDomainError("the nonlinear calibration fit did not converge; try method='log-linear'")
    return _LawFit(float(popt[0]), float(popt[1]), np.asarray(pcov, dtype=np.float64),
                   float(np.sum((info["fvec"]) ** 2)))


def _fits_by_layer(points: _Points, layer: Sequence[str], *, method: CalibrationMethod, absolute_sigma: bool,
                   scatter: Literal["relative", "none"]) -> dict[str, tuple[float, float]]:
    """label -> (L_a, its error) [m] of a separate fit of each label with three or more distinct points."""
    h, sig = points.h, points.sigma
    labels = np.asarray(list(layer), dtype=object)
    if labels.size != h.size:
        raise PhysicsDomainError(f"layer has {labels.size} labels for {h.size} points")
    by_layer: dict[str, tuple[float, float]] = {}
    for lab in dict.fromkeys(labels.tolist()):
        m = labels == lab
        if np.count_nonzero(m) >= 3 and np.ptp(h[m]) > 0:
            sub = fit_calibration(h[m], points.intensity[m], intensity_err=None if sig is None else sig[m],
                                  method=method, absolute_sigma=absolute_sigma, scatter=scatter)
            by_layer[str(lab)] = (sub.la_m, sub.la_err_m)
    return by_layer


def fit_calibration(h_m: ArrayLike, intensity: ArrayLike, *, intensity_err: ArrayLike | None = None,
                    dark: float = 0.0, method: CalibrationMethod = "nonlinear",
                    absolute_sigma: bool = False, scatter: Literal["relative", "none"] = "relative",
                    layer: Sequence[str] | None = None) -> Calibration:
    """Fit I = I0 exp(-h/L_a) to (h, I) pairs, with the covariance of (I0, L_a).

    The procedure of Forterre & Pouliquen (2003), figure 4: the mean light through uniform layers
    of known thickness, at rest (static) and flowing, is fitted by one exponential.

    Parameters
    ----------
    h_m : array_like, shape (n,)
        Layer thicknesses [m], measured independently.
    intensity : array_like, shape (n,)
        Mean detector output through each layer [counts or V].
    intensity_err : array_like, shape (n,), optional
        1σ errors of ``intensity`` (e.g. standard errors of the means). Without them, a constant
        *relative* error is assumed (weights I², i.e. equal weights on ln I) and the covariance is
        scaled by the reduced chi².
    dark : float, keyword-only
        Dark offset subtracted from ``intensity`` first [same unit].
    method : {"nonlinear", "log-linear"}, keyword-only
        ``"nonlinear"``: weighted least squares on I (Levenberg–Marquardt, started from the
        log-linear fit). ``"log-linear"``: weighted least squares on ln I with weights (I/σ_I)²
        (first-order error propagation); unbiased to O(σ²/I²).
    absolute_sigma : bool, keyword-only
        If True, ``intensity_err`` are taken as the whole 1σ errors. If False (default), the
        points may scatter more than their errors say (lamp drift between points, errors of the
        independent thickness measurement): see ``scatter``.
    scatter : {"relative", "none"}, keyword-only
        With ``intensity_err`` and ``absolute_sigma=False``: ``"relative"`` (default) adds in
        quadrature an extra scatter proportional to I (drift and thickness errors both are), of
        the relative size r that makes chi² equal its degrees of freedom (r = 0 when the errors
        already explain the scatter), and reports r as ``relative_scatter``; ``"none"`` keeps
        the weights and scales the covariance by the reduced chi².
    layer : sequence of str, optional
        A label per point, e.g. ``"static"`` / ``"flowing"``; each label with three or more points
        is also fitted alone and reported in :attr:`Calibration.by_layer`.

    Returns
    -------
    Calibration
        I0, L_a, their errors and covariance, chi² and dof.

    Raises
    ------
    PhysicsDomainError
        For fewer than three points, mismatched lengths, non-positive intensities after the dark
        subtraction, a single thickness, or a fit giving L_a <= 0 (light growing with thickness).
    OptionError
        For an unknown ``method`` or ``scatter``, or ``absolute_sigma=True`` without ``intensity_err``.

    Examples
    --------
    >>> h = np.array([1e-3, 2e-3, 4e-3, 6e-3])
    >>> cal = fit_calibration(h, transmitted_intensity(h, i0=2000.0, la_m=3.7e-3))
    >>> round(cal.la_m * 1e3, 6), round(cal.i0, 6)
    (3.7, 2000.0)
    """
    points = _checked_points(h_m, intensity, intensity_err, dark=dark, method=method, scatter=scatter,
                             absolute_sigma=absolute_sigma)
    h, i, sig = points
    rel = np.ones_like(i) if sig is None else sig / i  # without errors: a constant relative error
    dof = h.size - 2
    r_scatter = 0.0
    if sig is not None and not absolute_sigma and scatter == "relative" and dof > 0:
        r_scatter = _relative_scatter(h, i, rel, dof)
        rel = np.sqrt(rel**2 + r_scatter**2)
        sig = rel * i
        absolute_sigma = True
    law = _log_linear_fit(h, i, rel)
    if method == "nonlinear":
        law = _nonlinear_fit(h, i, sig if sig is not None else i, law)  # no errors: constant relative error
    if law.la_m <= 0:
        raise PhysicsDomainError(f"fitted L_a={law.la_m:g} m is not positive; check the data")
    cov = law.covariance
    if not absolute_sigma and dof > 0:
        cov = cov * (law.chi2 / dof)
        if sig is None:
            r_scatter = math.sqrt(law.chi2 / dof)
    by_layer = ({} if layer is None else
                _fits_by_layer(_Points(h, i, sig), layer, method=method, absolute_sigma=absolute_sigma,
                               scatter=scatter))
    return Calibration(i0=law.i0, la_m=law.la_m, i0_err=math.sqrt(cov[0, 0]), la_err_m=math.sqrt(cov[1, 1]),
                       covariance=cov, chi2=law.chi2, dof=dof, n_points=int(h.size), method=method,
                       absolute_sigma=absolute_sigma, relative_scatter=r_scatter, by_layer=by_layer)
