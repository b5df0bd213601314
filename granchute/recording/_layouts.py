"""A lab's own file layouts: which samples of a TDMS, MAT, HDF5 or CSV file are the probes.

Each ``*_layout`` function opens a file, picks the probe channels a :class:`Selection` names (or the
only sensible default) and returns a :class:`Layout`: the file's metadata (contract names and the
file's own, e.g. ``Fs``, ``wf_increment``), the shape and dtype of the probes' samples and two
readers (whole, and chunk by chunk in bounded memory). When nothing selects the probes, the error
lists what the file holds, with shapes, and names the flag that would select them.
"""

from __future__ import annotations

import logging
import re
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from granchute.errors import DataQualityWarning, RecordingError, require

__all__ = ["Layout", "Selection", "csv_layout", "h5_layout", "mat_layout", "tdms_layout"]

log = logging.getLogger("granchute.recording")

_SMALL = 64  # metadata arrays hold at most this many values; larger ones are data, not metadata


@dataclass(frozen=True)
class Selection:
    """What picks the probes in a file: the mapping flags of :class:`~granchute.recording.InputMapping`."""

    channels: tuple[str, ...] | None = None
    variable: str | None = None
    time_column: str | None = None
    skip_rows: int | None = None


@dataclass(frozen=True)
class Layout:
    """The probes of a file: metadata, shape, dtype, and how to read them."""

    meta: dict[str, Any]
    n_probes: int
    n_samples: int
    dtype: np.dtype[Any]
    read: Callable[[], NDArray[Any]]
    chunks: Callable[[int], Iterator[NDArray[Any]]]
    names: tuple[str, ...]


def _shape(shape: tuple[int, ...]) -> str:
    return "scalar" if len(shape) == 0 or shape == (1, 1) else "×".join(str(n) for n in shape)


def _listing(items: list[tuple[str, tuple[int, ...]]]) -> str:
    return ", ".join(f"{name} ({_shape(shape)})" for name, shape in items) or "nothing"


def _orient(shape: tuple[int, int], name: str, src: str, *, matlab_dims: tuple[int, int]) -> bool:
    """True when the probes run along axis 1 of an array of ``shape`` (samples × probes): the short axis."""
    if shape[0] == shape[1]:
        raise RecordingError(f"{src}: variable {name!r} is {_shape(shape)}: square, so which axis holds the probes "
                             f"is unclear; give the probes as --channels of 1-D variables, or save it as "
                             f"samples × probes with more samples than probes")
    transposed = shape[0] > shape[1]
    n_probes, n_samples = min(shape), max(shape)
    rows, cols = matlab_dims
    what = "samples × channels" if (rows > cols) else "channels × samples"
    msg = (f"{src}: variable {name!r} is {rows}×{cols} ({what}): read as {n_probes} probes of {n_samples} samples "
           f"(probes along the short axis)")
    if n_probes > _SMALL or n_samples < 10 * n_probes:
        warnings.warn(msg + "; check the orientation", DataQualityWarning, stacklevel=4)
    else:
        log.info(msg)
    return transposed


def _numeric_2d(arr_shape: tuple[int, ...], dtype: np.dtype[Any], name: str, src: str, flag: str) -> None:
    if dtype.kind not in "iuf":
        raise RecordingError(f"{src}: {name!r} holds {dtype} data; expected numbers (int16 counts or float volts); "
                             f"name a numeric one with {flag}")
    if max(arr_shape, default=0) < 2:
        raise RecordingError(f"{src}: {name!r} holds {_shape(arr_shape)} value(s), not samples; name the samples × "
                             f"probes matrix with {flag}")
    if len(arr_shape) != 2:
        raise RecordingError(f"{src}: {name!r} has shape {_shape(arr_shape)}; {flag} needs a 2-D array "
                             f"(samples × probes); give 1-D channels with --channels instead")


def _meta_value(v: Any) -> Any | None:
    """A small value worth keeping as metadata (a number, text or a short vector), else None."""
    if isinstance(v, str | bytes):
        return v.decode() if isinstance(v, bytes) else v
    arr = np.asarray(v)
    if arr.dtype.kind in "US":
        return str(arr.item()) if arr.size == 1 else None
    if arr.dtype.kind not in "iufb" or arr.size > _SMALL or arr.size == 0:
        return None
    arr = np.squeeze(arr)
    return arr.item() if arr.ndim == 0 else arr


