"""Recording formats: round trips, foreign files, overrides, chunked and mapped reading, bad files, atomic writes."""

import importlib.util
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from granchute.errors import DataQualityWarning, MissingDependencyError, RecordingError
from granchute.recording import (
    FORMATS,
    READERS,
    WRITERS,
    Recording,
    convert_recording,
    iter_chunks,
    read_header,
    read_recording,
    write_recording,
)

ROOT = Path(__file__).resolve().parents[1]


def _needs(suffix: str, opts: dict | None = None) -> str | None:
    """The optional package (of granchute[io]) that a format and its writer options need, if any."""
    if suffix == ".tdms":
        return "nptdms"
    if suffix in (".h5", ".hdf5") or (suffix == ".mat" and (opts or {}).get("version") == "7.3"):
        return "h5py"
    return None


def _io(suffix: str, *values, opts: dict | None = None, id: str | None = None):
    """A parameter ``(suffix, *values)`` skipped, with the reason, when its format's extra is missing."""
    module = _needs(suffix, opts)
    missing = module is not None and importlib.util.find_spec(module) is None
    return pytest.param(suffix, *values, id=id,
                        marks=pytest.mark.skipif(missing, reason=f"{suffix} needs {module}: install granchute[io]"))


def _require_io(module: str) -> None:
    """Skip the calling test, with the reason, when ``module`` (of granchute[io]) is not installed."""
    pytest.importorskip(module, reason=f"needs {module}: install granchute[io]")


# (suffix, writer options): every registered writer and its variants
_VARIANTS = [(".npz", {}), (".npz", {"compress": True}), (".csv", {}), (".csv", {"time_column": True}),
             (".tdms", {}), (".mat", {}), (".mat", {"version": "7.3"}), (".h5", {}), (".h5", {"chunks": True}),
             (".hdf5", {"compression": "gzip"})]
VARIANTS = [_io(s, o, opts=o, id=f"{s}{'-' + '-'.join(f'{k}={v}' for k, v in o.items()) if o else ''}")
            for s, o in _VARIANTS]


def _rec(dtype=np.int16, n=5003, n_probes=3, **kw):
    rng = np.random.default_rng(0)
    if np.dtype(dtype).kind == "f":
        inten = rng.normal(2.0, 0.1, size=(n_probes, n)).astype(dtype)
    else:
        inten = rng.integers(1000, 30000, size=(n_probes, n)).astype(dtype)
    base = dict(intensity=inten, fs_hz=100_000.0, probe_x_m=np.array([0.06, 0.16, 0.66][:n_probes]),
                la_m=3.7e-3, forcing_hz=3.0, dark_counts=np.array([10.0, 11.5, 12.0][:n_probes]),
                volts_per_count=20 / 65536, adc_min_counts=-32768.0, adc_max_counts=32767.0, theta_deg=29.0,
                h_m=3.1e-3, material="glass-beads", t0_s=0.25,
                truth_json=json.dumps({"harmonics": [{"harmonic": 1, "sigma_per_m": 2.1}]}),
                extra={"saturated_fraction": np.zeros(n_probes), "run_index": 7, "note": "a, b = c",
                       "seed_text": "12", "gain_db": 3.5})
    base.update(kw)
    return Recording(**base)


def assert_same(a: Recording, b: Recording):
    assert b.intensity.dtype == a.intensity.dtype
    np.testing.assert_array_equal(np.asarray(b.intensity), np.asarray(a.intensity))
    assert b.fs_hz == a.fs_hz
    np.testing.assert_array_equal(b.probe_x_m, a.probe_x_m)
    ma, mb = a.metadata(), b.metadata()
    assert set(ma) == set(mb), set(ma) ^ set(mb)
    for k, va in ma.items():
        vb = mb[k]
        if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
            assert np.shape(va) == np.shape(vb), k
            np.testing.assert_array_equal(vb, va, err_msg=k)
        else:
            assert vb == va and type(vb) is type(va), (k, va, vb)


def test_every_suffix_is_registered_for_reading_and_writing():
    assert set(READERS) == set(WRITERS) == set(FORMATS) == {".npz", ".csv", ".tdms", ".mat", ".h5", ".hdf5"}


