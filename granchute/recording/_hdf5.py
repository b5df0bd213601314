"""HDF5 recordings through h5py (the optional extra ``io``): a dataset ``intensity`` of shape
(n_probes, n_samples), with every other name as one of its attributes.

granchute writes the dataset contiguous and uncompressed by default, so that ``mmap=True`` maps it
(``np.memmap`` at the dataset's offset in the file); ``chunks=True`` (or compression) trades that
for HDF5 chunking. Chunked reading slices the dataset through h5py, in bounded memory, whatever its
layout. Attributes of the file's root group are read too (dataset attributes win).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from granchute._fileio import atomic_path
from granchute.errors import RecordingError, require
from granchute.recording._bounds import check_inflation, check_metadata_size, declared_bytes
from granchute.recording._core import Recording, RecordingHeader, existing_file, flat_metadata, recording_from_arrays

__all__ = ["iter_h5_chunks", "read_h5", "read_h5_header", "write_h5"]

_BLOCK = 1 << 20


def _h5py(feature: str) -> Any:
    return require("h5py", extra="io", feature=feature)


def write_h5(rec: Recording, path: str | Path, *, chunks: bool = False, compression: str | None = None) -> Path:
    """Write ``rec`` as HDF5: dataset ``intensity`` with the metadata as its attributes, atomically.

    Parameters
    ----------
    rec : Recording
        The recording.
    path : str or Path
        Target file (``.h5`` or ``.hdf5``).
    chunks : bool, keyword-only
        Store the dataset in HDF5 chunks of (n_probes, 65536) instead of contiguously.
    compression : str, optional
        An h5py compression filter (``"gzip"``, ``"lzf"``); implies chunks. Compressed or chunked
        datasets cannot be memory-mapped (they can still be read in chunks).
    """
    h5py = _h5py("writing HDF5 recordings")
    path = Path(path)
    use_chunks = (rec.n_probes, min(rec.n_samples, 1 << 16)) if (chunks or compression) and rec.n_samples else None
    from granchute.recording._csv import _write_blocks

    with atomic_path(path, suffix=path.suffix or ".h5") as tmp:
        with h5py.File(tmp, "w") as f:
            ds = f.create_dataset("intensity", shape=rec.intensity.shape, dtype=rec.intensity.dtype,
                                  chunks=use_chunks, compression=compression)
            for a, block in _write_blocks(rec.intensity, _BLOCK):
                ds[:, a:a + block.shape[1]] = block
            for key, v in flat_metadata(rec).items():
                ds.attrs[key] = v if isinstance(v, str) else np.asarray(v)
    return path


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.ndarray) and v.dtype.kind == "O":
        return [x.decode() if isinstance(x, bytes) else x for x in v.tolist()]
    return v


def _open(path: Path, src: str) -> Any:
    h5py = _h5py("reading HDF5 recordings")
    existing_file(path)
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise RecordingError(f"{src}: not a readable HDF5 file (truncated or corrupt?): {exc}") from exc


def attr_bytes(attrs: Any, key: str) -> tuple[int, tuple[int, ...]]:
    """Declared bytes and shape of attribute ``key``, from its header (the value is not read)."""
    aid = attrs.get_id(key)
    shape = tuple(int(d) for d in (aid.shape or ()))
    return declared_bytes(shape, max(aid.dtype.itemsize, 1)), shape


def checked_attr(attrs: Any, key: str, src: str) -> Any:
    """Attribute ``key``, read once its declared size passes :data:`~granchute.recording._bounds.METADATA_MAX_BYTES`."""
    nbytes, shape = attr_bytes(attrs, key)
    check_metadata_size(nbytes, key, src, shape=shape)
    return attrs[key]


def check_h5_samples(ds: Any, name: str, src: str) -> None:
    """Refuse a dataset whose declared samples inflate far beyond the bytes stored for it (fill values of a
    never-written dataset, or a compression bomb), before any is read."""
    nbytes = declared_bytes(ds.shape, ds.dtype.itemsize)
    try:
        stored = int(ds.id.get_storage_size())
    except (OSError, RuntimeError, ValueError):
        stored = 0
    check_inflation(nbytes, stored, f"dataset {name!r}", src)


def _dataset(f: Any, src: str) -> Any:
    if "intensity" not in f or not hasattr(f["intensity"], "shape"):
        raise RecordingError(f"{src}: no dataset 'intensity' (expected shape (n_probes, n_samples)); "
                             f"the datasets are {sorted(f.keys())}")
    ds = f["intensity"]
    if ds.dtype.kind not in "iuf":
        raise RecordingError(f"{src}: dataset 'intensity' has dtype {ds.dtype}; expected int16 counts or float "
                             f"(re-save it as numbers)")
    if ds.ndim not in (1, 2):
        raise RecordingError(f"{src}: dataset 'intensity' has shape {ds.shape}; expected (n_probes, n_samples)")
    check_h5_samples(ds, "intensity", src)
    return ds


def _meta(f: Any, ds: Any, src: str) -> dict[str, Any]:
    data: dict[str, Any] = {}
    for attrs in (f.attrs, ds.attrs):
        for key in attrs:
            try:
                data[key] = _attr(checked_attr(attrs, key, src))
            except (OSError, TypeError, KeyError) as exc:
                raise RecordingError(f"{src}: attribute {key!r} is unreadable ({exc})") from exc
    return data


def read_h5(path: str | Path, *, mmap: bool = False, **overrides: Any) -> Recording:
    """Read an HDF5 recording. Keyword arguments override file metadata.

    Parameters
    ----------
    path : str or Path
        The file.
    mmap : bool, keyword-only
        Map a contiguous, uncompressed dataset read-only (``np.memmap``) instead of reading it; its
        samples are then not checked (see :func:`granchute.recording.read_recording`).
    **overrides
        Recording fields that replace the file's values.
    """
    path = Path(path)
    src = str(path)
    mapping: tuple[Any, int, tuple[int, int]] | None = None
    with _open(path, src) as f:
        ds = _dataset(f, src)
        data = _meta(f, ds, src)
        if mmap:
            offset = ds.id.get_offset() if ds.chunks is None and ds.compression is None else None
            if offset is None:
                raise RecordingError(f"{src}: dataset 'intensity' is chunked or compressed and cannot be "
                                     f"memory-mapped; iterate with iter_chunks() or re-write it with write_h5()")
            shape = ds.shape if ds.ndim == 2 else (1, ds.shape[0])
            mapping = (ds.dtype, int(offset), (int(shape[0]), int(shape[1])))
        else:
            data["intensity"] = ds[()]
    if mapping is not None:
        dt, off, shp = mapping
        data["intensity"] = np.memmap(path, dtype=dt, mode="r", offset=off, shape=shp)
    return recording_from_arrays(data, src, overrides, check_samples=not mmap)


def read_h5_header(path: str | Path, **overrides: Any) -> RecordingHeader:
    """Metadata, shape and dtype of an HDF5 recording, without reading its samples."""
    path = Path(path)
    src = str(path)
    with _open(path, src) as f:
        ds = _dataset(f, src)
        data = _meta(f, ds, src)
        shape = ds.shape if ds.ndim == 2 else (1, ds.shape[0])
        dtype = ds.dtype
    return RecordingHeader.from_fields(shape[0], shape[1], dtype, path.suffix.lower(), data, src=src,
                                       overrides=overrides)


def iter_h5_chunks(path: str | Path, header: RecordingHeader, chunk_samples: int) -> Iterator[NDArray[Any]]:
    """Blocks of ``chunk_samples`` samples, sliced from the dataset."""
    path = Path(path)
    src = str(path)
    with _open(path, src) as f:
        ds = _dataset(f, src)
        n = ds.shape[-1]
        for a in range(0, n, chunk_samples):
            blk = ds[..., a:a + chunk_samples]
            yield blk if blk.ndim == 2 else blk[np.newaxis, :]
