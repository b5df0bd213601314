"""The experiment planner: its design rules, its checks of light and noise, its pilots, and its promise."""

import math
import tomllib
import warnings

import numpy as np
import pytest

from data_synth.theory_runs import planted_run
from granchute import theory
from granchute.campaign import load_campaign, run_campaign
from granchute.errors import GranchuteWarning, OptionError, PhysicsDomainError
from granchute.planner import (
    NOISE_BAND_HZ,
    OUTLET_MARGIN_M,
    TargetUnreachableError,
    design_campaign,
    light_check,
    measure_noise_mm,
    plan_experiment,
)
from granchute.recording import Recording


@pytest.mark.parametrize("noise_mm", [0.0, 0.01])
def test_each_flow_gets_frequencies_around_its_own_cutoff_all_measurable_at_the_far_probe(noise_mm):
    d = design_campaign("glass-beads", 27.0, chute_length_m=2.0, noise_mm=noise_mm)
    x_far = d["probe_x_m"][-1]
    assert 0 < d["probe_x_m"][0] < d["probe_x_m"][1] < x_far <= 2.0 - OUTLET_MARGIN_M
    A = d["amplitude_mm"] * 1e-3
    band = NOISE_BAND_HZ[1] - NOISE_BAND_HZ[0]
    lab_floor = 10 * math.sqrt((noise_mm * 1e-3) ** 2 / band / d["record_s"])  # the lab's part alone
    cutoffs = []
    for F, grid, a_min in zip(d["froude"], d["frequency_hz"], d["detectable_amplitude_mm"], strict=True):
        st = theory.flow_state("glass-beads", 27.0, froude=F)
        fc = theory.cutoff_frequency_root_hz(st)  # the root of sigma, not the closed form the planner uses
        cutoffs.append(fc)
        f = np.asarray(grid)
        assert np.sum(f < fc) >= 2 and np.sum(f > fc) >= 2, (F, fc, f)
        assert a_min * 1e-3 >= lab_floor
        far = A * np.exp(theory.dispersion(st, f).sigma_per_m * x_far)
        assert np.all(far >= a_min * 1e-3), (F, far, a_min)
        smax = theory.dispersion(st, np.linspace(0.01, 1, 200) * fc).sigma_per_m.max()
        assert (A + 4 * noise_mm * 1e-3) * math.exp(smax * x_far) <= 0.05 * st.h_m * 1.01  # linear
        v = theory.dispersion(st, [f[0]]).phase_velocity_m_s[0]
        assert d["probe_x_m"][1] - d["probe_x_m"][0] < 0.5 * v / f[0]  # the close pair is unambiguous
    # every flow has its own grid: the slowest flow's cutoff is below the fastest flow's lowest frequencies
    assert d["frequency_hz"][0] != d["frequency_hz"][-1] and cutoffs[0] < cutoffs[-1]
    assert max(d["frequency_hz"][0]) < 2 * cutoffs[0]  # no 10 Hz at F = 0.75 (cutoff about 3.2 Hz)


def test_a_far_probe_of_the_lab_is_kept_and_its_undetectable_frequencies_dropped():
    d = design_campaign("glass-beads", 27.0, chute_length_m=2.0, probe_x_m=[0.1, 0.2, 1.9], noise_mm=0.01)
    assert d["probe_x_m"] == [0.1, 0.2, 1.9]
    for F, f, a_min in zip(d["froude"], d["frequency_hz"], d["detectable_amplitude_mm"], strict=True):
        st = theory.flow_state("glass-beads", 27.0, froude=F)
        assert np.all(0.05 * np.exp(theory.dispersion(st, f).sigma_per_m * 1.9) >= a_min)
        assert np.sum(np.array(f) > theory.cutoff_frequency_hz(st)) >= 2
    with pytest.raises(OptionError, match="beyond the chute"):
        design_campaign("glass-beads", 27.0, chute_length_m=1.0, probe_x_m=[0.1, 0.2, 1.5])


def test_light_check_warns_for_thick_layers_and_suggests_the_gain():
    la = 3.7e-3
    thick = light_check([1.0], [19e-3], la_m=la, amplitude_mm=0.05)
    t = math.exp(-19 / 3.7)
    assert thick.transmitted_fraction[0] == pytest.approx(t, rel=1e-12)
    lsb = 20.0 / 2**16
    assert thick.adc_steps[0] == pytest.approx(5.0 * t * 0.05e-3 / la / lsb, rel=1e-12)
    assert thick.adc_steps[0] < 10 and thick.notes and "gain" in thick.notes[0]
    # the suggested gain puts the layer at half the ADC range above dark: V0 g t = 0.5 (10 - 0.02)
    assert 5.0 * thick.gain_factor[0] * t == pytest.approx(0.5 * (10 - 0.02), rel=1e-12)
    thin = light_check([1.0], [4e-3], la_m=la, amplitude_mm=0.05)
    assert thin.gain_factor == [None] and not thin.notes


