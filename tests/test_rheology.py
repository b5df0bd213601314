"""granchute.rheology: the material's nu_factor, and the fit of nu_factor, alpha, beta to measured cutoffs.

Known answers: nu scales with nu_factor and f_c with nu_factor^-1/2 (the closed-form cutoff); planted
parameters in cutoffs made by the theory plus noise (Monte Carlo: the reported error matches the
scatter); planted rheologies in virtual campaigns (slow); the paper's own numbers at 29 deg.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings

import numpy as np
import pandas as pd
import pytest

from granchute import rheology, theory
from granchute.errors import DataQualityWarning, GranchuteError, OptionError, PhysicsDomainError
from granchute.materials import GLASS_BEADS, get_material, material_from_mapping

BEADS = GLASS_BEADS


def _beads(**kw):
    return dataclasses.replace(BEADS, **kw)


def _cutoff_obs(points, *, nu_factor=1.0, alpha=1.0, rel_err=0.01, froude_err=0.0, seed=None):
    """Cutoffs of the theory at (theta, F) with planted parameters; noise of rel_err (and froude_err) if seeded."""
    mat = _beads(nu_factor=nu_factor)
    rng = np.random.default_rng(seed) if seed is not None else None
    rows = []
    for th, F in points:
        fc = theory.cutoff_frequency_hz(theory.flow_state(mat, th, froude=F, alpha=alpha))
        err = rel_err * fc
        F_rep = F
        if rng is not None:
            fc = fc + err * rng.standard_normal()
            F_rep = F + froude_err * rng.standard_normal()
        rows.append({"theta_deg": th, "froude": F_rep, "cutoff_hz": fc, "cutoff_err_hz": err,
                     **({"froude_err": froude_err} if froude_err else {})})
    return rheology.observations_from_frame(pd.DataFrame(rows))


def _quiet(fn, *a, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataQualityWarning)
        return fn(*a, **kw)


# ============================================================================ nu_factor on the material
def test_nu_factor_defaults_to_one_and_scales_the_viscosity_and_the_cutoff():
    assert BEADS.nu_factor == 1.0
    nu1 = theory.viscosity_m32_s(BEADS, 29.0)
    assert theory.viscosity_m32_s(_beads(nu_factor=1.4), 29.0) == pytest.approx(1.4 * nu1, rel=1e-14)
    # f_c ~ sqrt(Re) ~ nu^-1/2 (the closed-form cutoff: k_c^2 proportional to Re)
    fc1 = theory.cutoff_frequency_hz(theory.flow_state(BEADS, 29.0, froude=1.02))
    fc2 = theory.cutoff_frequency_hz(theory.flow_state(_beads(nu_factor=2.0), 29.0, froude=1.02))
    assert fc2 == pytest.approx(fc1 / math.sqrt(2.0), rel=1e-12)
    assert round(fc1, 2) == 8.37  # Gray & Edwards' nu unchanged


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_nu_factor_must_be_positive_and_finite(bad):
    with pytest.raises(PhysicsDomainError, match="nu_factor"):
        _beads(nu_factor=bad)


def test_material_tables_and_scenes_accept_nu_factor(tmp_path):
    m = material_from_mapping({"base": "glass-beads", "nu_factor": 1.4})
    assert m.nu_factor == 1.4 and m.beta == BEADS.beta
    assert get_material(m.to_dict()).nu_factor == 1.4
    from granchute.chute.solver import Problem
    from granchute.scene import load_scene

    p = tmp_path / "s.toml"
    p.write_text('[flow]\ntheta_deg = 29.0\nfroude = 1.0\n[flow.material]\nbase = "glass-beads"\nnu_factor = 1.4\n'
                 "[forcing]\nfrequency_hz = 3.0\namplitude_mm = 0.05\n[probes]\nx_m = [0.06, 0.66]\n"
                 "[record]\nduration_s = 1.0\nfs_hz = 1000\n")
    scene = load_scene(p)
    assert scene.material.nu_factor == 1.4
    state = scene.flow_state()
    assert state.nu_m32_s == pytest.approx(1.4 * theory.viscosity_m32_s(BEADS, 29.0), rel=1e-14)
    # the virtual chute takes nu from the theory's state
    assert Problem.from_state(scene.material, state).nu_m32_s == state.nu_m32_s


# ============================================================================ the fit, on theory-made cutoffs
POINTS_2ANGLES = [(th, F) for th in (26.0, 29.0) for F in (1.0, 1.1, 1.2, 1.3)]


def test_fit_recovers_planted_parameters_without_noise():
    obs = _cutoff_obs(POINTS_2ANGLES, nu_factor=1.4, alpha=1.25)
    r = _quiet(rheology.fit_rheology, obs, fit=("nu_factor", "alpha"))
    assert r.values["nu_factor"] == pytest.approx(1.4, rel=1e-6)
    assert r.values["alpha"] == pytest.approx(1.25, rel=1e-6)
    assert r.chi2 < 1e-8 and r.dof == len(obs) - 2
    assert r.default_tests["nu_factor"]["p_value_default"] < 1e-6


def test_reported_errors_match_the_scatter_over_seeds():
    """50 noisy data sets (errors in f_c and in F): pulls of mean 0, width 1, ~68 % within 1 sigma."""
    truth = {"nu_factor": 1.4, "alpha": 1.25}
    pulls = {n: [] for n in truth}
    for seed in range(50):
        obs = _cutoff_obs(POINTS_2ANGLES, nu_factor=1.4, alpha=1.25, rel_err=0.02, froude_err=0.005, seed=seed)
        r = _quiet(rheology.fit_rheology, obs, fit=tuple(truth), profile_points=3)
        for n, v in truth.items():
            pulls[n].append((r.values[n] - v) / r.errors[n])
    for n in truth:
        p = np.asarray(pulls[n])
        assert abs(p.mean()) < 0.45, (n, p.mean())
        assert 0.7 < p.std(ddof=1) < 1.35, (n, p.std(ddof=1))
        assert 0.5 < np.mean(np.abs(p) < 1.0) < 0.86, (n, np.mean(np.abs(p) < 1.0))


def test_froude_errors_widen_the_cutoff_errors_through_dfc_dF():
    pts = [(29.0, 1.0), (29.0, 1.2)]
    plain = _quiet(rheology.fit_rheology, _cutoff_obs(pts, rel_err=0.01), fit=("nu_factor",))
    wide = _quiet(rheology.fit_rheology, _cutoff_obs(pts, rel_err=0.01, froude_err=0.02), fit=("nu_factor",))
    # effective variance: err^2 + (d f_c/d F)^2 err_F^2, d f_c/dF by central differences
    st = lambda F: theory.cutoff_frequency_hz(theory.flow_state(BEADS, 29.0, froude=F))  # noqa: E731
    for i, F in enumerate((1.0, 1.2)):
        d = (st(F + 1e-5) - st(F - 1e-5)) / 2e-5
        want = math.hypot(0.01 * st(F), d * 0.02)
        assert wide.data["total_err"].iloc[i] == pytest.approx(want, rel=1e-4)
    assert wide.errors["nu_factor"] > 1.5 * plain.errors["nu_factor"]


def test_profile_of_a_linear_like_parameter_gives_the_covariance_error():
    obs = _cutoff_obs(POINTS_2ANGLES, nu_factor=1.4, rel_err=0.01)
    r = _quiet(rheology.fit_rheology, obs, fit=("nu_factor",))
    lo, hi = r.profiles["nu_factor"].interval
    assert r.profiles["nu_factor"].constrained
    assert (hi - lo) / 2 == pytest.approx(r.errors["nu_factor"], rel=0.05)
    i = int(np.argmin(np.abs(r.profiles["nu_factor"].values - (r.values["nu_factor"] + 3 * r.errors["nu_factor"]))))
    assert r.profiles["nu_factor"].delta_chi2[i] == pytest.approx(9.0, rel=0.15)


# ============================================================================ degeneracy
def test_one_cutoff_cannot_fix_two_parameters():
    obs = _cutoff_obs([(29.0, 1.02)])
    with pytest.warns(DataQualityWarning, match="only a combination"):
        r = rheology.fit_rheology(obs, fit=("nu_factor", "alpha"))
    assert r.values == {"nu_factor": None, "alpha": None} and r.errors["alpha"] is None
    assert r.p_value is None


def test_cutoffs_fix_only_beta_over_nu_factor():
    obs = _cutoff_obs(POINTS_2ANGLES, nu_factor=1.4)
    with pytest.warns(DataQualityWarning, match="only a combination"):
        r = rheology.fit_rheology(obs, fit=("nu_factor", "beta"))
    assert r.values["nu_factor"] is None and r.values["beta"] is None


def test_alpha_and_nu_correlation_one_angle_two_angles_and_dispersion_rows():
    """For gamma = 0 a second angle at the same F leaves the correlation as it is; a wider F range
    lowers it, and v_phi rows break it."""
    Fs = (1.0, 1.05, 1.1)
    corr = {}
    for key, pts in {"29": [(29.0, F) for F in Fs], "26+29": [(th, F) for th in (26.0, 29.0) for F in Fs]}.items():
        with pytest.warns(DataQualityWarning, match="nearly degenerate"):
            r = rheology.fit_rheology(_cutoff_obs(pts, alpha=1.1), fit=("nu_factor", "alpha"), profile_points=3)
        corr[key] = r.correlation[0, 1]
    assert abs(corr["29"]) > 0.99
    assert corr["26+29"] == pytest.approx(corr["29"], abs=1e-6)
    wide = _quiet(rheology.fit_rheology, _cutoff_obs([(29.0, F) for F in (0.85, 0.95, 1.05, 1.15)], alpha=1.1),
                  fit=("nu_factor", "alpha"), profile_points=3)
    assert abs(wide.correlation[0, 1]) < abs(corr["29"]) - 0.03
    obs = _cutoff_obs([(29.0, F) for F in Fs], alpha=1.1)
    rows = obs.table.iloc[[0]].assign(kind="phase_velocity", frequency_hz=3.0, value=0.0, err=0.001)
    st = theory.flow_state(BEADS, 29.0, froude=Fs[0], alpha=1.1)
    rows["value"] = theory.dispersion(st, [3.0]).phase_velocity_m_s[0]
    both = rheology.Observations(table=pd.concat([obs.table, rows], ignore_index=True))
    r = _quiet(rheology.fit_rheology, both, fit=("nu_factor", "alpha"), profile_points=3)
    assert abs(r.correlation[0, 1]) < 0.9
    assert r.values["alpha"] == pytest.approx(1.1, rel=1e-5)


# ============================================================================ the paper's own numbers
def test_paper_state_gives_the_defaults_numbers_quoted_for_it():
    """At h = 5.3 mm, u = 21.7 cm/s: f_c = 8.34 Hz and sigma = 0.0127/0.0090/0.0042 cm^-1 at 2/5/7 Hz."""
    obs = rheology.paper_29deg()
    r = _quiet(rheology.fit_rheology, obs, fit=("nu_factor",), fixed={"nu_factor": 1.0})
    st = theory.flow_state(BEADS, 29.0, h_m=5.3e-3, u_m_s=0.217)
    assert round(theory.cutoff_frequency_hz(st), 2) == 8.34
    assert np.round(theory.dispersion(st, [2.0, 5.0, 7.0]).sigma_per_m / 100, 4).tolist() == [0.0127, 0.0090, 0.0042]
    assert len(obs) == 6 and set(obs.table["kind"]) == set(rheology.KINDS)
    assert r.chi2_defaults > 0


def test_paper_cutoff_alone_fixes_nu_factor_in_closed_form():
    """One cutoff and one parameter: f_c ~ nu^-1/2, so nu_factor = (f_c(1)/7 Hz)^2 and err = 2 nu err_f/f."""
    obs = rheology.paper_29deg(kinds=("cutoff",))
    with pytest.warns(DataQualityWarning, match="no test of the fit"):
        r = rheology.fit_rheology(obs, fit=("nu_factor",))
    fc1 = theory.cutoff_frequency_hz(theory.flow_state(BEADS, 29.0, h_m=5.3e-3, u_m_s=0.217))
    nu = (fc1 / 7.0) ** 2
    assert r.values["nu_factor"] == pytest.approx(nu, rel=1e-6)
    total = r.data["total_err"].iloc[0]
    assert 0.5 < total < 0.52  # the flow's h, u errors add a little to the 0.5 Hz
    assert r.errors["nu_factor"] == pytest.approx(2 * nu * total / 7.0, rel=1e-3)


def test_paper_all_rows_nu_fit():
    r = _quiet(rheology.fit_rheology, rheology.paper_29deg(), fit=("nu_factor",))
    nu, err = r.values["nu_factor"], r.errors["nu_factor"]
    assert 1.0 < nu < 2.0 and 0.05 < err < 0.5
    assert r.p_value is not None and r.p_value > 0.01  # one nu describes f_c, sigma and v_phi within errors


# ============================================================================ results and bad input
def test_result_dict_and_frame():
    r = _quiet(rheology.fit_rheology, _cutoff_obs(POINTS_2ANGLES, nu_factor=1.2, alpha=1.2),
               fit=("nu_factor", "alpha"), profile_points=5)
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert set(d["parameters"]) == {"nu_factor", "alpha"}
    assert {"value", "err", "default", "p_value_default"} <= set(d["parameters"]["alpha"])
    assert d["correlation"]["nu_factor"]["alpha"] == pytest.approx(r.correlation[0, 1])
    assert len(d["profile"]["alpha"]["values"]) == 5
    f = r.to_frame()
    assert f["parameter"].tolist() == ["nu_factor", "alpha"] and f["constrained"].all()
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.chi2 = 0.0  # type: ignore[misc]


@pytest.mark.parametrize("kw, match", [({"fit": ("nu",)}, "nu_factor"), ({"fit": ()}, "choose"),
                                       ({"profile_points": 2}, "profile_points"),
                                       ({"fixed": {"gamma": 0.1}}, "unknown")])
def test_bad_options(kw, match):
    with pytest.raises(OptionError, match=match):
        rheology.fit_rheology(_cutoff_obs([(29.0, 1.0), (29.0, 1.1)]), **kw)


@pytest.mark.parametrize("table, match", [
    ({"theta_deg": [29.0], "froude": [1.0], "cutoff_hz": [7.0]}, "no cutoff_err_hz"),
    ({"theta_deg": [29.0], "froude": [1.0], "cutoff_hz": [7.0], "cutoff_err_hz": [0.0]}, "error"),
    ({"theta_deg": [29.0], "cutoff_hz": [7.0], "cutoff_err_hz": [0.5]}, "neither froude"),
    ({"theta_deg": [29.0], "froude": [1.0], "cutof_hz": [7.0]}, "unknown columns"),
    ({"theta_deg": [29.0], "froude": [1.0], "sigma_per_m": [1.0], "sigma_err_per_m": [0.1]}, "frequency"),
    ({"theta_deg": [29.0], "froude": [1.0]}, "no cutoff_hz"),
    ({"theta_deg": ["x"], "froude": [1.0], "cutoff_hz": [7.0], "cutoff_err_hz": [0.5]}, "not a number"),
])
def test_bad_tables_name_the_row_and_the_way_out(table, match):
    with pytest.raises(GranchuteError, match=match):
        rheology.observations_from_frame(pd.DataFrame(table))


def test_campaign_outdir_reader(tmp_path):
    out = tmp_path / "camp"
    out.mkdir()
    (out / "campaign.json").write_text(json.dumps(
        {"base": {"flow": {"material": {"base": "glass-beads", "nu_factor": 1.4}}}}))
    mat = _beads(nu_factor=1.4)
    rows = []
    for F in (0.85, 1.05, 0.5):
        st = theory.flow_state(mat, 29.0, froude=F)
        fc = theory.cutoff_frequency_hz(st)
        rows.append({"theta_deg": 29.0, "froude": F, "h_m": st.h_m, "cutoff_frequency_hz": fc,
                     "cutoff_frequency_err_hz": None if fc is None else 0.01,
                     "cutoff_reason": None if fc else "no sign change"})
    pd.DataFrame(rows).to_csv(out / "flows.csv", index=False)
    obs = rheology.read_sources([out])
    assert len(obs) == 2 and obs.material is not None and obs.material.nu_factor == 1.4
    assert "without a measured cutoff" in obs.notes[0]
    r = _quiet(rheology.fit_rheology, obs, fit=("nu_factor",))
    assert r.values["nu_factor"] == pytest.approx(1.4, rel=1e-6)
    with pytest.raises(PhysicsDomainError, match="no flows.csv"):
        rheology.read_campaign_cutoffs(tmp_path)


# ============================================================================ virtual campaigns (slow)
@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    pytest.importorskip("numba", reason="the virtual campaigns run the numba stepper; install granchute[fast]")
    from granchute.campaign import run_campaign
    from tests.conftest import ROOT

    out = {}
    for name in ("nu1.4", "nu1", "alpha1.25"):
        d = tmp_path_factory.mktemp(name) / "out"
        run_campaign(ROOT / "data_synth" / "campaigns" / f"rheology-{name}.toml", d, workers=2, progress=False)
        out[name] = d
    return out


def _angle(obs, theta):
    t = obs.table[obs.table["theta_deg"] == theta].reset_index(drop=True)
    return rheology.Observations(table=t, material=obs.material)


@pytest.mark.slow
@pytest.mark.parametrize("theta", [26.0, 29.0])
def test_virtual_campaign_planted_nu_is_recovered(campaigns, theta):
    obs = _angle(rheology.read_sources([campaigns["nu1.4"]]), theta)
    r = _quiet(rheology.fit_rheology, obs, fit=("nu_factor",))
    nu, err = r.values["nu_factor"], r.errors["nu_factor"]
    assert abs(nu - 1.4) < 0.05 * 1.4 and abs(nu - 1.4) < 2 * err, (nu, err)


@pytest.mark.slow
def test_virtual_campaign_nu_and_alpha_on_two_angles(campaigns):
    r = _quiet(rheology.fit_rheology, rheology.read_sources([campaigns["nu1.4"]]), fit=("nu_factor", "alpha"))
    assert abs(r.values["nu_factor"] - 1.4) < 2 * r.errors["nu_factor"]
    assert abs(r.values["nu_factor"] - 1.4) < 0.05 * 1.4


@pytest.mark.slow
def test_virtual_campaign_default_nu_is_consistent_with_one(campaigns):
    r = _quiet(rheology.fit_rheology, rheology.read_sources([campaigns["nu1"]]), fit=("nu_factor",))
    assert abs(r.values["nu_factor"] - 1.0) < 2 * r.errors["nu_factor"]
    assert r.default_tests["nu_factor"]["p_value_default"] > 0.05


@pytest.mark.slow
def test_virtual_campaign_planted_alpha_on_two_angles(campaigns):
    r = _quiet(rheology.fit_rheology, rheology.read_sources([campaigns["alpha1.25"]]), fit=("nu_factor", "alpha"))
    assert abs(r.values["alpha"] - 1.25) < 2 * r.errors["alpha"], (r.values, r.errors)
    assert abs(r.values["nu_factor"] - 1.0) < 2 * r.errors["nu_factor"]