def _index_or_name(token: str, names: list[str]) -> int | None:
    """The position of ``token`` in ``names``: exact, then case- and space-insensitive, then a 0-based index."""
    if token in names:
        return names.index(token)
    for norm in (lambda n: n.strip().lower(), lambda n: re.sub(r"\s*[\(\[].*?[\)\]]\s*$", "", n).strip().lower()):
        keys = [norm(n) for n in names]
        if norm(token) in keys:
            return keys.index(norm(token))
    if token.strip().isdigit() and int(token) < len(names):
        return int(token)
    return None


# ------------------------------------------------------------------ TDMS
def tdms_layout(path: Path, src: str, sel: Selection, overrides: dict[str, Any]) -> Layout:
    """Probe channels of a TDMS file: ``--channels`` names (``group/channel`` when ambiguous), else the one group."""
    tdms: Any = require("nptdms", extra="io", feature="reading TDMS recordings")
    from granchute.recording._tdms import _read_notes, _require_numbers, channel_metadata, iter_tdms_chunks

    with _read_notes(src):
        try:
            f = tdms.TdmsFile.read_metadata(str(path))
        except Exception as exc:  # npTDMS raises ValueError, KeyError, struct.error, EOFError on bad files
            raise RecordingError(f"{src}: not a readable TDMS file (truncated or corrupt?): {exc}") from exc
        everything = [(g, c) for g in f.groups() for c in g.channels()]
        listing = _listing([(f"{g.name}/{c.name}", (len(c),)) for g, c in everything])
        if sel.channels is None:
            groups = [g for g in f.groups() if g.channels()]
            if len(groups) != 1:
                raise RecordingError(f"{src}: {len(groups)} TDMS groups hold channels; the file holds {listing}; "
                                     f"name the probe channels with --channels A,B (group/channel when ambiguous)")
            picked = [(groups[0], c) for c in groups[0].channels()]
        else:
            picked = [_tdms_channel(tok, everything, src, listing) for tok in sel.channels]
        _require_numbers([(c.name, c.dtype) for _, c in picked], src)
        props: dict[str, Any] = dict(f.properties)
        for g in dict.fromkeys(g for g, _ in picked):
            props.update(g.properties)
        data, channels, n = channel_metadata(props, [c for _, c in picked], src, overrides)
    kinds = {np.dtype(c.dtype) for c in channels}
    if len(kinds) > 1:
        raise RecordingError(f"{src}: the channels have different dtypes {sorted(str(k) for k in kinds)}; "
                             f"export them with one data type")
    dtype = kinds.pop()
    from granchute.recording._bounds import check_stored, declared_bytes

    check_stored(declared_bytes((len(channels), n), dtype.itemsize), path.stat().st_size,
                 f"channels {[c.name for c in channels]}", src)  # TDMS is never compressed
    pairs = [(g.name, c.name) for g, c in picked]

    def read() -> NDArray[Any]:
        with _read_notes(src):
            full = tdms.TdmsFile.read(str(path))
            return np.stack([full[gn][cn][:] for gn, cn in pairs])

    def chunks(m: int) -> Iterator[NDArray[Any]]:
        return iter_tdms_chunks(path, _DtypeOnly(dtype), m, channels=pairs)  # type: ignore[arg-type]

    return Layout(data, len(pairs), n, dtype, read, chunks, tuple(f"{gn}/{cn}" for gn, cn in pairs))


@dataclass(frozen=True)
class _DtypeOnly:
    dtype: np.dtype[Any]


def _tdms_channel(token: str, everything: list[tuple[Any, Any]], src: str, listing: str) -> tuple[Any, Any]:
    hits = [(g, c) for g, c in everything if c.name == token]
    if not hits and "/" in token:
        gname, _, cname = token.partition("/")
        hits = [(g, c) for g, c in everything if g.name == gname and c.name == cname]
    if not hits and token.strip().isdigit() and int(token) < len(everything):
        hits = [everything[int(token)]]
    if len(hits) == 1:
        return hits[0]
    if not hits:
        raise RecordingError(f"{src}: no TDMS channel {token!r}; the file holds {listing}; "
                             f"name the probe channels with --channels")
    names = [f"{g.name}/{c.name}" for g, c in hits]
    raise RecordingError(f"{src}: channel {token!r} is in {len(hits)} groups; name one as group/channel in "
                         f"--channels ({', '.join(names)})")


# ------------------------------------------------------------------ HDF5 and MAT v7.3
def _h5_items(f: Any) -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    f.visititems(lambda name, obj: out.append(("/" + name, obj)) if hasattr(obj, "shape") else None)
    return [(n, o) for n, o in out if not n.startswith(("/#refs#", "/#subsystem#"))]


