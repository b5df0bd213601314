"""The Recording type and what every file format shares: metadata names, validation, headers.

A :class:`Recording` holds ``intensity`` of shape (n_probes, n_samples) (int16 ADC counts or float
volts/counts), the sampling rate ``fs_hz``, the probe positions ``probe_x_m`` (downstream of the
forcing nozzle) and optional metadata named as in the Recording contract (docs/formats.md).
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from granchute.errors import DataQualityWarning, RecordingError

__all__ = [
    "METADATA_KEYS",
    "PER_PROBE_KEYS",
    "Recording",
    "RecordingHeader",
    "SampleChecker",
    "sampling_rate_from",
]

FS_NAMES: tuple[str, ...] = ("fs_hz", "fs", "Fs", "sample_rate", "SampleRate")
"""Metadata names that hold a sampling rate [Hz], in the order they are looked up."""

PERIOD_NAMES: tuple[str, ...] = ("dt", "wf_increment")
"""Metadata names that hold a sampling period [s]; the rate is its inverse, to 9 significant digits."""


def rate_from_period(period: float) -> float:
    """1/period rounded to 9 significant digits [Hz]: LabVIEW's ``wf_increment`` = 1e-5 s is 100000 Hz.

    A DAQ stores the period as the double nearest 1/fs; its inverse is then off by one ulp or so
    (99999.99999999999 for 1e-5), which changes block sizes and frequency grids downstream.
    """
    fs = 1.0 / float(period)
    return float(f"{fs:.9g}") if math.isfinite(fs) else fs


def _short(v: Any) -> str:
    """A metadata value as a message shows it (arrays by their first values)."""
    a = np.asarray(v)
    if a.ndim == 0:
        return repr(a.item())
    return f"{a.ravel()[:3].tolist()}{'...' if a.size > 3 else ''} (shape {a.shape})"


def sampling_rate_from(meta: Mapping[str, Any]) -> float | None:
    """The sampling rate [Hz] a file's metadata give, or None.

    Looks up ``fs_hz``, ``fs``, ``Fs``, ``sample_rate``, ``SampleRate`` (rates [Hz]) and then
    ``dt``, ``wf_increment`` (periods [s], inverted and rounded to 9 significant digits). Values
    that are not positive finite scalars are skipped.
    """
    for names, is_period in ((FS_NAMES, False), (PERIOD_NAMES, True)):
        for name in names:
            if name not in meta:
                continue
            try:
                v = float(np.asarray(meta[name], dtype=np.float64).reshape(()))
            except (TypeError, ValueError):
                continue
            if math.isfinite(v) and v > 0:
                return rate_from_period(v) if is_period else v
    return None

METADATA_KEYS: tuple[str, ...] = (
    "la_m", "forcing_hz", "dark_counts", "volts_per_count", "adc_min_counts", "adc_max_counts",
    "theta_deg", "h_m", "material", "t0_s", "truth_json",
)
"""Optional metadata names, shared by every file format (docs/formats.md, the Recording contract)."""

_SCALAR_FLOAT_KEYS = ("la_m", "forcing_hz", "volts_per_count", "adc_min_counts", "adc_max_counts",
                      "theta_deg", "h_m", "t0_s")


def existing_file(path: str | Path) -> tuple[Path, str]:
    """``path`` as a Path and as the string messages name it by, after checking that the file exists.

    Raises
    ------
    RecordingError
        When there is no such file: every reader starts with this.
    """
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"{p}: no such recording file")
    return p, str(p)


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
    """Photodetector traces of several probes and their metadata (docs/formats.md, the Recording contract).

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
            raise RecordingError(f"{src}: probe_x_m={x.tolist()} holds non-finite positions; give finite positions "
                                 f"[m] downstream of the nozzle (e.g. --probe-x-m 0.06,0.16)")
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



PER_PROBE_KEYS: frozenset[str] = frozenset({"probe_x_m", "dark_counts", "saturated_fraction",
                                            "dark_clipped_fraction"})
"""Metadata that may hold one value per probe (formats without arrays keep them per channel)."""


