"""The experiment planner: its design rules, its pilots, and a check that its plan keeps its promise."""

import math

import numpy as np
import pytest

from data_synth.theory_runs import planted_run
from granchute import theory
from granchute.campaign import load_campaign, run_campaign
from granchute.errors import OptionError, PhysicsDomainError
from granchute.planner import design_campaign, plan_experiment


@pytest.mark.parametrize("theta", [24.0, 26.0, 29.0])
def test_design_brackets_every_cutoff_and_keeps_probes_safe(theta):
    d = design_campaign("glass-beads", theta)
    Fc = theory.critical_froude()
    assert min(d["froude"]) > Fc and max(d["froude"]) < 2 * Fc
    for F in d["froude"]:
        st = theory.flow_state("glass-beads", theta, froude=F)
        fc = theory.cutoff_frequency_hz(st)
        f = np.array(d["frequency_hz"])
        assert np.sum(f < fc) >= 2 and np.sum(f > fc) >= 1, (F, fc, f)
        # the close pair is less than half a wavelength apart at the lowest frequency
        v = theory.dispersion(st, [f[0]]).phase_velocity_m_s[0]
        dx = d["probe_x_m"][1] - d["probe_x_m"][0]
        assert dx < 0.5 * v / f[0]
        # the far probe sees a linear wave: A exp(sigma_max x) < 0.05 h0
        smax = theory.dispersion(st, f).sigma_per_m.max()
        assert d["amplitude_mm"] * 1e-3 * math.exp(smax * d["probe_x_m"][-1]) <= 0.05 * st.h_m * 1.001


def test_plan_refuses_impossible_requests():
    with pytest.raises(PhysicsDomainError, match="theta_deg=20"):
        design_campaign("glass-beads", 20.0)
    with pytest.raises(OptionError, match="target_froude_err=-0.1"):
        plan_experiment("glass-beads", 26.0, target_froude_err=-0.1, experiment=planted_run, workers=1)


def test_planned_campaign_reaches_the_promised_precision(tmp_path):
    target = 0.02
    plan = plan_experiment("glass-beads", 24.0, target_froude_err=target, experiment=planted_run, workers=1)
    assert plan.predicted_froude_err <= target
    assert len(plan.pilots) == 2 and plan.total_litres > 0
    assert plan.total_litres == pytest.approx(sum(plan.litres_per_run) * len(plan.frequency_hz))
    res = run_campaign(load_campaign(plan.campaign(seed=99)), tmp_path / "check", experiment=planted_run,
                       workers=1, progress=False)
    ang = res.to_dict()["angles"][0]
    assert ang["critical_froude_err"] <= target
    assert abs(ang["critical_froude"] - 2 / 3) <= 2 * ang["critical_froude_err"] + 0.002
    assert "pilots of" in " ".join(plan.notes)


def test_plan_counts_the_material_a_run_consumes():
    plan = plan_experiment("glass-beads", 29.0, target_froude_err=0.01, experiment=planted_run, workers=1)
    h, u = plan.h_m[0], plan.velocity_m_s[0]
    assert plan.litres_per_run[0] == pytest.approx(h * u * 0.35 * (plan.duration_s + plan.settling_s) * 1e3)
    text = plan.campaign_toml()
    doc = __import__("tomllib").loads(text)
    assert doc["sweep"]["froude"] == plan.froude and doc["base"]["record"]["duration_s"] == plan.duration_s
    assert doc == plan.campaign()  # the written TOML reads back as the campaign document, number for number
    assert load_campaign(doc).runs()[0].scene["forcing"]["amplitude_mm"] == plan.amplitude_mm
