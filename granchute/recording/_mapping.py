"""Reading a lab's own files: the input mapping (flags and lab profile) applied to any readable file.

An :class:`InputMapping` says which channels of a file are the probes (``channels``, ``variable``,
``time_column``, ``skip_rows``) and supplies metadata the file may lack (``probe_x_m``, ``fs_hz``,
``la_m``, the dark level, the ADC range, ...). Two mappings are combined: the command-line
``flags`` and a lab ``profile`` (:func:`load_lab_profile`). Precedence: flags, then the file's own
metadata, then the profile (docs/formats.md, "A lab's own files").

- :func:`read_mapped` gives a :class:`Recording`; :func:`mapped_header` its metadata without the
  samples; :func:`iter_mapped_chunks` the samples in blocks, in bounded memory (TDMS, HDF5, MAT
  v7.3, CSV and npz; a MAT v5 file is loaded whole).
- The dark level is carried in ``dark_counts`` (the file's unit): the ``dark`` value, or the
  per-channel mean of ``dark_file`` read with the same mapping. The ADC range goes to
  ``adc_min_counts``/``adc_max_counts`` in the file's unit (volts for float volts).
- The calibration path is not applied here (the command line applies it).

Example::

    from granchute.recording import InputMapping, read_mapped
    rec = read_mapped("scope.csv", InputMapping(probe_x_m=(0.1, 0.3)))     # preamble and time column found
    rec = read_mapped("daq.mat", InputMapping(variable="data", probe_x_m=(0.1, 0.3)))
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from granchute.errors import DataQualityWarning, OptionError, RecordingError, require
from granchute.recording._core import (
    Recording,
    RecordingHeader,
    checked_blocks,
    existing_file,
    recording_from_arrays,
    sampling_rate_from,
)
from granchute.recording._layouts import Layout, Selection, csv_layout, csv_shape, h5_layout, mat_layout, tdms_layout

__all__ = ["InputMapping", "iter_mapped_chunks", "load_lab_profile", "mapped_header", "open_mapped",
           "read_mapped", "sampling_rate_from"]

log = logging.getLogger("granchute.recording")


@dataclass(frozen=True)
class InputMapping:
    """How to read a lab's file: which channels are the probes, and metadata the file may lack.

    Every field is optional (None: not given). Units: ``probe_x_m`` [m], ``la_m`` [m], ``fs_hz``
    and ``forcing_hz`` [Hz], ``theta_deg`` [deg]; ``adc_range`` and ``dark`` in the file's unit
    (counts, or volts for float volts).

    Attributes
    ----------
    channels : tuple of str
        Probe channels, upstream first: TDMS channel names (``group/channel`` when ambiguous),
        CSV column names, HDF5 dataset paths, or 0-based column indices ("0", "1").
    variable : str
        MAT variable or HDF5 dataset holding a 2-D array (probes along its short axis).
    time_column : str
        CSV time column: never a probe; gives fs when none is given.
    skip_rows : int
        CSV lines before the header row.
    adc_range : (float, float)
        ADC limits; samples at or beyond them are masked.
    dark : tuple of float
        Dark level, one value or one per probe.
    dark_file : str
        A lamp-off (or covered-plate) recording read with the same mapping; its per-channel mean
        is the dark level.
    probe_x_m, la_m, fs_hz, forcing_hz, material, theta_deg
        Recording metadata.
    calibration : str
        Path of a CALIBRATION.toml (applied by the command line).
    chute_length_m : float
        Length of the lab's chute [m] (used by ``granchute plan``; never recording metadata).
    """

    channels: tuple[str, ...] | None = None
    variable: str | None = None
    time_column: str | None = None
    skip_rows: int | None = None
    adc_range: tuple[float, float] | None = None
    dark: tuple[float, ...] | None = None
    dark_file: str | None = None
    probe_x_m: tuple[float, ...] | None = None
    la_m: float | None = None
    fs_hz: float | None = None
    forcing_hz: float | None = None
    material: str | None = None
    theta_deg: float | None = None
    calibration: str | None = None
    chute_length_m: float | None = None


_PROFILE_KEYS = {"channels": "channels", "variable": "variable", "time_column": "time_column",
                 "skip_rows": "skip_rows", "probe_x_m": "probe_x_m", "la_m": "la_m", "dark": "dark",
                 "dark_file": "dark_file", "adc_range_v": "adc_range", "calibration": "calibration",
                 "material": "material", "theta_deg": "theta_deg", "fs_hz": "fs_hz", "forcing_hz": "forcing_hz",
                 "chute_length_m": "chute_length_m"}


def _floats(value: Any, key: str, src: str) -> tuple[float, ...]:
    vals = value if isinstance(value, list | tuple) else [value]
    try:
        return tuple(float(v) for v in vals)
    except (TypeError, ValueError):
        raise RecordingError(f"{src}: {key} = {value!r} is not a number or a list of numbers") from None


def load_lab_profile(path: str | Path) -> InputMapping:
    """Read a lab profile (TOML): a lab's standing values, so the daily command needs no flags.

    Keys: ``channels`` (list, or "A,B"), ``variable``, ``time_column``, ``skip_rows``,
    ``probe_x_m`` [m], ``la_m`` [m], ``dark`` (scalar or list, the file's unit), ``dark_file``,
    ``adc_range_v`` ([min, max], the file's unit), ``calibration``, ``material``, ``theta_deg``
    [deg], ``fs_hz`` [Hz], ``forcing_hz`` [Hz], ``chute_length_m`` [m] (for ``granchute plan``).
    Relative paths (``dark_file``, ``calibration``) are resolved against the profile's folder.

    Raises
    ------
    RecordingError
        For a missing file, invalid TOML, an unknown key or a value of the wrong kind.
    """
    import tomllib

    p = Path(path)
    src = str(p)
    try:
        with open(p, "rb") as fh:
            doc = tomllib.load(fh)
    except OSError as exc:
        raise RecordingError(f"lab profile {src}: cannot read it ({exc.strerror}); check the --lab path") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        why = " ".join(str(exc).split())
        raise RecordingError(f"lab profile {src} is not valid TOML (UTF-8 text): {why}") from exc
    unknown = sorted(set(doc) - set(_PROFILE_KEYS))
    if unknown:
        raise RecordingError(f"lab profile {src}: unknown keys {unknown}; the keys are {sorted(_PROFILE_KEYS)}")
    out: dict[str, Any] = {}
    for key, v in doc.items():
        name = _PROFILE_KEYS[key]
        if name == "channels":
            if not (isinstance(v, str) or (isinstance(v, list) and all(isinstance(c, str | int) for c in v))):
                raise RecordingError(f"{src}: channels = {v!r}: give a list of names or 0-based indices, "
                                     f'e.g. channels = ["Dev1/ai0", "Dev1/ai1"]')
            out[name] = tuple(str(c).strip() for c in (v.split(",") if isinstance(v, str) else v))
        elif name in ("probe_x_m", "dark"):
            out[name] = _floats(v, key, src)
        elif name == "adc_range":
            r = _floats(v, key, src)
            if len(r) != 2 or not r[0] < r[1]:
                raise RecordingError(f"{src}: adc_range_v = {v!r}: give [min, max] with min < max")
            out[name] = r
        elif name in ("la_m", "theta_deg", "fs_hz", "forcing_hz", "chute_length_m"):
            out[name] = _floats(v, key, src)[0]
        elif name == "skip_rows":
            if not isinstance(v, int) or v < 0:
                raise RecordingError(f"{src}: skip_rows = {v!r}: give a whole number of lines >= 0")
            out[name] = v
        elif name in ("dark_file", "calibration"):
            q = Path(str(v)).expanduser()
            out[name] = str(q if q.is_absolute() else p.parent / q)
        else:
            out[name] = str(v)
    return InputMapping(**out)


# ------------------------------------------------------------------ combining flags, file and profile
_EMPTY = InputMapping()


def _selection(flags: InputMapping, profile: InputMapping) -> Selection:
    def pick(name: str) -> Any:
        v = getattr(flags, name)
        return getattr(profile, name) if v is None else v

    return Selection(channels=pick("channels"), variable=pick("variable"), time_column=pick("time_column"),
                     skip_rows=pick("skip_rows"))


def _metadata(m: InputMapping) -> dict[str, Any]:
    """The Recording fields an InputMapping sets (None values left out; the dark level apart)."""
    out: dict[str, Any] = {"fs_hz": m.fs_hz, "la_m": m.la_m, "forcing_hz": m.forcing_hz, "material": m.material,
                           "theta_deg": m.theta_deg,
                           "probe_x_m": None if m.probe_x_m is None else np.asarray(m.probe_x_m, dtype=float)}
    if m.adc_range is not None:
        lo, hi = (float(v) for v in m.adc_range)
        if not lo < hi:
            raise OptionError(f"ADC range {m.adc_range!r}: give MIN,MAX with MIN < MAX (e.g. --adc-range-v -5,5)")
        out["adc_min_counts"], out["adc_max_counts"] = lo, hi
    if m.dark is not None:
        out["dark_counts"] = m.dark[0] if len(m.dark) == 1 else np.asarray(m.dark, dtype=float)
    return {k: v for k, v in out.items() if v is not None}


@dataclass(frozen=True)
class _Plan:
    path: Path
    src: str
    suffix: str
    layout: Layout | None  # None: the file is in granchute's own layout, read by its format's reader
    overrides: dict[str, Any]  # flags, then "defaults" (the profile)


def _native(path: Path, suffix: str, sel: Selection, src: str) -> bool:
    """True when the file is in granchute's own layout and nothing in ``sel`` asks for a mapping."""
    if sel.channels is not None or sel.variable is not None:
        if suffix == ".npz":
            raise RecordingError(f"{src}: a .npz recording holds only its probes; --channels and --variable apply "
                                 f"to TDMS, MAT, HDF5 and CSV files")
        return False
    if suffix == ".npz":
        return True
    if suffix == ".tdms":
        return False  # the TDMS layout reader covers granchute's own TDMS too
    if suffix == ".csv":
        if sel.time_column is not None or sel.skip_rows is not None:
            return False
        from granchute.recording._layouts import _TIME_NAME

        shape = csv_shape(path, src, None)
        with open(path, encoding="utf-8-sig", errors="replace") as fh:  # latin-1 exports go the mapped way
            first = next((i for i, line in enumerate(fh) if line.strip() and not line.lstrip().startswith("#")), -1)
        cols = shape.columns
        return (shape.header_line == first and shape.units is None and shape.sep == "," and shape.decimal == "."
                and not any(_TIME_NAME.match(c) for c in (cols[1:] if cols[:1] == ["t_s"] else cols)))
    if suffix == ".mat":
        return _mat_native(path, src)
    h5py: Any = require("h5py", extra="io", feature="reading HDF5 recordings")
    try:
        with h5py.File(path, "r") as f:
            dims = getattr(f.get("intensity"), "shape", None)
    except OSError as exc:
        raise RecordingError(f"{src}: not a readable HDF5 file (truncated or corrupt?): {exc}") from exc
    # an (n_samples, n_probes) intensity is read through the layout reader, which turns it round
    return dims is not None and (len(dims) != 2 or dims[0] <= dims[1] or 1 in dims)


def _mat_native(path: Path, src: str) -> bool:
    """A MAT file with ``intensity`` as probes × samples (MATLAB's view); a transposed one is mapped."""
    from granchute.recording._mat import _is_v73

    if _is_v73(path):
        h5py: Any = require("h5py", extra="io", feature="reading MAT v7.3 recordings")
        try:
            with h5py.File(path, "r") as f:
                dims = tuple(f["intensity"].shape[::-1]) if "intensity" in f else None
        except OSError as exc:
            raise RecordingError(f"{src}: not a readable MAT v7.3 file: {exc}") from exc
    else:
        from granchute.recording._mat import v5_variables

        dims = next((s for n, s, _c in v5_variables(path, src) if n == "intensity"), None)
    return dims is not None and (len(dims) != 2 or dims[0] <= dims[1] or 1 in dims)


def _has_dataset(path: Path, name: str) -> bool:
    h5py: Any = require("h5py", extra="io", feature="reading HDF5 recordings")
    with h5py.File(path, "r") as f:
        return name in f


def _plan(path: str | Path, flags: InputMapping, profile: InputMapping | None, *,
          with_dark_file: bool = True, whole: bool = False) -> _Plan:
    from granchute.recording import FORMATS

    profile = profile or _EMPTY
    p, src = existing_file(path)
    suffix = p.suffix.lower()
    if suffix not in FORMATS:
        raise RecordingError(f"{src}: unknown recording format {suffix!r}; known formats are {sorted(FORMATS)}")
    sel = _selection(flags, profile)
    overrides = _metadata(flags)
    defaults = _metadata(profile)
    native = _native(p, suffix, sel, src)
    layout = None
    if not native:
        both = {**overrides, "defaults": defaults}
        if suffix == ".tdms":
            layout = tdms_layout(p, src, sel, both)
        elif suffix == ".csv":
            layout = csv_layout(p, src, sel, both, whole=whole)
        elif suffix == ".mat":
            layout = mat_layout(p, src, sel)
        elif sel.variable is None and sel.channels is None:
            layout = h5_layout(p, src, replace(sel, variable="/intensity") if _has_dataset(p, "intensity") else sel)
        else:
            layout = h5_layout(p, src, sel)
        log.info("%s: probes %s", src, ", ".join(layout.names))
    plan = _Plan(p, src, suffix, layout, {**overrides, "defaults": defaults})
    if with_dark_file:
        plan = _with_dark_file(plan, flags, profile)
    return plan


def _with_dark_file(plan: _Plan, flags: InputMapping, profile: InputMapping) -> _Plan:
    """Put the dark file's per-channel mean in the overrides (a flag's) or the defaults (a profile's)."""
    if flags.dark is not None:
        return plan
    dark_file = flags.dark_file if flags.dark_file is not None else (
        profile.dark_file if profile.dark is None else None)
    if dark_file is None:
        return plan
    header = _header(plan)
    stripped_flags = replace(flags, dark=None, dark_file=None, fs_hz=header.fs_hz,
                             probe_x_m=tuple(float(x) for x in header.probe_x_m))
    dark_plan = _plan(dark_file, stripped_flags, replace(profile, dark=None, dark_file=None), with_dark_file=False)
    dark_header = _header(dark_plan)
    if dark_header.n_probes != header.n_probes:
        raise RecordingError(f"dark file {dark_file}: {dark_header.n_probes} probes for {header.n_probes} in "
                             f"{plan.src}; record the dark level with the same channels")
    total = np.zeros(header.n_probes)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataQualityWarning)  # a dark recording is dark by design
        for _start, block in _chunks(dark_plan, dark_header, 1 << 18):
            total += block.sum(axis=1, dtype=np.float64)
    if dark_header.n_samples == 0:
        raise RecordingError(f"dark file {dark_file} holds no samples; record a few seconds with the lamp off")
    mean = total / dark_header.n_samples
    log.info("dark level from %s: %s", dark_file, ", ".join(f"{v:.6g}" for v in mean))
    overrides = dict(plan.overrides)
    if flags.dark_file is not None:
        overrides["dark_counts"] = mean
    else:
        overrides["defaults"] = {**overrides["defaults"], "dark_counts": mean}
    return replace(plan, overrides=overrides)


def _header(plan: _Plan) -> RecordingHeader:
    from granchute.recording import read_header

    if plan.layout is None:
        return read_header(plan.path, **plan.overrides)
    lay = plan.layout
    return RecordingHeader.from_fields(lay.n_probes, lay.n_samples, lay.dtype, plan.suffix, lay.meta,
                                       src=plan.src, overrides=plan.overrides)


def _chunks(plan: _Plan, header: RecordingHeader, chunk_samples: int) -> Iterator[tuple[int, NDArray[Any]]]:
    from granchute.recording import iter_chunks

    if plan.layout is None:
        yield from iter_chunks(plan.path, chunk_samples=chunk_samples, **plan.overrides)
        return
    yield from checked_blocks(plan.src, header, plan.layout.chunks(chunk_samples))


# ------------------------------------------------------------------ public
def read_mapped(path: str | Path, flags: InputMapping = _EMPTY, profile: InputMapping | None = None) -> Recording:
    """Read any readable file as a Recording, with the mapping of ``flags`` and ``profile`` applied.

    Parameters
    ----------
    path : str or Path
        The recording (.npz, .tdms, .mat, .h5/.hdf5, .csv).
    flags : InputMapping
        The command line's mapping: wins over the file's metadata.
    profile : InputMapping, optional
        A lab profile's (:func:`load_lab_profile`): used where neither flags nor file give a value.

    Raises
    ------
    RecordingError
        When the file cannot be mapped: the one-line message lists what the file holds
        (variables, datasets, channels or columns, with shapes) and the flag that selects them.
    """
    from granchute.recording import read_recording

    plan = _plan(path, flags, profile, whole=True)
    if plan.layout is None:
        return read_recording(plan.path, **plan.overrides)
    intensity = plan.layout.read()  # first: a whole CSV read completes the metadata from its time column
    data = {**plan.layout.meta, "intensity": intensity}
    return recording_from_arrays(data, plan.src, plan.overrides)


def mapped_header(path: str | Path, flags: InputMapping = _EMPTY,
                  profile: InputMapping | None = None) -> RecordingHeader:
    """Metadata, shape and dtype of a mapped file, without reading its samples (see :func:`read_mapped`)."""
    return _header(_plan(path, flags, profile))


def iter_mapped_chunks(path: str | Path, flags: InputMapping = _EMPTY, profile: InputMapping | None = None, *,
                       chunk_samples: int = 1 << 20) -> Iterator[tuple[int, NDArray[Any]]]:
    """The probes' samples of a mapped file in ``(start, block)`` pairs, in bounded memory.

    ``block`` has shape (n_probes, m), m = ``chunk_samples`` (the last shorter). Memory stays
    bounded by a few blocks for TDMS (npTDMS ``data_chunks``), HDF5 and MAT v7.3 (h5py slices),
    CSV (pyarrow's streaming reader, else pandas chunks) and npz; a MAT v5 file is loaded whole
    (scipy.io cannot read part of one).
    """
    if not (isinstance(chunk_samples, int | np.integer) and chunk_samples > 0):
        raise OptionError(f"chunk_samples={chunk_samples!r} must be a positive integer (e.g. 1 << 20)")
    plan = _plan(path, flags, profile)
    yield from _chunks(plan, _header(plan), int(chunk_samples))


def open_mapped(path: str | Path, flags: InputMapping = _EMPTY, profile: InputMapping | None = None, *,
                chunk_samples: int = 1 << 20) -> tuple[RecordingHeader, Iterator[tuple[int, NDArray[Any]]]]:
    """:func:`mapped_header` and :func:`iter_mapped_chunks` of one file, mapped once (a dark file read once)."""
    if not (isinstance(chunk_samples, int | np.integer) and chunk_samples > 0):
        raise OptionError(f"chunk_samples={chunk_samples!r} must be a positive integer (e.g. 1 << 20)")
    p = Path(path)
    if p.suffix.lower() == ".csv" and p.is_file() and p.stat().st_size <= WHOLE_CSV_BYTES:
        # Parsed whole (on every core when pyarrow is installed): no counting pass, no streaming
        # reader; the same samples as the streamed blocks (tests/test_mapping.py).
        rec = read_mapped(path, flags, profile)
        dtype = rec.intensity.dtype
        placeholder = np.broadcast_to(np.zeros((), dtype=dtype), rec.intensity.shape)
        header = RecordingHeader(n_probes=rec.n_probes, n_samples=rec.n_samples, dtype=dtype, format=".csv",
                                 meta=replace(rec, intensity=placeholder))
        return header, _slices(rec.intensity, int(chunk_samples))
    plan = _plan(path, flags, profile)
    header = _header(plan)
    return header, _chunks(plan, header, int(chunk_samples))


WHOLE_CSV_BYTES = 256 << 20
"""CSV files up to this size [bytes] are parsed whole by :func:`open_mapped` (memory about twice the
file's size), larger ones streamed in blocks (memory bounded by the block size)."""


def _slices(intensity: NDArray[Any], chunk_samples: int) -> Iterator[tuple[int, NDArray[Any]]]:
    for start in range(0, intensity.shape[1], chunk_samples):
        yield start, intensity[:, start:start + chunk_samples]


def mapping_fields() -> tuple[str, ...]:
    """The field names of :class:`InputMapping`, in order."""
    return tuple(f.name for f in fields(InputMapping))


def as_mapping(values: Mapping[str, Any]) -> InputMapping:
    """An InputMapping from a dict (unknown names raise OptionError)."""
    unknown = sorted(set(values) - set(mapping_fields()))
    if unknown:
        raise OptionError(f"unknown input-mapping fields {unknown}; known are {list(mapping_fields())}")
    return InputMapping(**values)