# -------------------------------------------------------------------- headers
@dataclass(frozen=True, eq=False)
class RecordingHeader:
    """Everything a recording file says except its samples: what :func:`read_header` returns.

    It carries the same metadata attributes as :class:`Recording` (``fs_hz``, ``probe_x_m``,
    ``la_m``, ..., ``extra``), validated the same way and with the same overrides applied, plus the
    shape and dtype of the samples, so that out-of-core code can plan its pass before reading.

    Attributes
    ----------
    n_probes, n_samples : int
        Shape of ``intensity`` in the file.
    dtype : numpy.dtype
        Its dtype (int16 counts, or float).
    format : str
        The file suffix, e.g. ``".npz"``.
    meta : Recording
        The metadata as a Recording whose ``intensity`` is a zero-stride placeholder of the right
        shape and dtype (it holds no samples: never analyse it). Attribute access on the header
        falls through to it: ``header.fs_hz``, ``header.la_m``, ``header.metadata()``.
    """

    n_probes: int
    n_samples: int
    dtype: np.dtype[Any]
    format: str
    meta: Recording

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in ("meta", "intensity"):
            raise AttributeError(name)
        return getattr(self.meta, name)

    @property
    def duration_s(self) -> float:
        """Record length n_samples / fs [s]."""
        return self.n_samples / float(self.meta.fs_hz)

    @classmethod
    def from_fields(cls, n_probes: int, n_samples: int, dtype: Any, fmt: str, data: Mapping[str, Any], *,
                    src: str, overrides: Mapping[str, Any]) -> RecordingHeader:
        """Validate metadata ``data`` (and ``overrides``) for a file of the given shape and dtype."""
        dt = np.dtype(dtype)
        placeholder = np.broadcast_to(np.zeros((), dtype=dt), (int(n_probes), int(n_samples)))
        meta = recording_from_arrays({**data, "intensity": placeholder}, src, overrides, check_samples=False)
        return cls(n_probes=int(n_probes), n_samples=int(n_samples), dtype=dt, format=fmt, meta=meta)

    def recording(self, intensity: NDArray[Any]) -> Recording:
        """A Recording of these metadata with the given samples (e.g. one chunk)."""
        return replace(self.meta, intensity=intensity)


# -------------------------------------------------------------------- sample checks
class SampleChecker:
    """Checks samples as they are read, whole or chunk by chunk, with messages naming file and channel.

    - NaN or infinite samples are an error (:class:`RecordingError`): a gap in a trace would
      silently bias every spectrum.
    - A dark channel (every sample 0, or at or below the dark level or the bottom ADC code) and a
      saturated channel (more than half of the samples at the top ADC code, or, without a known
      ADC range, at the dtype's maximum) are **warnings** (:class:`DataQualityWarning`): the file
      is consistent and the other probes remain usable, so the caller decides (drop the probe, or
      stop). A channel that clips more than 1% of its samples gets a warning too.
    """

    def __init__(self, src: str, n_probes: int, *, dtype: Any, adc_min: float | None, adc_max: float | None,
                 dark: Any = None, probe_x_m: Any = None) -> None:
        self.src = src
        self.dtype = np.dtype(dtype)
        self.x = None if probe_x_m is None else np.asarray(probe_x_m, dtype=np.float64)
        if adc_max is None and self.dtype.kind in "iu":
            adc_max = float(np.iinfo(self.dtype).max)
        self.adc_min, self.adc_max = adc_min, adc_max
        d = None if dark is None else np.broadcast_to(np.asarray(dark, dtype=np.float64), (n_probes,))
        self.dark = d
        self.n = 0
        self.lo = np.full(n_probes, np.inf)
        self.hi = np.full(n_probes, -np.inf)
        self.n_top = np.zeros(n_probes, dtype=np.int64)
        self.n_bottom = np.zeros(n_probes, dtype=np.int64)

    def _channel(self, k: int) -> str:
        where = "" if self.x is None or k >= self.x.size else f" (x = {self.x[k]:g} m)"
        return f"channel {k}{where}"

    def update(self, start: int, block: NDArray[Any]) -> None:
        """Check ``block`` of shape (n_probes, m), whose first sample has index ``start``."""
        if block.dtype.kind == "f":
            bad = ~np.isfinite(block)
            if bad.any():
                k, i = (int(v) for v in np.argwhere(bad)[0])
                count = int(np.count_nonzero(bad[k]))
                raise RecordingError(
                    f"{self.src}: {self._channel(k)} holds {count} NaN or infinite samples in this stretch, the first "
                    f"at sample {start + i}; fix: re-export the channel without gaps, or cut the record before "
                    f"sample {start + i}")
        if block.shape[1] == 0:
            return
        lo = block.min(axis=1).astype(np.float64)
        hi = block.max(axis=1).astype(np.float64)
        np.minimum(self.lo, lo, out=self.lo)
        np.maximum(self.hi, hi, out=self.hi)
        if self.adc_max is not None:
            for kk in np.flatnonzero(hi >= self.adc_max):
                self.n_top[kk] += np.count_nonzero(block[kk] >= self.adc_max)
        if self.adc_min is not None:
            for kk in np.flatnonzero(lo <= self.adc_min):
                self.n_bottom[kk] += np.count_nonzero(block[kk] <= self.adc_min)
        self.n += block.shape[1]

    def finish(self) -> None:
        """Warn about dark, saturated and clipping channels seen so far."""
        if self.n == 0:
            return
        for k in range(self.lo.size):
            ch = self._channel(k)
            dark_level = -np.inf if self.dark is None else self.dark[k]
            if (self.lo[k] == self.hi[k] == 0) or self.hi[k] <= dark_level or (
                    self.adc_min is not None and self.hi[k] <= self.adc_min):
                warnings.warn(
                    f"{self.src}: {ch} is dark: every sample is <= {self.hi[k]:g}, at the dark level; the lamp was off "
                    f"or the detector is unplugged; drop this probe from the analysis or check its cable",
                    DataQualityWarning, stacklevel=3)
            elif self.n_top[k] > 0.5 * self.n:
                warnings.warn(
                    f"{self.src}: {ch} is saturated: {100 * self.n_top[k] / self.n:.3g}% of its samples sit at the top "
                    f"of the ADC range ({self.adc_max:g}); lower the detector gain (or the lamp) and record again, or "
                    f"drop this probe", DataQualityWarning, stacklevel=3)
            elif self.n_top[k] + self.n_bottom[k] > 0.01 * self.n:
                warnings.warn(
                    f"{self.src}: {ch} clips {100 * (self.n_top[k] + self.n_bottom[k]) / self.n:.3g}% of its samples "
                    f"at the ADC limits; its harmonics are distorted; lower the gain or drop this probe",
                    DataQualityWarning, stacklevel=3)
            elif self.lo[k] == self.hi[k]:
                warnings.warn(
                    f"{self.src}: {ch} is constant ({self.lo[k]:g}): no signal; check the detector or drop this probe",
                    DataQualityWarning, stacklevel=3)


