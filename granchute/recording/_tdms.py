"""TDMS recordings (National Instruments), through npTDMS (the optional extra ``io``).

Layout: one group; one channel per probe, in order; each channel's ``wf_increment`` is 1/fs and
``wf_start_offset`` is t0; channel property ``x_m`` is the probe position. Other metadata are group
properties; per-probe metadata (``dark_counts`` per probe, ``saturated_fraction``, ...) are
channel properties of the same name. A file from LabVIEW or DAQmx with several groups needs
``group=``; without ``wf_increment`` it needs ``fs_hz`` (``--fs-hz``).

granchute writes TDMS in segments of 2**20 samples, so that :func:`iter_tdms_chunks` (through
npTDMS's ``data_chunks()``) reads any granchute TDMS file in bounded memory. A foreign file
written as one huge segment is streamed segment by segment: the bound is then its segment size.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import logging
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from granchute._fileio import atomic_path
from granchute.errors import GranchuteWarning, RecordingError, require
from granchute.recording._core import (
    PER_PROBE_KEYS,
    Recording,
    RecordingHeader,
    existing_file,
    flat_metadata,
    rate_from_period,
    recording_from_arrays,
)

__all__ = ["iter_tdms_chunks", "read_tdms", "read_tdms_header", "write_tdms"]

_GROUP = "recording"
_SEGMENT = 1 << 20
_JSON_KEYS = "granchute_json_keys"
_WF = ("wf_increment", "wf_start_offset", "wf_samples", "wf_start_time", "x_m", "NI_ArrayColumn",
       "NI_ChannelName", "unit_string", "NI_UnitDescription")


def _nptdms(feature: str) -> Any:
    return require("nptdms", extra="io", feature=feature)


class _Notes:
    """npTDMS's log messages during one read, in order, without repeats."""

    def __init__(self) -> None:
        self.messages: list[str] = []

    def add(self, record: logging.LogRecord) -> None:
        msg = " ".join(record.getMessage().split())
        if msg not in self.messages:
            self.messages.append(msg)


_ACTIVE: contextvars.ContextVar[_Notes | None] = contextvars.ContextVar("granchute_tdms_notes", default=None)
"""The notes of the read under way in this thread (None: npTDMS logs as it always does)."""
_REPORTED: dict[str, set[str]] = {}
"""npTDMS messages already issued as a warning, per file (its header and its data are read apart)."""


class _ToTheRead(logging.Filter):
    """On npTDMS's loggers: a record logged during one of granchute's reads goes to that read's notes
    and no further (npTDMS's own console handler and a propagating root handler printed each message
    twice, neither naming the file)."""

    def filter(self, record: logging.LogRecord) -> bool:
        notes = _ACTIVE.get()
        if notes is None:
            return True
        notes.add(record)
        return False


_FILTER = _ToTheRead()
_ENDS_EARLY = ("less data than expected", "not a multiple of the chunk size", "truncat")
"""Words of npTDMS's messages about a file that stops before its metadata say it should."""


@contextlib.contextmanager
def _read_notes(src: str) -> Iterator[None]:
    """npTDMS's warnings during a read, as granchute's: one :class:`GranchuteWarning` per message and
    file, or, when the read fails with a :class:`RecordingError`, appended to its message.

    Never held across a ``yield`` of the caller: the notes belong to the thread's current context."""
    for name, lg in list(logging.root.manager.loggerDict.items()):
        if name.startswith("nptdms") and isinstance(lg, logging.Logger) and _FILTER not in lg.filters:
            lg.addFilter(_FILTER)
    notes = _Notes()
    token = _ACTIVE.set(notes)
    try:
        yield
    except RecordingError as exc:
        if notes.messages and exc.args:
            early = any(h in m.lower() for m in notes.messages for h in _ENDS_EARLY)
            hint = (": the file ends early and may be truncated; copy it again from the acquisition machine"
                    if early else "")
            exc.args = (f"{exc.args[0]} (npTDMS: {'; '.join(notes.messages)}{hint})", *exc.args[1:])
        notes.messages.clear()
        raise
    finally:
        _ACTIVE.reset(token)
        seen = _REPORTED.setdefault(src, set())
        for msg in notes.messages:
            if msg not in seen:
                seen.add(msg)
                warnings.warn(f"{src}: npTDMS: {msg}", GranchuteWarning, stacklevel=4)


