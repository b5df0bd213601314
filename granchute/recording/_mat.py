"""MATLAB recordings: the same variable names as the ``.npz``; ``intensity`` is (n_probes, n_samples).

Version 5 files (MATLAB's ``-v7`` and earlier) go through :func:`scipy.io.loadmat` with
``squeeze_me=True`` (a one-probe recording then has a scalar ``probe_x_m``: that is fine). Version
7.3 files are HDF5 files with a 512-byte MATLAB header; they are read (and, with
``version="7.3"``, written) through h5py (the optional extra ``io``). MATLAB stores arrays
column-major, so a MATLAB (n_probes × n_samples) matrix is an HDF5 dataset of shape
(n_samples, n_probes): this module transposes.

Chunked reading: v7.3 files are sliced through h5py, in bounded memory. A v5 file cannot be read in
part through scipy.io, so :func:`iter_mat_chunks` loads it whole: save long records with
``-v7.3`` (or as ``.npz``/``.h5``).
"""

from __future__ import annotations

import struct
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from granchute._fileio import atomic_path
from granchute.errors import OptionError, RecordingError, require
from granchute.recording._bounds import check_inflation, check_metadata_size, declared_bytes
from granchute.recording._core import Recording, RecordingHeader, existing_file, flat_metadata, recording_from_arrays

__all__ = ["iter_mat_chunks", "read_mat", "read_mat_header", "write_mat"]

MatVersion = Literal["5", "7.3"]
_BLOCK = 1 << 20


def _is_v73(path: Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(128)
    return head.startswith(b"MATLAB 7.3 MAT-file")


def write_mat(rec: Recording, path: str | Path, *, version: MatVersion = "5") -> Path:
    """Write ``rec`` as a MATLAB file, atomically.

    Parameters
    ----------
    rec : Recording
        The recording.
    path : str or Path
        Target file (``.mat``).
    version : {"5", "7.3"}, keyword-only
        ``"5"`` (default; scipy.io, readable by every MATLAB and Octave; variables below 2 GB) or
        ``"7.3"`` (HDF5 through h5py; any size, and chunked reading).
    """
    path = Path(path)
    meta = flat_metadata(rec)
    if version == "5":
        from scipy.io import savemat

        payload: dict[str, Any] = {"intensity": rec.intensity}
        for key, v in meta.items():
            payload[key] = v if isinstance(v, str) else np.asarray(v)
        if rec.intensity.nbytes >= 2**31:
            raise RecordingError(f"{path}: intensity is {rec.intensity.nbytes / 2**30:.2f} GiB, above the 2 GiB "
                                 f"limit of MAT v5 variables; use version='7.3'")
        with atomic_path(path, suffix=".mat") as tmp:
            with open(tmp, "wb") as fh:
                savemat(fh, payload, format="5", do_compression=False, oned_as="row")
        return path
    if version != "7.3":
        raise OptionError(f"version={version!r} is not one of ('5', '7.3')")
    h5py: Any = require("h5py", extra="io", feature="writing MAT v7.3 recordings")
    from granchute.recording._csv import _write_blocks

    with atomic_path(path, suffix=".mat") as tmp:
        with h5py.File(tmp, "w", userblock_size=512) as f:
            ds = f.create_dataset("intensity", shape=(rec.n_samples, rec.n_probes), dtype=rec.intensity.dtype)
            ds.attrs["MATLAB_class"] = np.bytes_(_matlab_class(rec.intensity.dtype))
            for a, block in _write_blocks(rec.intensity, _BLOCK):
                ds[a:a + block.shape[1], :] = block.T
            for key, v in meta.items():
                _write_mat73_var(f, key, v)
        header = (f"MATLAB 7.3 MAT-file, Platform: granchute, Created on: "
                  f"{time.strftime('%a %b %d %H:%M:%S %Y')} HDF5 schema 1.00 .").encode("ascii")
        block512 = header.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02" + b"IM"
        with open(tmp, "r+b") as fh:
            fh.write(block512.ljust(512, b"\x00"))
    return path


def _matlab_class(dtype: np.dtype[Any]) -> str:
    return {"f8": "double", "f4": "single", "i1": "int8", "i2": "int16", "i4": "int32", "i8": "int64",
            "u1": "uint8", "u2": "uint16", "u4": "uint32", "u8": "uint64"}[f"{dtype.kind}{dtype.itemsize}"]


def _write_mat73_var(f: Any, key: str, v: Any) -> None:
    if isinstance(v, str):
        codes = np.frombuffer(v.encode("utf-16-le"), dtype=np.uint16)
        ds = f.create_dataset(key, data=codes.reshape(-1, 1) if codes.size else np.zeros((0, 0), np.uint16))
        ds.attrs["MATLAB_class"] = np.bytes_("char")
        ds.attrs["MATLAB_int_decode"] = np.int32(2)
        return
    arr = np.asarray(v)
    if arr.dtype.kind == "b":
        arr = arr.astype(np.uint8)
    ds = f.create_dataset(key, data=arr.reshape(-1, 1) if arr.ndim <= 1 else arr.T)
    ds.attrs["MATLAB_class"] = np.bytes_(_matlab_class(arr.dtype) if arr.dtype.kind != "b" else "logical")


def _read_mat73_var(ds: Any) -> Any:
    cls = ds.attrs.get("MATLAB_class", b"")
    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
    if cls == "char":
        codes = np.asarray(ds[()], dtype=np.uint16).T.ravel()
        return codes.tobytes().decode("utf-16-le")
    arr = np.asarray(ds[()]).T
    arr = np.squeeze(arr)
    return arr.item() if arr.ndim == 0 else arr


def _open_v73(path: Path, src: str) -> Any:
    h5py: Any = require("h5py", extra="io", feature="reading MAT v7.3 recordings")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise RecordingError(f"{src}: not a readable MAT v7.3 (HDF5) file (truncated or corrupt?): {exc}") from exc


def _v73_meta(f: Any, src: str) -> dict[str, Any]:
    data: dict[str, Any] = {}
    for key in f:
        if key in ("intensity", "#refs#", "#subsystem#"):
            continue
        obj = f[key]
        if not hasattr(obj, "shape"):
            continue
        check_metadata_size(declared_bytes(obj.shape, obj.dtype.itemsize), key, src, shape=obj.shape[::-1])
        try:
            data[key] = _read_mat73_var(obj)
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"{src}: MAT variable {key!r} cannot be read as numbers or text ({exc}); "
                                 f"store numbers or char arrays") from exc
    return data


