"""CSV recordings: ``# key = value`` header lines, a column header row, one column per probe.

::

    # fs_hz = 100000.0
    # probe_x_m = 0.06, 0.16, 0.66
    # la_m = 0.0037
    # material = "glass-beads"
    # intensity_dtype = int16
    t_s,probe_0,probe_1,probe_2
    0.0,7012,7320,6554
    1e-05,7008,7315,6560
    ...

- Values: numbers as written (an integer stays an int), lists comma-separated (a one-element list
  ends with a comma, ``0.5,``), text either bare (``glass-beads``) or JSON-quoted (``"a, b"``; the
  writer quotes text that would otherwise read back as a number, a list or not at all).
- Comment lines without ``=`` are ignored. ``intensity_dtype`` (written by granchute) restores
  the dtype; without it, integral data are read as the smallest of int16/int32/int64 that holds
  them, and anything else as float64.
- An optional first column ``t_s`` gives the sample times. It must agree with ``fs_hz`` (within
  1% of a sample period) and gives ``t0_s``; without ``fs_hz`` in the header, fs is taken from it.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from granchute._fileio import atomic_path
from granchute.errors import RecordingError
from granchute.recording._core import (
    METADATA_KEYS,
    PER_PROBE_KEYS,
    Recording,
    RecordingHeader,
    existing_file,
    flat_metadata,
    recording_from_arrays,
)

__all__ = ["iter_csv_chunks", "read_csv", "read_csv_header", "stream_float_blocks", "write_csv"]

_TEXT_KEYS = frozenset({"material", "truth_json"})
_FLOAT_KEYS = frozenset({"fs_hz", *METADATA_KEYS} - _TEXT_KEYS - {"dark_counts"})
_TIME = "t_s"
_DTYPE_KEY = "intensity_dtype"
_WRITE_BLOCK = 1 << 16


# ------------------------------------------------------------------ header values
def _format_value(key: str, v: Any, src: str) -> str:
    if isinstance(v, str):
        raw_ok = "\n" not in v and "\r" not in v and v == v.strip() and v and not v.startswith('"')
        if raw_ok and _parse_value(key, v, src, 0) == v:
            return v
        return json.dumps(v)
    arr = np.asarray(v)
    if arr.dtype.kind in "US":
        return json.dumps(str(arr))
    if arr.ndim == 0:
        return _format_number(arr.item())
    if arr.ndim != 1 or arr.size == 0:
        raise RecordingError(f"{src}: metadata {key!r} has shape {arr.shape}; a CSV header holds numbers, text and "
                             f"1-D lists only; write this recording as .npz or .h5 instead")
    text = ", ".join(_format_number(x) for x in arr.tolist())
    return text + ("," if arr.size == 1 else "")


def _format_number(x: Any) -> str:
    if isinstance(x, bool | np.bool_):
        return str(int(x))
    if isinstance(x, int | np.integer):
        return str(int(x))
    return repr(float(x))


def _parse_number(text: str) -> int | float:
    t = text.strip()
    try:
        return int(t)
    except ValueError:
        return float(t)


def _parse_value(key: str, text: str, src: str, lineno: int) -> Any:
    t = text.strip()
    if t.startswith('"'):
        try:
            v = json.loads(t)
        except ValueError as exc:
            raise RecordingError(f"{src}: line {lineno}: {key} = {t} is not a valid quoted string; "
                                 f"close the quotes or remove them") from exc
        if not isinstance(v, str):
            raise RecordingError(f"{src}: line {lineno}: {key} = {t} is not a quoted string")
        return v
    if key in _TEXT_KEYS:
        return t
    parts = t.split(",")
    is_list = len(parts) > 1
    if is_list and parts[-1].strip() == "":
        parts = parts[:-1]
    try:
        nums = [_parse_number(p) for p in parts]
    except ValueError:
        if key in _FLOAT_KEYS or key in PER_PROBE_KEYS:
            raise RecordingError(f"{src}: line {lineno}: {key} = {t!r} is not a number{' list' if is_list else ''}; "
                                 f"fix the header line or override it (e.g. --{key.replace('_', '-')})") from None
        return t
    if not is_list:
        return nums[0]
    return np.asarray(nums, dtype=np.int64 if all(isinstance(n, int) for n in nums) else np.float64)


def _read_preamble(path: Path, src: str) -> tuple[dict[str, Any], list[str], int]:
    """Header metadata, column names, and the number of lines before the first data row."""
    meta: dict[str, Any] = {}
    try:
        fh = open(path, encoding="utf-8", newline="")
    except OSError as exc:
        raise RecordingError(f"{src}: cannot open the recording file: {exc}") from exc
    with fh:
        lineno = 0
        try:
            for line in fh:
                lineno += 1
                s = line.strip()
                if not s:
                    continue
                if s.startswith("#"):
                    body = s[1:]
                    if "=" in body:
                        key, _, val = body.partition("=")
                        key = key.strip()
                        if key:
                            meta[key] = _parse_value(key, val, src, lineno)
                    continue
                columns = [c.strip() for c in next(csv.reader([s]))]
                return meta, columns, lineno
        except UnicodeDecodeError as exc:
            raise RecordingError(f"{src}: line {lineno + 1} is not UTF-8 text: is this really a CSV file? "
                                 f"({exc})") from exc
    raise RecordingError(f"{src}: no column header row and no data; expected a row like 'probe_0,probe_1' "
                         f"after the '# key = value' lines")


def _columns(columns: list[str], src: str) -> tuple[bool, list[str]]:
    if any(c == "" for c in columns):
        raise RecordingError(f"{src}: the column header row {','.join(columns)!r} has an empty column name; "
                             f"name every column (e.g. probe_0, probe_1)")
    has_t = columns[0] == _TIME
    if _TIME in columns[1:]:
        raise RecordingError(f"{src}: the {_TIME} column must come first, not at position {columns.index(_TIME)}")
    probes = columns[1:] if has_t else columns
    if not probes:
        raise RecordingError(f"{src}: no probe columns, only {_TIME}; add one column per probe")
    try:  # a header row of numbers means the header row is missing
        [float(c) for c in columns]
    except ValueError:
        pass
    else:
        raise RecordingError(f"{src}: the first row {','.join(columns)!r} is numbers, not column names; "
                             f"add a header row like 't_s,probe_0,probe_1'")
    return has_t, probes


def _diagnose(path: Path, skip: int, columns: list[str], src: str) -> None:
    """Find the first ragged row or non-numeric cell and raise a message naming it (slow path)."""
    try:
        _diagnose_rows(path, skip, columns, src)
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{src}: byte {exc.start} after line {skip} is not UTF-8 text ({exc.reason}); "
                             f"this is not a CSV export, or re-export it as UTF-8") from None


def _diagnose_rows(path: Path, skip: int, columns: list[str], src: str) -> None:
    with open(path, encoding="utf-8", newline="") as fh:
        for _ in range(skip):
            fh.readline()
        lineno = skip
        for row in csv.reader(fh):
            lineno += 1
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(columns):
                raise RecordingError(
                    f"{src}: line {lineno} has {len(row)} fields but the header row has {len(columns)} "
                    f"({','.join(columns)}): a ragged row; fix or delete line {lineno}")
            for c, cell in zip(columns, row, strict=True):
                try:
                    float(cell)
                except ValueError:
                    raise RecordingError(
                        f"{src}: line {lineno}, column {c!r}: cell {cell.strip()!r} is not a number; "
                        f"fix the cell or delete line {lineno}") from None
                if cell.strip().lower() in ("nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity"):
                    raise RecordingError(
                        f"{src}: line {lineno}, column {c!r}: sample {cell.strip()!r} is not finite; re-export the "
                        f"channel without gaps, or cut the record before line {lineno}")


def has_pyarrow() -> bool:
    """True when pyarrow can be imported (its CSV reader parses on every core)."""
    import importlib.util

    return importlib.util.find_spec("pyarrow") is not None


_ARROW_BLOCK = 4 << 20  # bytes of text per pyarrow block: a few MB keeps memory bounded


def _data_offset(path: Path, skip: int) -> int | None:
    """Byte offset of line ``skip`` (0-based), or None when the skipped lines end in a bare CR."""
    with open(path, "rb") as fh:
        skipped = b"".join(fh.readline() for _ in range(skip))
    return None if b"\r" in skipped.replace(b"\r\n", b"") else len(skipped)


def _arrow_blocks(path: Path, offset: int, n_columns: int, use: list[int], *, sep: str,
                  chunk: int) -> Iterator[NDArray[np.float64]]:
    """(m, len(use)) float64 blocks of exactly ``chunk`` rows (the last shorter), Fortran-ordered, via pyarrow."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    names = [f"c{i}" for i in range(n_columns)]
    keep = [names[i] for i in use]  # include_columns gives the columns in this order
    read = pacsv.ReadOptions(column_names=names, block_size=_ARROW_BLOCK)
    parse = pacsv.ParseOptions(delimiter=sep)
    convert = pacsv.ConvertOptions(column_types=dict.fromkeys(keep, pa.float64()), include_columns=keep,
                                   null_values=[""], strings_can_be_null=False)
    with pa.OSFile(str(path)) as raw:
        raw.seek(offset)
        reader = pacsv.open_csv(raw, read_options=read, parse_options=parse, convert_options=convert)
        out = np.empty((chunk, len(use)), order="F")
        filled = 0
        for batch in reader:
            cols = [batch.column(j).to_numpy(zero_copy_only=False) for j in range(len(use))]
            pos, n = 0, batch.num_rows
            while pos < n:
                take = min(chunk - filled, n - pos)
                for j, col in enumerate(cols):
                    out[filled:filled + take, j] = col[pos:pos + take]
                filled += take
                pos += take
                if filled == chunk:
                    yield out
                    out = np.empty((chunk, len(use)), order="F")
                    filled = 0
        if filled:
            yield out[:filled]


