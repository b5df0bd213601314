"""``granchute fit-rheology``: JSON contract, text output, one-line errors and their exit statuses."""

from __future__ import annotations

import dataclasses
import json

import pandas as pd
import pytest

from granchute import theory
from granchute.cli import main
from granchute.materials import GLASS_BEADS


def _strict_json(text):
    def no_nan(tok):
        raise AssertionError(f"JSON holds {tok}")
    return json.loads(text, parse_constant=no_nan)


@pytest.fixture
def table(tmp_path):
    """Cutoffs of beads with nu planted at 1.4 and alpha 1.25 at 26 and 29 deg, 1 % errors, F to 0.002."""
    mat = dataclasses.replace(GLASS_BEADS, nu_factor=1.4)
    rows = []
    for th in (26.0, 29.0):
        for F in (1.0, 1.1, 1.2, 1.3):
            fc = theory.cutoff_frequency_hz(theory.flow_state(mat, th, froude=F, alpha=1.25))
            rows.append({"theta_deg": th, "froude": F, "froude_err": 0.002, "cutoff_hz": fc,
                         "cutoff_err_hz": 0.01 * fc})
    st = theory.flow_state(mat, 29.0, froude=1.2, alpha=1.25)
    rows.append({"theta_deg": 29.0, "froude": 1.2, "frequency_hz": 3.0,
                 "phase_velocity_m_s": float(theory.dispersion(st, [3.0]).phase_velocity_m_s[0]),
                 "phase_velocity_err_m_s": 0.005})
    p = tmp_path / "cutoffs.csv"
    pd.DataFrame(rows).to_csv(p, index=False)
    return p


def test_json_document(table, capsys):
    assert main(["fit-rheology", str(table), "--json"]) == 0
    d = _strict_json(capsys.readouterr().out)
    for key in ("parameters", "correlation", "chi2", "dof", "p_value_defaults", "profile", "warnings"):
        assert key in d
    assert d["parameters"]["nu_factor"]["value"] == pytest.approx(1.4, rel=1e-6)
    assert d["parameters"]["alpha"]["value"] == pytest.approx(1.25, rel=1e-6)
    assert d["parameters"]["alpha"]["err"] > 0
    assert d["dof"] == 9 - 2 and d["p_value_defaults"] < 1e-6
    assert d["correlation"]["alpha"]["nu_factor"] == pytest.approx(d["correlation"]["nu_factor"]["alpha"])


def test_fit_one_parameter_and_text_output(table, capsys):
    assert main(["fit-rheology", str(table), "--fit", "nu_factor"]) == 0
    cap = capsys.readouterr()
    assert "nu_factor" in cap.out and "alpha" not in cap.out.split("fitted")[1].split("\n")[0]
    assert "chi2" in cap.out
    assert "warning: chi2=" in cap.err  # alpha fixed at 1 misfits data planted at 1.25


def test_null_values_stay_null_in_json(tmp_path, capsys):
    p = tmp_path / "one.csv"
    p.write_text("theta_deg,froude,cutoff_hz,cutoff_err_hz\n29,1.02,7.0,0.5\n")
    assert main(["fit-rheology", str(p), "--json"]) == 0
    cap = capsys.readouterr()
    d = _strict_json(cap.out)
    assert d["parameters"]["nu_factor"]["value"] is None and d["p_value"] is None
    assert any("only a combination" in w for w in d["warnings"])
    assert "warning:" in cap.err


@pytest.mark.parametrize("argv_tail, status, match", [
    (["--fit", "nu,alpha"], 2, "not among"),
    (["--material", "quartz"], 1, "quartz"),
])
def test_bad_options(table, capsys, argv_tail, status, match):
    assert main(["fit-rheology", str(table), *argv_tail]) == status
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err


def test_empty_fit_list_is_a_usage_error(table, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["fit-rheology", str(table), "--fit", ","])
    assert exc.value.code == 2 and "name one or more" in capsys.readouterr().err


@pytest.mark.parametrize("content, match", [
    ("theta_deg,froude,cutoff_hz\n29,1.0,7\n", "no cutoff_err_hz"),
    ("theta_deg,froude,cutoff_hz,cutoff_err_hz\n19,1.0,7,0.5\n", "delta1"),
    ("", "not a readable CSV"),
])
def test_bad_tables_are_one_line_exit_1(tmp_path, capsys, content, match):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    assert main(["fit-rheology", str(p), "--fit", "nu_factor"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]


def test_missing_source_and_unfinished_campaign(tmp_path, capsys):
    assert main(["fit-rheology", str(tmp_path / "nothing")]) == 1
    assert "no such campaign OUTDIR" in capsys.readouterr().err
    assert main(["fit-rheology", str(tmp_path)]) == 1
    assert "no flows.csv" in capsys.readouterr().err


def test_inputs_are_not_modified(table, capsys):
    before = table.read_bytes()
    assert main(["fit-rheology", str(table), "--json"]) == 0
    capsys.readouterr()
    assert table.read_bytes() == before
