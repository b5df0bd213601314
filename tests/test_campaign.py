"""Campaign machinery: sweep expansion, seeds, per-run storage, refusal, resume after a kill, Dask."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from data_synth.theory_runs import planted_run
from granchute.campaign import load_campaign, run_campaign, run_seed
from granchute.errors import CampaignError, SceneError

ROOT = Path(__file__).resolve().parents[1]
DOC = {
    "base": {"flow": {"material": "glass-beads", "model": "viscous"}, "forcing": {"amplitude_mm": 0.05},
             "probes": {"x_m": [0.06, 0.16, 0.66]}, "record": {"duration_s": 10.0, "fs_hz": 100000, "seed": 1}},
    "sweep": {"theta_deg": [29.0], "froude": [0.75, 0.85, 0.95, 1.05, 1.15],
              "frequency_hz": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0]},
}


def _angles(result):
    return [{k: a[k] for k in ("theta_deg", "critical_froude", "critical_froude_err", "critical_thickness_m",
                               "critical_thickness_err_m", "n_runs")} for a in result.to_dict()["angles"]]


def test_sweep_is_a_cartesian_product_with_derived_seeds():
    runs = load_campaign(DOC).runs()
    assert len(runs) == 45
    assert len({r.seed for r in runs}) == 45
    assert runs[3].seed == run_seed(1, 3) and runs[3].scene["record"]["seed"] == runs[3].seed
    assert runs[10].scene["flow"]["froude"] == 0.85 and runs[10].scene["forcing"]["frequency_hz"] == 2.0
    assert DOC["base"]["record"]["seed"] == 1  # the base is not mutated


@pytest.mark.parametrize("bad,pattern", [
    ({"sweep": {"theta": [29.0]}}, "unknown \\[sweep\\] keys \\['theta'\\]"),
    ({"sweep": {"froude": ["x"]}}, "must be a list of numbers"),
    ({"base": None}, "no \\[base\\] table"),
])
def test_bad_campaign_files_are_refused(bad, pattern):
    doc = {**DOC, **bad}
    if doc.get("base") is None:
        doc.pop("base")
    with pytest.raises(SceneError, match=pattern):
        load_campaign(doc).runs()


def test_campaign_recovers_threshold_and_is_reproducible(tmp_path):
    a = run_campaign(load_campaign(DOC), tmp_path / "a", experiment=planted_run, workers=1, progress=False)
    b = run_campaign(load_campaign(DOC), tmp_path / "b", experiment=planted_run, workers=2, progress=False)
    assert _angles(a) == _angles(b)
    ang = _angles(a)[0]
    assert abs(ang["critical_froude"] - 2 / 3) < 2 * ang["critical_froude_err"] + 0.002
    assert len(list((tmp_path / "a" / "runs").iterdir())) == 45
    assert (a.runs.groupby("run")["speed_guess_source"].first().value_counts().to_dict()
            == {"sweep": 40, "theory": 5})


def test_existing_outdir_is_refused_and_resume_skips_finished_runs(tmp_path):
    out = tmp_path / "o"
    first = run_campaign(load_campaign(DOC), out, experiment=planted_run, workers=1, progress=False)
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    with pytest.raises(CampaignError, match="already holds campaign results.*--resume"):
        run_campaign(load_campaign(DOC), out, experiment=planted_run, workers=1, progress=False)
    again = run_campaign(load_campaign(DOC), out, resume=True, experiment=planted_run, workers=1, progress=False)
    assert _angles(again) == _angles(first)
    assert stamps == {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    other = json.loads(json.dumps(DOC))
    other["sweep"]["froude"] = [0.9, 1.0]
    with pytest.raises(CampaignError, match="different campaign"):
        run_campaign(load_campaign(other), out, resume=True, experiment=planted_run, workers=1, progress=False)


def test_killed_campaign_resumes_to_the_same_result(tmp_path):
    ref = run_campaign(load_campaign(DOC), tmp_path / "ref", experiment=planted_run, workers=1, progress=False)
    out = tmp_path / "killed"
    (tmp_path / "c.json").write_text(json.dumps(DOC))
    code = (f"import json, sys; sys.path.insert(0, {str(ROOT)!r}); from data_synth.theory_runs import planted_run; "
            f"from granchute.campaign import load_campaign, run_campaign; "
            f"run_campaign(load_campaign(json.load(open({str(tmp_path / 'c.json')!r}))), {str(out)!r}, "
            f"experiment=planted_run, workers=1, progress=False)")
    env = {**os.environ, "GRANCHUTE_FAKE_RUN_S": "0.1"}
    proc = subprocess.Popen([sys.executable, "-c", code], env=env)
    deadline = time.time() + 60
    while time.time() < deadline:
        n = len(list((out / "runs").glob("run-*"))) if (out / "runs").exists() else 0
        if n >= 10:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_before = len(list((out / "runs").glob("run-*")))
    assert 10 <= n_before < 45, n_before
    assert not (out / "thresholds.csv").exists()
    resumed = run_campaign(load_campaign(DOC), out, resume=True, experiment=planted_run, workers=1, progress=False)
    assert _angles(resumed) == _angles(ref)
    # every number but the compute time is the same
    pd.testing.assert_frame_equal(resumed.runs.drop(columns="compute_s").reset_index(drop=True),
                                  ref.runs.drop(columns="compute_s").reset_index(drop=True))


def test_dask_local_cluster_gives_the_same_results(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None,
                                  processes=True) as cluster:
        dask_res = run_campaign(load_campaign(DOC), tmp_path / "dask", scheduler=cluster.scheduler_address,
                                experiment=planted_run, progress=False)
    local = run_campaign(load_campaign(DOC), tmp_path / "local", experiment=planted_run, workers=1, progress=False)
    assert _angles(dask_res) == _angles(local)


def test_dead_scheduler_gives_a_clear_error_fast(tmp_path):
    pytest.importorskip("distributed")
    t = time.time()
    with pytest.raises(CampaignError, match="cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'"):
        run_campaign(load_campaign(DOC), tmp_path / "o", scheduler="tcp://127.0.0.1:9", experiment=planted_run,
                     progress=False, scheduler_timeout_s=2.0)
    assert time.time() - t < 30


def test_cli_refuses_existing_outdir(tmp_path):
    (tmp_path / "camp.toml").write_text("[base]\nflow = { material = 'glass-beads' }\nprobes = { x_m = [0.1, 0.2] }\n"
                                        "forcing = { amplitude_mm = 0.02 }\n"
                                        "record = { duration_s = 1.0, fs_hz = 100000 }\n[sweep]\ntheta_deg = [29.0]\n"
                                        "froude = [1.0]\nfrequency_hz = [2.0]\n")
    (tmp_path / "o" / "runs").mkdir(parents=True)
    p = subprocess.run([sys.executable, "-m", "granchute", "campaign", str(tmp_path / "camp.toml"), "-o",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and "already holds campaign results" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "granchute", "campaign", str(tmp_path / "camp.toml"), "-o",
                        str(tmp_path / "x"), "--scheduler", "tcp://127.0.0.1:9"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 1 and "Traceback" not in p.stderr


@pytest.mark.parametrize("store", ["parquet", "csv"])
def test_resumed_campaign_gives_the_same_run_table_through_either_store(tmp_path, monkeypatch, store):
    """Without pyarrow the runs are stored as CSV; read back, they keep their dtypes and their None values."""
    if store == "parquet":
        pytest.importorskip("pyarrow")
    else:  # what the store chooses on a plain `pip install .`, without pyarrow
        from granchute.campaign import _store

        monkeypatch.setattr(_store, "default_format", lambda: "csv")
    out = tmp_path / store
    fresh = run_campaign(load_campaign(DOC), out, experiment=planted_run, workers=1, progress=False)
    assert {p.suffix for p in (out / "runs").iterdir()} == {f".{store}"}
    for p in sorted((out / "runs").iterdir())[::2]:
        p.unlink()  # half the runs are read back, half run again
    resumed = run_campaign(load_campaign(DOC), out, resume=True, experiment=planted_run, workers=1, progress=False)
    runs = resumed.runs.drop(columns="compute_s")
    pd.testing.assert_frame_equal(runs, fresh.runs.drop(columns="compute_s"))
    assert runs["recording"].map(lambda v: v is None).all()
    assert runs["speed_guess_source"].isin(["sweep", "theory"]).all() and runs["probe_indices"].eq("0,1,2").all()
    assert runs["recording"].dtype == object and runs["sigma_per_m"].dtype == "float64"
    assert runs["run"].dtype == "int64" and runs["sweep_h_mm"].isna().all()


def test_csv_and_parquet_stores_read_back_the_same_table(tmp_path):
    pytest.importorskip("pyarrow")
    from granchute.campaign import RunStore

    df = run_campaign(load_campaign(DOC), tmp_path / "o", experiment=planted_run, workers=1, progress=False).runs
    df = df[df["run"] == 0].assign(warnings="", cycles=pd.array([None], dtype="Int64"), flow_path=None)
    back = {}
    for fmt in ("parquet", "csv"):
        store = RunStore(tmp_path / fmt, fmt=fmt)
        store.dir.mkdir(parents=True)
        store.write(0, df)
        back[fmt] = store.done()[0]
    pd.testing.assert_frame_equal(back["csv"], back["parquet"])
    pd.testing.assert_frame_equal(back["csv"], df.reset_index(drop=True))
    assert back["csv"]["warnings"].iloc[0] == "" and back["csv"]["flow_path"].iloc[0] is None