def stream_float_blocks(path: Path, skip: int, n_columns: int, use: list[int], *, sep: str, chunk: int,
                        fallback: Callable[[], Iterator[NDArray[np.float64]]]) -> Iterator[NDArray[np.float64]]:
    """The columns ``use`` of a CSV's data rows (after ``skip`` lines) in blocks of ``chunk`` rows, streamed.

    pyarrow's streaming reader parses the blocks (bit-identical to pandas' C engine and to ``float``
    on decimal text). A block it cannot parse, or one holding a non-finite value, hands over to
    ``fallback`` (the C engine's chunks of ``chunk`` rows, from the first row): its blocks up to
    that point are dropped and the rest, with its error messages naming the bad row, are yielded.
    Memory: a few blocks of ``chunk`` rows and of 4 MiB of text.
    """
    import pyarrow as pa

    done = 0
    offset = _data_offset(path, skip)
    if offset is not None:
        try:
            for block in _arrow_blocks(path, offset, n_columns, use, sep=sep, chunk=chunk):
                if not np.isfinite(block).all():
                    break
                yield block
                done += block.shape[0]
            else:
                return
        except (pa.ArrowInvalid, pa.ArrowTypeError, UnicodeDecodeError):
            pass
    for block in fallback():  # done is a whole number of blocks: all but the last are full
        if done > 0:
            done -= block.shape[0]
            continue
        yield block


