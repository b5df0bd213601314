"""Synthetic Beer–Lambert calibration data: the experiment of Forterre & Pouliquen (2003), figure 4.

Uniform layers of known thickness, at rest (static) or flowing, are recorded for a short while by
the photodetector model (:func:`granchute.optics.detect`, default noise, lamp drift and flicker);
the mean dark-subtracted counts of each are one (h, I) point. A flowing layer's thickness also
fluctuates (``flow_noise_mm`` rms, 1–50 Hz), and the independent thickness measurement can carry
an error (``h_err_mm``). Each point is a separate recording, so the lamp drift differs between
points, as between calibration runs on a real chute.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.chute.forcing import periodic_gaussian_noise
from granchute.optics import Detector, detect

__all__ = ["CalibrationData", "calibration_points"]


@dataclass(frozen=True)
class CalibrationData:
    """(h, I) calibration pairs.

    Attributes
    ----------
    h_m : ndarray, shape (n,)
        Measured thickness of each layer [m] (true thickness plus the measurement error).
    intensity : ndarray, shape (n,)
        Mean dark-subtracted detector output [counts].
    intensity_err : ndarray, shape (n,)
        Standard error of each mean, from the scatter of 20 block means [counts]; it does not
        see the drift between points, which is why the fit scales its covariance by chi².
    layer : tuple of str
        ``"static"`` or ``"flowing"`` per point.
    i0_counts : float
        True I0 of the detector [counts] (V0 / LSB).
    la_m : float
        True attenuation length [m].
    """

    h_m: NDArray[np.float64]
    intensity: NDArray[np.float64]
    intensity_err: NDArray[np.float64]
    layer: tuple[str, ...]
    i0_counts: float
    la_m: float


def calibration_points(h_m: ArrayLike, *, la_m: float, layer: Sequence[str] | str = "static",
                       detector: Detector | None = None, duration_s: float = 0.05, h_err_mm: float = 0.0,
                       flow_noise_mm: float = 0.05, seed: int | None = None) -> CalibrationData:
    """Record each layer and return its mean light: synthetic data for :func:`granchute.calibration.fit_calibration`.

    Parameters
    ----------
    h_m : array_like, shape (n,)
        True thicknesses of the layers [m].
    la_m : float, keyword-only
        True attenuation length [m].
    layer : str or sequence of str
        ``"static"`` or ``"flowing"`` (one for all, or one per layer).
    detector : Detector, optional
        Default :class:`~granchute.optics.Detector` (its default gain and noise).
    duration_s : float
        Length of each recording [s] (at 100 kHz).
    h_err_mm : float
        Rms error of the independent thickness measurement [mm].
    flow_noise_mm : float
        Rms thickness fluctuation of a flowing layer [mm].
    seed : int, optional
        Seed.
    """
    det = detector if detector is not None else Detector()
    rng = np.random.default_rng(seed)
    h = np.asarray(h_m, dtype=np.float64).ravel()
    labels = (layer,) * h.size if isinstance(layer, str) else tuple(layer)
    flow_fs = 2000.0
    n = round(duration_s * flow_fs)
    means, errs = [], []
    for hk, lab in zip(h, labels, strict=True):
        series = np.full(n, hk)
        if lab == "flowing" and flow_noise_mm > 0:
            f = np.fft.rfftfreq(n, 1.0 / flow_fs)
            _, w = periodic_gaussian_noise(rng, ((f >= 1.0) & (f <= 50.0)).astype(np.float64), n,
                                           rms=flow_noise_mm * 1e-3, level="std")
            series = series + w
        rec = detect(series[None, :], flow_fs, [0.0], la_m=la_m, detector=det, seed=rng)
        c = rec.intensity[0].astype(np.float64) - float(rec.dark_counts)  # type: ignore[arg-type]
        blocks = c[: c.size // 20 * 20].reshape(20, -1).mean(axis=1)
        means.append(c.mean())
        errs.append(blocks.std(ddof=1) / np.sqrt(blocks.size))
    h_meas = h + rng.standard_normal(h.size) * h_err_mm * 1e-3
    return CalibrationData(h_m=h_meas, intensity=np.asarray(means), intensity_err=np.asarray(errs), layer=labels,
                           i0_counts=det.i0_v / det.volts_per_count, la_m=float(la_m))