@pytest.mark.parametrize(("suffix", "opts"), VARIANTS)
def test_round_trip_is_identical(tmp_path, suffix, opts):
    rec = _rec()
    path = write_recording(rec, tmp_path / f"run{suffix}", **opts)
    assert_same(rec, read_recording(path))
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int32])
@pytest.mark.parametrize("suffix", [_io(s) for s in (".npz", ".csv", ".tdms", ".mat", ".h5")])
def test_round_trip_keeps_float_and_wide_dtypes(tmp_path, suffix, dtype):
    rec = _rec(dtype=dtype, n=301, n_probes=1, dark_counts=0.5, extra={"saturated_fraction": np.zeros(1)})
    assert_same(rec, read_recording(write_recording(rec, tmp_path / f"run{suffix}")))


@pytest.mark.parametrize(("suffix", "opts"), VARIANTS)
def test_header_and_chunks_match_the_whole(tmp_path, suffix, opts):
    rec = _rec()
    path = write_recording(rec, tmp_path / f"run{suffix}", **opts)
    hdr = read_header(path, la_m=1.46e-3)
    assert (hdr.n_probes, hdr.n_samples) == rec.intensity.shape
    assert hdr.la_m == 1.46e-3 and hdr.fs_hz == rec.fs_hz and hdr.material == "glass-beads"
    assert hdr.duration_s == pytest.approx(rec.duration_s)
    starts, blocks = zip(*iter_chunks(path, chunk_samples=1000), strict=True)
    assert starts == tuple(range(0, 5003, 1000))
    assert [b.shape[1] for b in blocks] == [1000] * 5 + [3]
    whole = np.concatenate(blocks, axis=1)
    np.testing.assert_array_equal(whole, rec.intensity)
    if suffix != ".csv":
        assert whole.dtype == hdr.dtype == rec.intensity.dtype


@pytest.mark.parametrize("suffix", [_io(".npz"), _io(".h5")])
def test_mmap_maps_the_samples(tmp_path, suffix):
    rec = _rec()
    path = write_recording(rec, tmp_path / f"run{suffix}")
    back = read_recording(path, mmap=True)
    assert isinstance(back.intensity, np.memmap)
    assert_same(rec, back)


def test_mmap_refuses_what_cannot_be_mapped(tmp_path):
    rec = _rec()
    with pytest.raises(RecordingError, match="iter_chunks"):
        read_recording(write_recording(rec, tmp_path / "run.csv"), mmap=True)
    with pytest.raises(RecordingError, match="compressed .npz cannot be memory-mapped"):
        read_recording(write_recording(rec, tmp_path / "z.npz", compress=True), mmap=True)
    _require_io("h5py")
    with pytest.raises(RecordingError, match="chunked or compressed"):
        read_recording(write_recording(rec, tmp_path / "c.h5", chunks=True), mmap=True)


def test_fortran_ordered_npz_reads_in_chunks(tmp_path):
    rec = _rec()
    path = tmp_path / "f.npz"
    np.savez(path, intensity=np.asfortranarray(rec.intensity), fs_hz=1e5, probe_x_m=rec.probe_x_m)
    blocks = [b for _, b in iter_chunks(path, chunk_samples=777)]
    np.testing.assert_array_equal(np.concatenate(blocks, axis=1), rec.intensity)
    np.testing.assert_array_equal(read_recording(path, mmap=True).intensity, rec.intensity)


# ------------------------------------------------------------------ foreign files
def test_tdms_from_nptdms_own_writer_takes_fs_from_wf_increment(tmp_path):
    _require_io("nptdms")
    from nptdms import ChannelObject, GroupObject, TdmsWriter

    path = tmp_path / "labview.tdms"
    data = np.random.default_rng(1).integers(0, 4000, size=(2, 2500)).astype(np.int16)
    with TdmsWriter(str(path)) as w:
        w.write_segment([GroupObject("Untitled", properties={"theta_deg": 29.0, "material": "sand"})] + [
            ChannelObject("Untitled", f"Dev1/ai{k}", data[k],
                          properties={"wf_increment": 2e-5, "wf_start_offset": 0.5, "x_m": [0.1, 0.7][k]})
            for k in range(2)])
    rec = read_recording(path)
    assert rec.fs_hz == pytest.approx(50_000.0, rel=1e-12)
    assert rec.t0_s == 0.5 and rec.theta_deg == 29.0 and rec.material == "sand"
    np.testing.assert_array_equal(rec.probe_x_m, [0.1, 0.7])
    np.testing.assert_array_equal(rec.intensity, data)
    assert read_header(path).fs_hz == pytest.approx(50_000.0, rel=1e-12)


