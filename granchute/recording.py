"""The Recording type: photodetector traces of several probes, with their metadata, and its file formats.

A :class:`Recording` holds ``intensity`` of shape (n_probes, n_samples) (int16 ADC counts or float
volts/counts), the sampling rate ``fs_hz``, the probe positions ``probe_x_m`` (downstream of the
forcing nozzle) and optional metadata named as in DESIGN.md. The ``.npz`` format is canonical; it is
read with ``allow_pickle=False`` (an object array is refused, never unpickled) and written atomically.

Readers and writers are registered by file suffix in :data:`READERS` and :data:`WRITERS`, so that
the CLI and the tests enumerate the formats from one place.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from granchute._fileio import atomic_path
from granchute.errors import RecordingError

__all__ = [
    "METADATA_KEYS",
    "READERS",
    "WRITERS",
    "Recording",
    "read_npz",
    "read_recording",
    "write_npz",
    "write_recording",
]

METADATA_KEYS: tuple[str, ...] = (
    "la_m", "forcing_hz", "dark_counts", "volts_per_count", "adc_min_counts", "adc_max_counts",
    "theta_deg", "h_m", "material", "t0_s", "truth_json",
)
"""Optional metadata names, shared by every file format (DESIGN.md, Recording contract)."""

_SCALAR_FLOAT_KEYS = ("la_m", "forcing_hz", "volts_per_count", "adc_min_counts", "adc_max_counts",
                      "theta_deg", "h_m", "t0_s")


def _check_scalar(name: str, value: Any, source: str) -> float | None:
    if value is None:
        return None
    try:
        v = float(np.asarray(value).reshape(()))
    except (TypeError, ValueError) as exc:
        raise RecordingError(f"{source}: metadata {name}={value!r} is not a number") from exc
    if not math.isfinite(v):
        raise RecordingError(f"{source}: metadata {name}={v!r} is not finite; fix the file or override the flag")
    return v


@dataclass(frozen=True, eq=False)
class Recording:
    """Photodetector traces of several probes and their metadata (DESIGN.md, Recording contract).

    Attributes
    ----------
    intensity : ndarray, shape (n_probes, n_samples)
        Transmitted light, int16 ADC counts or float (volts or counts). Never an object array.
    fs_hz : float
        Sampling rate [Hz].
    probe_x_m : ndarray, shape (n_probes,)
        Probe positions downstream of the forcing nozzle [m].
    la_m : float or None
        Light attenuation length L_a [m] of I = I0 exp(-h/L_a).
    forcing_hz : float or None
        Forcing frequency f0 [Hz].
    dark_counts : float, ndarray of shape (n_probes,), or None
        Detector output with the light off, per probe or shared [same unit as intensity].
    volts_per_count : float or None
        ADC scale [V/count].
    adc_min_counts, adc_max_counts : float or None
        ADC range, for saturation and dark-clipping flags [counts].
    theta_deg : float or None
        Inclination [deg].
    h_m : float or None
        Mean thickness [m].
    material : str or None
        Material name, e.g. ``"glass-beads"``.
    t0_s : float
        Time of the first sample [s]; phases are referred to it.
    truth_json : str or None
        JSON that a virtual recording carries: the theory's sigma and v_phi per harmonic, and the scene.
    source : str or None
        Where the recording was read from (for messages); not written to files.
    extra : dict
        Further scalar metadata found in a file, kept for round trips.
    """

    intensity: NDArray[Any]
    fs_hz: float
    probe_x_m: NDArray[np.float64]
    la_m: float | None = None
    forcing_hz: float | None = None
    dark_counts: float | NDArray[np.float64] | None = None
    volts_per_count: float | None = None
    adc_min_counts: float | None = None
    adc_max_counts: float | None = None
    theta_deg: float | None = None
    h_m: float | None = None
    material: str | None = None
    t0_s: float = 0.0
    truth_json: str | None = None
    source: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        src = self.source or "recording"
        inten = self.intensity
        if not isinstance(inten, np.ndarray):
            inten = np.asarray(inten)
        if inten.dtype == object or inten.dtype.kind not in "iuf":
            raise RecordingError(
                f"{src}: intensity has dtype {inten.dtype}; expected int16 counts or float volts/counts "
                f"(convert the array, e.g. intensity.astype(np.float32))"
            )
        if inten.ndim == 1:
            inten = inten[np.newaxis, :]
        if inten.ndim != 2:
            raise RecordingError(f"{src}: intensity has shape {inten.shape}; expected (n_probes, n_samples)")
        x = np.atleast_1d(np.asarray(self.probe_x_m, dtype=np.float64))
        if x.ndim != 1 or x.size != inten.shape[0]:
            raise RecordingError(
                f"{src}: probe_x_m has {x.size} positions but intensity has {inten.shape[0]} probes; "
                f"give one position per probe (e.g. --probe-x-m 0.06,0.16,0.66)"
            )
        if not np.all(np.isfinite(x)):
            raise RecordingError(f"{src}: probe_x_m={x.tolist()} holds non-finite positions")
        fs = _check_scalar("fs_hz", self.fs_hz, src)
        if fs is None or fs <= 0:
            raise RecordingError(f"{src}: fs_hz={self.fs_hz!r} must be a positive sampling rate; give --fs-hz")
        object.__setattr__(self, "intensity", inten)
        object.__setattr__(self, "probe_x_m", x)
        object.__setattr__(self, "fs_hz", fs)
        for key in _SCALAR_FLOAT_KEYS:
            object.__setattr__(self, key, _check_scalar(key, getattr(self, key), src))
        if self.t0_s is None:
            object.__setattr__(self, "t0_s", 0.0)
        if self.la_m is not None and self.la_m <= 0:
            raise RecordingError(f"{src}: la_m={self.la_m} must be positive (e.g. --la-mm 3.7 for glass beads)")
        if self.forcing_hz is not None and not (0 < self.forcing_hz < fs / 2):
            raise RecordingError(
                f"{src}: forcing_hz={self.forcing_hz} must lie in (0, fs/2 = {fs / 2:g}) Hz; fix --forcing-hz"
            )
        if self.dark_counts is not None:
            dark = np.asarray(self.dark_counts, dtype=np.float64)
            if dark.ndim == 0:
                object.__setattr__(self, "dark_counts", float(dark))
            elif dark.shape != (inten.shape[0],):
                raise RecordingError(
                    f"{src}: dark_counts has {dark.size} values for {inten.shape[0]} probes; "
                    f"give one value or one per probe"
                )
            else:
                object.__setattr__(self, "dark_counts", dark)
        if self.material is not None:
            object.__setattr__(self, "material", str(self.material))
        if self.truth_json is not None:
            try:
                json.loads(self.truth_json)
            except (TypeError, ValueError) as exc:
                raise RecordingError(f"{src}: truth_json is not valid JSON ({exc})") from exc

    # ---------------------------------------------------------------- views
    @property
    def n_probes(self) -> int:
        """Number of probes."""
        return int(self.intensity.shape[0])

    @property
    def n_samples(self) -> int:
        """Number of samples per probe."""
        return int(self.intensity.shape[1])

    @property
    def duration_s(self) -> float:
        """Record length n_samples / fs [s]."""
        return self.n_samples / self.fs_hz

    def time_s(self) -> NDArray[np.float64]:
        """Sample times t0 + n / fs [s]."""
        return self.t0_s + np.arange(self.n_samples) / self.fs_hz

    def truth(self) -> dict[str, Any] | None:
        """The parsed ``truth_json`` of a virtual recording, or ``None``."""
        return None if self.truth_json is None else json.loads(self.truth_json)

    def metadata(self) -> dict[str, Any]:
        """The optional metadata that are set, as a dict keyed by the contract names."""
        out: dict[str, Any] = {}
        for key in METADATA_KEYS:
            v = getattr(self, key)
            if v is not None:
                out[key] = v
        out.update(self.extra)
        return out

    def with_overrides(self, **overrides: Any) -> Recording:
        """A copy with metadata replaced; ``None`` values are ignored (command-line flags over file)."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise RecordingError(f"unknown recording fields {unknown}; known are {sorted(known)}")
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})