def _prop(v: Any) -> Any:
    if isinstance(v, str):
        return v
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer) and -(2**31) <= int(v) < 2**31:
        return np.int32(v)
    return np.float64(v)


def write_tdms(rec: Recording, path: str | Path, *, group: str = _GROUP) -> Path:
    """Write ``rec`` as TDMS (one group, one channel per probe), atomically.

    Parameters
    ----------
    rec : Recording
        The recording.
    path : str or Path
        Target file (``.tdms``).
    group : str, keyword-only
        Group name. Default ``"recording"``.
    """
    tdms = _nptdms("writing TDMS recordings")
    path = Path(path)
    meta = flat_metadata(rec)
    meta.pop("probe_x_m")
    group_props: dict[str, Any] = {}
    chan_props: list[dict[str, Any]] = [
        {"wf_increment": np.float64(1.0 / rec.fs_hz), "wf_start_offset": np.float64(rec.t0_s),
         "wf_samples": np.int32(min(rec.n_samples, 2**31 - 1)), "x_m": np.float64(rec.probe_x_m[k])}
        for k in range(rec.n_probes)]
    json_keys = []
    for key, v in meta.items():
        arr = np.asarray(v) if not isinstance(v, str) else None
        if arr is None or arr.ndim == 0:
            group_props[key] = _prop(v)
        elif key in PER_PROBE_KEYS and arr.shape == (rec.n_probes,):
            for k in range(rec.n_probes):
                chan_props[k][key] = _prop(arr[k].item())
        else:
            group_props[key] = json.dumps(arr.tolist())
            json_keys.append(key)
    if json_keys:
        group_props[_JSON_KEYS] = ",".join(json_keys)
    from granchute.recording._csv import _write_blocks

    with atomic_path(path, suffix=".tdms") as tmp:
        with tdms.TdmsWriter(str(tmp)) as writer:
            for a, block in _write_blocks(rec.intensity, _SEGMENT):
                objs: list[Any] = []
                if a == 0:
                    objs.append(tdms.GroupObject(group, properties=group_props))
                for k in range(rec.n_probes):
                    objs.append(tdms.ChannelObject(group, f"probe_{k}", np.ascontiguousarray(block[k]),
                                                   properties=chan_props[k] if a == 0 else None))
                writer.write_segment(objs)
    return path


def _py(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.datetime64):
        return str(v)
    return v


def _select_group(f: Any, group: str | None, src: str) -> Any:
    groups = [g for g in f.groups() if len(g.channels()) > 0]
    if group is not None:
        for g in f.groups():
            if g.name == group:
                return g
        raise RecordingError(f"{src}: no TDMS group {group!r}; the groups are {[g.name for g in f.groups()]}")
    if len(groups) == 1:
        return groups[0]
    if not groups:
        raise RecordingError(f"{src}: no TDMS group holds channels; is this a recording?")
    raise RecordingError(f"{src}: {len(groups)} TDMS groups hold channels ({[g.name for g in groups]}); "
                         f"choose one with group=...")


def _tdms_metadata(g: Any, src: str, overrides: dict[str, Any]) -> tuple[dict[str, Any], list[Any], int]:
    return channel_metadata(dict(g.properties), list(g.channels()), src, overrides)