def _h5_attrs(obj: Any, src: str) -> dict[str, Any]:
    from granchute.recording._hdf5 import checked_attr

    out: dict[str, Any] = {}
    for key in obj.attrs:
        if key.startswith("MATLAB_"):
            continue
        try:
            v = _meta_value(checked_attr(obj.attrs, key, src))
        except (OSError, TypeError, KeyError):
            continue
        if v is not None:
            out[key] = v
    return out


def h5_layout(path: Path, src: str, sel: Selection, *, matlab: bool = False) -> Layout:
    """Probe datasets of an HDF5 (or MAT v7.3) file: ``--channels /a,/b`` (1-D each) or ``--variable /data`` (2-D)."""
    from granchute.recording._hdf5 import check_h5_samples

    h5py: Any = require("h5py", extra="io", feature="reading HDF5 recordings")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise RecordingError(f"{src}: not a readable HDF5 file (truncated or corrupt?): {exc}") from exc
    with f:
        items = _h5_items(f)
        shapes = [(n.lstrip("/") if matlab else n, tuple(o.shape[::-1]) if matlab else tuple(o.shape))
                  for n, o in items]
        listing = _listing(shapes)
        what = "variables" if matlab else "datasets"
        if matlab and sel.variable is None and sel.channels is None and "intensity" in f:
            sel = replace(sel, variable="intensity")  # a samples × probes intensity, MATLAB's orientation
        if sel.variable is None and sel.channels is None:
            raise RecordingError(f"{src}: no 'intensity' {what[:-1]}; the file holds {listing}; name the 2-D one "
                                 f"with --variable NAME, or 1-D channels with --channels A,B")

        def find(name: str) -> str:
            key = name if name.startswith("/") else "/" + name
            try:
                link = f.get(key, getlink=True)
            except (KeyError, ValueError):  # a path through a missing group
                link = None
            if isinstance(link, h5py.ExternalLink):
                raise RecordingError(f"{src}: {name!r} is an external link to another file; granchute reads only "
                                     f"data stored in the file itself: copy the data into it "
                                     f"(h5py: f[name] = f[name][()])")
            try:
                obj = f[key] if key in f else None
            except KeyError:  # a soft link to nothing
                target = link.path if isinstance(link, h5py.SoftLink) else "?"
                raise RecordingError(f"{src}: {name!r} is a link to {target!r}, which the file does not hold; "
                                     f"name the dataset itself with --channels or --variable") from None
            if obj is not None and hasattr(obj, "shape"):
                if getattr(obj, "external", None):
                    raise RecordingError(f"{src}: dataset {name!r} keeps its samples in another file (external "
                                         f"storage); granchute reads only data stored in the file itself")
                return key
            raise RecordingError(f"{src}: no {what[:-1]} {name!r}; the file holds {listing}; name one with "
                                 f"{'--variable' if sel.variable else '--channels'}")

        meta = _h5_attrs(f, src)
        for n, o in items:  # small datasets are metadata (MATLAB scalars such as Fs)
            if o.size <= _SMALL and o.dtype.kind in "iufSU":
                v = _meta_value(o[()])
                if v is not None:
                    meta.setdefault(n.rsplit("/", 1)[-1], v)
        if sel.variable is not None:
            key = find(sel.variable)
            ds = f[key]
            _numeric_2d(ds.shape, ds.dtype, key, src, "--variable")
            check_h5_samples(ds, key, src)
            for obj in (ds.parent, ds):
                meta.update(_h5_attrs(obj, src))
            dims = tuple(ds.shape[::-1]) if matlab else tuple(ds.shape)
            probes_on_axis1 = _orient(ds.shape, key.lstrip("/") if matlab else key, src, matlab_dims=dims)
            n_samples, n_probes = (ds.shape if probes_on_axis1 else ds.shape[::-1])
            keys, dtype = [key], ds.dtype
            picked = _column_indices(sel.channels, int(n_probes), sel.variable, src)
            if picked is not None:
                n_probes = len(picked)
        else:
            picked = None
            keys = [find(c) for c in sel.channels or ()]
            dsets = [f[k] for k in keys]
            for k, d in zip(keys, dsets, strict=True):
                check_h5_samples(d, k, src)
            for k, d in zip(keys, dsets, strict=True):
                if d.ndim != 1 and not (d.ndim == 2 and 1 in d.shape):
                    raise RecordingError(f"{src}: {what[:-1]} {k!r} has shape {_shape(d.shape)}; --channels "
                                         f"needs 1-D ones; give a 2-D array with --variable {k}")
            lengths = [int(d.size) for d in dsets]
            if len(set(lengths)) > 1:
                raise RecordingError(f"{src}: the channels have {lengths} samples; every probe needs the same "
                                     f"length (truncate the longer ones)")
            dtypes = {d.dtype for d in dsets}
            if len(dtypes) > 1:
                raise RecordingError(f"{src}: the channels have different dtypes {sorted(map(str, dtypes))}")
            for obj in (dsets[0].parent, *dsets):
                meta.update(_h5_attrs(obj, src))
            n_probes, n_samples, dtype = len(keys), lengths[0], dsets[0].dtype
            probes_on_axis1 = False
            if dtype.kind not in "iuf":
                raise RecordingError(f"{src}: {keys[0]!r} holds {dtype} data; expected numbers")

    def block(f: Any, a: int, b: int) -> NDArray[Any]:
        if sel.variable is not None:
            ds = f[keys[0]]
            raw = ds[a:b, :] if probes_on_axis1 else ds[:, a:b]
            rows = raw.T if probes_on_axis1 else raw
            return np.ascontiguousarray(rows if picked is None else rows[picked])
        return np.stack([_slice_1d(f[k], a, b) for k in keys])

    def read() -> NDArray[Any]:
        with h5py.File(path, "r") as f:
            return block(f, 0, n_samples)

    def chunks(m: int) -> Iterator[NDArray[Any]]:
        with h5py.File(path, "r") as f:
            for a in range(0, n_samples, m):
                yield block(f, a, min(a + m, n_samples))

    return Layout(meta, int(n_probes), int(n_samples), np.dtype(dtype), read, chunks, tuple(keys))


