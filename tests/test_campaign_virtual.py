"""Virtual threshold campaigns through the whole chain: virtual chute, detector, analysis, extrapolation.

The truths (viscous model): F_c = 2/3 for alpha = 1 and 2/sqrt(5) = 0.894 for alpha = 5/4; h_c = 1.955 mm at
29 deg and 5.64 mm at 26 deg (Forterre & Pouliquen 2003; docs/physics.md, "Linear theory"). The thresholds
come from the recordings and their analysis, never from the theory's cutoffs.
"""

import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from granchute import theory
from granchute.campaign import load_campaign, run_campaign

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGNS = ROOT / "data_synth" / "campaigns"


def _angle(path, tmp_path, **kw):
    doc = tomllib.loads(Path(path).read_text())
    res = run_campaign(load_campaign(doc), tmp_path / Path(path).stem, progress=False, **kw)
    return res, res.to_dict()["angles"][0]


@pytest.mark.slow
def test_minimal_campaign_recovers_the_beads_threshold_at_29_deg(tmp_path):
    res, a = _angle(CAMPAIGNS / "beads-29deg.toml", tmp_path)  # the README's main job
    hc = theory.critical_thickness_m("glass-beads", 29.0)
    assert a["n_runs"] == 45 and a["n_with_cutoff"] == 5
    assert abs(a["critical_froude"] - 2 / 3) <= 0.015
    assert abs(a["critical_froude"] - 2 / 3) <= 2 * a["critical_froude_err"]
    assert abs(a["critical_thickness_m"] / hc - 1) <= 0.05
    assert abs(a["critical_thickness_m"] - hc) <= 2 * a["critical_thickness_err_m"]
    # the cycle counts came from the sweep, run after run, except the first frequency of each flow
    src = res.runs.groupby("run")["speed_guess_source"].first().value_counts().to_dict()
    assert src == {"sweep": 40, "theory": 5}


def test_campaign_at_26_deg_recovers_the_critical_thickness(tmp_path):
    _, a = _angle(CAMPAIGNS / "beads-26deg.toml", tmp_path)
    hc = theory.critical_thickness_m("glass-beads", 26.0)
    assert hc == pytest.approx(5.64e-3, abs=5e-6)
    assert abs(a["critical_thickness_m"] / hc - 1) <= 0.05
    assert abs(a["critical_thickness_m"] - hc) <= 2 * a["critical_thickness_err_m"]
    assert abs(a["critical_froude"] - 2 / 3) <= 2 * a["critical_froude_err"]


def test_campaign_with_a_bagnold_profile_recovers_its_critical_froude(tmp_path):
    _, a = _angle(CAMPAIGNS / "beads-29deg-bagnold.toml", tmp_path)
    truth = 2 / math.sqrt(5)
    assert abs(a["critical_froude"] - truth) <= 0.02
    assert abs(a["critical_froude"] - truth) <= 2 * a["critical_froude_err"]


SMALL = {
    "base": {"flow": {"material": "glass-beads", "model": "viscous"}, "forcing": {"amplitude_mm": 0.02},
             "probes": {"x_m": [0.06, 0.16, 0.66]}, "record": {"duration_s": 2.0, "fs_hz": 100000, "seed": 5}},
    "sweep": {"theta_deg": [29.0], "froude": [0.8, 0.95, 1.1], "frequency_hz": [2.0, 4.0, 6.0, 8.0, 10.0]},
}


def _runs(res):
    return res.runs.drop(columns="compute_s").sort_values(["run", "harmonic", "probe_indices"]).reset_index(drop=True)


def test_real_chain_on_dask_matches_local_and_survives_a_kill(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    local = run_campaign(load_campaign(SMALL), tmp_path / "local", workers=1, progress=False)
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cl:
        dask_res = run_campaign(load_campaign(SMALL), tmp_path / "dask", scheduler=cl.scheduler_address,
                                progress=False)
    pd.testing.assert_frame_equal(_runs(dask_res), _runs(local))
    # kill the CLI mid-campaign, then resume: the same numbers as the uninterrupted run
    (tmp_path / "small.json").write_text(json.dumps(SMALL))
    toml = tmp_path / "small.toml"
    toml.write_text(_toml(SMALL))
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "granchute", "campaign", str(toml), "-o", str(out), "--workers",
                             "1", "--no-progress"])
    deadline = time.time() + 120
    while time.time() < deadline and len(list((out / "runs").glob("run-*"))) < 3 if (out / "runs").exists() \
            else time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert 3 <= len(list((out / "runs").glob("run-*"))) < 15
    p = subprocess.run([sys.executable, "-m", "granchute", "campaign", str(toml), "-o", str(out), "--resume",
                        "--workers", "1", "--no-progress", "--json"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    resumed = json.loads(p.stdout)["angles"][0]
    ref = local.to_dict()["angles"][0]
    for key in ("critical_froude", "critical_froude_err", "critical_thickness_m"):
        assert resumed[key] == pytest.approx(ref[key], rel=1e-12, abs=1e-15), key


def _toml(doc):
    def val(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = ["[base]"]
    for tab, content in doc["base"].items():
        lines.append(f"{tab} = {{ " + ", ".join(f"{k} = {val(v)}" for k, v in content.items()) + " }")
    lines.append("[sweep]")
    lines += [f"{k} = {val(v)}" for k, v in doc["sweep"].items()]
    return "\n".join(lines) + "\n"


@pytest.mark.slow
def test_planner_plan_at_24_deg_keeps_its_promise_on_the_virtual_chute(tmp_path):
    from granchute.planner import plan_experiment

    target = 0.01
    plan = plan_experiment("glass-beads", 24.0, target_froude_err=target)  # pilots run the real chain
    assert plan.predicted_froude_err <= target
    res = run_campaign(load_campaign(plan.campaign(seed=2024)), tmp_path / "plan24", progress=False)
    a = res.to_dict()["angles"][0]
    assert a["critical_froude_err"] <= target
    assert abs(a["critical_froude"] - 2 / 3) <= 2 * a["critical_froude_err"]
    hc = theory.critical_thickness_m("glass-beads", 24.0)
    assert abs(a["critical_thickness_m"] / hc - 1) <= 0.05
