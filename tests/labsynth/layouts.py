"""Writers of the file layouts lab DAQs produce, from a :func:`tests.labsynth.generator.lab_recording` dict.

Each writer stores the samples exactly (float64 or int16; text at 17 significant digits), so an
analysis of the written file can be compared with one of the canonical npz of the same samples.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

_SCOPE_PREAMBLE = ("Model,DSO-X 2024A", "Serial Number,MY58120417", "Date,2024-03-14 10:22:05",
                   "Acquisition,Normal,Averages,1", "Probe attenuation,1X")


def channel_names(rec: Mapping[str, Any], template: str) -> list[str]:
    """``template.format(i=..., letter=...)`` for each probe channel."""
    return [template.format(i=i, letter="ABCDE"[i]) for i in range(rec["intensity"].shape[0])]


def write_canonical_npz(path: Path | str, rec: Mapping[str, Any], *, probe_x_m: Sequence[float] | None = None,
                        fs_hz: float | None = None, la_m: float | None = None, dark: Any = None,
                        adc_range: tuple[float, float] | None = None, forcing_hz: float | None = None) -> Path:
    """granchute's canonical npz: ``intensity`` (n_probes, n_samples), ``fs_hz``, ``probe_x_m``, and the
    optional ``dark_counts``, ``adc_min_counts``/``adc_max_counts`` (file unit), ``la_m`` [m],
    ``forcing_hz`` [Hz] when given."""
    arrays: dict[str, Any] = {
        "intensity": np.asarray(rec["intensity"]),
        "fs_hz": np.float64(rec["fs_hz"] if fs_hz is None else fs_hz),
        "probe_x_m": np.asarray(rec["probe_x_m"] if probe_x_m is None else probe_x_m, dtype=float),
    }
    if dark is not None:
        arrays["dark_counts"] = np.asarray(dark, dtype=float)
    if adc_range is not None:
        arrays["adc_min_counts"], arrays["adc_max_counts"] = np.float64(adc_range[0]), np.float64(adc_range[1])
    if la_m is not None:
        arrays["la_m"] = np.float64(la_m)
    if forcing_hz is not None:
        arrays["forcing_hz"] = np.float64(forcing_hz)
    path = Path(path)
    np.savez(path, **arrays)
    return path


def write_mat_v5(path: Path | str, rec: Mapping[str, Any], *, variable: str = "data", fs_name: str = "Fs",
                 extra: Mapping[str, Any] | None = None) -> Path:
    """A MATLAB v5 file as ``save`` writes it: ``data`` samples x channels, and ``Fs`` [Hz]."""
    content: dict[str, Any] = {variable: np.asarray(rec["intensity"]).T, fs_name: float(rec["fs_hz"])}
    content.update(extra or {})
    path = Path(path)
    scipy.io.savemat(path, content)
    return path


def _mat_class(arr: np.ndarray) -> bytes:
    return {np.dtype(np.float64): b"double", np.dtype(np.float32): b"single", np.dtype(np.int16): b"int16",
            np.dtype(np.int32): b"int32", np.dtype(np.uint16): b"uint16"}[arr.dtype]


def write_mat_v73(path: Path | str, rec: Mapping[str, Any], *, variable: str = "data", fs_name: str = "Fs",
                  extra: Mapping[str, Any] | None = None) -> Path:
    """A MATLAB v7.3 file (HDF5 with MATLAB's 512-byte header): each variable a dataset holding the
    transpose of the MATLAB array (column-major), with a ``MATLAB_class`` attribute; scalars are 1x1."""
    import h5py

    path = Path(path)
    content: dict[str, np.ndarray] = {variable: np.asarray(rec["intensity"]).T,
                                      fs_name: np.array([[float(rec["fs_hz"])]])}
    for name, value in (extra or {}).items():
        content[name] = np.atleast_2d(np.asarray(value))
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, arr in content.items():
            dset = f.create_dataset(name, data=np.ascontiguousarray(arr.T))
            dset.attrs["MATLAB_class"] = np.bytes_(_mat_class(arr))
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Thu Mar 14 10:22:05 2024 HDF5 schema 1.00 ."
    header = text.ljust(116, b" ") + b"\x00" * 8 + struct.pack("<H", 0x0200) + b"IM"
    with open(path, "r+b") as f:
        f.write(header.ljust(512, b"\x00"))
    return path


def _time_and_samples(rec: Mapping[str, Any]) -> np.ndarray:
    samples = np.asarray(rec["intensity"])
    t = np.arange(samples.shape[1]) / float(rec["fs_hz"])
    return np.column_stack([t, samples.T.astype(float)])


def write_scope_csv(path: Path | str, rec: Mapping[str, Any], *, time_column: str = "Time (s)",
                    channel_template: str = "Channel {letter} (V)") -> Path:
    """An oscilloscope export: free-text preamble lines, a blank line, then ``Time (s),Channel A (V),...``."""
    path = Path(path)
    header = ",".join([time_column, *channel_names(rec, channel_template)])
    with open(path, "w", newline="\n") as f:
        f.write("\n".join(_SCOPE_PREAMBLE) + "\n\n" + header + "\n")
        np.savetxt(f, _time_and_samples(rec), fmt="%.17g", delimiter=",")
    return path


def write_euro_csv(path: Path | str, rec: Mapping[str, Any], *, time_column: str = "Zeit (s)",
                   channel_template: str = "Kanal {i} (V)") -> Path:
    """A European-locale export: ``;`` separator and decimal commas."""
    path = Path(path)
    rows = _time_and_samples(rec)
    lines = [";".join([time_column, *channel_names(rec, channel_template)])]
    lines += [";".join(f"{v:.17g}".replace(".", ",") for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_hdf5(path: Path | str, rec: Mapping[str, Any], *, template: str = "ch{i}",
               attrs: Mapping[str, Any] | None = None) -> Path:
    """An HDF5 file with one 1-D dataset per channel (``/ch0``, ``/ch1``...) and a root ``sample_rate`` [Hz]."""
    import h5py

    path = Path(path)
    with h5py.File(path, "w") as f:
        for i, series in enumerate(np.asarray(rec["intensity"])):
            f.create_dataset(template.format(i=i), data=series)
        f.attrs["sample_rate"] = float(rec["fs_hz"])
        for key, value in (attrs or {}).items():
            f.attrs[key] = value
    return path


def _tdms_channels(rec: Mapping[str, Any], group: str, names: Sequence[str], start: int, stop: int) -> list:
    from nptdms import ChannelObject

    props = {"wf_increment": 1.0 / float(rec["fs_hz"]), "wf_start_offset": 0.0, "wf_samples": stop - start,
             "unit_string": "V", "NI_UnitDescription": "Volts"}
    return [ChannelObject(group, name, np.asarray(series[start:stop], dtype=np.float64), properties=props)
            for name, series in zip(names, np.asarray(rec["intensity"]), strict=True)]


def write_tdms(path: Path | str, rec: Mapping[str, Any], *, group: str = "Measurement",
               channel_template: str = "Dev1/ai{i}", segment_samples: int = 50_000) -> Path:
    """A LabVIEW DAQmx log: group ``Measurement``, channels ``Dev1/ai0``... float64 volts, with
    ``wf_increment`` = 1/fs [s], ``wf_start_offset`` = 0 and ``unit_string`` = "V", written in segments."""
    from nptdms import GroupObject, RootObject, TdmsWriter

    path = Path(path)
    names = channel_names(rec, channel_template)
    n = np.asarray(rec["intensity"]).shape[1]
    with TdmsWriter(path) as writer:
        for start in range(0, n, segment_samples):
            objects: list = []
            if start == 0:
                objects = [RootObject(properties={"name": "bench run", "author": "lab"}),
                           GroupObject(group, properties={"operator": "lab"})]
            writer.write_segment(objects + _tdms_channels(rec, group, names, start, min(n, start + segment_samples)))
    return path


def write_tdms_groups(path: Path | str, rec: Mapping[str, Any], *, channel_template: str = "Dev1/ai{i}") -> Path:
    """A TDMS file with several groups: ``Settings`` (metadata and a small setpoint channel) and ``Data``."""
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    path = Path(path)
    names = channel_names(rec, channel_template)
    n = np.asarray(rec["intensity"]).shape[1]
    settings = GroupObject("Settings", properties={"lamp_current_A": 1.2, "gain_dB": 20.0, "operator": "lab"})
    setpoints = ChannelObject("Settings", "Setpoints", np.array([1.0, 2.0, 3.0]))
    with TdmsWriter(path) as writer:
        writer.write_segment([RootObject(properties={"name": "bench run"}), settings, setpoints,
                              GroupObject("Data"), *_tdms_channels(rec, "Data", names, 0, n)])
    return path
