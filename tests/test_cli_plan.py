"""`granchute plan`: the JSON document of docs/cli.md, the lab profile, the noise file, exit codes and messages."""

import json
import math
import tomllib

import numpy as np
import pytest

import granchute.campaign
from data_synth.theory_runs import planted_run
from granchute.cli import main
from granchute.planner import NOISE_BAND_HZ
from granchute.recording import Recording, write_recording


@pytest.fixture
def fast_pilots(monkeypatch):
    """The pilots' experiment: the theory plus calibrated noise (the campaign machinery, not the physics)."""
    monkeypatch.setattr(granchute.campaign, "run_experiment", planted_run)


def test_plan_json_contract_with_a_lab_profile(tmp_path, capsys, fast_pilots):
    lab = tmp_path / "lab.toml"
    lab.write_text('material = "glass-beads"\nchute_length_m = 1.8\nprobe_x_m = [0.08, 0.18, 1.6]\n')
    out = tmp_path / "c.toml"
    assert main(["plan", "--theta-deg", "27", "--target-froude-err", "0.01", "--noise-mm", "0.005",
                 "--lab", str(lab), "--workers", "1", "-o", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("froude", "h_m", "velocity_m_s", "discharge_m2_s", "frequency_hz", "probe_x_m", "duration_s",
                "transmitted_fraction", "predicted_froude_err", "total_litres", "notes"):
        assert key in doc, key
    n = len(doc["froude"])
    assert all(len(doc[k]) == n for k in ("h_m", "discharge_m2_s", "frequency_hz", "transmitted_fraction"))
    assert all(isinstance(f, list) and len(f) >= 4 for f in doc["frequency_hz"])
    assert doc["probe_x_m"] == [0.08, 0.18, 1.6] and doc["chute_length_m"] == 1.8
    assert doc["discharge_m2_s"][0] == pytest.approx(doc["h_m"][0] * doc["velocity_m_s"][0], rel=1e-12)
    assert all(math.exp(-h / 3.7e-3) == pytest.approx(t, rel=1e-9)  # 7.40 d with d = 0.5 mm
               for h, t in zip(doc["h_m"], doc["transmitted_fraction"], strict=True))
    campaign = tomllib.loads(out.read_text())
    assert campaign["sweep"]["frequency_hz"] == doc["frequency_hz"]
    assert len(granchute.campaign.load_campaign(campaign).runs()) == sum(len(f) for f in doc["frequency_hz"])


def test_unreachable_target_is_exit_1_with_one_line(capsys, fast_pilots):
    assert main(["plan", "--theta-deg", "27", "--chute-length-m", "2", "--target-froude-err", "0.0001",
                 "--max-duration-s", "60", "--workers", "1", "--json"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "out of reach" in err[0] and "best" in err[0]


def test_24_deg_warns_about_the_light(capsys, fast_pilots):
    assert main(["plan", "--theta-deg", "24", "--target-froude-err", "0.05", "--workers", "1"]) == 0
    cap = capsys.readouterr()
    assert "warning: light:" in cap.err and "gain" in cap.err
    assert "T^-" not in cap.out  # the error model is told in words


@pytest.mark.parametrize(("flag", "value"), [("--target-froude-err", "0"), ("--chute-length-m", "-1"),
                                             ("--noise-mm", "nan"), ("--plane-width-cm", "inf"),
                                             ("--amplitude-mm", "0"), ("--theta-deg", "nan"),
                                             ("--max-duration-s", "-5")])
def test_bad_numbers_are_usage_errors_naming_the_flag(capsys, flag, value):
    args = ["plan", "--theta-deg", "27", flag, value] if flag != "--theta-deg" else ["plan", flag, value]
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    assert flag in capsys.readouterr().err


def test_noise_file_and_noise_mm_exclude_each_other(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["plan", "--theta-deg", "27", "--noise-mm", "0.01", "--noise-file", "x.npz"])
    assert exc.value.code == 2


def test_the_noise_of_a_quiet_recording_reaches_the_plan(tmp_path, capsys, fast_pilots):
    fs, n, s_h, la = 1000.0, 100_000, 3e-5, 3.7e-3  # white delta-h of 0.03 mm rms per sample
    dh = np.random.default_rng(5).normal(0, s_h, (2, n))
    rec = Recording(intensity=np.round(20000.0 * np.exp(-(4e-3 + dh) / la)).astype(np.int16), fs_hz=fs,
                    probe_x_m=np.array([0.1, 0.5]), la_m=la, dark_counts=0.0)
    path = tmp_path / "quiet.npz"
    write_recording(rec, path)
    assert main(["plan", "--theta-deg", "27", "--chute-length-m", "2", "--noise-file", str(path),
                 "--workers", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    expected_mm = s_h * math.sqrt(2 * (NOISE_BAND_HZ[1] - NOISE_BAND_HZ[0]) / fs) * 1e3
    assert doc["noise_mm"] == pytest.approx(expected_mm, rel=0.05)
    assert "quiet.npz" in doc["notes"][0]