def _frames(path: Path, skip: int, columns: list[str], src: str, chunk: int | None) -> Iterator[NDArray[np.float64]]:
    if chunk is not None and has_pyarrow():
        yield from stream_float_blocks(path, skip, len(columns), list(range(len(columns))), sep=",", chunk=chunk,
                                       fallback=lambda: _c_frames(path, skip, columns, src, chunk))
        return
    yield from _c_frames(path, skip, columns, src, chunk)


def _c_frames(path: Path, skip: int, columns: list[str], src: str,
              chunk: int | None) -> Iterator[NDArray[np.float64]]:
    import pandas as pd

    try:
        reader = pd.read_csv(path, skiprows=skip, header=None, names=columns, dtype=np.float64, engine="c",
                             chunksize=chunk, skip_blank_lines=True, encoding="utf-8",
                             na_filter=True, keep_default_na=False, na_values=[""])
        if chunk is None:
            yield np.asarray(reader, dtype=np.float64)
            return
        for df in reader:
            yield np.asarray(df, dtype=np.float64)
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        _diagnose(path, skip, columns, src)
        raise RecordingError(f"{src}: unreadable CSV data ({exc}); check the rows after line {skip}") from exc


def _check_block(block: NDArray[np.float64], start: int, path: Path, *, skip: int, columns: list[str],
                 src: str) -> None:
    if not np.all(np.isfinite(block)):
        _diagnose(path, skip, columns, src)  # empty cells of short rows read as NaN
        r, c = (int(v) for v in np.argwhere(~np.isfinite(block))[0])
        raise RecordingError(f"{src}: row {start + r} (data row, from 0), column {columns[c]!r} is not finite; "
                             f"re-export the channel without gaps")


