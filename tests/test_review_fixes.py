"""Regression tests for faults a code review found: each failed before its fix."""

import subprocess
import sys

import pytest

from data_synth.theory_runs import planted_run
from granchute import theory
from granchute.campaign import load_campaign, run_campaign
from granchute.errors import SceneError
from granchute.materials import SAND, material_from_mapping
from granchute.planner import plan_experiment
from granchute.threshold import extrapolate_threshold

BASE = {"flow": {"material": "glass-beads", "model": "viscous"}, "forcing": {"amplitude_mm": 0.02},
        "probes": {"x_m": [0.06, 0.16, 0.66]}, "record": {"duration_s": 1.0, "fs_hz": 100000, "seed": 1}}


def test_a_bad_base_scene_is_refused_before_the_outdir_is_written(tmp_path):
    doc = {"base": {**BASE, "flow": {"material": "glass-beads", "modle": "viscous"}},
           "sweep": {"theta_deg": [29.0], "froude": [1.0], "frequency_hz": [2.0]}}
    with pytest.raises(SceneError, match="run 0"):
        run_campaign(load_campaign(doc), tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()  # fixing the TOML and re-running is then allowed


def test_non_finite_values_in_a_campaign_are_refused():
    doc = {"base": {**BASE, "forcing": {"amplitude_mm": float("nan")}},
           "sweep": {"theta_deg": [29.0], "froude": [1.0], "frequency_hz": [2.0]}}
    with pytest.raises(SceneError, match=r"base.forcing.amplitude_mm = nan"):
        load_campaign(doc)


@pytest.mark.parametrize("convention", ["paper", "gray-edwards"])
def test_critical_froude_follows_the_velocity_law_convention(convention):
    Fc = theory.critical_froude(gamma=SAND.gamma, theta_deg=34.0, convention=convention)
    above = theory.flow_state(SAND, 34.0, froude=1.01 * Fc, convention=convention)
    below = theory.flow_state(SAND, 34.0, froude=0.99 * Fc, convention=convention)
    assert above.unstable and not below.unstable


def test_truncation_error_needs_a_degree_of_freedom():
    F = [0.8, 0.95, 1.1]
    fc = [theory.cutoff_frequency_hz(theory.flow_state("glass-beads", 29.0, froude=f)) for f in F]
    thr = extrapolate_threshold(29.0, F, [2e-3, 2.5e-3, 3e-3], fc, [0.01, 0.01, 0.01])
    assert thr.critical_froude_sys_err is None
    assert any("fewer than 4 flows" in w for w in thr.warnings)


def test_a_cutoff_without_an_error_is_named_not_called_stable():
    F = [0.8, 0.9, 1.0, 1.1]
    fc = [theory.cutoff_frequency_hz(theory.flow_state("glass-beads", 29.0, froude=f)) for f in F]
    thr = extrapolate_threshold(29.0, F, [2e-3, 2.3e-3, 2.6e-3, 3e-3], fc, [0.01, None, 0.01, 0.01])
    assert any("have a cutoff but no determined error" in w for w in thr.warnings)
    assert not any("no measured cutoff" in w for w in thr.warnings)


def test_usage_errors_exit_2():
    for args in (["theory", "--theta-deg", "29", "--froude", "1", "--velocity-m-s", "0.2"],
                 ["analyze", "x.npz", "--harmonics", "0"]):
        p = subprocess.run([sys.executable, "-m", "granchute", *args], capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, (args, p.stderr)
        assert "Traceback" not in p.stderr


def test_planner_writes_a_user_material_into_its_campaign():
    mat = material_from_mapping({"base": "glass-beads", "name": "my-beads", "beta": 0.14})
    plan = plan_experiment(mat, 29.0, target_froude_err=0.05, experiment=planted_run, workers=1)
    assert isinstance(plan.material, dict) and plan.material["beta"] == 0.14
    import tomllib

    doc = tomllib.loads(plan.campaign_toml())
    assert doc["base"]["flow"]["material"]["name"] == "my-beads"