def test_tdms_without_wf_increment_or_x_m_needs_flags(tmp_path):
    _require_io("nptdms")
    from nptdms import ChannelObject, GroupObject, TdmsWriter

    path = tmp_path / "bare.tdms"
    with TdmsWriter(str(path)) as w:
        w.write_segment([GroupObject("g"), ChannelObject("g", "a", np.arange(100.0)),
                         ChannelObject("g", "b", np.arange(100.0))])
    with pytest.raises(RecordingError, match=r"bare.tdms: channel 'a' has no x_m .*--probe-x-m"):
        read_recording(path)
    with pytest.raises(RecordingError, match=r"bare.tdms: no fs_hz .*--fs-hz"):
        read_recording(path, probe_x_m=[0.0, 1.0])
    rec = read_recording(path, probe_x_m=[0.0, 1.0], fs_hz=1000.0)
    assert rec.fs_hz == 1000.0 and rec.n_probes == 2


def test_tdms_with_two_groups_asks_which(tmp_path):
    _require_io("nptdms")
    from nptdms import ChannelObject, TdmsWriter

    path = tmp_path / "two.tdms"
    with TdmsWriter(str(path)) as w:
        w.write_segment([ChannelObject(g, "a", np.arange(10.0), properties={"wf_increment": 1e-3, "x_m": 0.1})
                         for g in ("run1", "run2")])
    with pytest.raises(RecordingError, match=r"2 TDMS groups .*group="):
        read_recording(path)
    assert read_recording(path, group="run2").fs_hz == pytest.approx(1000.0)
    assert sum(b.shape[1] for _, b in iter_chunks(path, chunk_samples=3, group="run1")) == 10


def test_csv_written_by_hand_is_read(tmp_path):
    path = tmp_path / "lab.csv"
    path.write_text("# exported by the lab's DAQ\n# fs_hz = 1000\n# probe_x_m = 0.1, 0.5\n"
                    "# material = glass-beads\n# la_m = 0.0037\n\nt_s,ch_a,ch_b\n"
                    + "".join(f"{k / 1000},{100 + k},{200 - k}\n" for k in range(50)))
    rec = read_recording(path)
    assert rec.fs_hz == 1000 and rec.material == "glass-beads" and rec.intensity.dtype == np.int16
    assert rec.t0_s == 0.0
    np.testing.assert_array_equal(rec.intensity[1], 200 - np.arange(50))
    no_fs = tmp_path / "nofs.csv"
    no_fs.write_text("# probe_x_m = 0.1\nt_s,a\n" + "".join(f"{2.0 + k / 500},{k}\n" for k in range(20)))
    rec = read_recording(no_fs)
    assert rec.fs_hz == pytest.approx(500.0) and rec.t0_s == 2.0


def test_mat_v5_from_scipy_and_v73_from_h5py_layout(tmp_path):
    from scipy.io import savemat

    data = np.arange(12.0).reshape(2, 6)
    savemat(tmp_path / "m.mat", {"intensity": data, "fs_hz": 10.0, "probe_x_m": [0.1, 0.2], "material": "sand"})
    rec = read_recording(tmp_path / "m.mat")
    np.testing.assert_array_equal(rec.intensity, data)
    assert rec.material == "sand" and rec.fs_hz == 10.0
    one = tmp_path / "one.mat"
    savemat(one, {"intensity": np.arange(5.0), "fs_hz": 10.0, "probe_x_m": 0.3})  # squeezed to 1-D
    assert read_recording(one).intensity.shape == (1, 5)


