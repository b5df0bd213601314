"""A lab's own files: DAQ layouts read through the input flags and a lab profile (docs/formats.md)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from granchute.cli import main
from granchute.errors import RecordingError
from granchute.recording import (
    InputMapping,
    Recording,
    load_lab_profile,
    mapped_header,
    read_mapped,
    sampling_rate_from,
    write_recording,
)

ROOT = Path(__file__).resolve().parents[1]
X = (0.06, 0.16, 0.36)
F0 = 20.0



@pytest.fixture(autouse=True)
def _stream_every_csv(monkeypatch):
    """open_mapped parses small CSVs whole; these tests are about the streamed blocks."""
    import granchute.recording._mapping as mapping

    monkeypatch.setattr(mapping, "WHOLE_CSV_BYTES", 0)


def _need(module: str) -> None:
    pytest.importorskip(module, reason=f"{module} (the optional extra 'io') is not installed")


def _volts(fs: float = 1e5, n: int = 100_000, seed: int = 3) -> np.ndarray:
    """Three probes of float volts: I = I0 exp(-h/L_a), h a growing wave at F0 [Hz], plus noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    out = np.empty((len(X), n))
    for k, x in enumerate(X):
        h = 4e-3 + 2e-4 * np.exp(1.5 * x) * np.sin(2 * np.pi * F0 * (t - x / 0.8))
        out[k] = 0.08 + 3.0 * np.exp(-h / 3.7e-3) + 2e-3 * rng.standard_normal(n)
    return out


def _analyze(capsys, *argv: str) -> dict:
    assert main(["analyze", *argv, "--json", "--harmonics", "3", "--speed-guess-m-s", "0.8±0.02",
                 "--dark-counts", "0.08"]) == 0
    return json.loads(capsys.readouterr().out)


def _same(a: dict, b: dict) -> None:
    ra, rb = a["dispersion"], b["dispersion"]
    assert len(ra) == len(rb) > 0
    for x, y in zip(ra, rb, strict=True):
        for key in ("sigma_per_m", "phase_velocity_m_s"):
            if x[key] is None or y[key] is None:
                assert x[key] == y[key]
            else:
                assert x[key] == pytest.approx(y[key], rel=1e-9, abs=1e-12), key
    assert any(r["phase_velocity_m_s"] is not None for r in ra)


@pytest.fixture(scope="module")
def volts() -> np.ndarray:
    return _volts()


@pytest.fixture
def reference(tmp_path, volts, capsys):
    path = write_recording(Recording(intensity=volts, fs_hz=1e5, probe_x_m=X), tmp_path / "ref.npz")
    return _analyze(capsys, str(path))


def _write_tdms_labview(path: Path, v: np.ndarray, fs: float = 1e5, *, groups: bool = False) -> Path:
    from nptdms import ChannelObject, TdmsWriter

    objs = [ChannelObject("Untitled", f"Dev1/ai{k}", v[k], properties={"wf_increment": 1.0 / fs,
                                                                       "wf_start_offset": 0.0})
            for k in range(v.shape[0])]
    if groups:  # National Instruments style: several groups, one name in two of them
        objs += [ChannelObject("Environment", "Dev1/ai0", np.arange(10.0), properties={"wf_increment": 1.0}),
                 ChannelObject("Environment", "temperature", np.arange(10.0))]
    with TdmsWriter(str(path)) as w:
        w.write_segment(objs)
    return path


def _write_scope_csv(path: Path, v: np.ndarray, fs: float = 1e5, *, semicolon: bool = False) -> Path:
    t = np.arange(v.shape[1]) / fs
    sep = ";" if semicolon else ","
    rows = np.column_stack([t, v.T])
    lines = [sep.join(f"{x:.17g}" for x in row) for row in rows]
    if semicolon:
        lines = [ln.replace(".", ",") for ln in lines]
        head = f"Gerät{sep}Oszilloskop\nDatum{sep}16.12.2026\nZeit (s){sep}Kanal A (V){sep}Kanal B (V){sep}Kanal C (V)"
    else:
        head = ("Model,DSO-X 2004A\nSerial Number,MY5212\nAcquisition,Normal\n\n"
                "Time (s),Channel A (V),Channel B (V),Channel C (V)")
    path.write_text(head + "\n" + "\n".join(lines) + "\n", encoding="utf-8")
    return path