def _time_check(t: NDArray[np.float64], start: int, fs: float, t0: float, src: str) -> None:
    if not (math.isfinite(fs) and fs > 0):
        raise RecordingError(f"{src}: fs_hz={fs!r}; expected a sampling rate above 0 Hz; fix fs_hz in the header "
                             f"or give --fs-hz")
    expect = t0 + (start + np.arange(t.size)) / fs
    err = np.abs(t - expect)
    tol = 0.01 / fs + 1e-12 * np.abs(expect)
    if np.any(err > tol):
        i = int(np.argmax(err > tol))
        raise RecordingError(
            f"{src}: column {_TIME} disagrees with fs_hz={fs:g}: data row {start + i} has t_s={t[i]!r} but "
            f"t0_s + row/fs_hz = {expect[i]!r}; fix fs_hz in the header (or --fs-hz), or drop the {_TIME} column")


def _fs_from_time(path: Path, skip: int, columns: list[str], src: str) -> tuple[float, float]:
    """fs and t0 from the first and last t_s values (streamed), when the header has no fs_hz."""
    first = last = None
    count = 0
    for blk in _frames(path, skip, columns, src, 1 << 16):
        if blk.size == 0:
            continue
        if first is None:
            first = float(blk[0, 0])
        last = float(blk[-1, 0])
        count += blk.shape[0]
    if first is None or last is None or count < 2 or not last > first:
        raise RecordingError(f"{src}: no fs_hz in the header and the {_TIME} column cannot give it "
                             f"(fewer than two increasing times); give --fs-hz")
    return (count - 1) / (last - first), first


def _resolve_time(meta: dict[str, Any], has_t: bool, path: Path, *, skip: int, columns: list[str], src: str,
                  overrides: dict[str, Any]) -> None:
    fs = overrides.get("fs_hz") if overrides.get("fs_hz") is not None else meta.get("fs_hz")
    if has_t and fs is None:
        meta["fs_hz"], t0 = _fs_from_time(path, skip, columns, src)
        meta.setdefault("t0_s", t0)


def _dtype_of(meta: dict[str, Any], src: str) -> np.dtype[Any] | None:
    name = meta.pop(_DTYPE_KEY, None)
    if name is None:
        return None
    try:
        dt = np.dtype(str(name))
    except TypeError as exc:
        raise RecordingError(f"{src}: {_DTYPE_KEY} = {name!r} is not a numpy dtype; use e.g. int16 or float64") \
            from exc
    if dt.kind not in "iuf":
        raise RecordingError(f"{src}: {_DTYPE_KEY} = {name!r}: intensity must be integer counts or float; "
                             f"use int16 or float64")
    return dt


