"""`granchute theory`: the JSON document of docs/cli.md, exit codes and one-line errors."""

import json
import subprocess
import sys

import pytest

from granchute.cli import main


def _run(*args):
    return subprocess.run([sys.executable, "-m", "granchute", *args], capture_output=True, text=True, timeout=120)


def test_theory_json_contract(capsys):
    assert main(["theory", "--material", "glass-beads", "--theta-deg", "29", "--froude", "1.02", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("critical_froude", "critical_thickness_m", "cutoff_frequency_hz", "kinematic_wave_speed_m_s",
                "gravity_wave_speed_m_s", "dispersion"):
        assert key in out
    assert out["cutoff_frequency_hz"] == pytest.approx(8.37, abs=0.005)
    assert out["critical_froude"] == pytest.approx(2 / 3)
    freqs = [row["frequency_hz"] for row in out["dispersion"]]
    assert freqs[0] == 0.5 and freqs[-1] == 20.0 and len(freqs) == 40


def test_theory_json_is_the_library_summary(capsys):
    from granchute import theory

    assert main(["theory", "--material", "sand", "--theta-deg", "34", "--froude", "0.8", "--convention",
                 "gray-edwards", "--frequencies-hz", "1,3", "--json"]) == 0
    state = theory.flow_state("sand", 34.0, froude=0.8, convention="gray-edwards")
    doc = theory.stability_summary(state, [1.0, 3.0], convention="gray-edwards").to_dict()
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(doc))
    assert doc["velocity_convention"] == "gray-edwards" and doc["material"] == "sand"


def test_theory_inviscid_and_stable_have_null_cutoff(capsys):
    main(["theory", "--theta-deg", "29", "--froude", "1.02", "--model", "inviscid", "--json"])
    assert json.loads(capsys.readouterr().out)["cutoff_frequency_hz"] is None
    main(["theory", "--theta-deg", "29", "--froude", "0.5", "--json", "--frequencies-hz", "1,2"])
    out = json.loads(capsys.readouterr().out)
    assert out["cutoff_frequency_hz"] is None and len(out["dispersion"]) == 2


def test_theory_measured_base_state(capsys):
    main(["theory", "--theta-deg", "29", "--h-mm", "5.3", "--velocity-m-s", "0.217", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert out["froude"] == pytest.approx(1.02, abs=0.01) and out["h_m"] == pytest.approx(5.3e-3)


def test_theory_table_is_readable(capsys):
    assert main(["theory", "--theta-deg", "29", "--froude", "1.02", "--frequencies-hz", "1,2"]) == 0
    text = capsys.readouterr().out
    assert "f_c = 8.3725 Hz" in text and "sigma_per_m" in text


@pytest.mark.parametrize("args,pattern", [
    (["--theta-deg", "19", "--froude", "1"], "theta_deg=19 is at or below delta1=20.90"),
    (["--theta-deg", "29", "--froude", "1", "--alpha", "0.5"], "alpha=0.5 must be >= 1"),
    (["--theta-deg", "29", "--froude", "-1"], "froude=-1.0 must be positive"),
    (["--theta-deg", "29", "--h-mm", "0.2"], "h_m=0.0002 is at or below the thinnest flowing layer"),
    (["--theta-deg", "29", "--froude", "1", "--frequencies-hz", "1,-2"], "frequency_hz=-2 is negative"),
])
def test_bad_input_exits_1_with_one_line(args, pattern):
    p = _run("theory", *args)
    assert p.returncode == 1
    assert "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert pattern in p.stderr


def test_usage_error_exits_2():
    assert _run("theory", "--froude", "1").returncode == 2