# ------------------------------------------------------------------ the four layouts, one command each
def test_labview_tdms_one_flag(tmp_path, volts, reference, capsys):
    _need("nptdms")
    path = _write_tdms_labview(tmp_path / "run.tdms", volts)
    assert mapped_header(path, InputMapping(probe_x_m=X)).fs_hz == 100000.0  # 1/1e-5, not 99999.99999999999
    _same(_analyze(capsys, str(path), "--probe-x-m", "0.06,0.16,0.36"), reference)


def test_ni_tdms_several_groups(tmp_path, volts, reference, capsys):
    _need("nptdms")
    path = _write_tdms_labview(tmp_path / "ni.tdms", volts, groups=True)
    out = _analyze(capsys, str(path), "--channels", "Untitled/Dev1/ai0,Dev1/ai1,Dev1/ai2",
                   "--probe-x-m", "0.06,0.16,0.36")
    _same(out, reference)


def test_mat_v5_data_matrix_in_matlab_orientation(tmp_path, volts, reference, capsys, caplog):
    scipy_io = pytest.importorskip("scipy.io")
    path = tmp_path / "daq.mat"
    scipy_io.savemat(path, {"data": volts.T, "Fs": 1e5, "comment": "bench 2"})  # samples × channels
    with caplog.at_level("INFO", logger="granchute.recording"):
        rec = read_mapped(path, InputMapping(variable="data", probe_x_m=X))
    assert rec.intensity.shape == (3, volts.shape[1]) and rec.fs_hz == 1e5
    assert "100000×3 (samples × channels): read as 3 probes" in caplog.text
    _same(_analyze(capsys, str(path), "--variable", "data", "--probe-x-m", "0.06,0.16,0.36"), reference)


def test_mat_v73(tmp_path, volts, reference, capsys):
    _need("h5py")
    import h5py

    path = tmp_path / "daq73.mat"
    with h5py.File(path, "w", userblock_size=512) as f:
        f["data"] = volts  # MATLAB sees it as 100000×3 (HDF5 stores the transpose)
        f["dt"] = np.array([[1e-5]])
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64".ljust(116, b" ") + b"\0" * 8 + b"\0\x02IM")
    _same(_analyze(capsys, str(path), "--variable", "data", "--probe-x-m", "0.06,0.16,0.36"), reference)


def test_hdf5_datasets_and_sample_rate(tmp_path, volts, reference, capsys):
    _need("h5py")
    import h5py

    path = tmp_path / "ch.h5"
    with h5py.File(path, "w") as f:
        for k in range(3):
            f[f"ch{k}"] = volts[k]
        f.attrs["sample_rate"] = 1e5
    _same(_analyze(capsys, str(path), "--channels", "/ch0,/ch1,/ch2", "--probe-x-m", "0.06,0.16,0.36"), reference)


@pytest.mark.parametrize("semicolon", [False, True])
def test_oscilloscope_csv(tmp_path, volts, reference, capsys, semicolon):
    pytest.importorskip("pandas")
    path = _write_scope_csv(tmp_path / "scope.csv", volts, semicolon=semicolon)
    rec = read_mapped(path, InputMapping(probe_x_m=X))
    assert rec.n_probes == 3 and rec.fs_hz == 1e5  # the time column is no probe, and gives fs
    np.testing.assert_array_equal(rec.intensity, volts)
    _same(_analyze(capsys, str(path), "--probe-x-m", "0.06,0.16,0.36"), reference)
    named = "Zeit (s)" if semicolon else "Time (s)"
    out = _analyze(capsys, str(path), "--time-column", named, "--channels", "1,2,3", "--probe-x-m", "0.06,0.16,0.36")
    _same(out, reference)
    skipped = read_mapped(path, InputMapping(skip_rows=2 if semicolon else 4, probe_x_m=X))
    np.testing.assert_array_equal(skipped.intensity, volts)