def _cast(values: NDArray[np.float64], dtype: np.dtype[Any] | None, src: str, columns: list[str],
          start: int) -> NDArray[Any]:
    if dtype is not None and dtype.kind == "f":
        return values.astype(dtype)
    integral = bool(np.all(values == np.round(values)))
    if dtype is None:
        if not integral:
            return values
        lo, hi = (values.min(), values.max()) if values.size else (0.0, 0.0)
        for cand in (np.int16, np.int32, np.int64):
            info = np.iinfo(cand)
            if info.min <= lo and hi <= info.max:
                return values.astype(cand)
        return values
    info = np.iinfo(dtype)
    bad = (values != np.round(values)) | (values < info.min) | (values > info.max)
    if bad.any():
        r, c = (int(v) for v in np.argwhere(bad)[0])
        raise RecordingError(f"{src}: data row {start + r}, column {columns[c]!r}: value {values[r, c]!r} is not an "
                             f"{dtype} count as '{_DTYPE_KEY}' says; fix the value or the {_DTYPE_KEY} line")
    return values.astype(dtype)


# ------------------------------------------------------------------ public
def write_csv(rec: Recording, path: str | Path, *, time_column: bool = False) -> Path:
    """Write ``rec`` as CSV with a ``# key = value`` header, atomically.

    Parameters
    ----------
    rec : Recording
        The recording.
    path : str or Path
        Target file.
    time_column : bool, keyword-only
        Lead with a ``t_s`` column of sample times t0 + n/fs [s].

    Notes
    -----
    Floats are written with enough digits to read back bit for bit (9 for float32, 17 for float64).
    Large recordings are written in blocks of 65536 rows; CSV is slow and big (about 6 bytes per
    int16 sample): prefer ``.npz`` or ``.h5`` for long records.
    """
    path = Path(path)
    src = str(path)
    inten = rec.intensity
    lines = ["# granchute recording (CSV): metadata lines, then one column per probe"]
    meta = flat_metadata(rec)
    meta[_DTYPE_KEY] = str(inten.dtype)
    for key, v in meta.items():
        if not key.isidentifier():
            raise RecordingError(f"{src}: metadata name {key!r} cannot be a CSV header key; use letters, digits and _")
        value = _format_value(key, v, src) if key != _DTYPE_KEY else str(v)
        lines.append(f"# {key} = {value}")
    names = ([_TIME] if time_column else []) + [f"probe_{k}" for k in range(rec.n_probes)]
    lines.append(",".join(names))
    if inten.dtype.kind in "iu":
        fmt = "%d"
    elif inten.dtype.itemsize <= 4:
        fmt = "%.9g"
    else:
        fmt = "%.17g"
    with atomic_path(path, suffix=".csv.tmp") as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write("\n".join(lines) + "\n")
            for a, block in _write_blocks(inten, _WRITE_BLOCK):
                buf = io.StringIO()
                cols = block.T
                if time_column:
                    t = rec.t0_s + (a + np.arange(block.shape[1])) / rec.fs_hz
                    np.savetxt(buf, np.column_stack([t, cols.astype(np.float64)]),
                               fmt=["%.15g"] + [fmt] * rec.n_probes, delimiter=",")
                else:
                    np.savetxt(buf, cols, fmt=fmt, delimiter=",")
                fh.write(buf.getvalue())
    return path


def _write_blocks(inten: NDArray[Any], block: int) -> Iterator[tuple[int, NDArray[Any]]]:
    """Column blocks of the samples, in order (the writers' one loop; tests interrupt it)."""
    for a in range(0, inten.shape[1], block):
        yield a, np.asarray(inten[:, a:a + block])