def _column_indices(channels: tuple[str, ...] | None, n_probes: int, variable: str, src: str) -> list[int] | None:
    """``--channels`` beside ``--variable``: 0-based indices along the matrix's probe axis (None: all)."""
    if channels is None:
        return None
    out = []
    for c in channels:
        try:
            i = int(str(c).strip())
        except ValueError:
            i = -1
        if not 0 <= i < n_probes:
            raise RecordingError(f"{src}: --channels {c!r}: beside --variable {variable}, --channels takes 0-based "
                                 f"probe indices of that matrix (0 to {n_probes - 1}); give e.g. --channels 0,1")
        out.append(i)
    return out


def _slice_1d(ds: Any, a: int, b: int) -> NDArray[Any]:
    if ds.ndim == 1:
        return np.asarray(ds[a:b])
    return np.asarray(ds[a:b, 0] if ds.shape[1] == 1 else ds[0, a:b])


# ------------------------------------------------------------------ MAT v5
def mat_layout(path: Path, src: str, sel: Selection) -> Layout:
    """Probes of a MAT file: ``--variable NAME`` (2-D, orientation detected) or ``--channels`` of 1-D variables."""
    from granchute.recording._mat import _is_v73

    if _is_v73(path):
        return h5_layout(path, src, sel, matlab=True)
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    from granchute.recording._mat import _V5_BROKEN, v5_variables

    listing = _listing([(n, s) for n, s, _cls in v5_variables(path, src)])
    try:
        raw = loadmat(path, squeeze_me=False, chars_as_strings=True)
    except NotImplementedError as exc:
        raise RecordingError(f"{src}: a MAT v7.3 file without its header; install h5py and re-save it") from exc
    except (*_V5_BROKEN, MatReadError) as exc:
        raise RecordingError(f"{src}: not a readable MAT file (truncated or corrupt?): {exc}; re-export or re-copy "
                             f"it") from exc
    variables = {k: v for k, v in raw.items() if not k.startswith("__")}
    if sel.variable is None and sel.channels is None and "intensity" in variables:
        sel = replace(sel, variable="intensity")  # a samples × probes intensity, MATLAB's orientation
    if sel.variable is None and sel.channels is None:
        raise RecordingError(f"{src}: no 'intensity' variable; the file holds {listing}; name the samples × probes "
                             f"matrix with --variable NAME (or 1-D channels with --channels A,B)")
    meta = {k: mv for k, v in variables.items() if (mv := _meta_value(v)) is not None}
    if sel.variable is not None:
        if sel.variable not in variables:
            raise RecordingError(f"{src}: no variable {sel.variable!r}; the file holds {listing}; name one with "
                                 f"--variable")
        arr = np.asarray(variables[sel.variable])
        _numeric_2d(arr.shape, arr.dtype, sel.variable, src, "--variable")
        on_axis1 = _orient(arr.shape, sel.variable, src, matlab_dims=arr.shape)
        inten = np.ascontiguousarray(arr.T if on_axis1 else arr)
        meta.pop(sel.variable, None)
        names: tuple[str, ...] = (sel.variable,)
        wanted = _column_indices(sel.channels, inten.shape[0], sel.variable, src)
        if wanted is not None:
            inten = np.ascontiguousarray(inten[wanted])
            names = tuple(f"{sel.variable}[{i}]" for i in wanted)
    else:
        missing = [c for c in sel.channels or () if c not in variables]
        if missing:
            raise RecordingError(f"{src}: no variable {missing[0]!r}; the file holds {listing}; name them with "
                                 f"--channels")
        cols = [np.ravel(np.asarray(variables[c])) for c in sel.channels or ()]
        if len({c.size for c in cols}) > 1:
            raise RecordingError(f"{src}: the channels have {[c.size for c in cols]} samples; every probe needs the "
                                 f"same length")
        inten = np.stack(cols)
        names = tuple(sel.channels or ())
        for c in names:
            meta.pop(c, None)
    if inten.dtype.kind not in "iuf":
        raise RecordingError(f"{src}: {names[0]!r} holds {inten.dtype} data; expected numbers")

    def chunks(m: int) -> Iterator[NDArray[Any]]:
        for a in range(0, inten.shape[1], m):
            yield inten[:, a:a + m]

    return Layout(meta, inten.shape[0], inten.shape[1], inten.dtype, lambda: inten, chunks, names)