def test_lab_profile_and_no_flags(tmp_path, volts, reference, capsys):
    _need("h5py")
    import h5py

    path = tmp_path / "ch.h5"
    with h5py.File(path, "w") as f:
        grp = f.create_group("acq")
        for k in range(3):
            grp[f"ch{k}"] = volts[k]
        grp.attrs["fs"] = 1e5
    lab = tmp_path / "bench.toml"
    lab.write_text('channels = ["/acq/ch0", "/acq/ch1", "/acq/ch2"]\nprobe_x_m = [0.06, 0.16, 0.36]\n'
                   'dark = 0.08\nmaterial = "glass-beads"\n')
    prof = load_lab_profile(lab)
    assert prof.channels == ("/acq/ch0", "/acq/ch1", "/acq/ch2") and prof.dark == (0.08,)
    _same(_analyze(capsys, str(path), "--lab", str(lab)), reference)


def test_precedence_flags_file_profile(tmp_path, volts):
    _need("h5py")
    import h5py

    path = tmp_path / "ch.h5"
    with h5py.File(path, "w") as f:
        f["a"], f["b"] = volts[0], volts[1]
        f.attrs["Fs"] = 5e4
    prof = InputMapping(channels=("/a", "/b"), fs_hz=1e3, probe_x_m=(0.0, 0.1), la_m=3e-3)
    assert mapped_header(path, InputMapping(), prof).fs_hz == 5e4  # the file beats the profile
    h = mapped_header(path, InputMapping(fs_hz=2e4, probe_x_m=(0.0, 0.2)), prof)
    assert h.fs_hz == 2e4 and h.probe_x_m.tolist() == [0.0, 0.2] and h.la_m == 3e-3  # flags beat both


# ------------------------------------------------------------------ sampling rates
@pytest.mark.parametrize("fs", [102400.0, 51200.0, 25600.0])
def test_daq_rates(tmp_path, fs):
    _need("nptdms")
    _need("h5py")
    import h5py
    import scipy.io

    v = _volts(fs=fs, n=20_000)
    tdms = _write_tdms_labview(tmp_path / "r.tdms", v, fs)
    mat = tmp_path / "r.mat"
    scipy.io.savemat(mat, {"data": v.T, "dt": 1.0 / fs})
    h5 = tmp_path / "r.h5"
    with h5py.File(h5, "w") as f:
        f["data"] = v.T
        f["data"].attrs["SampleRate"] = fs
    csv = _write_scope_csv(tmp_path / "r.csv", v, fs)
    for path, m in ((tdms, {}), (mat, {"variable": "data"}), (h5, {"variable": "/data"}), (csv, {})):
        assert mapped_header(path, InputMapping(probe_x_m=X, **m)).fs_hz == fs, path
    assert main(["analyze", str(tdms), "--probe-x-m", "0.06,0.16,0.36", "--forcing-hz", "20"]) == 0


def test_sampling_rate_names():
    assert sampling_rate_from({"wf_increment": 1e-5}) == 100000.0
    assert sampling_rate_from({"dt": 1 / 102400}) == 102400.0
    assert sampling_rate_from({"Fs": 25600}) == 25600.0
    assert sampling_rate_from({"SampleRate": np.float32(51200)}) == 51200.0
    assert sampling_rate_from({"x": 1}) is None


