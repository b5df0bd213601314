"""A corpus of bad inputs and faults over every command and every format.

Each case builds a folder of inputs (good recordings in every format, a scene, a campaign, a
calibration table) and one bad thing, runs the command in-process as a user types it, and checks:
the exit status (1 for data, physics or runtime errors, 2 for usage errors), exactly one error line
on stderr that names the value (``words``) and is not an internal error, no traceback, nothing new
left in the folder (no output, no temporary file), and every input byte for byte as it was.
The cases of tests/test_hostile_lab_files.py are kept there (run as subprocesses); ``plan`` and
``fit-rheology`` have their own tests.
"""

from __future__ import annotations

import hashlib
import io
import os
import subprocess
import sys
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from granchute.cli import main
from granchute.recording import Recording, write_recording

FS = 1000.0
T = np.arange(5000) / FS
A = 1 + 0.1 * np.sin(2 * np.pi * 3 * T)
B = 0.8 + 0.1 * np.sin(2 * np.pi * 3 * T - 1)
X = ["--probe-x-m", "0.06,0.16"]
FORMATS = ("npz", "csv", "tdms", "mat", "h5")

SCENE = """[flow]
material = "glass-beads"
theta_deg = 29.0
froude = 1.02
model = "viscous"
[forcing]
frequency_hz = 3.0
amplitude_mm = 0.001
[probes]
x_m = [0.06, 0.66]
[record]
duration_s = 1.0
fs_hz = 20000
seed = 3
"""

CAMPAIGN = """[base]
flow = { material = "glass-beads", model = "viscous" }
forcing = { amplitude_mm = 0.05 }
probes = { x_m = [0.06, 0.16] }
record = { duration_s = 1.0, fs_hz = 20000, seed = 1 }
[sweep]
theta_deg = [29.0]
froude = [1.0]
frequency_hz = [3.0]
"""

TABLE = "h_mm,p0,p1\n2,1.22,1.2\n4,0.71,0.70\n6,0.4,0.41\n8,0.24,0.235\n"

Make = Callable[[Path], list[str]]
CASES: dict[str, tuple[Make, int, str]] = {}


def case(name: str, status: int, words: str) -> Callable[[Make], Make]:
    def register(make: Make) -> Make:
        assert name not in CASES, name
        CASES[name] = (make, status, words)
        return make
    return register


def _good(d: Path, fmt: str, name: str = "run") -> Path:
    """A good two-probe recording in format ``fmt`` (3 Hz waves, 5 s at 1 kHz)."""
    pytest.importorskip("nptdms") if fmt == "tdms" else None
    pytest.importorskip("h5py") if fmt == "h5" else None
    rec = Recording(intensity=np.vstack([A, B]), fs_hz=FS, probe_x_m=np.array([0.06, 0.16]), dark_counts=0.0)
    return write_recording(rec, d / f"{name}.{fmt}")


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def _npy_header(shape: tuple[int, ...], descr: str = "<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def _npz(d: Path, members: dict[str, bytes], *, deflate: bool = False) -> Path:
    path = d / "run.npz"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED if deflate else zipfile.ZIP_STORED) as z:
        for name, data in members.items():
            z.writestr(name + ".npy", data)
    return path


def _good_members() -> dict[str, bytes]:
    return {"intensity": _npy(np.vstack([A, B])), "fs_hz": _npy(np.float64(FS)),
            "probe_x_m": _npy(np.array([0.06, 0.16]))}


