"""A bench's calibration: one Beer–Lambert fit per probe, their common L_a, CALIBRATION.toml.

Made from a table of mean intensities (:func:`calibrate_from_table`) or from one recording per
layer of known thickness (:func:`calibrate_from_recordings`); used by ``granchute analyze
--calibration`` for L_a and each probe's mean thickness (docs/signal.md, "Calibrating L_a").
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from granchute._numerics import weighted_least_squares
from granchute.calibration._law import Calibration, CalibrationError, _log_line, _root_of_excess, fit_calibration
from granchute.calibration._light import dark_per_probe, mean_light_of_file
from granchute.errors import PhysicsDomainError

__all__ = ["CalibrationSet", "ProbeCalibration", "calibrate_from_recordings", "calibrate_from_table",
           "load_calibration"]

FloatArray = NDArray[np.float64]


Covariance2 = tuple[tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class ProbeCalibration:
    """One probe's fit of I = I0 exp(-h/L_a) (Forterre & Pouliquen 2003, figure 4).

    Attributes
    ----------
    i0, i0_err : float
        Intensity with no layer and its 1σ error [the file's unit, dark subtracted].
    la_m, la_err_m : float
        Attenuation length and its 1σ error [m].
    chi2 : float
        Weighted sum of squared residuals of the fit.
    dof : int
        Degrees of freedom, n_layers - 2.
    cov : tuple of tuples, shape (2, 2)
        Covariance of (I0, L_a) [unit², unit·m, m²].
    """

    i0: float
    i0_err: float
    la_m: float
    la_err_m: float
    chi2: float
    dof: int
    cov: Covariance2

    @classmethod
    def from_fit(cls, fit: Calibration) -> ProbeCalibration:
        """The fields of a :class:`Calibration`."""
        c = fit.covariance
        return cls(fit.i0, fit.i0_err, fit.la_m, fit.la_err_m, fit.chi2, fit.dof,
                   ((float(c[0, 0]), float(c[0, 1])), (float(c[1, 0]), float(c[1, 1]))))

    def to_dict(self) -> dict[str, Any]:
        """The ``[[probes]]`` table of CALIBRATION.toml."""
        return {"i0": self.i0, "i0_err": self.i0_err, "la_m": self.la_m, "la_err_m": self.la_err_m,
                "chi2": self.chi2, "dof": self.dof, "cov": [list(row) for row in self.cov]}


@dataclass(frozen=True)
class CalibrationSet:
    """A bench's calibration: one :class:`ProbeCalibration` per probe (upstream first) and the common L_a.

    The common ``la_m`` is the inverse-variance weighted mean of the probes' L_a, ``la_err_m`` its
    error 1/sqrt(sum 1/σ_p²). When the probes disagree beyond their errors (chi² of the weighted
    mean improbably large, p < 0.01), the error is inflated by the Birge ratio sqrt(chi²/dof), as
    granchute's other weighted means. The mean assumes independent probe errors: a thickness error
    common to every probe (one gauge reading per layer) is not averaged down by more probes.

    Attributes
    ----------
    probes : tuple of ProbeCalibration
    la_m, la_err_m : float
        Common attenuation length and its 1σ error [m].
    unit : str or None
        Unit of the intensities (``"counts"``, ``"V"``), or None when unknown.
    """

    probes: tuple[ProbeCalibration, ...]
    la_m: float
    la_err_m: float
    unit: str | None = None

    @classmethod
    def from_probes(cls, probes: Sequence[ProbeCalibration], unit: str | None = None) -> CalibrationSet:
        """The set with the weighted common L_a of ``probes`` (Birge-inflated when they disagree)."""
        probes = tuple(probes)
        la = np.array([p.la_m for p in probes])
        err = np.array([p.la_err_m for p in probes])
        if len(probes) == 1:
            return cls(probes, float(la[0]), float(err[0]), unit)
        fit = weighted_least_squares(np.ones((la.size, 1)), la, sigma=err, scale="birge-if-improbable")
        return cls(probes, float(fit.coefficients[0]), float(math.sqrt(fit.covariance[0, 0])), unit)

    @property
    def n_probes(self) -> int:
        """Number of calibrated probes."""
        return len(self.probes)

    def to_dict(self) -> dict[str, Any]:
        """The CALIBRATION.toml document (also what ``granchute calibrate --json`` prints)."""
        import granchute

        doc = {"granchute_version": granchute.__version__, "unit": self.unit, "la_m": self.la_m,
               "la_err_m": self.la_err_m, "probes": [p.to_dict() for p in self.probes]}
        return {k: v for k, v in doc.items() if v is not None}  # TOML has no null: the same document in both

    def write_toml(self, path: str | Path) -> Path:
        """Write CALIBRATION.toml atomically; returns its path."""
        from granchute._fileio import atomic_write_text, dump_toml

        atomic_write_text(path, dump_toml(self.to_dict()))
        return Path(path)

    def mean_thickness_m(self, probe: int, mean_intensity: float, mean_intensity_err: float) -> tuple[float, float]:
        """Mean layer thickness h = L_a ln(I0 / I) at ``probe`` from its mean light, and its 1σ error [m].

        The error propagates, to first order, the probe's (I0, L_a) covariance and
        ``mean_intensity_err``. The mean light gives exp(-h/L_a) averaged over time, so waves of
        variance var(δh) make h smaller than the time-mean thickness by about var(δh) / (2 L_a)
        (a wave of amplitude A: A² / (4 L_a)).

        Parameters
        ----------
        probe : int
            Probe index, 0 upstream.
        mean_intensity, mean_intensity_err : float
            Dark-subtracted mean light and its 1σ error [the calibration's unit] (:func:`mean_light`).
        """
        if not 0 <= probe < self.n_probes:
            raise CalibrationError(f"probe {probe} is not calibrated: the calibration holds {self.n_probes} probes")
        if not (math.isfinite(mean_intensity) and mean_intensity > 0):
            raise CalibrationError(f"probe {probe}: mean light {mean_intensity:g} is not positive after the dark "
                                   f"subtraction; check --dark-counts")
        p = self.probes[probe]
        ratio = mean_intensity / p.i0
        if not LIGHT_RATIO_RANGE[0] < ratio < LIGHT_RATIO_RANGE[1]:
            raise CalibrationError(
                f"probe {probe}: mean light {mean_intensity:g} against the calibration's I0 = {p.i0:g} "
                f"{self.unit or '(its unit)'} gives h = {-p.la_m * math.log(ratio) * 1e3:.3g} mm, not a layer "
                f"thickness: the recording and the calibration are probably in different units (counts, volts) "
                f"or gains, or the dark level differs; calibrate in the recording's unit and gain")
        h = p.la_m * math.log(p.i0 / mean_intensity)
        jac = np.array([p.la_m / p.i0, h / p.la_m])  # dh / d(I0, L_a)
        var = float(jac @ np.asarray(p.cov) @ jac) + (p.la_m * mean_intensity_err / mean_intensity) ** 2
        return h, math.sqrt(max(var, 0.0))


_PROBE_KEYS = ("i0", "i0_err", "la_m", "la_err_m")

LIGHT_RATIO_RANGE = (math.exp(-30.0), 1.5)
"""Mean light over I0 that a layer can give: from 30 attenuation lengths (far below any detector's
range) to 1.5 (a layer never passes more light than none; the margin covers I0's error and lamp
drift). Outside it the light and the calibration do not share a unit or a gain."""


def _number(doc: Mapping[str, Any], key: str, where: str, *, positive: bool = True) -> float:
    v = doc.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or (positive and v <= 0):
        raise CalibrationError(f"{where}: {key}={v!r} must be a {'positive ' if positive else ''}finite number; "
                               f"remake the file with `granchute calibrate`")
    return float(v)


def _probe_from_dict(doc: Any, where: str) -> ProbeCalibration:
    if not isinstance(doc, Mapping):
        raise CalibrationError(f"{where} is not a table; remake the file with `granchute calibrate`")
    i0, i0_err, la, la_err = (_number(doc, k, where) for k in _PROBE_KEYS)
    cov = doc.get("cov", [[i0_err**2, 0.0], [0.0, la_err**2]])
    c = np.asarray(cov, dtype=object)
    if c.shape != (2, 2) or not all(isinstance(v, int | float) and math.isfinite(v) for v in c.ravel()):
        raise CalibrationError(f"{where}: cov={cov!r} must be the 2x2 covariance of (i0, la_m)")
    chi2 = _number(doc, "chi2", where, positive=False) if "chi2" in doc else math.nan
    dof = doc.get("dof", 0)
    if not isinstance(dof, int) or dof < 0:
        raise CalibrationError(f"{where}: dof={dof!r} must be a non-negative integer")
    return ProbeCalibration(i0, i0_err, la, la_err, chi2, dof,
                            ((float(c[0, 0]), float(c[0, 1])), (float(c[1, 0]), float(c[1, 1]))))


def load_calibration(path: str | Path) -> CalibrationSet:
    """Read and check a CALIBRATION.toml written by :meth:`CalibrationSet.write_toml`.

    Raises
    ------
    CalibrationError
        For a missing or invalid file, or a key of the wrong type (the message names the key).
    """
    import tomllib

    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError as exc:
        raise CalibrationError(f"calibration file {path} does not exist; make it with `granchute calibrate`") from exc
    except (IsADirectoryError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path} is not a calibration TOML ({' '.join(str(exc).split())})") from exc
    if "granchute_version" not in doc or not isinstance(doc.get("probes"), list) or not doc["probes"]:
        raise CalibrationError(f"{path}: not a granchute calibration (it needs granchute_version and [[probes]] "
                               f"tables); make it with `granchute calibrate`")
    probes = tuple(_probe_from_dict(p, f"{path}: [[probes]] {k}") for k, p in enumerate(doc["probes"]))
    unit = doc.get("unit")
    if unit is not None and not isinstance(unit, str):
        raise CalibrationError(f"{path}: unit={unit!r} must be a string such as 'counts' or 'V'")
    return CalibrationSet(probes, _number(doc, "la_m", str(path)), _number(doc, "la_err_m", str(path)), unit)


def _pooled_scatter(h_m: FloatArray, intensity: FloatArray, rel: FloatArray | None) -> float:
    """The relative scatter r shared by every probe, beyond the given relative errors ``rel``.

    r makes the chi² of all the probes' log-linear fits (errors sqrt(rel² + r²)) equal their total
    degrees of freedom; 0 when the given errors already explain the scatter. Without errors, the
    rms relative residual of all the fits.
    """
    log_i = np.log(intensity)
    dof = intensity.size - 2 * intensity.shape[0]
    if rel is None:
        ones = np.ones_like(h_m)
        rms = math.sqrt(sum(_log_line(h_m, row, ones)[2] for row in log_i) / dof)
        return max(rms, 1e-12)  # exact (synthetic) points: a vanishing, not a zero, error
    return _root_of_excess(lambda r: sum(_log_line(h_m, row, np.sqrt(e**2 + r * r))[2]
                                         for row, e in zip(log_i, rel, strict=True)) - dof)


def _fit_probes(h_m: FloatArray, intensity: FloatArray, err: FloatArray | None, *, names: Sequence[str],
                unit: str | None) -> CalibrationSet:
    """One :func:`fit_calibration` per probe row of ``intensity`` (n_probes, n_layers), then the common L_a.

    The probes share one relative scatter beyond their given errors (the same lamp drift between
    layers and the same thickness gauge): it is fitted from every probe's residuals at once
    (:func:`_pooled_scatter`), so that each probe's error rests on n_probes (n_layers - 2) degrees
    of freedom rather than n_layers - 2, and the weights of the common L_a are not themselves noisy.
    """
    if h_m.size < 3:
        raise CalibrationError(f"{h_m.size} layers: need at least 3 layers of different thickness to fit I0 and "
                               f"L_a with errors; add layers")
    if not np.all(np.isfinite(h_m)) or np.ptp(h_m) <= 0:
        raise CalibrationError(f"thicknesses {(h_m * 1e3).tolist()} mm: give finite values, not all equal")
    bad = np.argwhere(~(intensity > 0) | ~np.isfinite(intensity))
    if bad.size:
        p, k = bad[0]
        raise CalibrationError(f"probe {names[p]}: intensity {intensity[p, k]:g} at h = {h_m[k] * 1e3:g} mm is not "
                               f"positive after the dark subtraction; check --dark-counts or drop that layer")
    if err is not None and not np.all(np.isfinite(err) & (err > 0)):
        raise CalibrationError("the intensity errors must be finite and > 0; fix or drop the _err columns")
    rel = None if err is None else err / intensity
    r = _pooled_scatter(h_m, intensity, rel)
    sigma = intensity * (r if rel is None else np.sqrt(rel**2 + r * r))
    fits = []
    for p, name in enumerate(names):
        try:
            fit = fit_calibration(h_m, intensity[p], intensity_err=sigma[p], absolute_sigma=True)
        except PhysicsDomainError as exc:
            raise CalibrationError(f"probe {name}: {exc}") from exc
        fits.append(ProbeCalibration.from_fit(fit))
    return CalibrationSet.from_probes(fits, unit)


def calibrate_from_table(path: str | Path, *,
                         dark: float | Sequence[float] | None = None) -> CalibrationSet:
    """Calibrate from a CSV table: a column ``h_mm``, then one column of mean intensity per probe.

    Each row is a layer of known thickness; a column ``<probe>_err`` holds the 1σ errors of the
    column ``<probe>`` (optional). Lines starting with ``#`` are comments; ``# unit = V`` gives the
    unit. The intensities are in the file's unit; ``dark`` (one value or one per probe) is
    subtracted first.

    Raises
    ------
    CalibrationError
        For a missing ``h_mm`` column, non-numeric cells, fewer than 3 layers, or non-positive
        intensities after the dark subtraction.
    """
    import csv

    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (FileNotFoundError, IsADirectoryError) as exc:
        raise CalibrationError(f"calibration table {path} does not exist or is a folder") from exc
    except UnicodeDecodeError as exc:
        raise CalibrationError(f"calibration table {path} is not UTF-8 text ({exc}); save it as a CSV text "
                               f"file") from exc
    lines = text.splitlines()
    unit = next((ln.split("=", 1)[1].strip() for ln in lines
                 if ln.startswith("#") and ln[1:].split("=")[0].strip() == "unit" and "=" in ln), None)
    rows = [r for r in csv.reader(ln for ln in lines if ln.strip() and not ln.startswith("#"))]
    header = [c.strip() for c in rows[0]] if rows else []
    if "h_mm" not in header:
        raise CalibrationError(f"{path}: no column 'h_mm' (columns: {header}); the table needs h_mm, then one "
                               f"column of mean intensity per probe")
    try:
        values = np.array([[float(c) for c in r] for r in rows[1:]], dtype=np.float64).reshape(-1, len(header))
    except ValueError as exc:
        raise CalibrationError(f"{path}: a cell is not a number, or a row has another length ({exc})") from exc
    col = {name: values[:, j] for j, name in enumerate(header)}
    names = [c for c in header if c != "h_mm" and not c.endswith("_err")]
    if not names:
        raise CalibrationError(f"{path}: no probe column besides h_mm; add one column of mean intensity per probe")
    errs = [col.get(f"{n}_err") for n in names]
    if any(e is None for e in errs) and not all(e is None for e in errs):
        raise CalibrationError(f"{path}: give a <probe>_err column for every probe or for none")
    d = dark_per_probe(dark, len(names), str(path))
    intensity = np.array([col[n] for n in names]) - d[:, None]
    err = None if errs[0] is None else np.array(errs, dtype=np.float64)
    return _fit_probes(col["h_mm"] * 1e-3, intensity, err, names=names, unit=unit)


def calibrate_from_recordings(paths: Sequence[str | Path], thickness_m: Sequence[float], *, flags: Any = None,
                              profile: Any = None, dark: float | Sequence[float] | None = None) -> CalibrationSet:
    """Calibrate from one recording per layer of known thickness (Forterre & Pouliquen 2003, figure 4).

    Each recording gives one (h, mean light ± error) point per probe (:func:`mean_light`, read in
    bounded memory); each probe is fitted by :func:`fit_calibration`.

    Parameters
    ----------
    paths : sequence of path
        One recording per layer, all of the same probes.
    thickness_m : sequence of float
        The layers' thicknesses [m], in the order of ``paths``.
    flags, profile : InputMapping, optional
        The lab mapping (:func:`granchute.recording.read_mapped`); without them the files are read
        as granchute writes them.
    dark : float or sequence of float, optional
        Dark level [the file's unit], replacing the files' own.

    Raises
    ------
    CalibrationError
        For a thickness count other than the recording count, fewer than 3 layers, recordings with
        different probe counts, or non-positive mean light after the dark subtraction.
    """
    paths = list(paths)
    h = np.asarray(thickness_m, dtype=np.float64).ravel()
    if h.size != len(paths):
        raise CalibrationError(f"{len(paths)} recordings but {h.size} thicknesses; give one --thickness-mm value "
                               f"per recording, in the same order")
    if not np.all(np.isfinite(h) & (h >= 0)):
        raise CalibrationError(f"thicknesses {(h * 1e3).tolist()} mm must be finite and >= 0")
    lights = [mean_light_of_file(p, flags=flags, profile=profile, dark=dark) for p in paths]
    n = {m.size for m, _, _ in lights}
    if len(n) > 1:
        counts = ", ".join(f"{p}: {m.size}" for p, (m, _, _) in zip(paths, lights, strict=True))
        raise CalibrationError(f"the recordings hold different probe counts ({counts}); record every layer with "
                               f"the same probes, or select them with --channels")
    mean = np.column_stack([m for m, _, _ in lights])
    err = np.column_stack([e for _, e, _ in lights])
    err_or_none = err if np.all(np.isfinite(err) & (err > 0)) else None
    return _fit_probes(h, mean, err_or_none, names=[str(p) for p in range(mean.shape[0])], unit=lights[0][2])