# ------------------------------------------------------------------ CSV
_TIME_NAME = re.compile(r"^\s*(t|t_s|time|seconds?|zeit|temps)\s*([\(\[]\s*(?P<unit>[mµu]?s)\s*[\)\]])?\s*$",
                        re.IGNORECASE)
_UNIT = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
_FS_KEYS = {"fs_hz": "fs_hz", "fs": "fs", "sample_rate": "sample_rate", "samplerate": "SampleRate",
            "sampling_rate": "sample_rate", "dt": "dt", "sample_interval": "dt", "wf_increment": "wf_increment"}


@dataclass(frozen=True)
class CsvShape:
    """Where the header and the data start (0-based lines) and how the file is written."""

    header_line: int
    data_start: int
    columns: list[str]
    units: list[str] | None
    sep: str
    decimal: str
    encoding: str
    meta: dict[str, Any]


_UNIT_CELL = re.compile(r"^\s*([\(\[].*[\)\]]|[mµu]?s|[mµu]?v|seconds?|volts?|[mµu]?a|counts?|-|)\s*$", re.IGNORECASE)


def _split(line: str, sep: str) -> list[str]:
    import csv

    try:
        return [c.strip() for c in next(csv.reader([line], delimiter=sep))] if line.strip() else []
    except csv.Error as exc:  # e.g. a field of more than 131072 characters: not a CSV export of samples
        raise RecordingError(f"a line of {len(line)} characters cannot be split into CSV fields ({exc}); "
                             f"this is not a CSV export of samples, or give the rows to skip with --skip-rows N"
                             ) from None


def _is_numeric(cells: list[str], decimal: str) -> bool:
    if not cells:
        return False
    try:
        [float(c.replace(decimal, ".") if decimal != "." else c) for c in cells]
    except ValueError:
        return False
    return True


def _guess_sep(line: str) -> tuple[str, str]:
    if ";" in line:
        return ";", "," if re.search(r"\d,\d", line) else "."
    if "\t" in line:
        return "\t", "."
    return ",", "."


def _head_lines(path: Path, skip_rows: int | None) -> tuple[list[str], str]:
    """The lines up to and including the first numeric row (or the row after the header), and the encoding."""
    for encoding in ("utf-8-sig", "latin-1"):
        lines: list[str] = []
        try:
            with open(path, encoding=encoding, newline="") as fh:
                for lineno, line in enumerate(fh):
                    lines.append(line.rstrip("\r\n"))
                    s = line.strip()
                    past_header = skip_rows is None or lineno > skip_rows
                    if past_header and s and not s.startswith("#"):
                        sep, dec = _guess_sep(s)
                        if _is_numeric(_split(s, sep), dec):
                            break
                    if lineno >= 10_000:
                        break
        except UnicodeDecodeError:
            continue
        return lines, encoding
    raise AssertionError("latin-1 decodes every byte")  # pragma: no cover