def _v73_intensity(f: Any, src: str) -> Any:
    if "intensity" not in f:
        raise RecordingError(f"{src}: no 'intensity' variable (expected n_probes x n_samples)")
    ds = f["intensity"]
    if ds.dtype.kind not in "iuf":
        raise RecordingError(f"{src}: variable 'intensity' has dtype {ds.dtype}; expected int16 counts or float "
                             f"(convert it in MATLAB: intensity = double(intensity))")
    if ds.ndim != 2:
        raise RecordingError(f"{src}: variable 'intensity' has {ds.ndim} dimensions; expected n_probes x n_samples")
    from granchute.recording._hdf5 import check_h5_samples

    check_h5_samples(ds, "intensity", src)
    return ds


# what scipy.io raises on an empty, truncated or corrupt MAT v5 file (found by fuzzing)
_V5_BROKEN = (ValueError, TypeError, OSError, EOFError, KeyError, IndexError, AttributeError, OverflowError,
              UnicodeDecodeError, zlib.error, struct.error)
_ITEMSIZE = {"double": 8, "single": 4, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4, "uint32": 4,
             "int64": 8, "uint64": 8, "char": 2, "logical": 1}


def v5_variables(path: Path, src: str, *, samples: str | None = None) -> list[tuple[str, tuple[int, ...], str]]:
    """``(name, dims, class)`` of every variable of a MAT v5 file, its declared sizes checked before loading.

    scipy.io reads only the variables' headers here (a compressed variable is inflated as far as its
    header). Together the variables may not inflate more than the bound of
    :func:`granchute.recording._bounds.check_inflation` over the file's size; with ``samples`` (the
    variable holding the probes' samples), every other variable is metadata and is held to
    :data:`~granchute.recording._bounds.METADATA_MAX_BYTES`.
    """
    from scipy.io import whosmat
    from scipy.io.matlab import MatReadError

    try:
        found = [(str(n), tuple(int(d) for d in dims), str(cls)) for n, dims, cls in whosmat(path)]
    except NotImplementedError as exc:  # an HDF5 MAT file not caught by the header test
        raise RecordingError(f"{src}: a MAT v7.3 file without its header; install h5py and re-save it") from exc
    except (*_V5_BROKEN, MatReadError) as exc:
        raise RecordingError(f"{src}: not a readable MAT file (empty, truncated or corrupt?): "
                             f"{' '.join(str(exc).split()) or type(exc).__name__}; re-export or re-copy it") from exc
    if not found:
        raise RecordingError(f"{src}: not a readable MAT file: it holds no variables (empty or truncated?); "
                             f"re-export or re-copy it")
    sizes = {n: declared_bytes(dims, _ITEMSIZE.get(cls, 8)) for n, dims, cls in found}
    check_inflation(sum(sizes.values()), path.stat().st_size, f"its {len(found)} variables", src)
    if samples is not None:
        for n, dims, _cls in found:
            if n != samples:
                check_metadata_size(sizes[n], n, src, shape=dims)
    return found


