"""The campaign's linearity check: every point again at a second forcing amplitude, nonlinear points marked.

Known answers: a run table with planted shifts (marked iff the shift exceeds 3 combined errors), and
a virtual 29 deg glass-beads campaign whose air-jet forcing at 0.05 mm drives the 1-2 Hz points
nonlinear (measured sigma 0.2-0.4 1/m above the linear theory) while half that amplitude stays linear.
"""

import numpy as np
import pandas as pd
import pytest

from granchute import materials, theory
from granchute.campaign import fundamental_rows, load_campaign, run_campaign, thresholds_from_flows
from granchute.campaign._reduce import flows_frame
from granchute.errors import SceneError

BASE = {"flow": {"material": "glass-beads", "model": "viscous"}, "forcing": {"amplitude_mm": 0.05},
        "probes": {"x_m": [0.06, 0.16, 0.66]}, "record": {"duration_s": 4.0, "fs_hz": 100000, "seed": 1}}
DOC = {"base": BASE, "linearity": {"amplitude_factor": 0.5},
       "sweep": {"theta_deg": [29.0], "froude": [0.85, 0.95, 1.05], "frequency_hz": [1.0, 2.0, 5.0, 6.0, 8.0, 10.0]}}


def _table(shifts, errs):
    """Two runs per point (base, repeat), one flow, planted sigma shifts."""
    rows = []
    n = len(shifts)
    for rep in (0, 1):
        for i, (d, e) in enumerate(zip(shifts, errs, strict=True)):
            rows.append({"run": rep * n + i, "theta_deg": 29.0, "sweep_froude": 1.0, "sweep_h_mm": np.nan,
                         "frequency_hz_forcing": float(i + 1), "frequency_hz": float(i + 1), "harmonic": 1,
                         "method": "fit", "sigma_per_m": 1.0 + rep * d, "sigma_err_per_m": e / np.sqrt(2),
                         "froude": 1.0, "h_m": 3e-3})
    return pd.DataFrame(rows)


def test_points_are_nonlinear_exactly_when_sigma_moves_by_more_than_three_errors():
    fund = fundamental_rows(_table([0.0, 0.029, 0.031, -0.05, 0.5], [0.01] * 5)).sort_values("frequency_hz")
    assert list(fund["run"]) == [0, 1, 2, 3, 4]  # the base amplitude's runs only
    assert list(fund["linearity"]) == ["linear", "linear", "nonlinear", "nonlinear", "nonlinear"]
    assert fund["sigma_amplitude_shift_per_m"].to_numpy() == pytest.approx([0.0, 0.029, 0.031, -0.05, 0.5])
    assert fund["sigma_amplitude_shift_err_per_m"].to_numpy() == pytest.approx([0.01] * 5)


def test_without_a_linearity_check_nothing_is_marked_and_nothing_left_out():
    runs = _table([0.0, 0.5], [0.01, 0.01])
    runs = runs[runs["run"] < 2]
    fund = fundamental_rows(runs)
    assert fund["linearity"].isna().all() and len(fund) == 2
    assert "n_nonlinear" not in flows_frame(runs).columns


def test_linearity_table_is_checked():
    for bad in ({"amplitude_factor": 0.0}, {"amplitude_factor": 0.5, "second_amplitude_mm": 0.1},
                {"factor": 2.0}, {"amplitude_factor": "half"}):
        with pytest.raises(SceneError, match="linearity"):
            load_campaign({**DOC, "linearity": bad})
    with pytest.raises(SceneError, match="base amplitude"):
        load_campaign({**DOC, "linearity": {"second_amplitude_mm": 0.05}}).runs()
    with pytest.raises(SceneError, match="twice"):
        load_campaign({**DOC, "sweep": {**DOC["sweep"], "frequency_hz": [1.0, 1.0]}})


def test_repeats_follow_the_sweep_and_leave_its_runs_unchanged():
    plain = load_campaign({k: v for k, v in DOC.items() if k != "linearity"})
    checked = load_campaign(DOC)
    assert "linearity" not in plain.to_dict()
    a, b = plain.runs(), checked.runs()
    assert len(b) == 2 * len(a)
    assert [(s.index, s.seed, s.scene) for s in a] == [(s.index, s.seed, s.scene) for s in b[:len(a)]]
    rep = b[len(a):]
    assert all(s.linearity_repeat for s in rep)
    assert [s.scene["forcing"]["amplitude_mm"] for s in rep] == pytest.approx([0.025] * len(rep))
    assert len({s.seed for s in b}) == len(b)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("lin") / "o"
    return run_campaign(load_campaign(DOC), out, workers=1, progress=False)


def test_the_low_frequency_excess_is_marked_nonlinear_and_the_threshold_does_not_need_it(campaign):
    fund = fundamental_rows(campaign.runs)
    mat = materials.get_material("glass-beads")
    fund["theory"] = [float(theory.dispersion(theory.flow_state(mat, 29.0, froude=F), [f]).sigma_per_m[0])
                      for F, f in zip(fund["froude"], fund["frequency_hz"], strict=True)]
    excess = fund["sigma_per_m"] - fund["theory"]
    low = fund["frequency_hz"] <= 2.0
    assert (excess[low] > 0.2).all() and (excess[low] < 0.5).all()  # the excess is there at every F
    assert (fund.loc[low, "linearity"] == "nonlinear").all()
    marked = fund["linearity"] == "nonlinear"
    big = fund["sigma_amplitude_shift_per_m"].abs() > 3 * fund["sigma_amplitude_shift_err_per_m"]
    assert (marked == big).all()
    # the linear points are the linear theory's (the second amplitude's sigma too, where marked)
    lin = fund[~marked]
    assert np.abs(lin["sigma_per_m"] - lin["theory"]).max() < 0.02
    second = fund[low]
    dev = np.abs(second["sigma_second_amplitude_per_m"] - second["theory"])
    assert (dev < 3 * second["sigma_second_amplitude_err_per_m"] + 0.02).all(), dev
    left_out = thresholds_from_flows(flows_frame(campaign.runs), campaign.runs)[0]
    all_pts = thresholds_from_flows(flows_frame(campaign.runs, exclude_nonlinear=False), campaign.runs)[0]
    assert campaign.thresholds[0].critical_froude == left_out.critical_froude  # the campaign leaves them out
    assert abs(left_out.critical_froude - all_pts.critical_froude) <= np.hypot(left_out.critical_froude_err,
                                                                               all_pts.critical_froude_err)
    assert abs(left_out.critical_thickness_m - all_pts.critical_thickness_m) <= np.hypot(
        left_out.critical_thickness_err_m, all_pts.critical_thickness_err_m)
    assert left_out.critical_froude == pytest.approx(2 / 3, abs=3 * left_out.critical_froude_err + 0.01)
    assert (campaign.flows["n_nonlinear"] > 0).all()