# -------------------------------------------------------------------- .npz
def _npz_payload(rec: Recording) -> dict[str, Any]:
    out: dict[str, Any] = {"intensity": rec.intensity, "fs_hz": np.float64(rec.fs_hz),
                           "probe_x_m": rec.probe_x_m}
    for key, v in rec.metadata().items():
        if isinstance(v, str):
            out[key] = np.str_(v)
        else:
            out[key] = np.asarray(v)
    return out


def write_npz(rec: Recording, path: str | Path, *, compress: bool = False) -> Path:
    """Write ``rec`` to the canonical ``.npz`` format, atomically.

    Parameters
    ----------
    rec : Recording
        The recording.
    path : str or Path
        Target file; it appears only once complete.
    compress : bool, keyword-only
        Use ``np.savez_compressed`` (smaller, slower, and not memory-mappable).
    """
    path = Path(path)
    saver = np.savez_compressed if compress else np.savez
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            saver(fh, **_npz_payload(rec))
    return path


def read_npz(path: str | Path, **overrides: Any) -> Recording:
    """Read a canonical ``.npz`` recording. Keyword arguments override file metadata.

    Raises
    ------
    RecordingError
        For a missing, truncated or corrupt file, an object array (never unpickled), a missing
        ``intensity``, ``fs_hz`` or ``probe_x_m`` without an override, or inconsistent shapes.
    """
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise RecordingError(f"{src}: no such recording file")
    try:
        with np.load(path, allow_pickle=False) as z:
            data: dict[str, Any] = {}
            for key in z.files:
                try:
                    data[key] = z[key]
                except ValueError as exc:
                    raise RecordingError(
                        f"{src}: array {key!r} is an object array, which granchute never unpickles; "
                        f"re-save it as a numeric array"
                    ) from exc
    except RecordingError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise RecordingError(f"{src}: not a readable .npz file (truncated or corrupt?): {exc}") from exc
    return _recording_from_arrays(data, src, overrides)