@pytest.mark.parametrize("suffix", [_io(s) for s in (".csv", ".tdms", ".mat", ".h5")])
def test_command_line_overrides_take_precedence(tmp_path, suffix):
    path = write_recording(_rec(), tmp_path / f"run{suffix}")
    rec = read_recording(path, la_m=1.46e-3, forcing_hz=5.0, probe_x_m=[0.1, 0.2, 0.3], theta_deg=None)
    assert rec.la_m == 1.46e-3 and rec.forcing_hz == 5.0 and rec.theta_deg == 29.0
    np.testing.assert_array_equal(rec.probe_x_m, [0.1, 0.2, 0.3])
    with pytest.raises(RecordingError, match="cannot override 'la_mm'"):
        read_recording(path, la_mm=3.7)


def test_missing_optional_dependency_says_how_to_install(tmp_path, monkeypatch):
    rec = _rec()
    monkeypatch.setitem(sys.modules, "nptdms", None)
    monkeypatch.setitem(sys.modules, "h5py", None)
    for name in ("run.tdms", "run.h5"):
        with pytest.raises(MissingDependencyError, match=r"pip install 'granchute\[io\]'"):
            write_recording(rec, tmp_path / name)
        assert not (tmp_path / name).exists()
    with pytest.raises(MissingDependencyError, match=r"granchute\[io\]"):
        write_recording(rec, tmp_path / "run.mat", version="7.3")


# ------------------------------------------------------------------ bad files
def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


GOOD_CSV = "# fs_hz = 1000\n# probe_x_m = 0.1, 0.5\np0,p1\n" + "".join(f"{k},{k + 1}\n" for k in range(10))


def test_truncated_npz(tmp_path):
    path = write_recording(_rec(), tmp_path / "cut.npz")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(RecordingError, match=r"cut.npz: not a readable .npz file \(truncated or corrupt\?\)"):
        read_recording(path)
    with pytest.raises(RecordingError, match="cut.npz"):
        list(iter_chunks(path))


def test_csv_with_a_non_numeric_cell_names_line_and_column(tmp_path):
    path = _write(tmp_path / "bad.csv", GOOD_CSV.replace("4,5\n", "4,five\n"))
    with pytest.raises(RecordingError, match=r"bad.csv: line 8, column 'p1': cell 'five' is not a number; fix"):
        read_recording(path)
    with pytest.raises(RecordingError, match=r"line 8, column 'p1'"):
        list(iter_chunks(path, chunk_samples=3))


@pytest.mark.parametrize("row", ["4\n", "4,5,6\n"])
def test_csv_with_ragged_rows(tmp_path, row):
    path = _write(tmp_path / "ragged.csv", GOOD_CSV.replace("4,5\n", row))
    with pytest.raises(RecordingError, match=r"ragged.csv: line 8 has \d fields but the header row has 2 .*ragged"):
        read_recording(path)


def test_missing_fs(tmp_path):
    path = _write(tmp_path / "nofs.csv", GOOD_CSV.replace("# fs_hz = 1000\n", ""))
    with pytest.raises(RecordingError, match=r"nofs.csv: no fs_hz in the file; give the sampling rate with --fs-hz"):
        read_recording(path)
    assert read_recording(path, fs_hz=1000.0).fs_hz == 1000.0
    np.savez(tmp_path / "nofs.npz", intensity=np.ones((1, 10)), probe_x_m=[0.1])
    with pytest.raises(RecordingError, match="nofs.npz: no fs_hz"):
        read_recording(tmp_path / "nofs.npz")


def test_time_column_disagreeing_with_fs(tmp_path):
    text = "# fs_hz = 1000\n# probe_x_m = 0.1\nt_s,p0\n" + "".join(f"{k / 999},{k}\n" for k in range(2000))
    path = _write(tmp_path / "t.csv", text)
    with pytest.raises(RecordingError, match=r"t.csv: column t_s disagrees with fs_hz=1000: data row \d+ .*fix fs_hz"):
        read_recording(path)
    with pytest.raises(RecordingError, match="disagrees with fs_hz"):
        list(iter_chunks(path, chunk_samples=100))
    assert read_recording(path, fs_hz=999.0).fs_hz == 999.0