def _prepare(path: str | Path, overrides: dict[str, Any]) -> tuple[Path, str, dict[str, Any], list[str], int, bool,
                                                                     np.dtype[Any] | None]:
    path, src = existing_file(path)
    meta, columns, skip = _read_preamble(path, src)
    has_t, _probes = _columns(columns, src)
    dtype = _dtype_of(meta, src)
    _resolve_time(meta, has_t, path, skip=skip, columns=columns, src=src, overrides=overrides)
    return path, src, meta, columns, skip, has_t, dtype


def read_csv(path: str | Path, **overrides: Any) -> Recording:
    """Read a CSV recording (``# key = value`` header). Keyword arguments override file metadata.

    Raises
    ------
    RecordingError
        Naming the line and column: a non-numeric cell, a ragged row, a non-finite sample, a
        ``t_s`` column disagreeing with ``fs_hz``, a missing ``fs_hz`` (without ``t_s`` or override),
        a probe-count mismatch with ``probe_x_m``.
    """
    path, src, meta, columns, skip, has_t, dtype = _prepare(path, overrides)
    values = np.concatenate(list(_frames(path, skip, columns, src, None)) or [np.empty((0, len(columns)))])
    _check_block(values, 0, path, skip=skip, columns=columns, src=src)
    if values.shape[0] == 0:
        raise RecordingError(f"{src}: no data rows after the header row; the file is empty or truncated")
    if has_t:
        fs = overrides.get("fs_hz") if overrides.get("fs_hz") is not None else meta.get("fs_hz")
        if fs is None:
            raise RecordingError(f"{src}: no fs_hz in the file; give the sampling rate with --fs-hz")
        t = values[:, 0]
        t0: Any = overrides.get("t0_s") if overrides.get("t0_s") is not None else meta.get("t0_s", float(t[0]))
        _time_check(t, 0, float(fs), float(t0), src)
        meta.setdefault("t0_s", float(t[0]))
        values = values[:, 1:]
    meta["intensity"] = np.ascontiguousarray(_cast(values, dtype, src, columns[int(has_t):], 0).T)
    return recording_from_arrays(meta, src, overrides)


def _count_rows(path: Path, skip: int) -> int:
    """Number of non-blank data lines (streamed, bounded memory)."""
    with open(path, "rb") as fh:
        for _ in range(skip):
            fh.readline()
        return sum(1 for line in fh if line.strip())


def read_csv_header(path: str | Path, **overrides: Any) -> RecordingHeader:
    """Metadata, shape and dtype of a CSV recording, streaming once to count its rows."""
    path, src, meta, columns, skip, has_t, dtype = _prepare(path, overrides)
    n = _count_rows(path, skip)
    n_probes = len(columns) - int(has_t)
    if dtype is None:
        dtype = np.dtype(np.float64)
    return RecordingHeader.from_fields(n_probes, n, dtype, ".csv", meta, src=src, overrides=overrides)


def iter_csv_chunks(path: str | Path, header: RecordingHeader, chunk_samples: int) -> Iterator[NDArray[Any]]:
    """Blocks of at most ``chunk_samples`` rows of a CSV recording, as (n_probes, m) arrays."""
    path, src, _meta, columns, skip, has_t, dtype = _prepare(path, {})
    if dtype is None:
        dtype = np.dtype(np.float64)
    start = 0
    for raw in _frames(path, skip, columns, src, chunk_samples):
        _check_block(raw, start, path, skip=skip, columns=columns, src=src)
        if has_t:
            _time_check(raw[:, 0], start, float(header.fs_hz), float(header.t0_s), src)
        blk = raw[:, 1:] if has_t else raw
        yield np.ascontiguousarray(_cast(blk, dtype, src, columns[int(has_t):], start).T)
        start += blk.shape[0]
    if not math.isclose(start, header.n_samples):
        raise RecordingError(f"{src}: read {start} rows but counted {header.n_samples}; the file changed while read")