def _preamble_meta(head: list[tuple[int, str]], sep: str, dec: str, src: str) -> dict[str, Any]:
    """``# key = value`` lines, and preamble rows naming a rate or a period (``Sample Interval,1e-05``)."""
    from granchute.recording._csv import _parse_value

    meta: dict[str, Any] = {}
    for i, s in head:
        st = s.strip()
        if st.startswith("#") and "=" in st:
            key, _, val = st[1:].partition("=")
            if key.strip():
                meta[key.strip()] = _parse_value(key.strip(), val, src, i + 1)
            continue
        cells = _split(st.lstrip("#"), sep)
        key = cells[0].strip().lower().replace(" ", "_").rstrip(":") if cells else ""
        if len(cells) >= 2 and key in _FS_KEYS:
            try:
                meta.setdefault(_FS_KEYS[key], float(cells[1].replace(dec, ".") if dec != "." else cells[1]))
            except ValueError:
                pass
    return meta


def csv_shape(path: Path, src: str, skip_rows: int | None) -> CsvShape:
    """Find the header row (see :func:`_csv_shape`); errors of a line name the file."""
    try:
        return _csv_shape(path, src, skip_rows)
    except RecordingError as exc:
        msg = str(exc)
        raise RecordingError(msg if msg.startswith(src) else f"{src}: {msg}") from None


def _csv_shape(path: Path, src: str, skip_rows: int | None) -> CsvShape:
    """Find the header row: the last non-numeric row before the first numeric one (or the row after ``skip_rows``).

    A row of units under the header (``(s),(V)`` or ``second,Volt``) is recognised and skipped.
    """
    lines, encoding = _head_lines(path, skip_rows)
    first_data = len(lines) - 1
    data_line = lines[first_data] if lines else ""
    sep, dec = _guess_sep(data_line)
    if not _is_numeric(_split(data_line, sep), dec):
        first = next((ln.strip() for ln in lines if ln.strip()), "")
        holds = f" (it holds text rows such as {first[:80]!r})" if first else " (it is empty)"
        raise RecordingError(f"{src}: no numeric data rows were found in the first {len(lines)} lines{holds}"
                             + ("" if skip_rows is not None else "; give the number of lines before the header "
                                                                 "row with --skip-rows N"))
    head = [(i, s) for i, s in enumerate(lines[:first_data]) if s.strip()]
    meta = _preamble_meta(head, sep, dec, src)
    named = [i for i, s in head if not s.strip().startswith("#") and (skip_rows is None or i >= skip_rows)]
    if skip_rows is not None:
        if skip_rows >= len(lines) or not named:
            raise RecordingError(f"{src}: --skip-rows {skip_rows} leaves no header row before the data")
        named = named[:2]
    if not named:
        raise RecordingError(f"{src}: no header row before the first numeric row (line {first_data + 1}); name "
                             f"the columns in a header row, or give --skip-rows N")
    units = None
    header_line = named[-1]
    cells = _split(lines[header_line].lstrip("#"), sep)
    if len(named) >= 2 and all(_UNIT_CELL.match(c) for c in cells):
        prev = _split(lines[named[-2]].lstrip("#"), sep)
        if len(prev) == len(cells):
            units, header_line, cells = cells, named[-2], prev
    return CsvShape(header_line, first_data, cells, units, sep, dec, encoding, meta)


def _csv_columns(cols: list[str], sel: Selection, src: str) -> tuple[int | None, list[int]]:
    """The time column's index (named, or found by its name) and the probe columns' indices."""
    listing = ", ".join(repr(c) for c in cols)
    if sel.time_column is not None:
        t_idx = _index_or_name(sel.time_column, cols)
        if t_idx is None:
            raise RecordingError(f"{src}: no time column {sel.time_column!r}; the columns are {listing}; "
                                 f"name one with --time-column")
    else:
        t_idx = next((i for i, c in enumerate(cols) if _TIME_NAME.match(c)), None)
    if sel.channels is None:
        probes = [i for i in range(len(cols)) if i != t_idx]
    else:
        probes = []
        for tok in sel.channels:
            i = _index_or_name(tok, cols)
            if i is None:
                raise RecordingError(f"{src}: no column {tok!r}; the columns are {listing}; name the probes with "
                                     f"--channels (names or 0-based indices)")
            if i == t_idx:
                raise RecordingError(f"{src}: column {cols[i]!r} is the time column, never a probe; drop it from "
                                     f"--channels")
            if i in probes:
                raise RecordingError(f"{src}: column {cols[i]!r} is given twice in --channels; name each probe once")
            probes.append(i)
    if not probes:
        raise RecordingError(f"{src}: no probe columns; the columns are {listing}; name them with --channels")
    return t_idx, probes


def _time_unit(shape: CsvShape, t_idx: int) -> float:
    """Seconds per unit of the time column, from its name (``Time (ms)``) or the units row."""
    m = _TIME_NAME.match(shape.columns[t_idx])
    u = m.group("unit") if m and m.group("unit") else None
    if u is None and shape.units:
        u = shape.units[t_idx].strip("()[] ").lower().replace("seconds", "s").replace("second", "s")
    return _UNIT.get((u or "s").lower().replace("µ", "u"), 1.0)


