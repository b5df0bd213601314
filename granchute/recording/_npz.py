"""The canonical ``.npz`` format: read with ``allow_pickle=False``, written atomically, memory-mappable.

An uncompressed ``.npz`` (the default of :func:`write_npz`) stores ``intensity.npy`` as a plain zip
member, so its samples sit contiguously in the file at a fixed offset: :func:`read_npz` with
``mmap=True`` maps them (``np.memmap``) instead of reading them, and :func:`iter_npz_chunks` reads
them chunk by chunk with ``readinto``. A compressed ``.npz`` is streamed chunk by chunk through
the zip decompressor (one stream per probe), still in bounded memory.
"""

from __future__ import annotations

import io
import struct
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from granchute._fileio import atomic_path
from granchute.errors import RecordingError
from granchute.recording._bounds import (
    METADATA_MAX_BYTES,
    check_inflation,
    check_metadata_size,
    check_stored,
    declared_bytes,
)
from granchute.recording._core import Recording, RecordingHeader, existing_file, flat_metadata, recording_from_arrays

__all__ = ["iter_npz_chunks", "read_npz", "read_npz_header", "write_npz"]

# what zipfile, zlib and numpy raise on a truncated or corrupt archive (found by fuzzing)
_BROKEN = (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, zlib.error, struct.error, KeyError,
           NotImplementedError, RuntimeError, UnicodeDecodeError, OverflowError)

_MEMBER = "intensity.npy"