def checked_blocks(src: str, header: RecordingHeader,
                   blocks: Iterable[NDArray[Any]]) -> Iterator[tuple[int, NDArray[Any]]]:
    """``(start, block)`` pairs of ``blocks``, each checked as it comes (:class:`SampleChecker`).

    Every block must hold ``header.n_probes`` rows, and together ``header.n_samples`` samples per
    probe (fewer means a truncated file, or one that changed while read); the warnings about dark or
    saturated channels come after the last block.
    """
    chk = SampleChecker(src, header.n_probes, dtype=header.dtype, adc_min=header.adc_min_counts,
                        adc_max=header.adc_max_counts, dark=header.dark_counts, probe_x_m=header.probe_x_m)
    start = 0
    for block in blocks:
        if block.shape[0] != header.n_probes:
            raise RecordingError(f"{src}: a block has {block.shape[0]} probes, the header {header.n_probes}")
        chk.update(start, block)
        yield start, block
        start += block.shape[1]
    if start != header.n_samples:
        raise RecordingError(f"{src}: read {start} samples per probe but the header says {header.n_samples}; the "
                             f"file is truncated or changed while read")
    chk.finish()


def check_samples(rec: Recording) -> Recording:
    """Run :class:`SampleChecker` over a whole Recording (errors for NaN, warnings for dead channels)."""
    chk = SampleChecker(rec.source or "recording", rec.n_probes, dtype=rec.intensity.dtype,
                        adc_min=rec.adc_min_counts, adc_max=rec.adc_max_counts, dark=rec.dark_counts,
                        probe_x_m=rec.probe_x_m)
    chk.update(0, rec.intensity)
    chk.finish()
    return rec


# -------------------------------------------------------------------- building
def _as_text(v: Any) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.ndarray):
        if v.ndim == 0:
            return _as_text(v.item())
        if v.dtype.kind in "US":
            return "".join(_as_text(c) for c in v.ravel().tolist())
    return str(v)