def _zip_bomb(d: Path, member: str, header: bytes, n_zero_bytes: int) -> Path:
    """An .npz whose ``member`` inflates ``n_zero_bytes`` of zeros from a few kB (written stream-wise)."""
    path = d / "run.npz"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, data in _good_members().items():
            if name != member:
                z.writestr(name + ".npy", data)
        with z.open(member + ".npy", "w", force_zip64=True) as fh:
            fh.write(header)
            block = bytes(1 << 24)
            for _ in range(n_zero_bytes // len(block)):
                fh.write(block)
    return path


# ------------------------------------------------------------------ damaged files, every format and reader
def _damaged(kind: str, fmt: str) -> Callable[[Path], Path]:
    def make(d: Path) -> Path:
        if kind == "empty":
            (d / f"bad.{fmt}").write_bytes(b"")
        elif kind == "garbage":
            (d / f"bad.{fmt}").write_bytes(b"\x00\xff\x13garbage, not a recording\n" * 64)
        elif kind == "truncated":
            raw = _good(d, fmt, "whole").read_bytes()
            (d / f"whole.{fmt}").unlink()
            (d / f"bad.{fmt}").write_bytes(raw[: len(raw) // 3])
        return d / f"bad.{fmt}"
    return make


_DAMAGE_WORDS = {"npz": "bad.npz", "csv": "bad.csv", "tdms": "bad.tdms", "mat": "bad.mat", "h5": "bad.h5"}
_COMMANDS: dict[str, Callable[[Path, Path], list[str]]] = {
    "analyze": lambda d, p: ["analyze", p.name, *X],
    "convert": lambda d, p: ["convert", p.name, "out.npz", *X],
    "report": lambda d, p: ["report", p.name, "-o", "figs", *X],
    "calibrate": lambda d, p: ["calibrate", p.name, _good(d, "npz", "layer2").name, _good(d, "npz", "layer3").name,
                               "--thickness-mm", "2,4,6", "-o", "cal.toml", *X],
}

for _fmt in FORMATS:
    for _kind in ("empty", "garbage", "truncated"):
        if _fmt == "csv" and _kind == "truncated":
            continue  # a CSV cut at a line end is a shorter CSV
        for _cmd, _argv in _COMMANDS.items():
            def _make(d: Path, kind: str = _kind, fmt: str = _fmt, argv: Callable = _argv) -> list[str]:
                return argv(d, _damaged(kind, fmt)(d))
            case(f"{_cmd}-{_fmt}-{_kind}", 1, _DAMAGE_WORDS[_fmt])(_make)


# ------------------------------------------------------------------ no samples, every format
def _zero_samples(fmt: str) -> Make:
    def make(d: Path) -> list[str]:
        if fmt == "npz":
            np.savez(d / "run.npz", intensity=np.zeros((2, 0)), fs_hz=FS, probe_x_m=[0.06, 0.16])
        elif fmt == "csv":
            (d / "run.csv").write_text("# fs_hz = 1000\n# probe_x_m = 0.06,0.16\np0,p1\n")
        elif fmt == "tdms":
            nptdms = pytest.importorskip("nptdms")
            with nptdms.TdmsWriter(str(d / "run.tdms")) as w:
                w.write_segment([nptdms.ChannelObject("g", c, np.zeros(0), properties={"wf_increment": 1e-3,
                                                                                       "x_m": x})
                                 for c, x in (("a", 0.06), ("b", 0.16))])
        elif fmt == "mat":
            from scipy.io import savemat

            savemat(d / "run.mat", {"intensity": np.zeros((2, 0)), "fs_hz": FS, "probe_x_m": [0.06, 0.16]})
        else:
            h5py = pytest.importorskip("h5py")
            with h5py.File(d / "run.h5", "w") as f:
                ds = f.create_dataset("intensity", data=np.zeros((2, 0)))
                ds.attrs["fs_hz"] = FS
                ds.attrs["probe_x_m"] = [0.06, 0.16]
        return [f"run.{fmt}"]
    return make


for _fmt in FORMATS:
    _words = "no samples" if _fmt != "csv" else "run.csv"
    case(f"analyze-{_fmt}-zero-samples", 1, _words)(lambda d, f=_fmt: ["analyze", *_zero_samples(f)(d)])
    case(f"convert-{_fmt}-zero-samples", 1, _words)(
        lambda d, f=_fmt: ["convert", *_zero_samples(f)(d), "out.h5" if f == "npz" else "out.npz"])
    case(f"analyze-o-{_fmt}-zero-samples-among-good", 1, _words)(
        lambda d, f=_fmt: ["analyze", _good(d, "npz", "good").name, *_zero_samples(f)(d), "-o", "table.csv"])


# ------------------------------------------------------------------ non-finite or missing metadata, every format
def _with_meta(fmt: str, **meta: object) -> Make:
    def make(d: Path) -> list[str]:
        x = meta.get("probe_x_m", [0.06, 0.16])
        if fmt == "npz":
            np.savez(d / "run.npz", intensity=np.vstack([A, B]), fs_hz=meta.get("fs_hz", FS), probe_x_m=x)
        elif fmt == "csv":
            rows = "\n".join(f"{a:.6f},{b:.6f}" for a, b in zip(A, B, strict=True))
            xs = ",".join(str(v) for v in np.atleast_1d(x))
            (d / "run.csv").write_text(f"# fs_hz = {meta.get('fs_hz', FS)}\n# probe_x_m = {xs}\np0,p1\n{rows}\n")
        elif fmt == "mat":
            from scipy.io import savemat

            savemat(d / "run.mat", {"intensity": np.vstack([A, B]), "fs_hz": meta.get("fs_hz", FS), "probe_x_m": x})
        elif fmt == "h5":
            h5py = pytest.importorskip("h5py")
            with h5py.File(d / "run.h5", "w") as f:
                ds = f.create_dataset("intensity", data=np.vstack([A, B]))
                ds.attrs["fs_hz"] = meta.get("fs_hz", FS)
                ds.attrs["probe_x_m"] = x
        else:
            nptdms = pytest.importorskip("nptdms")
            inc = 1.0 / float(meta.get("fs_hz", FS))  # type: ignore[arg-type]
            with nptdms.TdmsWriter(str(d / "run.tdms")) as w:
                w.write_segment([nptdms.ChannelObject("g", c, s, properties={"wf_increment": inc, "x_m": float(xv)})
                                 for c, s, xv in (("a", A, np.atleast_1d(x)[0]), ("b", B, np.atleast_1d(x)[1]))])
        return [f"run.{fmt}"]
    return make


for _fmt in FORMATS:
    case(f"analyze-{_fmt}-probe-x-nan", 1, "probe_x_m")(
        lambda d, f=_fmt: ["analyze", *_with_meta(f, probe_x_m=[0.06, float("nan")])(d)])
    case(f"analyze-{_fmt}-probe-x-inf", 1, "probe_x_m")(
        lambda d, f=_fmt: ["analyze", *_with_meta(f, probe_x_m=[0.06, float("inf")])(d)])
    case(f"convert-{_fmt}-probe-x-nan", 1, "probe_x_m")(
        lambda d, f=_fmt: ["convert", *_with_meta(f, probe_x_m=[0.06, float("nan")])(d), "out.csv"])
for _fmt in ("npz", "mat", "h5"):
    case(f"analyze-{_fmt}-fs-negative", 1, "fs_hz")(lambda d, f=_fmt: ["analyze", *_with_meta(f, fs_hz=-5.0)(d)])


# ------------------------------------------------------------------ crafted files: allocation bounds
@case("analyze-npz-metadata-claims-1e12-floats", 1, "probe_x_m")
def _meta_claims(d: Path) -> list[str]:
    _npz(d, {**_good_members(), "probe_x_m": _npy_header((10**12,)) + bytes(64)})
    return ["analyze", "run.npz"]


@case("convert-npz-metadata-claims-1e12-floats", 1, "probe_x_m")
def _meta_claims_convert(d: Path) -> list[str]:
    _npz(d, {**_good_members(), "probe_x_m": _npy_header((10**12,)) + bytes(64)})
    return ["convert", "run.npz", "out.h5"]


@case("analyze-npz-intensity-claims-1e12-floats", 1, "intensity")
def _intensity_claims(d: Path) -> list[str]:
    _npz(d, {**_good_members(), "intensity": _npy_header((2, 10**12)) + bytes(64)})
    return ["analyze", "run.npz"]


@case("convert-npz-intensity-claims-1e12-floats", 1, "intensity")
def _intensity_claims_convert(d: Path) -> list[str]:
    _npz(d, {**_good_members(), "intensity": _npy_header((2, 10**12)) + bytes(64)}, deflate=True)
    return ["convert", "run.npz", "out.csv"]


@case("analyze-npz-metadata-deflate-bomb", 1, "extra_junk")
def _meta_bomb(d: Path) -> list[str]:
    path = _npz(d, _good_members())
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED) as z, \
            z.open("extra_junk.npy", "w") as fh:
        fh.write(_npy_header((4 << 20,)))
        fh.write(bytes(32 << 20))
    return ["analyze", "run.npz"]


@case("convert-npz-intensity-deflate-bomb", 1, "inflates")
def _intensity_bomb(d: Path) -> list[str]:
    _zip_bomb(d, "intensity", _npy_header((2, 20 << 20)), 320 << 20)
    return ["convert", "run.npz", "out.csv"]


@case("analyze-npz-object-array-metadata", 1, "object array")
def _object_meta(d: Path) -> list[str]:
    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    _npz(d, {**_good_members(), "notes": buf.getvalue()})
    return ["analyze", "run.npz"]


@case("analyze-npz-no-intensity", 1, "intensity")
def _no_intensity(d: Path) -> list[str]:
    members = _good_members()
    del members["intensity"]
    _npz(d, members)
    return ["analyze", "run.npz"]


@case("analyze-h5-attribute-of-24-mib", 1, "junk")
def _h5_big_attr(d: Path) -> list[str]:
    h5py = pytest.importorskip("h5py")
    with h5py.File(d / "run.h5", "w", libver="latest") as f:
        ds = f.create_dataset("intensity", data=np.vstack([A, B]))
        ds.attrs["fs_hz"] = FS
        ds.attrs["probe_x_m"] = [0.06, 0.16]
        ds.attrs["junk"] = np.zeros(3 << 20)
    return ["analyze", "run.h5"]


@case("convert-h5-never-written-dataset-of-1-tib", 1, "inflates")
def _h5_fill(d: Path) -> list[str]:
    h5py = pytest.importorskip("h5py")
    with h5py.File(d / "run.h5", "w") as f:
        ds = f.create_dataset("intensity", shape=(2, 10**11), dtype="f8", chunks=(2, 1 << 16), compression="gzip")
        ds.attrs["fs_hz"] = FS
        ds.attrs["probe_x_m"] = [0.06, 0.16]
    return ["convert", "run.h5", "out.npz"]


@case("analyze-h5-channels-never-written", 1, "inflates")
def _h5_fill_channels(d: Path) -> list[str]:
    h5py = pytest.importorskip("h5py")
    with h5py.File(d / "run.h5", "w") as f:
        for name in ("a", "b"):
            f.create_dataset(name, shape=(10**11,), dtype="f4", chunks=(1 << 16,), compression="gzip")
        f.attrs["sample_rate"] = FS
    return ["analyze", "run.h5", "--channels", "/a,/b", *X]


@case("analyze-mat-compressed-1000-fold", 1, "inflates")
def _mat_bomb(d: Path) -> list[str]:
    from scipy.io import savemat

    savemat(d / "run.mat", {"intensity": np.zeros((2, 20 << 20)), "fs_hz": FS, "probe_x_m": [0.06, 0.16]},
            do_compression=True)
    return ["analyze", "run.mat"]


@case("analyze-mat-metadata-of-24-mib", 1, "junk")
def _mat_big_meta(d: Path) -> list[str]:
    from scipy.io import savemat

    savemat(d / "run.mat", {"intensity": np.vstack([A, B]), "fs_hz": FS, "probe_x_m": [0.06, 0.16],
                            "junk": np.arange(3 << 20, dtype=float)})
    return ["analyze", "run.mat"]


@case("analyze-tdms-claims-more-samples-than-file", 1, "run.tdms")
def _tdms_claims(d: Path) -> list[str]:
    raw = bytearray(_good(d, "tdms", "whole").read_bytes())
    (d / "whole.tdms").unlink()
    (d / "run.tdms").write_bytes(bytes(raw[: len(raw) - 20000]))
    return ["analyze", "run.tdms"]


@case("analyze-mat-cell-array-intensity", 1, "cell array")
def _mat_cell(d: Path) -> list[str]:
    from scipy.io import savemat

    cells = np.empty((1, 2), dtype=object)
    cells[0, 0], cells[0, 1] = A, B
    savemat(d / "run.mat", {"intensity": cells, "fs_hz": FS, "probe_x_m": [0.06, 0.16]})
    return ["analyze", "run.mat"]


# ------------------------------------------------------------------ analyze: flags (usage errors, status 2)
def _flagged(*flags: str, fmt: str = "npz") -> Make:
    return lambda d: ["analyze", _good(d, fmt).name, *flags]


for _flag, _value in [("--fs-hz", "nan"), ("--fs-hz", "-1"), ("--la-mm", "0"), ("--la-mm", "inf"),
                      ("--forcing-hz", "0"), ("--harmonics", "0"), ("--harmonics", "two"), ("--block", "-3"),
                      ("--probe-x-m", "0.06,inf"), ("--probe-x-m", ","), ("--adc-range-v", "5,1"),
                      ("--skip-rows", "-1"), ("--dark-counts", "inf"), ("--channels", ","),
                      ("--method", "wavelet"), ("--speed-guess-m-s", "fast")]:
    case(f"analyze-flag{_flag}={_value}", 2, _flag)(_flagged(_flag, _value))
for _fmt in FORMATS:
    case(f"analyze-{_fmt}-dark-counts-nan", 2, "--dark-counts")(_flagged("--dark-counts", "nan", fmt=_fmt))
case("analyze-same-flow-one-recording", 2, "--same-flow")(_flagged("--same-flow"))
case("analyze-scan-and-same-flow", 2, "--scan")(_flagged("--scan", "--same-flow"))
case("analyze-o-onto-its-input", 2, "never overwrites an input")(_flagged("-o", "run.npz"))
case("analyze-missing-file", 1, "nowhere.npz")(lambda d: ["analyze", "nowhere.npz"])
case("analyze-unknown-suffix", 1, ".wav")(lambda d: ((d / "run.wav").write_bytes(b"RIFF"), ["analyze", "run.wav"])[1])
case("analyze-forcing-above-nyquist", 1, "forcing_hz")(_flagged("--forcing-hz", "600"))
case("analyze-probe-count-mismatch", 1, "probe_x_m")(_flagged("--probe-x-m", "0.06,0.16,0.3"))
case("analyze-dark-counts-per-probe-mismatch", 1, "dark_counts")(_flagged("--dark-counts", "0,0,0"))
case("analyze-calibration-missing", 1, "nocal.toml")(_flagged("--calibration", "nocal.toml"))
case("analyze-lab-profile-missing", 1, "nolab.toml")(_flagged("--lab", "nolab.toml"))
case("analyze-dark-file-missing", 1, "nodark.npz")(_flagged("--dark-file", "nodark.npz"))
case("analyze-npz-with-channels", 1, "--channels")(_flagged("--channels", "a,b"))
case("analyze-h5-unknown-variable", 1, "nothere")(_flagged("--variable", "nothere", fmt="h5"))
case("analyze-mat-unknown-variable", 1, "nothere")(_flagged("--variable", "nothere", fmt="mat"))
case("analyze-tdms-unknown-channel", 1, "nothere")(_flagged("--channels", "nothere,probe_0", fmt="tdms"))
case("analyze-csv-unknown-time-column", 1, "nothere")(_flagged("--time-column", "nothere", fmt="csv"))


# ------------------------------------------------------------------ convert
case("convert-unknown-output-format", 1, ".xyz")(lambda d: ["convert", _good(d, "npz").name, "out.xyz"])
case("convert-onto-its-input", 2, "run.npz")(lambda d: ["convert", _good(d, "npz").name, "run.npz", "--force"])


@case("convert-existing-output-without-force", 1, "--force")
def _convert_exists(d: Path) -> list[str]:
    _good(d, "npz")
    (d / "mine.csv").write_text("a user's own file\n")
    return ["convert", "run.npz", "mine.csv"]


case("convert-mat-version-9", 2, "--mat-version")(
    lambda d: ["convert", _good(d, "npz").name, "out.mat", "--mat-version", "9"])
case("convert-missing-input", 1, "nowhere.h5")(lambda d: ["convert", "nowhere.h5", "out.npz"])
for _fmt in ("csv", "tdms", "mat", "h5"):
    case(f"convert-{_fmt}-fs-zero-flag", 2, "--fs-hz")(
        lambda d, f=_fmt: ["convert", _good(d, f).name, "out.npz", "--fs-hz", "0"])


# ------------------------------------------------------------------ report
@case("report-corrupt-campaign-json", 1, "campaign.json")
def _report_corrupt(d: Path) -> list[str]:
    (d / "camp").mkdir()
    (d / "camp" / "campaign.json").write_text("{corrupt")
    return ["report", "camp", "-o", "figs"]


@case("report-campaign-json-not-a-record", 1, "campaign.json")
def _report_not_record(d: Path) -> list[str]:
    (d / "camp").mkdir()
    (d / "camp" / "campaign.json").write_text("[1, 2, 3]")
    return ["report", "camp", "-o", "figs"]


@case("report-campaign-json-not-utf8", 1, "campaign.json")
def _report_binary(d: Path) -> list[str]:
    (d / "camp").mkdir()
    (d / "camp" / "campaign.json").write_bytes(b"\xff\xfe\x00binary")
    return ["report", "camp", "-o", "figs"]


@case("report-folder-without-campaign", 1, "campaign.json")
def _report_empty_dir(d: Path) -> list[str]:
    (d / "camp").mkdir()
    return ["report", "camp", "-o", "figs"]


case("report-missing-source", 1, "nowhere")(lambda d: ["report", "nowhere", "-o", "figs"])
case("report-no-outdir", 2, "-o")(lambda d: ["report", _good(d, "npz").name])


# ------------------------------------------------------------------ calibrate
def _table(text: str | bytes) -> Make:
    def make(d: Path) -> list[str]:
        p = d / "tab.csv"
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        return ["calibrate", "tab.csv", "-o", "cal.toml"]
    return make


case("calibrate-table-two-layers", 1, "3")(_table("h_mm,p0\n2,1.0\n4,0.5\n"))
case("calibrate-table-no-h-mm", 1, "h_mm")(_table("thickness,p0\n1,2\n2,1\n3,0.5\n"))
case("calibrate-table-text-cell", 1, "abc")(_table("h_mm,p0\n2,1.0\n4,abc\n6,0.3\n"))
case("calibrate-table-negative-light", 1, "p0")(_table("h_mm,p0\n2,1.0\n4,-0.5\n6,0.3\n"))
case("calibrate-table-empty", 1, "tab.csv")(_table(""))
case("calibrate-table-not-utf8", 1, "tab.csv")(_table(b"\xff\xfe\x00\x01binary"))
case("calibrate-table-nan", 1, "p0")(_table("h_mm,p0\n2,1.0\n4,nan\n6,0.3\n"))
case("calibrate-o-onto-input", 2, "never overwrites an input")(
    lambda d: [*_table(TABLE)(d)[:2], "-o", "tab.csv", "--force"])


@case("calibrate-existing-output-without-force", 1, "--force")
def _cal_exists(d: Path) -> list[str]:
    argv = _table(TABLE)(d)
    (d / "cal.toml").write_text("# a user's own file\n")
    return argv


case("calibrate-thickness-count-mismatch", 1, "--thickness-mm")(
    lambda d: ["calibrate", _good(d, "npz").name, "--thickness-mm", "2,4", "-o", "cal.toml"])
case("calibrate-thickness-nan", 1, "nan")(
    lambda d: ["calibrate", _good(d, "npz").name, "--thickness-mm", "nan", "-o", "cal.toml"])


# ------------------------------------------------------------------ theory
def _theory(*flags: str) -> Make:
    return lambda d: ["theory", *flags]


for _name, _flags, _status, _words in [
    ("froude-1e300", ("--theta-deg", "29", "--froude", "1e300"), 1, "froude=1e+300"),
    ("frequency-1e-300", ("--theta-deg", "29", "--froude", "1.02", "--frequencies-hz", "1e-300"), 1, "1e-300"),
    ("frequency-negative", ("--theta-deg", "29", "--froude", "1.02", "--frequencies-hz", "-1"), 1, "-1"),
    ("frequency-nan", ("--theta-deg", "29", "--froude", "1.02", "--frequencies-hz", "nan"), 1, "frequency_hz"),
    ("frequencies-not-numbers", ("--theta-deg", "29", "--froude", "1", "--frequencies-hz", "a,b"), 2, "a,b"),
    ("theta-below-delta1", ("--theta-deg", "19", "--froude", "1"), 1, "theta_deg=19"),
    ("theta-above-delta2", ("--theta-deg", "60", "--froude", "1"), 1, "theta_deg=60"),
    ("theta-nan", ("--theta-deg", "nan", "--froude", "1"), 1, "theta_deg"),
    ("froude-negative", ("--theta-deg", "29", "--froude", "-1"), 1, "froude=-1"),
    ("froude-nan", ("--theta-deg", "29", "--froude", "nan"), 1, "froude=nan"),
    ("froude-inf", ("--theta-deg", "29", "--froude", "inf"), 1, "froude=inf"),
    ("alpha-below-1", ("--theta-deg", "29", "--froude", "1", "--alpha", "0.5"), 1, "alpha=0.5"),
    ("alpha-1e300", ("--theta-deg", "29", "--froude", "1", "--alpha", "1e300"), 1, "alpha=1e+300"),
    ("h-mm-zero", ("--theta-deg", "29", "--h-mm", "0"), 1, "h"),
    ("h-mm-1e300", ("--theta-deg", "29", "--h-mm", "1e300"), 1, "h_m=1e+297"),
    ("velocity-1e300", ("--theta-deg", "29", "--h-mm", "3", "--velocity-m-s", "1e300"), 1, "u_m_s=1e+300"),
    ("velocity-negative", ("--theta-deg", "29", "--h-mm", "3", "--velocity-m-s", "-1"), 1, "u_m_s=-1"),
    ("velocity-without-h", ("--theta-deg", "29", "--froude", "1", "--velocity-m-s", "1"), 2, "--velocity-m-s"),
    ("unknown-material", ("--theta-deg", "29", "--froude", "1", "--material", "custard"), 1, "custard"),
    ("froude-and-h", ("--theta-deg", "29", "--froude", "1", "--h-mm", "3"), 2, "--h-mm"),
    ("unknown-model", ("--theta-deg", "29", "--froude", "1", "--model", "bingham"), 2, "bingham"),
]:
    case(f"theory-{_name}", _status, _words)(_theory(*_flags))


# ------------------------------------------------------------------ simulate
def _simulate(*flags: str, scene: str = SCENE) -> Make:
    def make(d: Path) -> list[str]:
        (d / "scene.toml").write_text(scene)
        return ["simulate", "scene.toml", "-o", "rec.npz", *flags]
    return make


for _name, _flags, _status, _words in [
    ("froude-1e6", ("--froude", "1e6"), 1, "froude=1e+06"),
    ("froude-200-beyond-the-light", ("--froude", "200"), 1, "attenuation lengths"),
    ("theta-20.901-beyond-the-light", ("--theta-deg", "20.901"), 1, "attenuation lengths"),
    ("theta-below-delta1", ("--theta-deg", "20"), 1, "theta_deg=20"),
    ("seed-negative", ("--seed", "-1"), 2, "--seed"),
    ("seed-not-integer", ("--seed", "1.5"), 2, "--seed"),
    ("froude-nan", ("--froude", "nan"), 2, "--froude"),
    ("theta-inf", ("--theta-deg", "inf"), 2, "--theta-deg"),
    ("frequency-negative", ("--frequency-hz", "-3"), 1, "frequency_hz"),
    ("frequency-above-nyquist", ("--frequency-hz", "20000"), 1, "frequency_hz"),
    ("unknown-solver", ("--solver", "magic"), 2, "magic"),
]:
    case(f"simulate-{_name}", _status, _words)(_simulate(*_flags))
for _name, _old, _new, _words in [
    ("toml-seed-negative", "seed = 3", "seed = -3", "seed=-3"),
    ("toml-x-nan", "x_m = [0.06, 0.66]", "x_m = [0.06, nan]", "x_m"),
    ("toml-duration-negative", "duration_s = 1.0", "duration_s = -1.0", "duration_s"),
    ("toml-fs-zero", "fs_hz = 20000", "fs_hz = 0", "fs_hz"),
    ("toml-unknown-key", "seed = 3", "seed = 3\nsede = 4", "sede"),
    ("toml-unknown-material", '"glass-beads"', '"custard"', "custard"),
    ("toml-froude-string", "froude = 1.02", 'froude = "fast"', "froude"),
    ("toml-not-toml", "[flow]", "[flow", "scene.toml"),
]:
    case(f"simulate-{_name}", 1, _words)(_simulate(scene=SCENE.replace(_old, _new)))
case("simulate-o-onto-scene", 2, "never overwrites an input")(
    lambda d: [*_simulate()(d)[:3], "scene.toml"])
case("simulate-missing-scene", 1, "noscene.toml")(lambda d: ["simulate", "noscene.toml", "-o", "rec.npz"])


# ------------------------------------------------------------------ campaign: refused before it starts
def _campaign(text: str | bytes) -> Make:
    def make(d: Path) -> list[str]:
        (d / "c.toml").write_bytes(text if isinstance(text, bytes) else text.encode())
        return ["campaign", "c.toml", "-o", "out", "--workers", "1", "--no-progress"]
    return make


for _name, _text, _words in [
    ("sweep-is-a-number", "sweep = 5\n" + CAMPAIGN.split("[sweep]", maxsplit=1)[0], "sweep = 5"),
    ("unknown-top-level-table", CAMPAIGN + "[extras]\na = 1\n", "extras"),
    ("unknown-sweep-key", CAMPAIGN + "speed = [1.0]\n", "speed"),
    ("no-base", CAMPAIGN.split("[sweep]")[1].join(["[sweep]", ""]), "[base]"),
    ("empty-froude-list", CAMPAIGN.replace("froude = [1.0]", "froude = []"), "froude"),
    ("string-in-list", CAMPAIGN.replace("froude = [1.0]", 'froude = [1.0, "x"]'), "froude"),
    ("froude-and-h-mm", CAMPAIGN + "h_mm = [3.0]\n", "h_mm"),
    ("not-toml", "[base\n", "c.toml"),
    ("not-utf8", b"\xff\xfe[base]", "c.toml"),
    ("no-angle", CAMPAIGN.replace("theta_deg = [29.0]\n", ""), "theta_deg"),
    ("nan-in-base", CAMPAIGN.replace("amplitude_mm = 0.05", "amplitude_mm = nan"), "amplitude_mm"),
]:
    case(f"campaign-{_name}", 1, _words)(_campaign(_text))
case("campaign-missing-file", 1, "noc.toml")(lambda d: ["campaign", "noc.toml", "-o", "out"])
case("campaign-no-outdir", 2, "-o")(lambda d: ["campaign", *_campaign(CAMPAIGN)(d)[1:2]])


# ------------------------------------------------------------------ faults: memory
@case("analyze-memory-error-while-reading", 1, "out of memory")
def _memory(d: Path) -> list[str]:
    _good(d, "npz")
    return ["analyze", "run.npz"]


# ------------------------------------------------------------------ the runner
def _tree(d: Path) -> dict[str, str]:
    """Every file under ``d`` (relative path -> sha256), and every folder (-> "dir")."""
    out: dict[str, str] = {}
    for p in sorted(d.rglob("*")):
        rel = str(p.relative_to(d))
        out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    capsys.readouterr()
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's own usage errors
        status = int(exc.code or 0)
    return status, capsys.readouterr().err


def _log_to_this_stderr(monkeypatch: pytest.MonkeyPatch) -> None:
    """Point logging at the stderr capsys reads now: drop the root handlers (the command adds its own) and
    point other stream handlers (npTDMS keeps one, made at import) at it, not at an earlier test's."""
    import logging

    monkeypatch.setattr(logging.root, "handlers", [])
    handlers = [h for lg in list(logging.Logger.manager.loggerDict.values()) for h in getattr(lg, "handlers", [])]
    try:
        from nptdms.log import log_manager  # its handler is added to the loggers npTDMS makes later

        handlers.append(log_manager.console_handler)
    except ImportError:
        pass
    for h in dict.fromkeys(handlers):
        if isinstance(h, logging.StreamHandler) and not isinstance(h, logging.FileHandler):
            monkeypatch.setattr(h, "stream", sys.stderr)


@pytest.mark.parametrize("name", list(CASES))
def test_a_bad_input_is_one_line_and_changes_nothing(name, tmp_path, monkeypatch, capsys):
    make, status, words = CASES[name]
    monkeypatch.chdir(tmp_path)
    argv = make(tmp_path)
    if name == "analyze-memory-error-while-reading":
        import granchute.recording._npz as npz

        def no_memory(*a, **k):
            raise MemoryError("Unable to allocate 7.28 TiB for an array with shape (1000000000000,)")
        monkeypatch.setattr(npz, "_read_into", no_memory)
    before = _tree(tmp_path)
    _log_to_this_stderr(monkeypatch)
    got, err = _run(argv, capsys)
    assert got == status, err
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if "error:" in line or "internal error" in line]
    assert len(errors) == 1, err
    assert _tree(tmp_path) == before, "an output or temporary file was left, or an input changed"
    if "needs the optional package" in errors[0] and words not in errors[0]:
        pytest.skip(f"the core install refuses the format first, in one line: {errors[0]}")
    assert "internal error" not in errors[0] and words in errors[0], err


def test_the_corpus_covers_every_command_and_format():
    counts = _counts()
    assert sum(counts["command"].values()) >= 120
    assert set(counts["command"]) == {"analyze", "convert", "report", "calibrate", "theory", "simulate", "campaign"}
    assert all(counts["format"][f] >= 10 for f in FORMATS), counts["format"]


def _counts() -> dict[str, dict[str, int]]:
    by_cmd: dict[str, int] = {}
    by_fmt: dict[str, int] = {}
    for name in CASES:
        cmd = name.split("-")[0]
        by_cmd[cmd] = by_cmd.get(cmd, 0) + 1
        for f in FORMATS:
            if f"-{f}-" in name or name.endswith(f"-{f}"):
                by_fmt[f] = by_fmt.get(f, 0) + 1
    return {"command": by_cmd, "format": by_fmt}


@pytest.mark.skipif(sys.platform != "linux", reason="ulimit -v and /proc are Linux's")
def test_memory_error_under_ulimit_is_one_line(tmp_path):
    """A real MemoryError (address space limited with ulimit -v) while converting a 400 MB recording."""
    rng = np.random.default_rng(0)
    n = 25 << 20  # 2 probes x 25 Mi float32 samples: 200 MiB in the file, read whole by convert
    rec = Recording(intensity=rng.standard_normal((2, n), dtype=np.float32), fs_hz=FS,
                    probe_x_m=np.array([0.06, 0.16]))
    src = write_recording(rec, tmp_path / "big.npz")
    del rec
    probe = ("import resource, granchute.cli, granchute.recording, numpy, scipy.io, pandas\n"
             "print(int(open('/proc/self/status').read().split('VmPeak:')[1].split()[0]))")
    base_kib = int(subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                                  check=True).stdout)
    limit = base_kib + (120 << 10)  # 120 MiB above what the imports take: less than the samples
    cmd = f"ulimit -v {limit}; exec {sys.executable} -m granchute convert {src.name} out.h5"
    p = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, cwd=tmp_path, timeout=120,
                       env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr and "out of memory" in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == ["big.npz"]


_ = zlib  # the deflate bombs are made by zipfile's own compressor