def csv_layout(path: Path, src: str, sel: Selection, overrides: dict[str, Any], *, whole: bool = False) -> Layout:
    """Probe columns of a CSV file: a free-text preamble skipped, a time column never a probe.

    fs comes from the flags, else the preamble, else the time column ((n - 1) / (t_last - t_first),
    to 9 significant digits); the time column is then checked against it (a gap is an error).
    With ``whole``, the file is to be read at once: the rows are not counted beforehand
    (``n_samples`` is 0), and ``read()`` completes ``meta`` from the time column.
    """
    from granchute.recording._core import sampling_rate_from

    shape = csv_shape(path, src, sel.skip_rows)
    cols = shape.columns
    t_idx, probes = _csv_columns(cols, sel, src)
    use = ([t_idx] if t_idx is not None else []) + probes
    meta = dict(shape.meta)
    skip = shape.data_start
    n = 0 if whole else _count_rows(path, skip)
    unit = 1.0 if t_idx is None else _time_unit(shape, t_idx)
    rate_given = overrides.get("fs_hz") is not None or sampling_rate_from(meta) is not None
    if t_idx is not None and not whole:
        t_first, t_last = _first_last_time(path, src, shape, skip, t_idx)
        _time_metadata(meta, t_first * unit, t_last * unit, n, rate_given)

    def split(values: NDArray[np.float64], start: int) -> NDArray[np.float64]:
        if not np.all(np.isfinite(values)):
            r, c = (int(v) for v in np.argwhere(~np.isfinite(values))[0])
            raise RecordingError(f"{src}: data row {start + r} (from 0), column {cols[use[c]]!r} is empty or not "
                                 f"finite; re-export the channel without gaps")
        if t_idx is None:
            return values.T
        fs = overrides.get("fs_hz") or sampling_rate_from(meta)
        if fs:
            _check_times(values[:, 0] * unit, start, float(fs), float(meta.get("t0_s", 0.0)), src=src,
                         name=cols[t_idx])
        return values[:, 1:].T

    def read() -> NDArray[Any]:
        values = next(iter(_frames(path, src, shape, skip, use, chunk=None)))
        if t_idx is not None and whole and values.shape[0]:
            _time_metadata(meta, values[0, 0] * unit, values[-1, 0] * unit, values.shape[0], rate_given)
        return np.ascontiguousarray(split(values, 0))

    def chunks(m: int) -> Iterator[NDArray[Any]]:
        start = 0
        for values in _frames(path, src, shape, skip, use, chunk=m):
            yield np.ascontiguousarray(split(values, start))
            start += values.shape[0]

    return Layout(meta, len(probes), n, np.dtype(np.float64), read, chunks, tuple(cols[i] for i in probes))


def _time_metadata(meta: dict[str, Any], t_first: float, t_last: float, n: int, rate_given: bool) -> None:
    """t0 [s] from the first time; fs [Hz] from the span when no rate is given."""
    from granchute.recording._core import rate_from_period

    meta.setdefault("t0_s", float(t_first))
    if not rate_given and n >= 2 and t_last > t_first:
        meta["fs"] = rate_from_period((float(t_last) - float(t_first)) / (n - 1))


def _check_times(t: NDArray[np.float64], start: int, fs: float, t0: float, *, src: str, name: str) -> None:
    """A time column off t0 + i/fs by more than a quarter period (a gap, or another rate) is an error."""
    if t.size == 0:
        return
    err = np.arange(start, start + t.size, dtype=np.float64)  # one buffer: expected times, then |t - expected|
    err /= fs
    err += t0
    np.subtract(t, err, out=err)
    np.abs(err, out=err)
    tol = 0.25 / fs + 1e-9 * max(abs(float(t[0])), abs(float(t[-1])))
    if float(err.max()) > tol:
        i = int(np.argmax(err > tol))
        expect = t0 + (start + i) / fs
        raise RecordingError(f"{src}: data row {start + i}: {name} = {t[i]!r} s but t0 + row/fs = {expect!r} s "
                             f"at fs = {fs:g} Hz: a gap in the record, or another rate; give the right --fs-hz or "
                             f"export the record without gaps")