def _npz_payload(rec: Recording) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, v in flat_metadata(rec).items():
        out[key] = np.str_(v) if isinstance(v, str) else np.asarray(v)
    out["intensity"] = rec.intensity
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
        Use ``np.savez_compressed`` (smaller, slower, and not memory-mappable; chunked reading
        then decompresses one stream per probe).
    """
    path = Path(path)
    saver = np.savez_compressed if compress else np.savez
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            saver(fh, **_npz_payload(rec))
    return path


def _open_zip(path: Path) -> zipfile.ZipFile:
    path, src = existing_file(path)
    try:
        return zipfile.ZipFile(path)
    except (*_BROKEN, ValueError) as exc:
        raise RecordingError(f"{src}: not a readable .npz file (truncated or corrupt?): {exc}; "
                             f"re-export or re-copy it") from exc


def _read_header(fh: IO[bytes], key: str, src: str) -> tuple[tuple[int, ...], bool, np.dtype[Any]]:
    """The ``.npy`` header of an open member: shape, Fortran order, dtype (never an object dtype)."""
    try:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
    except (*_BROKEN, ValueError) as exc:
        raise RecordingError(f"{src}: array {key!r} has an unreadable header (truncated or corrupt?): {exc}; "
                             f"re-export or re-copy the file") from exc
    if dtype.hasobject:
        raise RecordingError(f"{src}: array {key!r} is an object array, which granchute never unpickles; "
                             f"re-save it as a numeric array")
    return shape, fortran, dtype


def _check_member(z: zipfile.ZipFile, name: str, nbytes: int, header_len: int, src: str) -> None:
    """Refuse a member whose header claims more samples than the member declares, or that inflates like a bomb."""
    info = z.getinfo(name)
    key = name.removesuffix(".npy")
    if nbytes > info.file_size - header_len:
        raise RecordingError(f"{src}: array {key!r} claims {nbytes} bytes in its header but its zip member holds "
                             f"{max(info.file_size - header_len, 0)} (truncated or crafted file?); re-export or "
                             f"re-copy the file")
    if info.compress_type == zipfile.ZIP_STORED:
        check_stored(info.file_size, Path(str(z.filename)).stat().st_size, f"array {key!r}", src)
    else:
        check_inflation(info.file_size, info.compress_size, f"array {key!r}", src)


def _load_member(z: zipfile.ZipFile, name: str, src: str) -> NDArray[Any]:
    """One member read in bounded memory: its declared sizes are checked before anything is allocated.

    A metadata member is read into a buffer of at most :data:`METADATA_MAX_BYTES` (zipfile never
    inflates a member beyond its declared size); ``intensity`` is allocated once its header agrees
    with its member's declared size and that size passes the inflation bound.
    """
    key = name.removesuffix(".npy")
    try:
        info = z.getinfo(name)
        if name != _MEMBER:
            check_metadata_size(info.file_size, key, src)
        with z.open(name) as fh:
            if name != _MEMBER:
                fh = io.BytesIO(fh.read(METADATA_MAX_BYTES + 1))  # noqa: PLW2901 - the bounded copy
            shape, fortran, dtype = _read_header(fh, key, src)
            nbytes = declared_bytes(shape, dtype.itemsize)
            _check_member(z, name, nbytes, fh.tell(), src)
            arr = np.empty(shape, dtype=dtype, order="F" if fortran else "C")
            _read_into(fh, arr.reshape(-1, order="A") if arr.size else arr, src, key)
            return arr
    except RecordingError:
        raise
    except (*_BROKEN, ValueError) as exc:
        raise RecordingError(f"{src}: array {key!r} is unreadable (truncated or corrupt?): {exc}; "
                             f"re-export or re-copy the file") from exc


def _metadata(z: zipfile.ZipFile, src: str) -> dict[str, Any]:
    return {n.removesuffix(".npy"): _load_member(z, n, src) for n in z.namelist() if n != _MEMBER}


def _npy_header(z: zipfile.ZipFile, src: str) -> tuple[tuple[int, ...], bool, np.dtype[Any], int]:
    """Shape, Fortran order, dtype of intensity.npy and the size of its .npy header."""
    if _MEMBER not in z.namelist():
        raise RecordingError(f"{src}: no 'intensity' array (expected shape (n_probes, n_samples))")
    try:
        with z.open(_MEMBER) as fh:
            shape, fortran, dtype = _read_header(fh, "intensity", src)
            header_len = fh.tell()
    except _BROKEN as exc:
        raise RecordingError(f"{src}: array 'intensity' has an unreadable header (truncated or corrupt?): {exc}") \
            from exc
    _check_member(z, _MEMBER, declared_bytes(shape, dtype.itemsize), header_len, src)
    if len(shape) == 1:
        shape = (1, shape[0])
    if len(shape) != 2:
        raise RecordingError(f"{src}: intensity has shape {shape}; expected (n_probes, n_samples)")
    return shape, fortran, dtype, header_len


def _data_offset(path: Path, z: zipfile.ZipFile, header_len: int) -> int | None:
    """Byte offset of intensity's samples in the file, or None when the member is compressed."""
    info = z.getinfo(_MEMBER)
    if info.compress_type != zipfile.ZIP_STORED:
        return None
    with open(path, "rb") as fh:
        fh.seek(info.header_offset)
        local = fh.read(30)
    if len(local) != 30 or local[:4] != b"PK\x03\x04":
        return None
    name_len, extra_len = struct.unpack("<HH", local[26:30])
    return info.header_offset + 30 + name_len + extra_len + header_len


def read_npz_header(path: str | Path, **overrides: Any) -> RecordingHeader:
    """Metadata, shape and dtype of a ``.npz`` recording, without reading its samples."""
    path = Path(path)
    src = str(path)
    with _open_zip(path) as z:
        shape, _fortran, dtype, _h = _npy_header(z, src)
        data = _metadata(z, src)
    return RecordingHeader.from_fields(shape[0], shape[1], dtype, ".npz", data, src=src, overrides=overrides)