def test_probe_count_mismatch(tmp_path):
    path = _write(tmp_path / "np.csv", GOOD_CSV.replace("0.1, 0.5", "0.1, 0.5, 0.9"))
    with pytest.raises(RecordingError,
                       match=r"np.csv: probe_x_m has 3 positions but intensity has 2 probes.*--probe-x-m"):
        read_recording(path)
    np.savez(tmp_path / "np.npz", intensity=np.ones((3, 10)), fs_hz=1.0, probe_x_m=[0.1, 0.2])
    with pytest.raises(RecordingError, match="np.npz: probe_x_m has 2 positions but intensity has 3 probes"):
        read_recording(tmp_path / "np.npz")
    with pytest.raises(RecordingError, match="np.npz: probe_x_m has 2"):
        read_header(tmp_path / "np.npz")


@pytest.mark.parametrize("suffix", [_io(s) for s in (".npz", ".h5", ".mat", ".tdms", ".csv")])
def test_nan_samples_name_the_channel_and_sample(tmp_path, suffix):
    rec = _rec(dtype=np.float64, n=2000)
    rec.intensity[1, 1234] = np.nan
    path = write_recording(rec, tmp_path / f"nan{suffix}")
    pattern = r"channel 1 \(x = 0.16 m\) holds 1 NaN or infinite samples.*sample 1234" if suffix != ".csv" else \
        r"line \d+, column 'probe_1': sample 'nan' is not finite"
    with pytest.raises(RecordingError, match=rf"nan{suffix}: .*" + pattern):
        read_recording(path)
    with pytest.raises(RecordingError, match=pattern):
        list(iter_chunks(path, chunk_samples=500))


def test_dark_and_saturated_channels_warn(tmp_path):
    inten = np.random.default_rng(0).integers(1000, 2000, size=(3, 1000)).astype(np.int16)
    inten[1] = 0
    inten[2, :900] = 32767
    rec = Recording(intensity=inten, fs_hz=1e5, probe_x_m=[0.1, 0.2, 0.3], adc_max_counts=32767.0)
    path = write_recording(rec, tmp_path / "dead.npz")
    with pytest.warns(DataQualityWarning) as got:
        read_recording(path)
    text = " | ".join(str(w.message) for w in got)
    assert "dead.npz: channel 1 (x = 0.2 m) is dark" in text and "drop this probe" in text
    assert "dead.npz: channel 2 (x = 0.3 m) is saturated: 90% of its samples" in text
    assert "lower the detector gain" in text
    assert "channel 0" not in text
    with pytest.warns(DataQualityWarning) as got:
        for _ in iter_chunks(path, chunk_samples=300):
            pass
    text = " | ".join(str(w.message) for w in got)
    assert "channel 1 (x = 0.2 m) is dark" in text and "channel 2 (x = 0.3 m) is saturated" in text


WRONG_DTYPES = {"complex": np.ones((2, 5), complex), "str": np.array([["a"] * 5] * 2), "bool": np.ones((2, 5), bool)}


@pytest.mark.parametrize("bad", sorted(WRONG_DTYPES))
def test_wrong_dtype(tmp_path, bad):
    data = WRONG_DTYPES[bad]
    np.savez(tmp_path / "dt.npz", intensity=data, fs_hz=1.0, probe_x_m=[0.0, 1.0])
    with pytest.raises(RecordingError, match=r"dt.npz: intensity has dtype .* expected int16 counts or float"):
        read_recording(tmp_path / "dt.npz")
    path = _write(tmp_path / "dt.csv", "# intensity_dtype = complex128\n" + GOOD_CSV)
    with pytest.raises(RecordingError, match="dt.csv: intensity_dtype = 'complex128'"):
        read_recording(path)


