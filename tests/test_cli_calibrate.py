"""``granchute calibrate`` and ``analyze --calibration``: CALIBRATION.toml from a table or from layer
recordings, and the mean thickness of each probe from the mean light of a recording."""

import json

import numpy as np
import pytest

from granchute.calibration import load_calibration
from granchute.cli import main
from granchute.recording import Recording, write_recording
from tests._chain_synth import dh_signals
from tests.test_calibration import FS, LA_TRUE, V0, static_layer, write_table

DARK_V = 0.05


def _run(capsys, *argv):
    status = main(list(argv))
    out = capsys.readouterr()
    return status, out.out, out.err


def test_table_round_trip(tmp_path, capsys):
    table = write_table(tmp_path / "table.csv", np.random.default_rng(4))
    status, out, _ = _run(capsys, "calibrate", str(table), "-o", str(tmp_path / "cal.toml"), "--json")
    assert status == 0
    doc = json.loads(out)
    assert load_calibration(tmp_path / "cal.toml").to_dict() == doc
    assert abs(doc["la_m"] / LA_TRUE - 1) < 0.01 and len(doc["probes"]) == 2 and doc["unit"] == "V"
    # an existing output is kept unless --force
    status, _, err = _run(capsys, "calibrate", str(table), "-o", str(tmp_path / "cal.toml"))
    assert status == 1 and "--force" in err and len(err.strip().splitlines()) == 1
    status, out, _ = _run(capsys, "calibrate", str(table), "-o", str(tmp_path / "cal.toml"), "--force")
    assert status == 0 and "L_a = 3." in out and "wrote" in out


@pytest.mark.parametrize(("content", "message"), [
    ("thickness,p0\n1,2\n", "no column 'h_mm'"),
    ("h_mm,p0\n2,1.0\n4,0.5\n", "need at least 3"),
    ("h_mm,p0\n2,1.0\n4,0.5\n6,-0.1\n", "not positive after the dark subtraction"),
])
def test_bad_tables_exit_1_with_one_line(tmp_path, capsys, content, message):
    (tmp_path / "t.csv").write_text(content)
    status, out, err = _run(capsys, "calibrate", str(tmp_path / "t.csv"), "-o", str(tmp_path / "cal.toml"))
    assert status == 1 and out == "" and message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "cal.toml").exists()


def _flowing_recording(path, *, h0_m=3e-3, seed=7):
    """Float volts through I = V0 exp(-(h0 + δh(t))/L_a) + dark + noise, at three probes."""
    x = np.array([0.06, 0.16, 0.36])
    dh, _truth = dh_signals(x, fs=FS, duration=20.0, seed=seed)
    rng = np.random.default_rng(seed + 1)
    v0 = np.array([*V0, 1.6])[:, None]
    volts = DARK_V + v0 * np.exp(-(h0_m + dh) / LA_TRUE) + 0.003 * rng.standard_normal(dh.shape)
    rec = Recording(intensity=volts.astype(np.float32), fs_hz=FS, probe_x_m=x, forcing_hz=5.0)
    write_recording(rec, path)
    return float(h0_m + dh.mean())


def test_calibrated_analysis_gives_the_mean_thickness_within_2_percent(tmp_path, capsys):
    rng = np.random.default_rng(21)
    heights_mm = [2.0, 3.5, 5.0, 6.5, 8.0]
    layers = [str(static_layer(tmp_path / f"layer{k}.npz", h * 1e-3, rng, i0=(*V0, 1.6), dark=DARK_V))
              for k, h in enumerate(heights_mm)]
    cal = tmp_path / "cal.toml"
    status, out, err = _run(capsys, "calibrate", *layers, "--thickness-mm", ",".join(map(str, heights_mm)),
                            "-o", str(cal), "--dark-counts", str(DARK_V), "--json")
    assert status == 0, err
    doc = json.loads(out)
    assert abs(doc["la_m"] / LA_TRUE - 1) < 0.01
    h_true = _flowing_recording(tmp_path / "run.npz")
    status, out, err = _run(capsys, "analyze", str(tmp_path / "run.npz"), "--calibration", str(cal),
                            "--dark-counts", str(DARK_V), "--json")
    assert status == 0, err
    result = json.loads(out)
    assert len(result["probes"]) == 3
    for p in result["probes"]:
        assert abs(p["mean_thickness_m"] / h_true - 1) < 0.02
        assert 0 < p["mean_thickness_err_m"] < 0.02 * h_true
        assert p["amplitude_m"][0] is not None  # L_a came from the calibration
    # the calibration's L_a sets the amplitudes: the same analysis with --la-mm of that L_a agrees
    status, out2, _ = _run(capsys, "analyze", str(tmp_path / "run.npz"), "--la-mm", str(doc["la_m"] * 1e3),
                           "--dark-counts", str(DARK_V), "--json")
    assert status == 0
    assert json.loads(out2)["dispersion"] == result["dispersion"]
    # a calibration of another bench (two probes) is refused in one line
    table = write_table(tmp_path / "two.csv", np.random.default_rng(5))
    assert _run(capsys, "calibrate", str(table), "-o", str(tmp_path / "two.toml"))[0] == 0
    status, out, err = _run(capsys, "analyze", str(tmp_path / "run.npz"), "--calibration",
                            str(tmp_path / "two.toml"), "--json")
    assert status == 1 and out == "" and "calibrates 2 probes" in err and len(err.strip().splitlines()) == 1


def test_recordings_need_their_thicknesses(tmp_path, capsys):
    rng = np.random.default_rng(2)
    layers = [str(static_layer(tmp_path / f"l{k}.npz", h, rng)) for k, h in enumerate((2e-3, 4e-3, 6e-3))]
    status, _, err = _run(capsys, "calibrate", *layers, "-o", str(tmp_path / "c.toml"))
    assert status == 2 and "--thickness-mm" in err
    status, _, err = _run(capsys, "calibrate", *layers, "--thickness-mm", "2,4", "-o", str(tmp_path / "c.toml"),
                          "--dark-counts", "0.05")
    assert status == 1 and "3 recordings but 2 thicknesses" in err and len(err.strip().splitlines()) == 1