def channel_metadata(props: dict[str, Any], channels: list[Any], src: str,
                     overrides: dict[str, Any]) -> tuple[dict[str, Any], list[Any], int]:
    """Metadata of the probe ``channels`` (group properties ``props``), their list and their length."""
    lengths = [len(c) for c in channels]
    if len(set(lengths)) > 1:
        k = next(i for i, n in enumerate(lengths) if n != lengths[0])
        raise RecordingError(f"{src}: channel {channels[k].name!r} has {lengths[k]} samples but channel "
                             f"{channels[0].name!r} has {lengths[0]}; every probe needs the same length "
                             f"(truncate the longer channels)")
    data: dict[str, Any] = {k: _py(v) for k, v in props.items()}
    for key in str(data.pop(_JSON_KEYS, "") or "").split(","):
        if key and key in data:
            data[key] = np.asarray(json.loads(data[key]))
    # sampling rate from wf_increment (every channel must agree)
    incs = [c.properties.get("wf_increment") for c in channels]
    if all(i is not None for i in incs):
        inc = float(incs[0])
        for c, i in zip(channels, incs, strict=True):
            if not np.isclose(float(i), inc, rtol=1e-9, atol=0.0):
                raise RecordingError(f"{src}: channel {c.name!r} has wf_increment={float(i)!r} but channel "
                                     f"{channels[0].name!r} has {inc!r}: the probes were sampled at different rates; "
                                     f"resample them to one rate")
        if not inc > 0:
            raise RecordingError(f"{src}: channel {channels[0].name!r} has wf_increment={inc!r}; expected 1/fs > 0; "
                                 f"give --fs-hz")
        fs_wf = rate_from_period(inc)
        fs_file = data.get("fs_hz")
        if fs_file is not None and not np.isclose(float(fs_file), fs_wf, rtol=1e-9):
            raise RecordingError(f"{src}: group property fs_hz={fs_file!r} disagrees with 1/wf_increment={fs_wf!r} "
                                 f"of channel {channels[0].name!r}; fix one of them or give --fs-hz")
        if fs_file is None:
            data["fs_hz"] = fs_wf
    elif any(i is not None for i in incs):
        k = next(i for i, v in enumerate(incs) if v is None)
        raise RecordingError(f"{src}: channel {channels[k].name!r} has no wf_increment while others do; "
                             f"give --fs-hz")
    if "t0_s" not in data:
        offs = [c.properties.get("wf_start_offset") for c in channels]
        if offs[0] is not None:
            data["t0_s"] = float(offs[0])
    xs = [c.properties.get("x_m") for c in channels]
    if all(v is not None for v in xs):
        data["probe_x_m"] = np.asarray([float(v) for v in xs])
    elif overrides.get("probe_x_m") is None and (overrides.get("defaults") or {}).get("probe_x_m") is None:
        k = next(i for i, v in enumerate(xs) if v is None)
        raise RecordingError(f"{src}: channel {channels[k].name!r} has no x_m property (the probe position); "
                             f"give the positions with --probe-x-m X1,X2,...")
    # per-probe channel properties
    names = set.intersection(*(set(c.properties) for c in channels)) - set(_WF) if channels else set()
    for key in sorted(names):
        vals = [_py(c.properties[key]) for c in channels]
        if all(isinstance(v, int | float) for v in vals):
            data[key] = np.asarray(vals)
    return data, channels, lengths[0] if lengths else 0


def read_tdms(path: str | Path, *, group: str | None = None, **overrides: Any) -> Recording:
    """Read a TDMS recording. Keyword arguments override file metadata.

    Parameters
    ----------
    path : str or Path
        The file.
    group : str, keyword-only, optional
        The group holding the probe channels, when there are several.
    **overrides
        Recording fields that replace the file's values (``fs_hz``, ``probe_x_m``, ...).
    """
    tdms = _nptdms("reading TDMS recordings")
    path, src = existing_file(path)
    with _read_notes(src):
        try:
            f = tdms.TdmsFile.read(str(path))
        except Exception as exc:  # npTDMS raises ValueError, KeyError, struct.error, EOFError on bad files
            raise RecordingError(f"{src}: not a readable TDMS file (truncated or corrupt?): {exc}") from exc
        g = _select_group(f, group, src)
        data, channels, _n = _tdms_metadata(g, src, overrides)
        arrays = [c[:] for c in channels]
    _require_numbers([(c.name, a.dtype) for c, a in zip(channels, arrays, strict=True)], src)
    kinds = {a.dtype for a in arrays}
    if len(kinds) > 1:
        raise RecordingError(f"{src}: the channels have different dtypes {sorted(str(k) for k in kinds)}; "
                             f"export them with one data type")
    data["intensity"] = np.stack(arrays) if arrays else np.empty((0, 0))
    return recording_from_arrays(data, src, overrides)