def _recording_from_arrays(data: Mapping[str, Any], src: str, overrides: Mapping[str, Any]) -> Recording:
    """Build a Recording from name -> value pairs of any format, applying overrides."""
    data = dict(data)
    if "intensity" not in data:
        raise RecordingError(f"{src}: no 'intensity' array (expected shape (n_probes, n_samples))")
    kwargs: dict[str, Any] = {"intensity": data.pop("intensity"), "source": src}
    for key in ("fs_hz", "probe_x_m", *METADATA_KEYS):
        if key in data:
            v = data.pop(key)
            if key in ("material", "truth_json"):
                v = str(np.asarray(v).reshape(()).item()) if np.ndim(v) == 0 else str(v)
            kwargs[key] = v
    extra = {}
    for key, v in data.items():
        arr = np.asarray(v)
        extra[key] = arr.item() if arr.ndim == 0 else arr
    kwargs["extra"] = extra
    for key, v in overrides.items():
        if v is not None:
            kwargs[key] = v
    if kwargs.get("fs_hz") is None:
        raise RecordingError(f"{src}: no fs_hz in the file; give the sampling rate with --fs-hz")
    if kwargs.get("probe_x_m") is None:
        raise RecordingError(f"{src}: no probe_x_m in the file; give the probe positions with --probe-x-m")
    return Recording(**kwargs)


# -------------------------------------------------------------------- registry
Reader = Callable[..., Recording]
Writer = Callable[..., Path]

READERS: dict[str, Reader] = {".npz": read_npz}
"""File suffix -> reader ``(path, **overrides) -> Recording``."""

WRITERS: dict[str, Writer] = {".npz": write_npz}
"""File suffix -> writer ``(recording, path) -> Path``."""


def _suffix(path: Path, table: Mapping[str, Any]) -> str:
    suffix = path.suffix.lower()
    if suffix not in table:
        raise RecordingError(f"{path}: unknown recording format {suffix!r}; known formats are {sorted(table)}")
    return suffix


def read_recording(path: str | Path, **overrides: Any) -> Recording:
    """Read a recording in any registered format (by suffix). Keyword arguments override metadata.

    Parameters
    ----------
    path : str or Path
        The file.
    **overrides
        Recording fields (``fs_hz``, ``probe_x_m``, ``la_m``, ``forcing_hz``, ``dark_counts``, ...)
        that replace the file's values; ``None`` values are ignored.
    """
    path = Path(path)
    return READERS[_suffix(path, READERS)](path, **overrides)


def write_recording(rec: Recording, path: str | Path, **options: Any) -> Path:
    """Write a recording in the format given by the suffix of ``path``, atomically."""
    path = Path(path)
    return WRITERS[_suffix(path, WRITERS)](rec, path, **options)