# ------------------------------------------------------------------ dark file, ADC range
def test_dark_file_and_adc_range(tmp_path, volts):
    _need("nptdms")
    path = _write_tdms_labview(tmp_path / "run.tdms", volts)
    dark_v = 0.08 + np.array([[0.0], [0.01], [0.02]]) + 1e-3 * np.random.default_rng(0).standard_normal((3, 5000))
    dark = _write_tdms_labview(tmp_path / "dark.tdms", dark_v)
    rec = read_mapped(path, InputMapping(probe_x_m=X, dark_file=str(dark), adc_range=(-5.0, 3.5)))
    np.testing.assert_allclose(rec.dark_counts, dark_v.mean(axis=1), rtol=1e-12)
    assert (rec.adc_min_counts, rec.adc_max_counts) == (-5.0, 3.5)
    # a profile's dark file is used when neither flags nor file give a dark level; a flag's value wins
    lab = tmp_path / "lab.toml"
    lab.write_text('dark_file = "dark.tdms"\nprobe_x_m = [0.06, 0.16, 0.36]\n')
    rec2 = read_mapped(path, InputMapping(), load_lab_profile(lab))
    np.testing.assert_allclose(rec2.dark_counts, dark_v.mean(axis=1), rtol=1e-12)
    assert read_mapped(path, InputMapping(dark=(0.05,)), load_lab_profile(lab)).dark_counts == 0.05


# ------------------------------------------------------------------ convert
@pytest.mark.parametrize("case", [
    ("tdms", "out.npz", ["--probe-x-m", "0.06,0.16,0.36"]),
    ("csv", "out.npz", ["--probe-x-m", "0.06,0.16,0.36"]),
    ("mat", "out.h5", ["--variable", "data", "--probe-x-m", "0.06,0.16,0.36"]),
])
def test_convert_then_analyze_equals_analyze(tmp_path, volts, capsys, case):
    make, out, flags = case
    if make == "tdms":
        _need("nptdms")
        src = _write_tdms_labview(tmp_path / "in.tdms", volts)
    elif make == "csv":
        src = _write_scope_csv(tmp_path / "in.csv", volts)
    else:
        _need("h5py")
        import scipy.io

        src = tmp_path / "in.mat"
        scipy.io.savemat(src, {"data": volts.T, "Fs": 1e5})
    target = tmp_path / out
    assert main(["convert", str(src), str(target), *flags]) == 0
    capsys.readouterr()
    _same(_analyze(capsys, str(target)), _analyze(capsys, str(src), *flags))
    assert main(["convert", str(src), str(target), *flags]) == 1  # no overwrite without --force
    assert "exists; give --force" in capsys.readouterr().err
    assert main(["convert", str(src), str(target), "--force", *flags]) == 0
    assert main(["convert", str(src), str(src), "--force", *flags]) == 2  # an input, --force or not: usage
    assert "granchute never overwrites an input" in capsys.readouterr().err


# ------------------------------------------------------------------ what cannot be mapped
def _unmappable(tmp_path: Path) -> list[tuple[list[str], list[str]]]:
    import h5py
    import scipy.io

    v = _volts(n=2000)
    mat = tmp_path / "daq.mat"
    scipy.io.savemat(mat, {"data": v.T, "Fs": 1e5})
    h5 = tmp_path / "ch.h5"
    with h5py.File(h5, "w") as f:
        f["ch0"], f["ch1"] = v[0], v[1]
    ni = _write_tdms_labview(tmp_path / "ni.tdms", v, groups=True)
    csv = tmp_path / "scope.csv"
    csv.write_text("Time (s),A (V)\n0,1\n1e-5,x\n")
    return [
        ([str(mat)], ["data (2000×3)", "Fs (scalar)", "--variable"]),
        ([str(mat), "--variable", "dta"], ["no variable 'dta'", "data (2000×3)", "--variable"]),
        ([str(h5)], ["/ch0 (2000)", "/ch1 (2000)", "--channels"]),
        ([str(h5), "--channels", "/ch9"], ["no dataset '/ch9'", "/ch0 (2000)", "--channels"]),
        ([str(ni)], ["Untitled/Dev1/ai0 (2000)", "Environment/temperature (10)", "--channels"]),
        ([str(ni), "--channels", "Dev1/ai0,Dev1/ai1"], ["Untitled/Dev1/ai0", "Environment/Dev1/ai0", "--channels"]),
        ([str(csv), "--channels", "B"], ["'Time (s)', 'A (V)'", "--channels"]),
    ]