def read_npz(path: str | Path, *, mmap: bool = False, **overrides: Any) -> Recording:
    """Read a canonical ``.npz`` recording. Keyword arguments override file metadata.

    Parameters
    ----------
    path : str or Path
        The file.
    mmap : bool, keyword-only
        Map the samples read-only (``np.memmap`` at their offset inside the uncompressed zip member)
        instead of reading them: opening costs no memory and the operating system pages samples in
        and out as they are used, so files larger than memory work. The samples are then not
        checked for NaN or dead channels (that would read them all); :func:`iter_chunks` checks as
        it goes. A compressed ``.npz`` cannot be mapped (an error says so).
    **overrides
        Recording fields that replace the file's values.

    Raises
    ------
    RecordingError
        For a missing, truncated or corrupt file, an object array (never unpickled), a missing
        ``intensity``, ``fs_hz`` or ``probe_x_m`` without an override, inconsistent shapes, or NaN
        samples.
    """
    path = Path(path)
    src = str(path)
    with _open_zip(path) as z:
        data = _metadata(z, src)
        if mmap:
            shape, fortran, dtype, header_len = _npy_header(z, src)
            offset = _data_offset(path, z, header_len)
            if offset is None:
                raise RecordingError(f"{src}: a compressed .npz cannot be memory-mapped; read it whole, iterate with "
                                     f"iter_chunks(), or re-write it uncompressed (write_npz(..., compress=False))")
            try:
                data["intensity"] = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape,
                                              order="F" if fortran else "C")
            except (ValueError, OSError) as exc:
                raise RecordingError(f"{src}: array 'intensity' is truncated ({exc}); re-export or re-copy the file") \
                    from exc
        elif _MEMBER in z.namelist():
            data["intensity"] = _load_member(z, _MEMBER, src)
    return recording_from_arrays(data, src, overrides, check_samples=not mmap)


def iter_npz_chunks(path: str | Path, header: RecordingHeader, chunk_samples: int) -> Iterator[NDArray[Any]]:
    """Blocks of ``chunk_samples`` samples (n_probes, m) of a ``.npz``, read with bounded memory."""
    path = Path(path)
    src = str(path)
    with _open_zip(path) as z:
        shape, fortran, dtype, header_len = _npy_header(z, src)
        offset = _data_offset(path, z, header_len)
        n_probes, n = shape
        item = dtype.itemsize
        if offset is not None:
            with open(path, "rb", buffering=0) as fh:
                for a in range(0, n, chunk_samples):
                    m = min(chunk_samples, n - a)
                    if fortran:  # samples interleaved by probe: one contiguous read
                        tmp = np.empty((m, n_probes), dtype=dtype)
                        fh.seek(offset + a * n_probes * item)
                        _read_into(fh, tmp, src)
                        yield tmp.T
                        continue
                    buf = np.empty((n_probes, m), dtype=dtype)
                    for k in range(n_probes):
                        fh.seek(offset + (k * n + a) * item)
                        _read_into(fh, buf[k], src)
                    yield buf
            return
        # compressed: one decompressing stream per probe row (or one for Fortran order)
        try:
            streams = [z.open(_MEMBER) for _ in range(1 if fortran else n_probes)]
        except _BROKEN as exc:
            raise RecordingError(f"{src}: array 'intensity' is unreadable (truncated or corrupt?): {exc}") from exc
        try:
            for k, st in enumerate(streams):
                _skip(st, header_len + (0 if fortran else k * n * item), src)
            for a in range(0, n, chunk_samples):
                m = min(chunk_samples, n - a)
                if fortran:
                    tmp = np.empty((m, n_probes), dtype=dtype)
                    _read_into(streams[0], tmp, src)
                    yield tmp.T
                    continue
                buf = np.empty((n_probes, m), dtype=dtype)
                for k, st in enumerate(streams):
                    _read_into(st, buf[k], src)
                yield buf
        finally:
            for st in streams:
                st.close()


def _skip(fh: IO[bytes], nbytes: int, src: str) -> None:
    left = nbytes
    while left > 0:
        try:
            got = fh.read(min(left, 1 << 22))
        except _BROKEN as exc:
            raise RecordingError(f"{src}: array 'intensity' is unreadable (truncated or corrupt?): {exc}") from exc
        if not got:
            raise RecordingError(f"{src}: array 'intensity' is truncated; re-export or re-copy the file")
        left -= len(got)


def _read_into(fh: IO[bytes], out: NDArray[Any], src: str, key: str = "intensity") -> None:
    assert out.flags.c_contiguous or out.flags.f_contiguous
    view = memoryview(out.reshape(-1, order="A").data).cast("B") if out.size else memoryview(b"")
    got = 0
    while got < len(view):
        try:
            r = fh.readinto(view[got:])  # type: ignore[attr-defined]
        except _BROKEN as exc:
            raise RecordingError(f"{src}: array {key!r} is unreadable (truncated or corrupt?): {exc}") from exc
        if not r:
            raise RecordingError(f"{src}: array {key!r} is truncated; re-export or re-copy the file")
        got += r