def _load_v5(path: Path, src: str) -> dict[str, Any]:
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    v5_variables(path, src, samples="intensity")
    try:
        raw = loadmat(path, squeeze_me=True, mat_dtype=False, chars_as_strings=True)
    except NotImplementedError as exc:  # an HDF5 MAT file not caught by the header test
        raise RecordingError(f"{src}: a MAT v7.3 file without its header; install h5py and re-save it") from exc
    except (*_V5_BROKEN, MatReadError) as exc:
        raise RecordingError(f"{src}: not a readable MAT file (truncated or corrupt?): "
                             f"{' '.join(str(exc).split()) or type(exc).__name__}; re-export or re-copy it") from exc
    data: dict[str, Any] = {}
    for key, v in raw.items():
        if key.startswith("__"):
            continue
        arr = np.asarray(v)
        if arr.dtype == object or arr.dtype.kind == "V":
            raise RecordingError(f"{src}: MAT variable {key!r} is a cell array or struct; store numbers or text "
                                 f"(e.g. intensity as a numeric matrix)")
        data[key] = v
    if "intensity" in data:
        inten = np.asarray(data["intensity"])
        if inten.ndim == 1:
            inten = inten[np.newaxis, :]
        data["intensity"] = inten
    return data


def read_mat(path: str | Path, **overrides: Any) -> Recording:
    """Read a MATLAB recording (v5 through scipy.io, v7.3 through h5py). Keyword arguments override metadata."""
    path, src = existing_file(path)
    if _is_v73(path):
        with _open_v73(path, src) as f:
            data = _v73_meta(f, src)
            data["intensity"] = np.ascontiguousarray(np.asarray(_v73_intensity(f, src)[()]).T)
    else:
        data = _load_v5(path, src)
    return recording_from_arrays(data, src, overrides)


def read_mat_header(path: str | Path, **overrides: Any) -> RecordingHeader:
    """Metadata, shape and dtype of a MAT recording (a v5 file is loaded whole to find them)."""
    path, src = existing_file(path)
    if _is_v73(path):
        with _open_v73(path, src) as f:
            data = _v73_meta(f, src)
            ds = _v73_intensity(f, src)
            n_samples, n_probes = ds.shape
            dtype = ds.dtype
    else:
        data = _load_v5(path, src)
        inten = data.pop("intensity", None)
        if inten is None:
            raise RecordingError(f"{src}: no 'intensity' variable (expected n_probes x n_samples)")
        n_probes, n_samples = inten.shape
        dtype = inten.dtype
    return RecordingHeader.from_fields(n_probes, n_samples, dtype, ".mat", data, src=src, overrides=overrides)


def iter_mat_chunks(path: str | Path, header: RecordingHeader, chunk_samples: int) -> Iterator[NDArray[Any]]:
    """Blocks of ``chunk_samples`` samples: sliced from a v7.3 file, cut from a loaded v5 file."""
    path = Path(path)
    src = str(path)
    if _is_v73(path):
        with _open_v73(path, src) as f:
            ds = _v73_intensity(f, src)
            for a in range(0, ds.shape[0], chunk_samples):
                yield np.ascontiguousarray(ds[a:a + chunk_samples, :].T)
        return
    inten = _load_v5(path, src)["intensity"]
    for a in range(0, inten.shape[1], chunk_samples):
        yield inten[:, a:a + chunk_samples]