def test_unmappable_layouts_exit_1_one_line(tmp_path):
    _need("h5py")
    _need("nptdms")
    for argv, expect in _unmappable(tmp_path):
        p = subprocess.run([sys.executable, "-m", "granchute", "analyze", *argv, "--probe-x-m", "0,0.1,0.2"],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert p.returncode == 1, (argv, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
        for piece in expect:
            assert piece in lines[0], (piece, lines[0])


def test_unmappable_from_python(tmp_path):
    scipy_io = pytest.importorskip("scipy.io")
    path = tmp_path / "x.mat"
    scipy_io.savemat(path, {"a": np.ones((4, 4))})
    with pytest.raises(RecordingError, match=r"a \(4×4\).*--variable"):
        read_mapped(path)
    with pytest.raises(RecordingError, match="square"):
        read_mapped(path, InputMapping(variable="a", probe_x_m=(0, 1, 2, 3), fs_hz=1.0))


# ------------------------------------------------------------------ bounded memory
CHILD = textwrap.dedent("""
    import sys
    import numpy as np
    from granchute.recording import InputMapping, iter_mapped_chunks, mapped_header

    def peak_kib():
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])

    m = InputMapping(channels=("Dev1/ai0", "Dev1/ai1", "Dev1/ai2"), probe_x_m=(0.0, 0.1, 0.2))
    hdr = mapped_header(sys.argv[1], m)
    total = np.zeros(hdr.n_probes)
    base = peak_kib()
    for start, block in iter_mapped_chunks(sys.argv[1], m, chunk_samples=1 << 18):
        total += block.sum(axis=1, dtype=np.float64)
    print(base, peak_kib(), repr(total.tolist()))
""")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux's VmHWM")
def test_mapped_tdms_chunks_have_bounded_memory(tmp_path):
    _need("nptdms")
    from nptdms import ChannelObject, TdmsWriter

    n, seg = 1 << 24, 1 << 20  # 3 probes × 16 Mi int16 samples = 96 MiB, in LabVIEW-like segments
    path = tmp_path / "big.tdms"
    expect = np.zeros(3)
    with TdmsWriter(str(path)) as w:
        for a in range(0, n, seg):
            blocks = [((np.arange(a, a + seg) % (1000 + k)).astype(np.int16)) for k in range(3)]
            expect += [b.sum(dtype=np.float64) for b in blocks]
            w.write_segment([ChannelObject("Untitled", f"Dev1/ai{k}", blocks[k],
                                           properties={"wf_increment": 1e-5} if a == 0 else None)
                             for k in range(3)])
    size_kib = path.stat().st_size / 1024
    p = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True, timeout=300,
                       cwd=ROOT)
    assert p.returncode == 0, p.stderr
    base, peak, total = p.stdout.split(maxsplit=2)
    assert eval(total) == expect.tolist()
    assert int(peak) - int(base) < size_kib / 4, (int(peak) - int(base), size_kib)


def test_transposed_intensity_is_turned_round(tmp_path, volts):
    _need("h5py")
    import h5py
    import scipy.io

    mat = tmp_path / "t.mat"
    scipy.io.savemat(mat, {"intensity": volts.T, "fs_hz": 1e5})  # the N×2 'intensity'
    h5 = tmp_path / "t.h5"
    with h5py.File(h5, "w") as f:
        f["intensity"] = volts.T
        f["intensity"].attrs["fs"] = 1e5
    for path in (mat, h5):
        rec = read_mapped(path, InputMapping(probe_x_m=X))
        np.testing.assert_array_equal(rec.intensity, volts)


def test_the_documented_profile_reads(tmp_path):
    text = (ROOT / "docs" / "formats.md").read_text(encoding="utf-8")
    block = text.split("```toml\n", 1)[1].split("```", 1)[0]
    lab = tmp_path / "bench.toml"
    lab.write_text(block)
    prof = load_lab_profile(lab)
    assert prof.channels == ("Dev1/ai0", "Dev1/ai1") and prof.adc_range == (-10.0, 10.0)
    assert prof.dark_file == str(tmp_path / "dark" / "lamp_off.tdms")
    assert prof.calibration == str(tmp_path / "calibration" / "2026-12.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("chanels = ['a']\n")
    with pytest.raises(RecordingError, match=r"unknown keys \['chanels'\]; the keys are"):
        load_lab_profile(bad)
    assert main(["analyze", "x.npz", "--lab", str(bad)]) == 1


def test_report_on_a_tdms_takes_the_input_flags(tmp_path, volts):
    _need("nptdms")
    pytest.importorskip("matplotlib")
    path = _write_tdms_labview(tmp_path / "run.tdms", volts)
    assert main(["report", str(path), "--probe-x-m", "0.06,0.16,0.36", "--dark-counts", "0.08",
                 "-o", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "run_dispersion.csv").exists()


def test_csv_units_row_latin1_and_time_gaps(tmp_path, volts):
    pytest.importorskip("pandas")
    v = volts[:2, :5000]
    t_ms = np.arange(v.shape[1]) / 1e5 * 1e3
    rows = "\n".join(f"{a:.17g},{b:.17g},{c:.17g}" for a, b, c in zip(t_ms, v[0], v[1], strict=True))
    path = tmp_path / "pico.csv"  # PicoScope: names, then units, a blank line, data in ms; latin-1 "µ"
    path.write_bytes(("Interval,10 µs\nTime,Channel A,Channel B\n(ms),(V),(V)\n\n" + rows + "\n").encode("latin-1"))
    rec = read_mapped(path, InputMapping(channels=("Channel B", "Channel A"), probe_x_m=(0.0, 0.1)))
    assert rec.fs_hz == 1e5
    np.testing.assert_array_equal(rec.intensity, v[::-1])
    gap = tmp_path / "gap.csv"
    lines = [f"{i / 1e5!r},{float(v[0, i])!r}" for i in range(200) if i != 120]
    gap.write_text("Time (s),A (V)\n" + "\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match="data row 120: Time .*a gap in the record"):
        read_mapped(gap, InputMapping(probe_x_m=(0.0,), fs_hz=1e5))


def test_negative_lists_parse_as_values():
    from granchute.cli import build_parser

    args = build_parser().parse_args(["analyze", "x.tdms", "--adc-range-v", "-5,5", "--probe-x-m", "-0.1,0.2"])
    assert args.adc_range_v == [-5.0, 5.0] and args.probe_x_m == [-0.1, 0.2]


def test_csv_channels_in_any_order_whole_and_chunked(tmp_path, volts):
    pytest.importorskip("pandas")
    path = _write_scope_csv(tmp_path / "scope.csv", volts)
    m = InputMapping(channels=("Channel C", "Channel A", "2"), probe_x_m=(0.0, 0.1, 0.2))
    np.testing.assert_array_equal(read_mapped(path, m).intensity, volts[[2, 0, 1]])
    from granchute.recording import open_mapped

    _hdr, blocks = open_mapped(path, m, chunk_samples=30_000)
    np.testing.assert_array_equal(np.concatenate([b for _, b in blocks], axis=1), volts[[2, 0, 1]])


def _arrow_and_c_blocks(path, mapping, chunk, monkeypatch):
    """The chunked read with pyarrow's streaming reader, then with pandas' C engine alone."""
    import granchute.recording._csv as gcsv
    from granchute.recording import open_mapped

    def blocks():
        _hdr, it = open_mapped(path, mapping, chunk_samples=chunk)
        return [b for _, b in it]

    arrow = blocks()
    with monkeypatch.context() as mp:
        mp.setattr(gcsv, "has_pyarrow", lambda: False)
        c_engine = blocks()
    return arrow, c_engine


def test_csv_chunks_through_pyarrow_equal_the_c_engine_and_the_whole_read(tmp_path, monkeypatch):
    pytest.importorskip("pyarrow")
    rng = np.random.default_rng(7)
    n = 50_001
    v = (rng.standard_normal((3, n)) * 10.0 ** rng.integers(-12, 12, (3, n))).tolist()  # 17-digit values
    lines = ["Model,DSO", "Sample Interval,1e-05", "", "Time (s),A,B,C"]
    lines += [f"{k / 1e5!r},{v[0][k]!r},{v[1][k]:.17g},{v[2][k]:.6g}" for k in range(n)]
    path = tmp_path / "scope.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    m = InputMapping(channels=("C", "A"), probe_x_m=(0.1, 0.3))
    whole = read_mapped(path, m).intensity
    assert whole[1].tolist() == v[0] and whole[0].tolist() == [float(f"{x:.6g}") for x in v[2]]
    for chunk in (1000, 4096, n, 2 * n):
        arrow, c_engine = _arrow_and_c_blocks(path, m, chunk, monkeypatch)
        assert [b.shape[1] for b in arrow] == [b.shape[1] for b in c_engine]
        assert all(b.shape[1] == chunk for b in arrow[:-1])
        np.testing.assert_array_equal(np.concatenate(arrow, axis=1), whole)  # bit for bit
        np.testing.assert_array_equal(np.concatenate(c_engine, axis=1), whole)


@pytest.mark.parametrize(("row", "match"), [("1e-05,7,x\n", "unreadable CSV data"),
                                            ("1e-05,7\n", "data row 1 .*column 'B' is empty or not finite"),
                                            ("1e-05,7,nan\n", "unreadable CSV data"),
                                            ("1e-05,7,\n", "data row 1 .*column 'B' is empty or not finite")])
def test_csv_chunk_errors_are_the_c_engines(tmp_path, monkeypatch, row, match):
    pytest.importorskip("pyarrow")
    path = tmp_path / "bad.csv"
    path.write_text("t,A,B\n0,1,2\n" + row + "".join(f"{k * 1e-5!r},3,4\n" for k in range(2, 20)))
    m = InputMapping(probe_x_m=(0.1, 0.3), fs_hz=1e5)
    for has in (True, False):
        import granchute.recording._csv as gcsv

        monkeypatch.setattr(gcsv, "has_pyarrow", lambda has=has: has)
        from granchute.recording import open_mapped

        with pytest.raises(RecordingError, match=match):
            _hdr, it = open_mapped(path, m, chunk_samples=4)
            list(it)


def test_csv_blank_lines_are_counted_out(tmp_path):
    path = tmp_path / "blank.csv"
    path.write_bytes(b"t,A\r\n0,1\r\n\r\n\r\n1e-05,2\n\n\n2e-05,3")
    from granchute.recording import open_mapped

    hdr, it = open_mapped(path, InputMapping(probe_x_m=(0.1,)), chunk_samples=2)
    assert hdr.n_samples == 3 and np.concatenate([b for _, b in it], axis=1).tolist() == [[1.0, 2.0, 3.0]]


def test_csv_chunks_through_pyarrow_have_bounded_memory(tmp_path):
    pytest.importorskip("pyarrow")
    import tracemalloc

    from granchute.recording import open_mapped

    path = tmp_path / "big.csv"
    rows = 4_000_000
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("Sample Interval,1e-05\nTime (s),A,B\n")
        for a in range(0, rows, 1 << 20):
            k = np.arange(a, min(a + (1 << 20), rows))
            np.savetxt(fh, np.column_stack([k / 1e5, 2 + np.sin(k), 2 + np.cos(k)]), fmt="%.8g,%.6g,%.6g")
    size = path.stat().st_size
    assert size > 80 * 2**20
    _hdr, warm = open_mapped(path, InputMapping(probe_x_m=(0.1, 0.3)), chunk_samples=10)
    next(warm)  # the modules imported on the first read are not the data's memory
    warm.close()
    tracemalloc.start()
    hdr, it = open_mapped(path, InputMapping(probe_x_m=(0.1, 0.3)), chunk_samples=1 << 16)
    n = sum(b.shape[1] for _, b in it)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert n == hdr.n_samples == rows
    assert peak < size / 5, (peak, size)  # 4 MiB blocks of text and of 65536 rows, not the file


@pytest.mark.parametrize("native", [True, False])
def test_small_csv_read_whole_gives_the_streamed_samples_and_header(tmp_path, monkeypatch, native):
    """Below WHOLE_CSV_BYTES, open_mapped parses the CSV whole: the same header fields and the same
    samples, bit for bit, as the streamed blocks of a larger file."""
    import granchute.recording._mapping as mapping
    from granchute.recording import open_mapped

    rng = np.random.default_rng(3)
    volts = 2.0 + 0.1 * rng.standard_normal((2, 5000))
    if native:
        from granchute.recording import Recording, write_recording

        path = write_recording(Recording(intensity=volts, fs_hz=1e5, probe_x_m=np.array([0.1, 0.7])),
                               tmp_path / "native.csv")
        m = InputMapping()
    else:
        path = _write_scope_csv(tmp_path / "scope.csv", np.vstack([volts, volts[:1]]))
        m = InputMapping(channels=("Channel A", "Channel B"), probe_x_m=(0.1, 0.7))

    def read(bound):
        monkeypatch.setattr(mapping, "WHOLE_CSV_BYTES", bound)
        hdr, it = open_mapped(path, m, chunk_samples=1234)
        parts = list(it)
        return hdr, [s for s, _ in parts], np.concatenate([b for _, b in parts], axis=1)

    (h_whole, s_whole, whole), (h_stream, s_stream, streamed) = read(1 << 30), read(0)
    np.testing.assert_array_equal(whole, streamed)
    assert s_whole == s_stream
    for key in ("n_probes", "n_samples", "dtype", "fs_hz", "t0_s"):
        assert getattr(h_whole, key) == getattr(h_stream, key), key
    np.testing.assert_array_equal(h_whole.probe_x_m, h_stream.probe_x_m)


@pytest.mark.parametrize("fmt", ["mat", "h5"])
def test_channels_beside_variable_pick_probes_of_the_matrix(tmp_path, fmt):
    """--channels with --variable selects 0-based probes of the matrix, in the order given; an index
    outside it is a one-line error naming it (before, --channels was ignored beside --variable)."""
    rng = np.random.default_rng(5)
    data = np.column_stack([np.full(3000, v) for v in (1.0, 2.0, 3.0)]) + 0.01 * rng.standard_normal((3000, 3))
    path = tmp_path / f"m.{fmt}"
    if fmt == "mat":
        import scipy.io

        scipy.io.savemat(path, {"data": data, "Fs": 1e5})
    else:
        h5py = pytest.importorskip("h5py")
        with h5py.File(path, "w") as f:
            f["data"] = data.T
            f["data"].attrs["sample_rate"] = 1e5
    m = InputMapping(variable="data", channels=("2", "0"), probe_x_m=(0.1, 0.5))
    rec = read_mapped(path, m)
    np.testing.assert_array_equal(rec.intensity, data.T[[2, 0]])
    from granchute.recording import open_mapped

    _hdr, blocks = open_mapped(path, m, chunk_samples=700)
    np.testing.assert_array_equal(np.concatenate([b for _, b in blocks], axis=1), data.T[[2, 0]])
    with pytest.raises(RecordingError, match=r"--channels '3': beside --variable data, .*0 to 2"):
        read_mapped(path, InputMapping(variable="data", channels=("3",), probe_x_m=(0.1,)))


@pytest.mark.parametrize("fs", [0.0, -5.0, float("nan"), "abc"])
def test_an_unusable_sampling_rate_is_named(tmp_path, fs):
    """A file whose Fs is not a positive finite number is told so, not 'no fs_hz in the file'."""
    import scipy.io

    path = tmp_path / "m.mat"
    scipy.io.savemat(path, {"data": np.full((500, 2), 2.0), "Fs": fs})
    with pytest.raises(RecordingError, match=r"the file's Fs = .* is not a positive finite sampling rate.*--fs-hz"):
        read_mapped(path, InputMapping(variable="data", probe_x_m=(0.1, 0.5)))
    assert read_mapped(path, InputMapping(variable="data", probe_x_m=(0.1, 0.5), fs_hz=1e4)).fs_hz == 1e4
