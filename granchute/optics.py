"""Light through a granular layer: Beer–Lambert law, its calibration, and the photodetector model.

The chute is lit from above by a parallel beam; photodetectors below the (transparent) plate see
the light transmitted through the layer (Forterre & Pouliquen 2003, §3.2 and figure 4):

    I = I0 exp(-h / L_a)                                                    (§3.2, figure 4)

with L_a = 7.40 d for glass beads and 1.82 d for sand (:attr:`granchute.materials.Material.la_m`).

This module holds three things:

- the law itself, :func:`transmitted_intensity` and its inverse :func:`thickness_from_intensity`;
- the calibration of figure 4, :func:`fit_calibration`: (I0, L_a) from (h, I) pairs of static and
  flowing layers, with their covariance (:class:`Calibration`);
- the photodetector, :class:`Detector` and :func:`detect`, which turns thickness series
  h(x_p, t) on the flow's time grid into a :class:`~granchute.recording.Recording` of int16 ADC
  counts at 100 kHz, with gain, dark offset, shot and electronic noise, 100 Hz lamp flicker, slow
  lamp drift, quantisation, saturation and dark clipping.

It belongs to the simulator side and imports only :mod:`granchute.recording` and
:mod:`granchute.errors` (and numpy/scipy); the analysis side never imports it.
"""

from __future__ import annotations

import functools
import json
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from fractions import Fraction
from typing import Any, Literal

import numpy as np
from numpy.lib.stride_tricks import as_strided
from numpy.typing import ArrayLike, NDArray

from granchute.errors import DataQualityWarning, PhysicsDomainError, RecordingError
from granchute.recording import Recording

__all__ = [
    "Calibration",
    "Detector",
    "NoiseDistribution",
    "attenuation_length_m",
    "detect",
    "fit_calibration",
    "thickness_from_intensity",
    "transmitted_intensity",
]

FloatArray = NDArray[np.float64]

NoiseDistribution = Literal["quantile-table", "gaussian"]
"""How the detector draws its white noise: ``"quantile-table"`` (Gaussian quantiles looked up by 16-bit
uniforms, fast) or ``"gaussian"`` (numpy's ziggurat normals, about 4x slower)."""

CalibrationMethod = Literal["nonlinear", "log-linear"]
"""Fit of I = I0 exp(-h/L_a): weighted nonlinear least squares, or weighted least squares on ln I."""


# =============================================================================== Beer–Lambert
def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise PhysicsDomainError(f"{name}={value!r} must be a positive finite number")
    return v


def attenuation_length_m(material: Any = None, *, la_m: float | None = None) -> float:
    """The light attenuation length L_a [m], given or taken from a material.

    Parameters
    ----------
    material : Material or str, optional
        A :class:`granchute.materials.Material` (or its name, e.g. ``"glass-beads"``), whose
        ``la_m`` = ``la_over_d * d_m`` is used (7.40 d for beads, 1.82 d for sand; figure 4).
    la_m : float, keyword-only, optional
        L_a [m]; takes precedence over the material.

    Returns
    -------
    float
        L_a [m].

    Raises
    ------
    PhysicsDomainError
        When neither is given, or L_a is not positive.
    """
    if la_m is not None:
        return _positive("la_m", la_m)
    if material is None:
        raise PhysicsDomainError("no attenuation length: give la_m=... [m] or a material (e.g. 'glass-beads')")
    if isinstance(material, str):
        from granchute.materials import get_material  # materials is a leaf module; allowed everywhere

        material = get_material(material)
    return _positive("la_m", material.la_m)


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
    """
    h = np.asarray(h_m, dtype=np.float64)
    if np.any(h < 0) or not np.all(np.isfinite(h)):
        raise PhysicsDomainError("h_m must be finite and >= 0: a layer thickness cannot be negative")
    return _positive("i0", i0) * np.exp(-h / _positive("la_m", la_m))


def thickness_from_intensity(intensity: ArrayLike, *, i0: float, la_m: float) -> FloatArray:
    """Invert Beer–Lambert: h = -L_a ln(I / I0) [m].

    Forterre & Pouliquen (2003), §3.2. The dark offset must be removed from ``intensity`` first.
    For the thickness *variation* δh = -L_a (ln I - <ln I>), which needs neither I0 nor the gain,
    see the signal chain.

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


