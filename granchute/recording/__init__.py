"""The Recording type: photodetector traces of several probes, with their metadata, and its file formats.

A :class:`Recording` holds ``intensity`` of shape (n_probes, n_samples) (int16 ADC counts or float
volts/counts), the sampling rate ``fs_hz``, the probe positions ``probe_x_m`` (downstream of the
forcing nozzle) and optional metadata named as in the Recording contract (docs/formats.md).

Formats, registered by file suffix in :data:`READERS` and :data:`WRITERS` (and :data:`FORMATS`):

====================  ==========================================================  ============
suffix                layout                                                      needs
====================  ==========================================================  ============
``.npz`` (canonical)  arrays named as the contract; read with allow_pickle=False  numpy
``.csv``              ``# key = value`` header, a header row, one column/probe    pandas
``.tdms``             one group, one channel per probe, ``wf_increment`` = 1/fs   npTDMS (io)
``.mat``              the contract's variable names; v5 (scipy) or v7.3 (h5py)    scipy / h5py
``.h5``, ``.hdf5``    dataset ``intensity``, the other names as its attributes    h5py (io)
====================  ==========================================================  ============

**A lab's own files.** :func:`read_mapped`, :func:`mapped_header` and :func:`iter_mapped_chunks`
read DAQ layouts (LabVIEW TDMS channels, a MAT ``data`` matrix, oscilloscope CSV, HDF5 datasets)
through an :class:`InputMapping` (the ``--channels``, ``--variable``, ... flags) and a lab profile
(:func:`load_lab_profile`); see docs/formats.md, "A lab's own files".

Every writer is atomic (the file appears complete or not at all). A missing optional package
raises :class:`~granchute.errors.MissingDependencyError` naming ``pip install 'granchute[io]'``.
Keyword arguments of the readers override the file's metadata (the command-line flags path):
``read_recording("run.csv", fs_hz=100e3, la_m=3.7e-3)``.

**Out-of-core reading.** For files larger than memory:

- :func:`read_header` gives every metadata value, the shape and the dtype without reading the
  samples (a :class:`RecordingHeader`; ``header.fs_hz``, ``header.n_samples``, ...);
- :func:`iter_chunks` yields ``(start, block)`` pairs, ``block`` of shape (n_probes, m) with
  m = ``chunk_samples`` (the last one shorter), in order, in memory bounded by a few chunks
  (npz: direct reads at the array's offset, or one decompressing stream per probe; TDMS: npTDMS
  ``data_chunks()``; HDF5 and MAT v7.3: h5py slices; CSV: pandas chunks). Each block is checked as
  it comes (NaN is an error naming the sample; dark or saturated channels warn at the end);
- :func:`read_recording` with ``mmap=True`` returns a Recording whose ``intensity`` is a read-only
  ``np.memmap`` (uncompressed ``.npz``, contiguous ``.h5``), for random access.

Example::

    from granchute.recording import read_header, iter_chunks
    hdr = read_header("long.npz", la_m=3.7e-3)
    total = 0.0
    for start, block in iter_chunks("long.npz", chunk_samples=1 << 20):
        total += block.sum(axis=1, dtype=float)          # (n_probes,)
    mean_counts = total / hdr.n_samples
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from granchute.errors import OptionError, RecordingError
from granchute.recording._core import (
    METADATA_KEYS,
    PER_PROBE_KEYS,
    Recording,
    RecordingHeader,
    SampleChecker,
    _recording_from_arrays,  # noqa: F401  (the foundation name, kept for other modules)
    check_samples,
    checked_blocks,
    recording_from_arrays,
    sampling_rate_from,
)
from granchute.recording._csv import iter_csv_chunks, read_csv, read_csv_header, write_csv
from granchute.recording._hdf5 import iter_h5_chunks, read_h5, read_h5_header, write_h5
from granchute.recording._mapping import (
    InputMapping,
    iter_mapped_chunks,
    load_lab_profile,
    mapped_header,
    open_mapped,
    read_mapped,
)
from granchute.recording._mat import iter_mat_chunks, read_mat, read_mat_header, write_mat
from granchute.recording._npz import iter_npz_chunks, read_npz, read_npz_header, write_npz
from granchute.recording._tdms import iter_tdms_chunks, read_tdms, read_tdms_header, write_tdms

__all__ = [
    "FORMATS",
    "METADATA_KEYS",
    "PER_PROBE_KEYS",
    "READERS",
    "WRITERS",
    "Format",
    "InputMapping",
    "Recording",
    "RecordingHeader",
    "SampleChecker",
    "check_samples",
    "convert_recording",
    "iter_chunks",
    "iter_mapped_chunks",
    "load_lab_profile",
    "mapped_header",
    "open_mapped",
    "read_csv",
    "read_h5",
    "read_header",
    "read_mapped",
    "read_mat",
    "read_npz",
    "read_recording",
    "read_tdms",
    "recording_from_arrays",
    "sampling_rate_from",
    "write_csv",
    "write_h5",
    "write_mat",
    "write_npz",
    "write_recording",
    "write_tdms",
]

Reader = Callable[..., Recording]
Writer = Callable[..., Path]


@dataclass(frozen=True)
class Format:
    """A registered file format: its reader, writer, header reader and chunk iterator."""

    name: str
    read: Reader
    write: Writer
    header: Callable[..., RecordingHeader]
    chunks: Callable[..., Iterator[NDArray[Any]]]
    mmap: bool = False


FORMATS: dict[str, Format] = {
    ".npz": Format("npz", read_npz, write_npz, read_npz_header, iter_npz_chunks, mmap=True),
    ".csv": Format("csv", read_csv, write_csv, read_csv_header, iter_csv_chunks),
    ".tdms": Format("tdms", read_tdms, write_tdms, read_tdms_header, iter_tdms_chunks),
    ".mat": Format("mat", read_mat, write_mat, read_mat_header, iter_mat_chunks),
    ".h5": Format("hdf5", read_h5, write_h5, read_h5_header, iter_h5_chunks, mmap=True),
    ".hdf5": Format("hdf5", read_h5, write_h5, read_h5_header, iter_h5_chunks, mmap=True),
}
"""File suffix -> :class:`Format`."""

READERS: dict[str, Reader] = {k: f.read for k, f in FORMATS.items()}
"""File suffix -> reader ``(path, **overrides) -> Recording``."""

WRITERS: dict[str, Writer] = {k: f.write for k, f in FORMATS.items()}
"""File suffix -> writer ``(recording, path, **options) -> Path``."""


def _suffix(path: Path, table: Mapping[str, Any]) -> str:
    suffix = path.suffix.lower()
    if suffix not in table:
        raise RecordingError(f"{path}: unknown recording format {suffix!r}; known formats are {sorted(table)}")
    return suffix


def read_recording(path: str | Path, *, mmap: bool = False, **overrides: Any) -> Recording:
    """Read a recording in any registered format (by suffix). Keyword arguments override metadata.

    Parameters
    ----------
    path : str or Path
        The file.
    mmap : bool, keyword-only
        Return ``intensity`` as a read-only ``np.memmap`` instead of reading it (uncompressed
        ``.npz`` and contiguous ``.h5`` only; other formats raise and point to :func:`iter_chunks`).
        Mapped samples are not checked for NaN or dead channels.
    **overrides
        Recording fields (``fs_hz``, ``probe_x_m``, ``la_m``, ``forcing_hz``, ``dark_counts``, ...)
        that replace the file's values; ``None`` values are ignored. The TDMS reader also takes
        ``group=``.

    Raises
    ------
    RecordingError
        For an unknown suffix, and every problem of the file (each message names the file, the
        channel or line where it applies, and the fix).
    MissingDependencyError
        When the format needs an optional package that is not installed.
    """
    path = Path(path)
    suffix = _suffix(path, READERS)
    if mmap:
        if not FORMATS[suffix].mmap:
            raise RecordingError(f"{path}: {suffix} files cannot be memory-mapped; read them whole, or in bounded "
                                 f"memory with granchute.recording.iter_chunks()")
        return READERS[suffix](path, mmap=True, **overrides)
    return READERS[suffix](path, **overrides)


def write_recording(rec: Recording, path: str | Path, **options: Any) -> Path:
    """Write a recording in the format given by the suffix of ``path``, atomically.

    ``options`` go to the format's writer: ``compress`` (npz), ``time_column`` (csv), ``version``
    (mat: ``"5"`` or ``"7.3"``), ``chunks``/``compression`` (h5), ``group`` (tdms).
    """
    path = Path(path)
    return WRITERS[_suffix(path, WRITERS)](rec, path, **options)


def read_header(path: str | Path, **overrides: Any) -> RecordingHeader:
    """Metadata, shape and dtype of a recording file, without reading its samples.

    Overrides apply as in :func:`read_recording`. A CSV file is streamed once to count its rows;
    a MAT v5 file is loaded (scipy.io cannot read part of one).
    """
    path = Path(path)
    return FORMATS[_suffix(path, FORMATS)].header(path, **overrides)


def iter_chunks(path: str | Path, *, chunk_samples: int = 1 << 20, header: RecordingHeader | None = None,
                **overrides: Any) -> Iterator[tuple[int, NDArray[Any]]]:
    """Read a recording chunk by chunk, in bounded memory: ``(start_index, block)`` pairs.

    Parameters
    ----------
    path : str or Path
        The file.
    chunk_samples : int, keyword-only
        Samples per probe in each block (the last block is shorter). Default 2**20 (about 10 s
        at 100 kHz; 6 MiB for three int16 probes).
    header : RecordingHeader, keyword-only, optional
        The file's header as :func:`read_header` gave it with the same overrides (not read again).
    **overrides
        As in :func:`read_recording`; they change the metadata (see :func:`read_header`), not the
        samples. ``fs_hz`` is checked against a CSV ``t_s`` column.

    Yields
    ------
    start : int
        Index of the block's first sample.
    block : ndarray, shape (n_probes, m)
        The samples, in the file's dtype. A fresh array each time (keep it if you need it).

    Raises
    ------
    RecordingError
        As for :func:`read_recording`, raised at the block where the problem is (NaN samples name
        the sample index). Warnings about dark or saturated channels come after the last block.
    OptionError
        When ``chunk_samples`` is not a positive integer.
    """
    if not (isinstance(chunk_samples, int | np.integer) and chunk_samples > 0):
        raise OptionError(f"chunk_samples={chunk_samples!r} must be a positive integer (e.g. 1 << 20)")
    path = Path(path)
    fmt = FORMATS[_suffix(path, FORMATS)]
    tdms_opts = {"group": overrides.pop("group")} if "group" in overrides else {}
    if header is None:
        header = fmt.header(path, **overrides, **tdms_opts)
    yield from checked_blocks(str(path), header, fmt.chunks(path, header, int(chunk_samples), **tdms_opts))


def convert_recording(source: str | Path, target: str | Path, *, write_options: Mapping[str, Any] | None = None,
                      **overrides: Any) -> Path:
    """Read ``source`` in its format and write it to ``target`` in the target's, with overrides applied.

    The lab's way in (``run.tdms`` -> ``run.npz``, fixing ``fs_hz`` or ``probe_x_m`` on the way).
    The source is read and checked whole before anything is written, and the write is atomic: a
    bad source, or a failure while writing, leaves no file under ``target`` (and an existing
    ``target`` untouched).

    Parameters
    ----------
    source, target : str or Path
        Files; their suffixes choose the formats.
    write_options : mapping, optional
        Options of the target's writer (see :func:`write_recording`).
    **overrides
        Metadata replacing the source's (as in :func:`read_recording`).
    """
    rec = read_recording(source, **overrides)
    return write_recording(rec, target, **dict(write_options or {}))
