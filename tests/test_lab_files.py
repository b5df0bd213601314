"""A lab's own recordings, end to end through the command line as a user types it.

The recordings come from ``tests.labsynth``, an independent generator with the answer planted (growth
rate, phase velocity, mean thickness, attenuation length) and a real bench's imperfections; they are
written in the layouts lab DAQs produce. The ``test_generator_*`` tests check the generator alone
(``pytest tests/test_lab_files.py -k generator``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from granchute.cli import main
from tests.labsynth import (
    calibration_table,
    lab_dark_recording,
    lab_recording,
    lock_in,
    write_canonical_npz,
    write_euro_csv,
    write_hdf5,
    write_mat_v5,
    write_mat_v73,
    write_scope_csv,
    write_tdms,
    write_tdms_groups,
)

FAR = (0.10, 0.70)              # 60 cm apart: 3.9 wavelengths of the fundamental
CLOSE = (0.10, 0.18, 0.50)      # a close pair (half a wavelength) and a far probe
LA_MM = 3.7
BENCH = {"frequency_wander_rel": 0.005, "clock_error_ppm": 50.0, "duration_s": 5.3}


def _rec(fs_hz: float = 20_000.0, **kw):
    return lab_recording(fs_hz=fs_hz, **{**BENCH, **kw})


def _xflag(x) -> str:
    return ",".join(f"{v:g}" for v in x)


# --- the generator alone ---------------------------------------------------------------------------


def _lock_in_estimates(rec, k: int, dark=None):
    truth = rec["truth"]
    dark = truth["dark"] if dark is None else dark
    y = -np.log(np.asarray(rec["intensity"], float) - np.asarray(dark, float)[:, None])
    z = lock_in(y, rec["fs_hz"], k * truth["apparent_f0_hz"])
    x = rec["probe_x_m"]
    sigma = np.log(np.abs(z[1:]) / np.abs(z[0])) / (x[1:] - x[0])
    delay = np.angle(z[0]) - np.angle(z[1:])
    cycles = np.round((truth["wavenumber_per_m"][k - 1] * (x[1:] - x[0]) - delay) / (2 * np.pi))
    v_phi = 2 * np.pi * k * truth["f0_hz"] * (x[1:] - x[0]) / (delay + 2 * np.pi * cycles)
    return sigma, v_phi, np.abs(z)


@pytest.mark.parametrize("seed", [1, 2])
def test_generator_plants_sigma_and_phase_velocity(seed):
    rec = _rec(dark_v=0.08, seed=seed)
    truth = rec["truth"]
    sigma, v_phi, amp = _lock_in_estimates(rec, 1)
    assert sigma == pytest.approx(truth["sigma_per_m"][0], rel=0.03)
    assert v_phi == pytest.approx(truth["phase_velocity_m_s"][0], rel=0.005)
    planted = truth["amplitude_m"][0] * np.exp(truth["sigma_per_m"][0] * rec["probe_x_m"]) / truth["la_m"]
    assert amp == pytest.approx(planted, rel=0.05)
    sigma2, v_phi2, _ = _lock_in_estimates(rec, 2)
    assert sigma2 == pytest.approx(truth["sigma_per_m"][1], rel=0.08)
    assert v_phi2 == pytest.approx(truth["phase_velocity_m_s"][1], rel=0.01)


def test_generator_without_imperfections_is_exact_to_the_lock_in():
    rec = lab_recording(white_noise_v=0.0, lamp_noise_rel=0.0, flicker_rel=0.0, natural_noise_m=0.0,
                        adc_bits=None, duration_s=6.0, f0_hz=3.0, seed=0)
    sigma, v_phi, _ = _lock_in_estimates(rec, 1)
    assert sigma == pytest.approx(rec["truth"]["sigma_per_m"][0], rel=2e-3)
    assert v_phi == pytest.approx(rec["truth"]["phase_velocity_m_s"][0], rel=1e-4)


def test_generator_imperfections_are_there():
    rec = _rec(dark_v=0.08, seed=3)
    truth = rec["truth"]
    assert truth["true_fs_hz"] == pytest.approx(rec["fs_hz"] * (1 + 50e-6), rel=1e-12)
    n = rec["intensity"].shape[1]
    assert (n / rec["fs_hz"] * truth["f0_hz"]) % 1.0 > 0.05          # not a whole number of cycles
    flicker = np.abs(lock_in(rec["intensity"], rec["fs_hz"], 100.0 * rec["fs_hz"] / truth["true_fs_hz"]))
    light = rec["intensity"].mean(axis=1) - truth["dark"]
    assert flicker / light == pytest.approx([2e-3, 2e-3], rel=0.1)   # common to both probes
    assert not np.allclose(truth["i0"][0], truth["i0"][1])           # the gains differ
    assert np.all(truth["cycles_between_probes"][1:] >= 3.0)          # far probes: several wavelengths


def test_generator_counts_are_int16_on_the_adc_scale():
    rec = _rec(unit="counts", dark_v=0.08, seed=4)
    truth = rec["truth"]
    assert rec["intensity"].dtype == np.int16 and rec["adc_min"] == -32768 and rec["adc_max"] == 32767
    expected = truth["dark"] + truth["i0"] * np.exp(-truth["mean_thickness_m"] / truth["la_m"])
    assert rec["intensity"].mean(axis=1) == pytest.approx(expected, rel=5e-3)
    sigma, _, _ = _lock_in_estimates(rec, 1)
    assert sigma == pytest.approx(truth["sigma_per_m"][0], rel=0.03)


def test_generator_clips_the_planted_fraction_at_the_level():
    rec = _rec(clip_v=3.75, clip_fraction={1: 0.3}, seed=5)
    assert rec["truth"]["clipped_fraction"] == pytest.approx([0.0, 0.3], abs=0.02)
    assert rec["intensity"][1].max() == 3.75 and rec["intensity"][0].max() < 3.75


def test_generator_dark_file_holds_the_dark_level():
    dark = lab_dark_recording(dark_v=(0.08, 0.05), fs_hz=20_000.0, duration_s=2.0, seed=6)
    assert dark["intensity"].mean(axis=1) == pytest.approx([0.08, 0.05], abs=2e-4)


def test_generator_calibration_table_follows_beer_lambert():
    table = calibration_table(np.arange(1, 6) * 1e-3, i0=(4.2, 3.6), dark=0.05, seed=1)
    slope = np.polyfit(table["h_m"], np.log(table["mean"] - 0.05), 1)[0]
    assert -1 / slope == pytest.approx(table["la_m"], rel=0.01)


def test_generator_layouts_hold_the_samples_exactly(tmp_path):
    rec = _rec(seed=7, duration_s=1.0)
    samples = rec["intensity"]
    mat = scipy.io.loadmat(write_mat_v5(tmp_path / "a.mat", rec))
    assert mat["data"].shape == samples.T.shape and np.array_equal(mat["data"].T, samples)
    assert float(mat["Fs"].squeeze()) == rec["fs_hz"]
    text = (write_scope_csv(tmp_path / "s.csv", rec)).read_text().splitlines()
    assert text[0] == "Model,DSO-X 2024A" and text[len(text) - samples.shape[1] - 1].startswith("Time (s),")
    body = np.loadtxt(text[-samples.shape[1]:], delimiter=",")
    assert np.array_equal(body[:, 1:].T, samples)
    euro = (write_euro_csv(tmp_path / "e.csv", rec)).read_text().splitlines()
    row = [float(v.replace(",", ".")) for v in euro[1].split(";")]
    assert row[1:] == list(samples[:, 0])
    with np.load(write_canonical_npz(tmp_path / "c.npz", rec, la_m=3.7e-3)) as z:
        assert np.array_equal(z["intensity"], samples) and float(z["fs_hz"]) == rec["fs_hz"]
    h5py = pytest.importorskip("h5py", reason="h5py is needed for the HDF5 and MAT v7.3 layouts")
    with h5py.File(write_mat_v73(tmp_path / "b.mat", rec)) as f:
        assert f["data"].shape == samples.shape and f["data"].attrs["MATLAB_class"] == b"double"
        assert np.array_equal(f["data"][()], samples)
    assert (tmp_path / "b.mat").read_bytes().startswith(b"MATLAB 7.3 MAT-file")
    with h5py.File(write_hdf5(tmp_path / "h.h5", rec)) as f:
        assert np.array_equal(f["ch1"][()], samples[1]) and f.attrs["sample_rate"] == rec["fs_hz"]
    nptdms = pytest.importorskip("nptdms", reason="npTDMS is needed for the TDMS layouts")
    fs100 = _rec(fs_hz=100_000.0, duration_s=1.0, seed=7)
    for writer, group in ((write_tdms, "Measurement"), (write_tdms_groups, "Data")):
        tdms = nptdms.TdmsFile.read(writer(tmp_path / f"{group}.tdms", fs100))
        channel = tdms[group]["Dev1/ai1"]
        assert channel.properties["wf_increment"] == 1e-5 and channel.properties["unit_string"] == "V"
        assert np.array_equal(channel[:], fs100["intensity"][1])


# --- the command line ---------------------------------------------------------------------------


def _run(capsys, *argv) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        status = main([str(a) for a in argv])
    except SystemExit as exc:          # argparse usage errors
        status = int(exc.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


def _analyze(capsys, *argv) -> dict:
    status, out, err = _run(capsys, "analyze", *argv, "--json")
    assert status == 0, err
    return json.loads(out)


def _entries(doc: dict, harmonic: int = 1) -> list[dict]:
    return [e for e in doc["dispersion"] if e["harmonic"] == harmonic]


def _same(a, b, rel=1e-9) -> bool:
    if a is None or b is None:
        return a is b
    return a == pytest.approx(b, rel=rel, abs=1e-15)


def _assert_same_fundamental(doc: dict, ref: dict):
    got, want = _entries(doc), _entries(ref)
    assert [e["probe_indices"] for e in got] == [e["probe_indices"] for e in want]
    for g, w in zip(got, want, strict=True):
        for key in ("sigma_per_m", "sigma_err_per_m", "phase_velocity_m_s", "phase_velocity_err_m_s"):
            assert _same(g[key], w[key]), (key, g[key], w[key])


def _assert_truthful(doc: dict, rec: dict, *, n_err: float = 3.0, need_cycles: bool = False):
    """sigma within n_err errors of the truth; v_phi within n_err errors, or null with a warning."""
    truth = rec["truth"]
    for e in _entries(doc):
        assert e["sigma_err_per_m"] > 0
        assert abs(e["sigma_per_m"] - truth["sigma_per_m"][0]) <= n_err * e["sigma_err_per_m"], e
        if e["phase_velocity_m_s"] is None:
            assert not need_cycles, e
            assert any("phase velocity" in w or "cycle" in w for w in doc["warnings"])
        else:
            assert e["phase_velocity_err_m_s"] > 0
            error = abs(e["phase_velocity_m_s"] - truth["phase_velocity_m_s"][0])
            assert error <= n_err * e["phase_velocity_err_m_s"], ("a wrong v_phi with a small error", e)
            if e["cycles"] is not None and len(e["probe_indices"]) == 2:
                i, j = e["probe_indices"]
                planted = truth["cycles_between_probes"][j] - truth["cycles_between_probes"][i]
                assert e["cycles"] == int(np.floor(planted)), ("a wrong cycle count", e)


def _h5py():
    return pytest.importorskip("h5py", reason="h5py is needed for HDF5 and MAT v7.3 files")


def _nptdms():
    return pytest.importorskip("nptdms", reason="npTDMS is needed for TDMS files")


TDMS_CHANNELS = "Dev1/ai0,Dev1/ai1"
# name: (suffix, writer, optional module, sampling rate [Hz], mapping flags, lab-profile lines)
LAYOUTS = {
    "mat-v5": (".mat", write_mat_v5, None, 50_000.0, ["--variable", "data"], ['variable = "data"']),
    "mat-v7.3": (".mat", write_mat_v73, _h5py, 50_000.0, ["--variable", "data"], ['variable = "data"']),
    "scope-csv": (".csv", write_scope_csv, None, 20_000.0, ["--time-column", "Time (s)"],
                  ['time_column = "Time (s)"']),
    "euro-csv": (".csv", write_euro_csv, None, 10_000.0, ["--time-column", "Zeit (s)"],
                 ['time_column = "Zeit (s)"']),
    "hdf5": (".h5", write_hdf5, _h5py, 50_000.0, ["--channels", "/ch0,/ch1"], ['channels = ["/ch0", "/ch1"]']),
    "tdms": (".tdms", write_tdms, _nptdms, 100_000.0, ["--channels", TDMS_CHANNELS],
             ['channels = ["Dev1/ai0", "Dev1/ai1"]']),
    "tdms-groups": (".tdms", write_tdms_groups, _nptdms, 100_000.0, ["--channels", TDMS_CHANNELS],
                    ['channels = ["Dev1/ai0", "Dev1/ai1"]']),
}


def _write_layout(tmp_path: Path, name: str, **kw):
    suffix, writer, needs, fs_hz, flags, profile = LAYOUTS[name]
    if needs is not None:
        needs()
    rec = _rec(fs_hz, **kw)
    path = writer(tmp_path / f"bench{suffix}", rec)
    return rec, path, flags, profile


def _canonical(capsys, tmp_path: Path, rec: dict, **meta) -> dict:
    npz = write_canonical_npz(tmp_path / "canonical.npz", rec, la_m=LA_MM * 1e-3, **meta)
    return _analyze(capsys, npz)


def _write_profile(path: Path, lines: list[str], x_m) -> Path:
    body = [*lines, f"probe_x_m = [{', '.join(repr(float(v)) for v in x_m)}]", f"la_m = {LA_MM * 1e-3!r}"]
    path.write_text("\n".join(body) + "\n")
    return path


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_layout_in_three_flags_equals_the_canonical_npz(layout, tmp_path, capsys):
    rec, path, flags, _ = _write_layout(tmp_path, layout, seed=11)
    argv = [path, *flags, "--probe-x-m", _xflag(FAR), "--la-mm", str(LA_MM)]
    assert len([a for a in argv if str(a).startswith("--")]) <= 3
    doc = _analyze(capsys, *argv)
    _assert_same_fundamental(doc, _canonical(capsys, tmp_path, rec))
    _assert_truthful(doc, rec)


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_layout_with_a_lab_profile_and_no_other_flag(layout, tmp_path, capsys):
    rec, path, _, profile = _write_layout(tmp_path, layout, seed=12)
    lab = _write_profile(tmp_path / "bench.toml", profile, FAR)
    doc = _analyze(capsys, path, "--lab", lab)
    _assert_same_fundamental(doc, _canonical(capsys, tmp_path, rec))
    _assert_truthful(doc, rec)


def test_close_probes_resolve_the_cycle_counts(tmp_path, capsys):
    rec = _rec(50_000.0, probe_x_m=CLOSE, i0_v=(4.2, 3.9, 3.6), white_noise_v=(1.5e-3, 2e-3, 3e-3), seed=13)
    path = write_mat_v5(tmp_path / "close.mat", rec)
    doc = _analyze(capsys, path, "--variable", "data", "--probe-x-m", _xflag(CLOSE))
    _assert_same_fundamental(doc, _canonical(capsys, tmp_path, rec))
    _assert_truthful(doc, rec, need_cycles=True)
    pairs = [e for e in _entries(doc) if e["method"] == "pair"]
    planted = rec["truth"]["cycles_between_probes"]
    assert {tuple(e["probe_indices"]): e["cycles"] for e in pairs} == {
        (i, j): int(np.floor(planted[j] - planted[i])) for i, j in ((0, 1), (0, 2), (1, 2))}


def test_tdms_wf_increment_is_read_as_exactly_100_khz(tmp_path, capsys):
    _nptdms()
    rec = _rec(100_000.0, seed=14, duration_s=4.0)
    path = write_tdms(tmp_path / "daq.tdms", rec)
    out = tmp_path / "daq.npz"
    status, _, err = _run(capsys, "convert", path, out, "--channels", TDMS_CHANNELS, "--probe-x-m", _xflag(FAR))
    assert status == 0, err
    with np.load(out) as z:
        assert float(z["fs_hz"]) == 100000.0
        assert np.array_equal(z["intensity"], rec["intensity"])
    doc = _analyze(capsys, path, "--channels", TDMS_CHANNELS, "--probe-x-m", _xflag(FAR))
    assert doc["recordings"][0]["forcing_hz"] == pytest.approx(rec["truth"]["f0_hz"], rel=0.01)
    _assert_truthful(doc, rec)


@pytest.mark.parametrize("fs_hz", [102_400.0, 51_200.0, 25_600.0])
def test_binary_fraction_rates_are_analysed_and_the_forcing_found(fs_hz, tmp_path, capsys):
    rec = lab_recording(fs_hz=fs_hz, duration_s=4.3, clock_error_ppm=50.0, seed=15)
    path = write_mat_v5(tmp_path / "rate.mat", rec)
    doc = _analyze(capsys, path, "--variable", "data", "--probe-x-m", _xflag(FAR))
    assert doc["recordings"][0]["forcing_hz"] == pytest.approx(rec["truth"]["apparent_f0_hz"], rel=1e-3)
    _assert_truthful(doc, rec)


# --- dark level ----------------------------------------------------------------------------------

DARK_BENCH = {"dark_v": (0.30, 0.25), "i0_v": (4.5, 2.5), "seed": 16}


def test_dark_from_a_lamp_off_file_recovers_sigma(tmp_path, capsys):
    rec = _rec(50_000.0, **DARK_BENCH)
    path = write_mat_v5(tmp_path / "run.mat", rec)
    dark = write_mat_v5(tmp_path / "dark.mat", lab_dark_recording(**{**BENCH, **DARK_BENCH, "fs_hz": 50_000.0,
                                                                        "duration_s": 2.0, "seed": 17}))
    doc = _analyze(capsys, path, "--variable", "data", "--probe-x-m", _xflag(FAR), "--dark-file", dark)
    (fit,) = [e for e in _entries(doc) if e["probe_indices"] == [0, 1]]
    assert abs(fit["sigma_per_m"] - rec["truth"]["sigma_per_m"][0]) <= 2 * fit["sigma_err_per_m"]
    assert not any("dark" in w.replace(str(tmp_path), "").lower() for w in doc["warnings"])


def test_dark_given_in_the_file_unit_matches_the_dark_file(tmp_path, capsys):
    rec = _rec(50_000.0, **DARK_BENCH)
    path = write_mat_v5(tmp_path / "run.mat", rec)
    doc = _analyze(capsys, path, "--variable", "data", "--probe-x-m", _xflag(FAR), "--dark-counts", "0.30,0.25")
    (fit,) = [e for e in _entries(doc) if e["probe_indices"] == [0, 1]]
    assert abs(fit["sigma_per_m"] - rec["truth"]["sigma_per_m"][0]) <= 2 * fit["sigma_err_per_m"]


def test_no_dark_level_warns_about_the_dark_level(tmp_path, capsys):
    rec = _rec(50_000.0, **DARK_BENCH)
    path = write_mat_v5(tmp_path / "run.mat", rec)
    doc = _analyze(capsys, path, "--variable", "data", "--probe-x-m", _xflag(FAR))
    dark_warnings = [w for w in doc["warnings"] if "dark" in w.replace(str(tmp_path), "").lower()]
    assert len(dark_warnings) == 1, doc["warnings"]
    assert "σ" in dark_warnings[0] or "sigma" in dark_warnings[0].lower()


# --- clipping ------------------------------------------------------------------------------------


def _no_zero_error(doc: dict):
    for section in ("dispersion", "probes"):
        for entry in doc[section]:
            for key, value in entry.items():
                if "err" in key:
                    values = value if isinstance(value, list) else [value]
                    assert all(v is None or v != 0 for v in values), (section, key, entry)


def _fraction_in(text: str) -> list[float]:
    """The fractions a warning states: 0.30, 30%, or "31788 of 106000"."""
    numbers = [float(m) for m in re.findall(r"\d+(?:\.\d+)?", text)]
    ratios = [float(a) / float(b) for a, b in re.findall(r"(\d+) of (\d+)", text) if float(b) > 0]
    return [v / 100 if "%" in text and v > 1 else v for v in numbers] + ratios


@pytest.mark.parametrize("with_range", [True, False], ids=["adc-range", "flat-top"])
def test_a_clipped_volt_channel_is_flagged_masked_and_still_measured(with_range, tmp_path, capsys):
    rec = _rec(20_000.0, clip_v=3.75, clip_fraction={1: 0.3}, seed=18)
    fraction = rec["truth"]["clipped_fraction"][1]
    path = write_scope_csv(tmp_path / "clipped.csv", rec)
    flags = ["--time-column", "Time (s)", "--probe-x-m", _xflag(FAR)]
    doc = _analyze(capsys, path, *flags, *(["--adc-range-v", "0,3.75"] if with_range else []))
    flagged = [w for w in doc["warnings"] if ("Channel B" in w or re.search(r"\b1\b", w))
               and any(abs(f - fraction) < 0.03 for f in _fraction_in(w))]
    assert flagged, doc["warnings"]
    (pair,) = [e for e in _entries(doc) if e["probe_indices"] == [0, 1]]
    assert abs(pair["sigma_per_m"] - rec["truth"]["sigma_per_m"][0]) <= 5 * pair["sigma_err_per_m"]
    _no_zero_error(doc)


# --- convert -------------------------------------------------------------------------------------


@pytest.mark.parametrize("layout", ["mat-v5", "scope-csv", "tdms", "hdf5"])
def test_convert_then_analyze_equals_analyze(layout, tmp_path, capsys):
    _, path, flags, _ = _write_layout(tmp_path, layout, seed=19, dark_v=0.05)
    flags = [*flags, "--probe-x-m", _xflag(FAR), "--la-mm", str(LA_MM), "--dark-counts", "0.05"]
    out = tmp_path / "converted.npz"
    status, _, err = _run(capsys, "convert", path, out, *flags)
    assert status == 0, err
    direct, converted = _analyze(capsys, path, *flags), _analyze(capsys, out)
    assert len(direct["dispersion"]) == len(converted["dispersion"])
    for a, b in zip(direct["dispersion"], converted["dispersion"], strict=True):
        for key in a:
            if key != "recording":
                assert _same(a[key], b[key]) if not isinstance(a[key], (list, str)) else a[key] == b[key], key


# --- files that cannot be mapped ---------------------------------------------------------------


def _mat_two_matrices(tmp_path: Path) -> tuple[Path, list[str], str]:
    rec = _rec(10_000.0, duration_s=1.0, seed=20)
    path = tmp_path / "two.mat"
    scipy.io.savemat(path, {"ch_raw": rec["intensity"].T, "ch_filtered": rec["intensity"].T * 0.5,
                            "Fs": 10_000.0})
    return path, ["ch_raw", "ch_filtered"], "--variable"


def _csv_all_text(tmp_path: Path) -> tuple[Path, list[str], str]:
    path = tmp_path / "notes.csv"
    path.write_text("operator,comment\nalice,lamp warm\nbob,plate clean\ncarol,ok\n")
    return path, ["operator", "comment"], "--"


def _hdf5_no_series(tmp_path: Path) -> tuple[Path, list[str], str]:
    h5py = _h5py()
    path = tmp_path / "frames.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("camera/frames", data=np.zeros((4, 8, 8)))
        f.create_dataset("gain", data=2.0)
    return path, ["frames"], "--"


@pytest.mark.parametrize("make", [_mat_two_matrices, _csv_all_text, _hdf5_no_series],
                         ids=["mat-without-variable", "csv-all-text", "hdf5-no-series"])
def test_an_unmappable_file_says_what_it_holds_and_which_flag(make, tmp_path, capsys):
    path, names, flag = make(tmp_path)
    status, out, err = _run(capsys, "analyze", path, "--probe-x-m", _xflag(FAR), "--json")
    assert status == 1 and "Traceback" not in err and not out.strip()
    lines = [line for line in err.splitlines() if all(n in line for n in names) and flag in line]
    assert len(lines) == 1, err


# --- calibration ---------------------------------------------------------------------------------


def test_calibrate_from_a_table_then_the_mean_thickness(tmp_path, capsys):
    gains, dark = (4.2, 3.6), 0.05
    table = calibration_table(np.array([1.0, 2.0, 3.0, 4.0, 5.0]) * 1e-3, i0=gains, dark=dark, seed=21)
    csv = tmp_path / "table.csv"
    rows = ["h_mm,probe0,probe1"] + [f"{h * 1e3:.3f},{float(m[0])!r},{float(m[1])!r}" for h, m in zip(table["h_m"],
                                                                                      table["mean"], strict=True)]
    csv.write_text("\n".join(rows) + "\n")
    cal = tmp_path / "cal.toml"
    status, out, err = _run(capsys, "calibrate", csv, "-o", cal, "--json", "--dark-counts", str(dark))
    assert status == 0, err
    result = json.loads(out)
    assert result["la_m"] == pytest.approx(table["la_m"], rel=0.01) and cal.exists()
    assert len(result["probes"]) == 2 and all(p["la_err_m"] > 0 for p in result["probes"])

    rec = _rec(50_000.0, i0_v=gains, dark_v=dark, seed=22)
    path = write_mat_v5(tmp_path / "run.mat", rec)
    doc = _analyze(capsys, path, "--variable", "data", "--probe-x-m", _xflag(FAR), "--dark-counts", str(dark),
                   "--calibration", cal)
    probes = doc["probes"]
    assert len(probes) == 2
    for p in probes:
        assert p["mean_thickness_m"] == pytest.approx(rec["truth"]["mean_thickness_m"], rel=0.02)
        assert p["mean_thickness_err_m"] > 0