def _require_numbers(channels: list[tuple[str, Any]], src: str) -> None:
    """Raise unless every (channel name, dtype) holds numbers; a channel of text is named as such."""
    for name, dt in channels:
        dtype = np.dtype(dt)
        if dtype.kind not in "iuf":
            what = "text" if dtype.kind in "OSU" else f"{dtype} data"
            raise RecordingError(f"{src}: channel {name!r} holds {what}; expected numbers "
                                 f"(int16 counts or float volts)")


def read_tdms_header(path: str | Path, *, group: str | None = None, **overrides: Any) -> RecordingHeader:
    """Metadata, shape and dtype of a TDMS recording, from its metadata only."""
    tdms = _nptdms("reading TDMS recordings")
    path, src = existing_file(path)
    with _read_notes(src):
        try:
            f = tdms.TdmsFile.read_metadata(str(path))
        except Exception as exc:
            raise RecordingError(f"{src}: not a readable TDMS file (truncated or corrupt?): {exc}") from exc
        g = _select_group(f, group, src)
        data, channels, n = _tdms_metadata(g, src, overrides)
    _require_numbers([(c.name, c.dtype) for c in channels], src)
    dtype = np.dtype(channels[0].dtype) if channels else np.dtype(np.float64)
    return RecordingHeader.from_fields(len(channels), n, dtype, ".tdms", data, src=src, overrides=overrides)


def iter_tdms_chunks(path: str | Path, header: RecordingHeader, chunk_samples: int, *,
                     group: str | None = None,
                     channels: list[tuple[str, str]] | None = None) -> Iterator[NDArray[Any]]:
    """Blocks of ``chunk_samples`` samples, streamed with npTDMS ``data_chunks()`` and re-cut to size.

    ``channels`` lists the (group, channel) names of the probes, in order (default: every channel
    of the one group, or of ``group``).
    """
    tdms = _nptdms("reading TDMS recordings")
    src = str(path)
    with _read_notes(src):
        f = tdms.TdmsFile.open(str(path))
    with f:
        with _read_notes(src):
            if channels is None:
                g = _select_group(f, group, src)
                channels = [(g.name, c.name) for c in g.channels()]
            names = channels
            pieces = iter(f.data_chunks())
        pending: list[list[NDArray[Any]]] = [[] for _ in names]
        have = [0] * len(names)
        while True:
            with _read_notes(src):  # each step on its own: never across the yield below
                chunk = next(pieces, None)
                if chunk is not None:
                    for k, (gname, name) in enumerate(names):
                        try:
                            d = chunk[gname][name][:]
                        except KeyError:
                            continue
                        if len(d):
                            pending[k].append(np.asarray(d))
                            have[k] += len(d)
            if chunk is None:
                break
            while min(have) >= chunk_samples:
                yield _take(pending, have, chunk_samples, header.dtype)
        while min(have) > 0:
            yield _take(pending, have, min(*have, chunk_samples), header.dtype)


def _take(pending: list[list[NDArray[Any]]], have: list[int], m: int, dtype: np.dtype[Any]) -> NDArray[Any]:
    out = np.empty((len(pending), m), dtype=dtype)
    for k, parts in enumerate(pending):
        got = 0
        while got < m:
            p = parts[0]
            take = min(m - got, len(p))
            out[k, got:got + take] = p[:take]
            got += take
            if take == len(p):
                parts.pop(0)
            else:
                parts[0] = p[take:]
        have[k] -= m
    return out