def recording_from_arrays(data: Mapping[str, Any], src: str, overrides: Mapping[str, Any], *,
                          check_samples: bool = True) -> Recording:
    """Build a Recording from name -> value pairs of any format, applying overrides.

    Parameters
    ----------
    data : mapping
        ``intensity`` plus the contract names (``fs_hz``, ``probe_x_m``, ...); any other name goes
        to ``extra``.
    src : str
        The file, for messages.
    overrides : mapping
        Recording fields that replace the file's values (command-line flags); ``None`` is ignored.
        The entry ``defaults`` (a mapping of Recording fields, e.g. a lab profile's) gives values
        used only where neither the file nor the other overrides give one.
    check_samples : bool, keyword-only
        Run :class:`SampleChecker` on the samples.
    """
    data = dict(data)
    overrides = dict(overrides)
    defaults = dict(overrides.pop("defaults", None) or {})
    unusable_rates = []
    if data.get("fs_hz") is None:
        fs = sampling_rate_from(data)
        if fs is not None:
            data["fs_hz"] = fs
        else:
            unusable_rates = [f"{n} = {_short(data[n])}" for n in (*FS_NAMES, *PERIOD_NAMES) if n in data]
    if "intensity" not in data:
        raise RecordingError(f"{src}: no 'intensity' array (expected shape (n_probes, n_samples))")
    kwargs: dict[str, Any] = {"intensity": data.pop("intensity"), "source": src}
    shape = np.shape(kwargs["intensity"])
    if len(shape) in (1, 2) and 0 in shape:
        raise RecordingError(f"{src}: intensity has shape {shape}: the file holds no samples; re-export the "
                             f"recording (a few seconds of every probe), or leave this file out")
    for key in ("fs_hz", "probe_x_m", *METADATA_KEYS):
        if key in data:
            v = data.pop(key)
            if key in ("material", "truth_json"):
                v = _as_text(v)
            kwargs[key] = v
    extra: dict[str, Any] = {}
    for key, v in data.items():
        arr = np.asarray(v)
        if arr.dtype == object:
            raise RecordingError(f"{src}: metadata {key!r} is an object array; store numbers or text")
        if key in PER_PROBE_KEYS:
            extra[key] = np.atleast_1d(arr)
        elif arr.dtype.kind in "US":
            extra[key] = _as_text(arr)
        else:
            extra[key] = arr.item() if arr.ndim == 0 else arr
    kwargs["extra"] = extra
    known = {f.name for f in fields(Recording)}
    for key, v in overrides.items():
        if key not in known or key in ("intensity", "source"):
            raise RecordingError(f"{src}: cannot override {key!r}; the metadata that flags can override are "
                                 f"{sorted(known - {'intensity', 'source', 'extra'})}")
        if v is not None:
            kwargs[key] = v
    for key, v in defaults.items():
        if key not in known or key in ("intensity", "source"):
            raise RecordingError(f"{src}: {key!r} is not a recording field a default can set")
        if v is not None and kwargs.get(key) is None:
            kwargs[key] = v
    if kwargs.get("fs_hz") is None:
        if unusable_rates:
            raise RecordingError(f"{src}: the file's {', '.join(unusable_rates)} is not a positive finite sampling "
                                 f"rate (or period); give the sampling rate with --fs-hz")
        raise RecordingError(f"{src}: no fs_hz in the file; give the sampling rate with --fs-hz")
    if kwargs.get("probe_x_m") is None:
        raise RecordingError(f"{src}: no probe_x_m in the file; give the probe positions with --probe-x-m")
    rec = Recording(**kwargs)
    if check_samples:
        check_samples_fn(rec)
    return rec


check_samples_fn = check_samples
_recording_from_arrays = recording_from_arrays  # the foundation's name


def flat_metadata(rec: Recording) -> dict[str, Any]:
    """``fs_hz``, ``probe_x_m`` and every metadata value that is set, for the writers."""
    from granchute.recording._bounds import METADATA_MAX_BYTES, check_metadata_size

    out: dict[str, Any] = {"fs_hz": rec.fs_hz, "probe_x_m": rec.probe_x_m}
    out.update(rec.metadata())
    where = rec.source or "recording"
    for key, v in out.items():  # refuse to write what the readers would refuse to read
        if isinstance(v, str):
            if len(v) > METADATA_MAX_BYTES // 4:
                check_metadata_size(len(v.encode("utf-8")), key, f"{where} (writing)")
            continue
        try:
            arr = np.asarray(v)
        except (TypeError, ValueError):
            arr = np.empty((), dtype=object)
        if arr.dtype.kind in "OV":
            raise RecordingError(f"{where}: metadata {key!r} is a {type(v).__name__}, which no granchute reader "
                                 f"reads back (files never hold pickles); store a number, a numeric array or a "
                                 f"string (e.g. json.dumps of it) in extra, or drop it")
        check_metadata_size(arr.nbytes, key, f"{where} (writing)", shape=arr.shape)
    return out