@pytest.mark.parametrize("bad", sorted(WRONG_DTYPES))
def test_wrong_dtype_in_hdf5(tmp_path, bad):
    _require_io("h5py")
    import h5py

    data = WRONG_DTYPES[bad]
    with h5py.File(tmp_path / "dt.h5", "w") as f:
        f["intensity"] = data if bad != "str" else data.astype("S1")
    with pytest.raises(RecordingError, match=r"dt.h5: .*dtype"):
        read_recording(tmp_path / "dt.h5", fs_hz=1.0, probe_x_m=[0.0, 1.0])


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_object_array_npz_is_never_unpickled(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.npz"
    np.savez(path, intensity=np.array([[_Evil(str(marker))]], dtype=object), fs_hz=1.0, probe_x_m=[0.0])
    np.savez(tmp_path / "evil_meta.npz", intensity=np.ones((1, 3)), fs_hz=1.0, probe_x_m=[0.0],
             note=np.array([_Evil(str(marker))], dtype=object))
    for p in (path, tmp_path / "evil_meta.npz"):
        for call in (read_recording, read_header, lambda q: list(iter_chunks(q)),
                     lambda q: read_recording(q, mmap=True)):
            with pytest.raises(RecordingError, match="object array, which granchute never unpickles"):
                call(p)
    assert not marker.exists()


BAD_FILES = {
    "non-numeric.csv": GOOD_CSV.replace("4,5\n", "4,five\n"),
    "ragged.csv": GOOD_CSV.replace("4,5\n", "4,5,6\n"),
    "nofs.csv": GOOD_CSV.replace("# fs_hz = 1000\n", ""),
    "count.csv": GOOD_CSV.replace("0.1, 0.5", "0.1, 0.5, 0.9"),
    "nan.csv": GOOD_CSV.replace("4,5\n", "4,nan\n"),
    "time.csv": "# fs_hz = 1000\n# probe_x_m = 0.1\nt_s,p0\n" + "".join(f"{k / 900},{k}\n" for k in range(20)),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_a_bad_source_leaves_no_output(tmp_path, name):
    src = _write(tmp_path / name, BAD_FILES[name])
    out = tmp_path / "out"
    with pytest.raises(RecordingError, match=name):
        convert_recording(src, out / "converted.npz")
    assert not out.exists() or list(out.iterdir()) == []


def test_convert_applies_overrides(tmp_path):
    _require_io("h5py")
    src = _write(tmp_path / "nofs.csv", BAD_FILES["nofs.csv"])
    path = convert_recording(src, tmp_path / "ok.h5", fs_hz=1000.0, la_m=3.7e-3)
    rec = read_recording(path)
    assert rec.fs_hz == 1000.0 and rec.la_m == 3.7e-3 and rec.intensity.dtype == np.int16


# ------------------------------------------------------------------ atomic writes
@pytest.mark.parametrize(("suffix", "opts"), VARIANTS)
def test_interrupted_write_leaves_no_file(tmp_path, monkeypatch, suffix, opts):
    import granchute.recording._csv as gcsv

    real = gcsv._write_blocks

    def interrupted(inten, block):
        for i, item in enumerate(real(inten, block)):
            if i == 1:
                raise KeyboardInterrupt("power cut")
            yield item

    def interrupted_array(fp, *a, **k):
        fp.write(b"\x93NUMPY partial")
        raise KeyboardInterrupt("power cut")

    def interrupted_savemat(fh, *a, **k):
        fh.write(b"MATLAB 5.0 partial")
        raise KeyboardInterrupt("power cut")

    monkeypatch.setattr(gcsv, "_WRITE_BLOCK", 1000)
    monkeypatch.setattr(gcsv, "_write_blocks", lambda inten, block: interrupted(inten, min(block, 1000)))
    monkeypatch.setattr(np.lib.format, "write_array", interrupted_array)
    import scipy.io

    monkeypatch.setattr(scipy.io, "savemat", interrupted_savemat)
    target = tmp_path / f"run{suffix}"
    target_old = tmp_path / f"old{suffix}"
    with pytest.raises(KeyboardInterrupt):
        write_recording(_rec(), target, **opts)
    assert list(tmp_path.iterdir()) == []
    del target_old


def test_interrupted_overwrite_keeps_the_old_file(tmp_path, monkeypatch):
    path = write_recording(_rec(), tmp_path / "run.csv")
    before = path.read_bytes()
    import granchute.recording._csv as gcsv

    def boom(inten, block):
        raise KeyboardInterrupt("power cut")
        yield  # pragma: no cover

    monkeypatch.setattr(gcsv, "_write_blocks", boom)
    with pytest.raises(KeyboardInterrupt):
        write_recording(_rec(la_m=1e-3), path)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["run.csv"]


# ------------------------------------------------------------------ bounded memory
CHILD = textwrap.dedent("""
    import resource, sys, warnings
    import numpy as np
    from granchute.recording import iter_chunks, read_header

    def peak_kib():
        # Linux keeps ru_maxrss across execve (the child would inherit the big parent's peak);
        # VmHWM is the peak of this process's own address space. Fall back to ru_maxrss elsewhere.
        try:
            with open("/proc/self/status") as fh:
                for line in fh:
                    if line.startswith("VmHWM:"):
                        return int(line.split()[1])
        except OSError:
            pass
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    path = sys.argv[1]
    hdr = read_header(path)
    total = np.zeros(hdr.n_probes)
    base = peak_kib()
    if sys.argv[2:] == ["whole"]:  # the control: what reading it all costs
        from granchute.recording import read_recording
        total += read_recording(path).intensity.sum(axis=1, dtype=np.float64)
    else:
        for start, block in iter_chunks(path, chunk_samples=1 << 18):
            total += block.sum(axis=1, dtype=np.float64)
    peak = peak_kib()
    print(base, peak, repr(total.tolist()))
""")


@pytest.mark.parametrize(("suffix", "mode"), [_io(".npz", "chunks"), _io(".h5", "chunks"), _io(".tdms", "chunks"),
                                             _io(".npz", "whole")])
def test_chunked_reading_has_bounded_memory(tmp_path, suffix, mode):
    """A child process sums a 96 MiB file chunk by chunk; its peak RSS grows by less than a quarter of the file.

    The control (``whole``) reads it at once in the same child and must grow by about the file (more
    than 90% of it: memory the child already holds, freed by the reader's imports, can take a few pages).
    """
    n = 1 << 24  # 3 probes x 16 Mi samples x int16 = 96 MiB
    inten = np.empty((3, n), dtype=np.int16)
    for k in range(3):
        inten[k] = np.arange(n, dtype=np.int64) % (1000 + k)
    path = write_recording(Recording(intensity=inten, fs_hz=1e5, probe_x_m=[0.0, 0.1, 0.2]), tmp_path / f"big{suffix}")
    expect = inten.sum(axis=1, dtype=np.float64).tolist()
    del inten
    size_kib = path.stat().st_size / 1024
    assert size_kib > 90 * 1024
    p = subprocess.run([sys.executable, "-c", CHILD, str(path), mode], capture_output=True, text=True, timeout=120,
                       cwd=ROOT)
    assert p.returncode == 0, p.stderr
    base, peak, total = p.stdout.split(maxsplit=2)
    assert eval(total) == expect  # the child read every sample
    grown_kib = int(peak) - int(base)  # KiB
    if mode == "whole":
        assert grown_kib > 0.9 * size_kib, (grown_kib, size_kib)
    else:
        assert grown_kib < size_kib / 4, (grown_kib, size_kib)


def test_tdms_channels_that_disagree_are_named(tmp_path):
    _require_io("nptdms")
    from nptdms import ChannelObject, TdmsWriter

    path = tmp_path / "odd.tdms"
    with TdmsWriter(str(path)) as w:
        w.write_segment([ChannelObject("g", "ai0", np.arange(10.0), properties={"wf_increment": 1e-3, "x_m": 0.1}),
                         ChannelObject("g", "ai1", np.arange(9.0), properties={"wf_increment": 1e-3, "x_m": 0.2})])
    with pytest.raises(RecordingError, match=r"odd.tdms: channel 'ai1' has 9 samples but channel 'ai0' has 10"):
        read_recording(path)
    path2 = tmp_path / "rates.tdms"
    with TdmsWriter(str(path2)) as w:
        w.write_segment([ChannelObject("g", "ai0", np.arange(10.0), properties={"wf_increment": 1e-3, "x_m": 0.1}),
                         ChannelObject("g", "ai1", np.arange(10.0), properties={"wf_increment": 2e-3, "x_m": 0.2})])
    with pytest.raises(RecordingError, match=r"rates.tdms: channel 'ai1' has wf_increment=0.002 .*resample"):
        read_recording(path2)


def test_misused_options_are_option_errors(tmp_path):
    from granchute.errors import OptionError

    with pytest.raises(OptionError, match="version"):
        write_recording(_rec(), tmp_path / "run.mat", version="4")
    assert not (tmp_path / "run.mat").exists()
    path = write_recording(_rec(), tmp_path / "run.npz")
    with pytest.raises(OptionError, match="chunk_samples"):
        list(iter_chunks(path, chunk_samples=0))