def test_the_lab_noise_is_measured_from_a_quiet_recording():
    fs, n, s_h, la = 1000.0, 200_000, 2e-5, 3.7e-3  # white delta-h, 0.02 mm rms per sample, 200 s
    rng = np.random.default_rng(3)
    dh = rng.normal(0, s_h, (2, n))
    counts = 20000.0 * np.exp(-(4e-3 + dh) / la)
    rec = Recording(intensity=counts, fs_hz=fs, probe_x_m=np.array([0.1, 0.5]), la_m=la, dark_counts=0.0)
    level, per_probe = measure_noise_mm(rec)
    expected = s_h * math.sqrt(2 * (NOISE_BAND_HZ[1] - NOISE_BAND_HZ[0]) / fs) * 1e3  # PSD 2 s^2/fs over the band
    assert len(per_probe) == 2 and level == max(per_probe)
    assert per_probe == pytest.approx([expected, expected], rel=0.05)


def test_plan_refuses_impossible_requests():
    with pytest.raises(PhysicsDomainError, match="theta_deg=20"):
        design_campaign("glass-beads", 20.0)
    for bad in ({"target_froude_err": -0.1}, {"chute_length_m": 0.0}, {"noise_mm": math.nan},
                {"plane_width_m": math.inf}):
        with pytest.raises(OptionError, match=next(iter(bad))):
            plan_experiment("glass-beads", 26.0, experiment=planted_run, workers=1, **bad)


def test_an_unreachable_target_raises_with_the_best_error_the_budget_allows():
    with pytest.raises(TargetUnreachableError) as exc:
        plan_experiment("glass-beads", 27.0, chute_length_m=2.0, target_froude_err=1e-4, experiment=planted_run,
                        workers=1, max_duration_s=60)
    e = exc.value
    msg = str(e)
    assert "\n" not in msg and "out of reach" in msg and f"{e.best_froude_err:.4f}" in msg
    assert e.best_froude_err > 1e-4 and e.plan.duration_s == 60
    assert e.best_froude_err == pytest.approx(e.plan.predicted_froude_err)


def test_planned_campaign_reaches_the_promised_precision(tmp_path):
    target = 0.01
    plan = plan_experiment("glass-beads", 27.0, chute_length_m=2.0, target_froude_err=target, experiment=planted_run,
                           workers=1)
    assert plan.predicted_froude_err <= target
    assert len(plan.pilots) == 2 and plan.total_litres > 0
    assert plan.total_litres == pytest.approx(sum(L * len(f) for L, f in zip(plan.litres_per_run, plan.frequency_hz,
                                                                              strict=True)))
    res = run_campaign(load_campaign(plan.campaign(seed=99)), tmp_path / "check", experiment=planted_run,
                       workers=1, progress=False)
    ang = res.to_dict()["angles"][0]
    assert ang["critical_froude_err"] <= target
    assert abs(ang["critical_froude"] - 2 / 3) <= 2 * ang["critical_froude_err"] + 0.002
    assert "pilots of" in " ".join(plan.notes) and "T^-" not in " ".join(plan.notes)


def test_plan_gives_the_discharge_and_writes_a_campaign_that_runs_as_it_is():
    with warnings.catch_warnings():
        warnings.simplefilter("error", GranchuteWarning)  # 27 deg: the light is enough, no warning
        plan = plan_experiment("glass-beads", 27.0, chute_length_m=2.0, noise_mm=0.005, experiment=planted_run,
                               workers=1)
    h, u = plan.h_m[0], plan.velocity_m_s[0]
    assert plan.discharge_m2_s[0] == pytest.approx(h * u, rel=1e-12)
    assert plan.discharge_l_s[0] == pytest.approx(h * u * 0.35 * 1e3, rel=1e-12)
    assert plan.litres_per_run[0] == pytest.approx(h * u * 0.35 * (plan.duration_s + plan.settling_s) * 1e3)
    doc = tomllib.loads(plan.campaign_toml())
    assert doc == plan.campaign()  # the written TOML reads back as the campaign document, number for number
    assert doc["sweep"]["frequency_hz"] == plan.frequency_hz and doc["base"]["forcing"]["noise_mm"] == 0.005
    runs = load_campaign(doc).runs()
    assert len(runs) == plan.n_runs
    for i, F in enumerate(plan.froude):
        assert sorted(r.frequency_hz for r in runs if r.froude == F) == sorted(plan.frequency_hz[i])