def _wls_log(h: FloatArray, y: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """Weighted linear fit y = a + b h; returns (params, covariance (unscaled), chi2)."""
    X = np.column_stack([np.ones_like(h), h])
    A = X.T @ (X * w[:, None])
    cov: FloatArray = np.linalg.inv(A).astype(np.float64)
    p: FloatArray = cov @ (X.T @ (w * y))
    r = y - X @ p
    return p, cov, float(np.sum(w * r * r))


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
    """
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
    if intensity_err is None:
        sig = None
        rel = np.ones_like(i)  # constant relative error
        if absolute_sigma:
            raise PhysicsDomainError("absolute_sigma=True needs intensity_err")
    else:
        sig = np.broadcast_to(np.asarray(intensity_err, dtype=np.float64), i.shape).astype(np.float64)
        if not np.all(np.isfinite(sig) & (sig > 0)):
            raise PhysicsDomainError("intensity_err must be finite and > 0")
        rel = sig / i
    if method not in ("nonlinear", "log-linear"):
        raise PhysicsDomainError(f"method={method!r} is not one of ('nonlinear', 'log-linear')")
    if scatter not in ("relative", "none"):
        raise PhysicsDomainError(f"scatter={scatter!r} is not one of ('relative', 'none')")
    dof = h.size - 2
    r_scatter = 0.0
    if sig is not None and not absolute_sigma and scatter == "relative" and dof > 0:
        # extra scatter proportional to I (lamp drift between points, thickness errors), sized so chi2 = dof
        def excess(r: float) -> float:
            return _wls_log(h, np.log(i), 1.0 / (rel**2 + r * r))[2] - dof

        if excess(0.0) > 0:
            from scipy.optimize import brentq

            hi_r = 1e-3
            while excess(hi_r) > 0 and hi_r < 10:
                hi_r *= 4
            r_scatter = float(brentq(excess, 0.0, hi_r, xtol=1e-12, rtol=1e-10))
        rel = np.sqrt(rel**2 + r_scatter**2)
        sig = rel * i
        absolute_sigma = True
    # log-linear: ln I = ln I0 - h / L_a, weights 1 / (sigma_I / I)^2
    p, cov_ab, chi2 = _wls_log(h, np.log(i), 1.0 / rel**2)
    a, b = float(p[0]), float(p[1])
    if not b < 0:
        raise PhysicsDomainError(f"the fitted slope d ln I / dh = {b:g} /m is not negative: the light does not "
                                 f"decrease with thickness; check the h_m and intensity pairing")
    i0, la = math.exp(a), -1.0 / b
    # Jacobian of (I0, La) wrt (a, b)
    J = np.array([[i0, 0.0], [0.0, 1.0 / b**2]])
    cov = J @ cov_ab @ J.T
    if method == "nonlinear":
        from scipy.optimize import curve_fit

        def model(hh: FloatArray, i0_: float, la_: float) -> FloatArray:
            return i0_ * np.exp(-hh / la_)

        s = sig if sig is not None else i  # constant relative error, as the log-linear weights
        popt, pcov, info, _msg, ier = curve_fit(model, h, i, p0=[i0, la], sigma=s, absolute_sigma=True,
                                                full_output=True)
        if ier not in (1, 2, 3, 4) or not np.all(np.isfinite(pcov)):
            raise PhysicsDomainError("the nonlinear calibration fit did not converge; try method='log-linear'")
        i0, la = float(popt[0]), float(popt[1])
        cov = np.asarray(pcov, dtype=np.float64)
        chi2 = float(np.sum((info["fvec"]) ** 2))
    if la <= 0:
        raise PhysicsDomainError(f"fitted L_a={la:g} m is not positive; check the data")
    if not absolute_sigma and dof > 0:
        cov = cov * (chi2 / dof)
        if sig is None:
            r_scatter = math.sqrt(chi2 / dof)
    by_layer: dict[str, tuple[float, float]] = {}
    if layer is not None:
        labels = np.asarray(list(layer), dtype=object)
        if labels.size != h.size:
            raise PhysicsDomainError(f"layer has {labels.size} labels for {h.size} points")
        for lab in dict.fromkeys(labels.tolist()):
            m = labels == lab
            if np.count_nonzero(m) >= 3 and np.ptp(h[m]) > 0:
                sub = fit_calibration(h[m], i[m], intensity_err=None if sig is None else sig[m], method=method,
                                      absolute_sigma=absolute_sigma, scatter=scatter)
                by_layer[str(lab)] = (sub.la_m, sub.la_err_m)
    return Calibration(i0=i0, la_m=la, i0_err=math.sqrt(cov[0, 0]), la_err_m=math.sqrt(cov[1, 1]),
                       covariance=cov, chi2=chi2, dof=dof, n_points=int(h.size), method=method,
                       absolute_sigma=absolute_sigma, relative_scatter=r_scatter, by_layer=by_layer)


# =============================================================================== detector
@dataclass(frozen=True)
class Detector:
    """A photodetector behind the chute plate, its amplifier and its ADC board.

    The defaults describe a silicon photodiode with a transimpedance amplifier read by a 16-bit,
    ±10 V acquisition board at 100 kHz (the paper digitises at 100 kHz, §3.2), under a halogen lamp
    on 50 Hz mains. The model, in volts at the ADC input, is

        V(t) = V_dark + V0 g(t) exp(-h(t)/L_a) + n(t),
        g(t) = exp(drift(t)) (1 + a1 cos(2π f_fl t + φ1) + a2 cos(4π f_fl t + φ2)),
        var n = σ_e² + (r_shot² V0) · V0 g exp(-h/L_a),

    then counts = clip(round((V - V_mid)/LSB)) with LSB = (V_max - V_min)/2**bits. The lamp terms
    (drift and flicker) are common to all probes (one lamp, one parallel beam); the noise n is
    independent per probe and white up to fs/2 (an anti-aliased acquisition).

    Parameters
    ----------
    i0_v : float
        Output above dark for unattenuated light (h = 0), V0 = lamp power × responsivity ×
        transimpedance gain [V]. Default 5.0 V: half the ADC's positive range on a bare plate, so
        a 3 mm bead layer (L_a = 3.7 mm) gives about 2.2 V. Thick sand layers pass ~2% of the
        light: raise the gain with :meth:`for_layer`.
    dark_v : float
        Output with the light off: photodiode dark current × gain plus amplifier offset [V].
        Default 0.02 V.
    shot_noise_rel : float
        Relative rms shot noise per sample at the unattenuated level V0, r_shot; the shot-noise
        variance scales with the signal. Default 2e-4: a 1 µA photocurrent over a 50 kHz bandwidth
        has sqrt(2 q I B)/I = 1.3e-4.
    electronic_noise_v : float
        Rms of the signal-independent white noise (amplifier, Johnson, ADC input) per sample [V].
        Default 1.0e-3 V, about 3 LSB of a ±10 V 16-bit board.
    flicker_hz : float
        Lamp flicker frequency: twice the mains frequency [Hz]. Default 100 Hz (50 Hz mains).
    flicker_rel : float
        Relative amplitude a1 of the flicker. Default 2e-3 (a halogen filament's thermal inertia
        smooths the mains ripple to ~0.1–0.5%).
    flicker_harmonic_rel : float
        Relative amplitude a2 of its second harmonic (200 Hz). Default 5e-4.
    drift_rel : float
        Rms of the slow relative drift of the lamp (warm-up, temperature), an Ornstein–Uhlenbeck
        process in ln g. Default 2e-3.
    drift_time_s : float
        Correlation time of that drift [s]. Default 20 s.
    adc_min_v, adc_max_v : float
        ADC input range [V]. Default ±10 V. Voltages outside are clipped: the recording then
        flags saturated (top) and dark-clipped (bottom) samples.
    adc_bits : int
        ADC resolution, 2..16 bits; counts are int16 around the middle of the range. Default 16.
    noise : {"quantile-table", "gaussian"}
        How the white noise is drawn. ``"quantile-table"`` (default): each 16-bit uniform (four per
        64-bit random word) picks one of 65536 equiprobable standard-normal quantiles: the
        Gaussian law discretised at probability 2**-16, unit variance, tails cut at 4.3σ. It costs
        a quarter of numpy's ziggurat normals, ``"gaussian"``, which are exact.
    interpolation_taps : int
        Length, in flow samples, of the Kaiser-windowed sinc (β = 8) that interpolates h from the
        flow's time grid to fs. Default 16 (see :func:`detect` for the band limit).
    """

    i0_v: float = 5.0
    dark_v: float = 0.02
    shot_noise_rel: float = 2.0e-4
    electronic_noise_v: float = 1.0e-3
    flicker_hz: float = 100.0
    flicker_rel: float = 2.0e-3
    flicker_harmonic_rel: float = 5.0e-4
    drift_rel: float = 2.0e-3
    drift_time_s: float = 20.0
    adc_min_v: float = -10.0
    adc_max_v: float = 10.0
    adc_bits: int = 16
    noise: NoiseDistribution = "quantile-table"
    interpolation_taps: int = 16

    def __post_init__(self) -> None:
        for name in ("i0_v", "flicker_hz", "drift_time_s"):
            _positive(name, getattr(self, name))
        for name in ("shot_noise_rel", "electronic_noise_v", "flicker_rel", "flicker_harmonic_rel", "drift_rel"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise PhysicsDomainError(f"Detector {name}={v!r} must be >= 0 (0 switches it off)")
        if self.flicker_rel + self.flicker_harmonic_rel >= 1:
            raise PhysicsDomainError("Detector flicker_rel + flicker_harmonic_rel must be < 1 "
                                     "(the lamp never goes dark)")
        if not (math.isfinite(self.dark_v) and self.adc_min_v < self.adc_max_v):
            raise PhysicsDomainError(f"Detector needs adc_min_v < adc_max_v, got ({self.adc_min_v}, {self.adc_max_v})")
        if not (isinstance(self.adc_bits, int | np.integer) and 2 <= self.adc_bits <= 16):
            raise PhysicsDomainError(f"Detector adc_bits={self.adc_bits!r} must be an integer in 2..16 (int16 counts)")
        if self.noise not in ("quantile-table", "gaussian"):
            raise PhysicsDomainError(f"Detector noise={self.noise!r} is not one of ('quantile-table', 'gaussian')")
        if not (isinstance(self.interpolation_taps, int | np.integer) and 4 <= self.interpolation_taps <= 64
                and self.interpolation_taps % 2 == 0):
            raise PhysicsDomainError(f"Detector interpolation_taps={self.interpolation_taps!r} must be even, in 4..64")

    # ---------------------------------------------------------------- ADC
    @property
    def volts_per_count(self) -> float:
        """ADC step, LSB = (adc_max_v - adc_min_v) / 2**adc_bits [V/count]."""
        return (self.adc_max_v - self.adc_min_v) / 2.0**self.adc_bits

    @property
    def adc_min_counts(self) -> int:
        """Lowest ADC code (dark clipping below it)."""
        return -(2 ** (self.adc_bits - 1))

    @property
    def adc_max_counts(self) -> int:
        """Highest ADC code (saturation above it)."""
        return 2 ** (self.adc_bits - 1) - 1

    def volts_to_counts(self, v: ArrayLike) -> FloatArray:
        """Unrounded, unclipped ADC code of a voltage: (V - V_mid) / LSB."""
        mid = 0.5 * (self.adc_min_v + self.adc_max_v)
        return (np.asarray(v, dtype=np.float64) - mid) / self.volts_per_count

    @property
    def dark_counts(self) -> float:
        """The dark offset as an (unrounded) ADC code [counts]."""
        return float(self.volts_to_counts(self.dark_v))

    def for_layer(self, h_m: float, *, la_m: float, level: float = 0.5) -> Detector:
        """A copy whose gain puts a layer of thickness ``h_m`` at ``level`` of the range above dark.

        What an experimenter does when setting the amplifier gain: V0 exp(-h/L_a) =
        level × (adc_max_v - dark_v).

        Parameters
        ----------
        h_m : float
            Mean layer thickness [m].
        la_m : float, keyword-only
            Attenuation length L_a [m].
        level : float, keyword-only
            Target fraction of the range above dark, in (0, 1). Default 0.5, leaving headroom for
            the troughs of the waves.
        """
        if not 0 < level < 1:
            raise PhysicsDomainError(f"level={level!r} must lie in (0, 1)")
        t = math.exp(-_positive("h_m", h_m) / _positive("la_m", la_m))
        return replace(self, i0_v=level * (self.adc_max_v - self.dark_v) / t)

    def to_dict(self) -> dict[str, Any]:
        """The settings as a plain dict (stored as ``detector_json`` in recordings)."""
        return {k: (int(v) if isinstance(v, np.integer) else v) for k, v in asdict(self).items()}


_KAISER_BETA = 8.0


def _kaiser_sinc(tau: FloatArray, half: float, cutoff: float) -> FloatArray:
    """cutoff * sinc(cutoff * tau) * Kaiser window of half-width ``half`` (tau in input samples)."""
    from scipy.special import i0 as bessel_i0

    x = np.clip(tau / half, -1.0, 1.0)
    w = bessel_i0(_KAISER_BETA * np.sqrt(1.0 - x * x)) / bessel_i0(_KAISER_BETA)
    return np.where(np.abs(tau) < half, cutoff * np.sinc(cutoff * tau) * w, 0.0)


def _rational_ratio(fs_hz: float, flow_fs_hz: float) -> tuple[int, int]:
    ratio = fs_hz / flow_fs_hz
    fr = Fraction(ratio).limit_denominator(64)
    if abs(fr.numerator / fr.denominator - ratio) > 1e-9 * ratio:
        raise PhysicsDomainError(
            f"fs_hz/flow_fs_hz = {fs_hz:g}/{flow_fs_hz:g} = {ratio:.12g} is not a ratio p/q of integers with "
            f"q <= 64; sample the flow at a rate that divides fs_hz evenly (e.g. flow_fs_hz={fs_hz / 50:g})")
    return fr.numerator, fr.denominator


def _interpolation_plan(p: int, q: int, taps: int) -> tuple[int, NDArray[np.float32]]:
    """Polyphase band-limited interpolation by p/q as one small matrix.

    Output sample m = r p + i sits at input position u = m q / p = r q + i q / p. It is
    sum_o x[r q + o] G[o - o_min, i], where G holds the windowed-sinc weights; a frame of p
    outputs is then one row of a strided view of x times G (a GEMM).
    Returns (o_min, G) with G of shape (n_offsets, p), columns normalised to unit DC gain.
    """
    cutoff = min(1.0, p / q)  # anti-alias when decimating
    half = taps / (2.0 * cutoff)
    i = np.arange(p)
    u = i * q / p
    b = np.floor(u).astype(np.int64)
    reach = math.ceil(half)
    o_min, o_max = -reach + 1, int(b[-1]) + reach
    o = np.arange(o_min, o_max + 1)
    G = _kaiser_sinc(u[None, :] - o[:, None], half, cutoff)
    G /= G.sum(axis=0, keepdims=True)
    return o_min, G.astype(np.float32)


def _frames_view(row: FloatArray, q: int, pad_l: int, pad_r: int, *, n_frames: int,
                 width: int) -> NDArray[np.float32]:
    """The padded input (float32) as a strided (n_frames, width) view whose row r starts at r q.

    Odd reflection about the end points pads the ends, keeping value and slope continuous.
    """
    n_in = row.size
    xp = np.empty(n_in + pad_l + pad_r, dtype=np.float32)
    xp[pad_l:pad_l + n_in] = row
    if pad_l:
        idx = np.minimum(np.arange(pad_l, 0, -1), n_in - 1)
        xp[:pad_l] = 2.0 * row[0] - row[idx]
    if pad_r:
        idx = np.maximum(n_in - 1 - np.arange(1, pad_r + 1), 0)
        xp[pad_l + n_in:] = 2.0 * row[-1] - row[idx]
    return as_strided(xp, shape=(n_frames, width), strides=(q * xp.strides[0], xp.strides[0]), writeable=False)


def _interpolate(row: ArrayLike, p: int, q: int, *, taps: int = 16) -> NDArray[np.float32]:
    """Band-limited resampling of one series by p/q, exactly as :func:`detect` does it (for tests)."""
    r = np.asarray(row, dtype=np.float64)
    o_min, G = _interpolation_plan(p, q, taps)
    n_out = (r.size * p) // q
    n_frames = -(-n_out // p)
    pad_l = -o_min
    pad_r = max(0, (n_frames - 1) * q + G.shape[0] + o_min - r.size + 1)
    W = _frames_view(r, q, pad_l, pad_r, n_frames=n_frames, width=G.shape[0])
    return (W @ G).reshape(-1)[:n_out]


def _check_thickness_series(h_m: ArrayLike, probe_x_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
    h = np.asarray(h_m, dtype=np.float64)
    if h.ndim == 1:
        h = h[np.newaxis, :]
    x = np.atleast_1d(np.asarray(probe_x_m, dtype=np.float64))
    if h.ndim != 2:
        raise PhysicsDomainError(f"h_m has shape {h.shape}; expected (n_probes, n_flow_samples)")
    if x.shape != (h.shape[0],):
        raise PhysicsDomainError(f"probe_x_m has {x.size} positions for {h.shape[0]} thickness series; "
                                 f"give one position per probe")
    if h.shape[1] < 2:
        raise PhysicsDomainError(f"h_m has {h.shape[1]} samples per probe; need at least 2")
    if not np.all(np.isfinite(h)):
        raise PhysicsDomainError("h_m holds NaN or infinite thicknesses; the flow solution has blown up")
    if np.any(h < 0):
        p = int(np.argwhere(h < 0)[0, 0])
        raise PhysicsDomainError(f"h_m at probe {p} (x = {x[p]:g} m) goes negative (min {h[p].min():g} m): "
                                 f"a layer thickness cannot be negative; reduce the perturbation amplitude")
    return h, x


def _lamp_log_drift(n: int, dt: float, detector: Detector, rng: np.random.Generator) -> FloatArray:
    """Ornstein–Uhlenbeck ln g(t) on a regular grid of step ``dt``, started in its stationary law.

    y[0] ~ N(0, s^2), y[k] = a y[k-1] + s sqrt(1 - a^2) e[k], a = exp(-dt / tau), s = ``drift_rel``.
    """
    if detector.drift_rel == 0:
        return np.zeros(n)
    from scipy.signal import lfilter

    a = math.exp(-dt / detector.drift_time_s)
    e = rng.standard_normal(n) * detector.drift_rel
    y = np.empty(n)
    y[0] = e[0]
    if n > 1:
        y[1:], _ = lfilter([math.sqrt(1.0 - a * a)], [1.0, -a], e[1:], zi=np.array([a * e[0]]))
    return y


@functools.cache
def _quantile_table() -> NDArray[np.float32]:
    """Standard-normal quantiles at the 65536 mid-probabilities (k + 1/2) / 65536, unit variance."""
    from scipy.special import ndtri

    t = ndtri((np.arange(65536) + 0.5) / 65536.0)
    return (t / t.std()).astype(np.float32)


_BLOCK = 1 << 15


def detect(h_m: ArrayLike, /, flow_fs_hz: float, probe_x_m: ArrayLike, *, la_m: float,
           fs_hz: float = 100_000.0, detector: Detector = Detector(),
           seed: int | np.random.Generator | None = None, t0_s: float = 0.0, truth_json: str | None = None,
           **metadata: Any) -> Recording:
    """Photodetector recording of thickness series: light, noise, ADC (Forterre & Pouliquen 2003, §3.2).

    The light through each probe's layer follows Beer–Lambert, I = I0 exp(-h/L_a) (figure 4); the
    detector adds its gain, dark offset, shot and electronic noise, the lamp's 100 Hz flicker and
    slow drift, and digitises to int16 counts at ``fs_hz`` (:class:`Detector`).

    Parameters
    ----------
    h_m : array_like, shape (n_probes, n_flow_samples), positional-only
        Layer thickness at each probe [m], sampled at ``flow_fs_hz`` from ``t0_s`` on. It is
        positional-only so that ``h_m=`` (the mean thickness) can go to the metadata.
    flow_fs_hz : float
        Sampling rate of ``h_m`` [Hz] (e.g. 1–5 kHz from the flow solver or the linear propagator).
        ``fs_hz / flow_fs_hz`` must be a ratio p/q of integers with q <= 64.
    probe_x_m : array_like, shape (n_probes,)
        Probe positions downstream of the nozzle [m].
    la_m : float, keyword-only
        Attenuation length L_a [m] (e.g. ``GLASS_BEADS.la_m`` = 3.7 mm); stored in the recording.
    fs_hz : float, keyword-only
        Acquisition rate [Hz]. Default 100 kHz, as in the paper.
    detector : Detector, keyword-only
        Detector, lamp and ADC settings.
    seed : int or numpy.random.Generator, keyword-only, optional
        Seed of the noise, the drift and the flicker phases; a Generator is used (and advanced) as is.
    t0_s : float, keyword-only
        Time of the first sample [s].
    truth_json : str, optional
        JSON string of the known answer (a virtual recording's planted σ and v_φ), carried as is.
    **metadata
        Recording fields (``theta_deg``, ``h_m`` (mean thickness), ``material``, ``forcing_hz``, ...)
        forwarded to the :class:`~granchute.recording.Recording`; other names go to its ``extra``
        (scalars, strings or per-probe arrays). ``extra=`` may also be given as a dict.

    Returns
    -------
    Recording
        int16 ``intensity`` of shape (n_probes, n_samples) with n_samples = n_flow_samples·p//q,
        ``fs_hz``, ``probe_x_m``, ``la_m``, ``dark_counts`` (the dark offset as a code),
        ``volts_per_count``, ``adc_min_counts``, ``adc_max_counts``, ``t0_s``, ``truth_json``, and in
        ``extra``: ``saturated_fraction`` and ``dark_clipped_fraction`` (per probe, the fraction of
        samples at the top and bottom ADC codes) and ``detector_json`` (the settings).

    Warns
    -----
    DataQualityWarning
        When samples are clipped at either end of the ADC range.

    Notes
    -----
    **Band limit.** ln I is interpolated from the flow grid to ``fs_hz`` by a polyphase
    Kaiser-windowed sinc (β = 8, ``detector.interpolation_taps`` flow samples long, unit DC gain,
    odd-reflection padding at the ends). With the default 16 taps, content below 0.6 × flow_fs_hz/2
    passes with a gain error below 1e-4 and residual images below -80 dB (measured in
    ``tests/test_optics.py``); content nearer flow_fs_hz/2 is attenuated. The first and last
    8 flow samples are approximate (end effects of the padding). Sample the flow at least 4× above
    its highest frequency of interest. ln I is interpolated, then exponentiated: since ln I is
    linear in h, this is the band-limited interpolation of h seen through Beer–Lambert.

    **Noise level.** The shot-noise variance is evaluated on the mid-range signal of blocks of
    32 k samples (0.33 ms at 100 kHz), over which the light changes by well under 1% for flow
    content below 100 Hz; its effect on the noise sd is then below 1e-3 of itself.

    **Cost.** One GEMM for the interpolation, then about a dozen float32 operations per sample on
    cache-sized blocks, and a quarter of a 64-bit random word per sample (:class:`Detector` ``noise``).
    """
    h, x = _check_thickness_series(h_m, probe_x_m)
    la = _positive("la_m", la_m)
    fs = _positive("fs_hz", fs_hz)
    ffs = _positive("flow_fs_hz", flow_fs_hz)
    if not isinstance(detector, Detector):
        raise PhysicsDomainError(f"detector={detector!r} is not a granchute.optics.Detector")
    rng = np.random.default_rng(seed)
    p, q = _rational_ratio(fs, ffs)
    n_probes, n_in = h.shape
    n_out = (n_in * p) // q
    d = detector
    lsb = d.volts_per_count
    cmin, cmax = float(d.adc_min_counts), float(d.adc_max_counts)
    dark_c = d.dark_counts
    i0_c = d.i0_v / lsb

    # --- log-intensity on the flow grid, in counts: ln(V0/LSB) + drift(t) - h / L_a (lamp drift is common)
    drift = _lamp_log_drift(n_in, 1.0 / ffs, d, rng)
    logi = (math.log(i0_c) + drift)[None, :] - h / la
    o_min, G = _interpolation_plan(p, q, d.interpolation_taps)
    n_frames = -(-n_out // p)
    pad_l = -o_min
    pad_r = max(0, (n_frames - 1) * q + G.shape[0] + o_min - n_in + 1)
    # --- flicker, common to all probes: a table of one period when fs / f_fl is an integer
    phases = rng.uniform(0.0, 2.0 * math.pi, size=2)
    frames_per_block = max(1, _BLOCK // p)
    block = frames_per_block * p
    period = fs / d.flicker_hz
    has_flicker = d.flicker_rel > 0 or d.flicker_harmonic_rel > 0
    table: NDArray[np.float32] | None = None
    P = round(period)
    if has_flicker and abs(period - P) < 1e-9 * period and P <= 1 << 20:
        k = np.arange(P + block) % P
        ph = 2.0 * math.pi * k / P
        table = (1.0 + d.flicker_rel * np.cos(ph + phases[0])
                 + d.flicker_harmonic_rel * np.cos(2.0 * ph + phases[1])).astype(np.float32)
    # --- noise: var = e^2 + k_shot * s (counts^2); scaled to the unit-variance draws
    e2 = (d.electronic_noise_v / lsb) ** 2
    k_shot = d.shot_noise_rel**2 * i0_c
    noisy = e2 > 0 or k_shot > 0
    ih = d.noise == "quantile-table"
    qtable = _quantile_table()
    bitgen = rng.bit_generator

    out = np.empty((n_probes, n_out), dtype=np.int16)
    s = np.empty(block, dtype=np.float32)
    n_sat = np.zeros(n_probes, dtype=np.int64)
    n_clip = np.zeros(n_probes, dtype=np.int64)
    nz = np.empty(block, dtype=np.float32)
    fr = np.empty((frames_per_block, p), dtype=np.float32)
    for j in range(n_probes):
        # interpolate ln I about its mean (float32 then keeps ~1e-7 of the light), scale back after exp
        c0 = float(np.mean(logi[j]))
        scale = math.exp(c0)
        W = _frames_view(logi[j] - c0, q, pad_l, pad_r, n_frames=n_frames, width=G.shape[0])
        table_j = None if table is None else table * np.float32(scale)
        for f0 in range(0, n_frames, frames_per_block):
            f1 = min(n_frames, f0 + frames_per_block)
            m0 = f0 * p
            m1 = min(n_out, f1 * p)
            nb = m1 - m0
            frv = fr[: f1 - f0]
            np.matmul(W[f0:f1], G, out=frv)
            sb = s[:nb]
            np.exp(frv.reshape(-1)[:nb], out=sb)
            if table_j is not None:
                k0 = m0 % P
                sb *= table_j[k0:k0 + nb]
            elif has_flicker:
                ph64 = 2.0 * math.pi * d.flicker_hz * (np.arange(m0, m1) / fs)
                sb *= (scale * (1.0 + d.flicker_rel * np.cos(ph64 + phases[0])
                                + d.flicker_harmonic_rel * np.cos(2.0 * ph64 + phases[1]))).astype(np.float32)
            else:
                sb *= np.float32(scale)
            offset = dark_c
            if noisy:
                # the shot-noise variance follows the signal block by block (a block lasts ~0.3 ms at
                # 100 kHz; a 10 Hz wave of 10% light modulation changes the light by 0.2% in one);
                # the block's mid-range stands for its mean (max and min are SIMD reductions, mean is not)
                level = 0.5 * (float(sb.max()) + float(sb.min()))
                sd = math.sqrt(e2 + k_shot * level)
                nzb = nz[:nb]
                if ih:  # Gaussian quantiles of 16-bit uniforms: four draws per random word
                    u16 = bitgen.random_raw((nb + 3) // 4).view(np.uint16)[:nb]
                    np.take(qtable, u16, out=nzb, mode="wrap")  # indices < 65536: no bounds check needed
                    nzb *= np.float32(sd)
                else:
                    rng.standard_normal(nb, dtype=np.float32, out=nzb)
                    nzb *= np.float32(sd)
                sb += nzb
            sb += np.float32(offset)
            np.rint(sb, out=sb)
            hi, lo = sb.max(), sb.min()
            if hi >= cmax or lo <= cmin:  # rare: count, then clip (skipped otherwise)
                n_sat[j] += np.count_nonzero(sb >= cmax)
                n_clip[j] += np.count_nonzero(sb <= cmin)
                np.clip(sb, cmin, cmax, out=sb)
            out[j, m0:m1] = sb
    sat = n_sat / n_out
    clipped = n_clip / n_out
    if np.any(sat > 0) or np.any(clipped > 0):
        bad = [f"probe {k} (x = {x[k]:g} m): {100 * sat[k]:.3g}% saturated, {100 * clipped[k]:.3g}% dark-clipped"
               for k in range(n_probes) if sat[k] > 0 or clipped[k] > 0]
        warnings.warn("detector clipped samples: " + "; ".join(bad)
                      + "; lower Detector.i0_v (or use Detector.for_layer) to keep the signal inside the ADC range",
                      DataQualityWarning, stacklevel=2)
    known = {f.name for f in fields(Recording)} - {"intensity", "fs_hz", "probe_x_m", "source", "extra"}
    kwargs: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    user_extra = metadata.pop("extra", None)
    if user_extra is not None:
        if not isinstance(user_extra, Mapping):
            raise RecordingError(f"extra={user_extra!r} must be a dict of metadata")
        extra.update(user_extra)
    for key, v in metadata.items():
        (kwargs if key in known else extra)[key] = v
    extra.update({"saturated_fraction": sat, "dark_clipped_fraction": clipped,
                  "detector_json": json.dumps(d.to_dict(), sort_keys=True)})
    kwargs.update(la_m=la, dark_counts=dark_c, volts_per_count=lsb, adc_min_counts=cmin, adc_max_counts=cmax,
                  t0_s=float(t0_s), truth_json=truth_json)
    return Recording(intensity=out, fs_hz=fs, probe_x_m=x, extra=extra, **kwargs)