def _frames(path: Path, src: str, shape: CsvShape, skip: int, use: list[int], *,
            chunk: int | None) -> Iterator[NDArray[np.float64]]:
    """The columns ``use`` (in that order) of the data rows: whole (``chunk`` None) or in blocks of ``chunk`` rows.

    With pyarrow, decimal points and UTF-8 text, a whole read goes through pandas' pyarrow engine and
    a chunked one through pyarrow's streaming reader (:func:`~granchute.recording._csv.stream_float_blocks`,
    which hands a bad block to pandas' C engine for its message); else pandas' C engine.
    """
    from granchute.recording._csv import has_pyarrow, stream_float_blocks

    arrow = shape.decimal == "." and shape.encoding == "utf-8-sig" and has_pyarrow()
    if chunk is not None and arrow:
        def c_engine() -> Iterator[NDArray[np.float64]]:
            return _pandas_frames(path, src, shape, skip, use, chunk=chunk, arrow=False)

        yield from stream_float_blocks(path, skip, len(shape.columns), use, sep=shape.sep, chunk=chunk,
                                       fallback=c_engine)
        return
    yield from _pandas_frames(path, src, shape, skip, use, chunk=chunk, arrow=arrow)


def _pandas_frames(path: Path, src: str, shape: CsvShape, skip: int, use: list[int], *,
                   chunk: int | None, arrow: bool) -> Iterator[NDArray[np.float64]]:
    import pandas as pd

    order = sorted(range(len(use)), key=lambda k: use[k])
    back = np.argsort(order)  # the columns are read in file order, then put in the order of `use`
    use = sorted(use)

    def reorder(a: NDArray[np.float64]) -> NDArray[np.float64]:
        return a if np.array_equal(back, np.arange(back.size)) else a[:, back]

    try:
        if chunk is None and arrow:
            # a whole read: pandas' pyarrow engine parses on every core
            frame = pd.read_csv(path, skiprows=skip, header=None, usecols=use, sep=shape.sep, dtype=np.float64,
                                engine="pyarrow", na_values=[""], keep_default_na=False)
            yield reorder(np.asarray(frame, dtype=np.float64))
            return
        reader = pd.read_csv(path, skiprows=skip, header=None, usecols=use, sep=shape.sep, decimal=shape.decimal,
                             dtype=np.float64, engine="c", chunksize=chunk, skip_blank_lines=True,
                             encoding=shape.encoding, na_filter=True, keep_default_na=False, na_values=[""],
                             index_col=False)
        if chunk is None:
            yield reorder(np.asarray(reader, dtype=np.float64))
            return
        for df in reader:
            yield reorder(np.asarray(df, dtype=np.float64))
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{src}: unreadable CSV data after line {skip} ({exc}); check that every row "
                             f"holds {len(shape.columns)} numbers separated by {shape.sep!r}, or give --skip-rows") \
            from exc


def _count_rows(path: Path, skip: int) -> int:
    """Non-blank lines after the first ``skip`` (streamed in 4 MiB blocks; ``\\n`` or ``\\r\\n`` line ends)."""
    n = 0
    buf = bytearray(2 + (1 << 22))
    view = memoryview(buf)
    buf[:2] = b"\n\n"  # the two bytes before each block: the lines before the data ended
    with open(path, "rb") as fh:
        for _ in range(skip):
            fh.readline()
        last = b"\n"
        while got := fh.readinto(view[2:]):
            a = np.frombuffer(buf, np.uint8, count=2 + got)
            ends = np.flatnonzero(a[2:] == 10) + 2
            before = a[ends - 1]
            blank = (before == 10) | ((before == 13) & (a[ends - 2] == 10))
            n += ends.size - int(np.count_nonzero(blank))
            last = bytes(a[-1:])
            buf[:2] = bytes(a[-2:])
        if last not in (b"\n", b""):
            n += 1
    return n


def _first_last_time(path: Path, src: str, shape: CsvShape, skip: int, t_idx: int) -> tuple[float, float]:
    """The first and last values of the time column (the last read from the file's tail)."""
    def value(line: bytes) -> float:
        cell = _split(line.decode(shape.encoding, "replace"), shape.sep)[t_idx]
        return float(cell.replace(shape.decimal, ".") if shape.decimal != "." else cell)

    with open(path, "rb") as fh:
        for _ in range(skip):
            fh.readline()
        first = fh.readline()
        while first and not first.strip():
            first = fh.readline()
        fh.seek(0, 2)
        size = fh.tell()
        fh.seek(max(size - 65536, 0))
        tail = [ln for ln in fh.read().splitlines() if ln.strip()]
    try:
        return value(first), value(tail[-1])
    except (ValueError, IndexError):
        raise RecordingError(f"{src}: the time column {shape.columns[t_idx]!r} does not hold numbers; give "
                             f"--fs-hz, or name the time column with --time-column") from None
