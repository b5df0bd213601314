"""The campaign store's identity: fingerprinted run files, the OUTDIR lock, result files never overwritten.

Every case builds its folder with a real campaign (planted runs: the theory's sigma and v_phi plus
noise, fast) and checks that ``--resume`` takes only what belongs to the campaign given, with a
message that names the file and the way out, and that a refused start changes nothing on disk.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from data_synth.theory_runs import planted_run
from granchute.campaign import _store, load_campaign, run_campaign
from granchute.errors import CampaignError, GranchuteWarning

ROOT = Path(__file__).resolve().parents[1]
DOC = {
    "base": {"flow": {"material": "glass-beads", "model": "viscous"}, "forcing": {"amplitude_mm": 0.05},
             "probes": {"x_m": [0.06, 0.16, 0.66]}, "record": {"duration_s": 10.0, "fs_hz": 100000, "seed": 1}},
    "sweep": {"theta_deg": [29.0], "froude": [0.75, 0.85, 0.95, 1.05, 1.15],
              "frequency_hz": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0]},
}


def _parquet():
    pytest.importorskip("pyarrow", reason="this case names Parquet run files; the CSV store is tested below")


def _other():
    doc = json.loads(json.dumps(DOC))
    doc["sweep"]["froude"] = [0.8, 0.9, 1.0, 1.1, 1.2]
    return doc


def _run(out, doc=DOC, **kw):
    return run_campaign(load_campaign(doc), out, experiment=planted_run, workers=1, progress=False, **kw)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished campaign folder (copied by each test that changes it)."""
    out = tmp_path_factory.mktemp("store") / "done"
    res = _run(out)
    return out, res


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _frame(res):
    return res.runs.drop(columns="compute_s").reset_index(drop=True)


def test_every_run_file_carries_the_fingerprint_and_its_index(finished):
    _parquet()
    import pyarrow.parquet as pq

    out, _ = finished
    fp = json.loads((out / "campaign.json").read_text())["fingerprint"]
    assert fp == _store.fingerprint(load_campaign(DOC)) and fp != _store.fingerprint(load_campaign(_other()))
    for p in sorted((out / "runs").iterdir()):
        meta = pq.read_metadata(p).metadata
        assert meta[b"granchute.campaign"].decode() == fp
        assert int(meta[b"granchute.run"]) == int(p.stem.split("-")[1])


def test_foreign_resume_without_campaign_json_is_refused(finished, tmp_path):
    _parquet()
    out = _copy(finished[0], tmp_path / "o")
    (out / "campaign.json").unlink()
    before = _snapshot(out)
    with pytest.raises(CampaignError, match=r"run-00000\.parquet belongs to another campaign .*CAMPAIGN.toml"):
        _run(out, _other(), resume=True)
    assert _snapshot(out) == before  # campaign.json not rebuilt from another campaign's runs


def test_missing_campaign_json_is_rebuilt_from_matching_runs(finished, tmp_path):
    out = _copy(finished[0], tmp_path / "o")
    spec = json.loads((out / "campaign.json").read_text())
    (out / "campaign.json").unlink()
    for name in _store.OUTPUT_NAMES:  # result files cannot be proven ours without campaign.json: moved away
        (out / name).unlink()
    again = _run(out, resume=True)
    pd.testing.assert_frame_equal(_frame(again), _frame(finished[1]))
    assert json.loads((out / "campaign.json").read_text())["fingerprint"] == spec["fingerprint"]


def test_stray_run_outside_the_campaign_is_refused(finished, tmp_path):
    _parquet()
    out = _copy(finished[0], tmp_path / "o")
    (out / "runs" / "run-00044.parquet").rename(out / "runs" / "run-00099.parquet")
    before = _snapshot(out)
    with pytest.raises(CampaignError, match=r"run-00099\.parquet is run 99, outside this campaign's runs \(0-44\)"):
        _run(out, resume=True)
    assert _snapshot(out) == before


def test_renamed_run_file_is_refused(finished, tmp_path):
    _parquet()
    out = _copy(finished[0], tmp_path / "o")
    (out / "runs" / "run-00044.parquet").unlink()
    (out / "runs" / "run-00043.parquet").rename(out / "runs" / "run-00044.parquet")
    with pytest.raises(CampaignError, match=r"run-00044\.parquet holds run 43, not run 44 .*delete it"):
        _run(out, resume=True)


def test_unknown_file_in_runs_is_refused(finished, tmp_path):
    out = _copy(finished[0], tmp_path / "o")
    (out / "runs" / "notes.txt").write_text("mine")
    with pytest.raises(CampaignError, match=r"notes\.txt is not a run file granchute writes; move it out"):
        _run(out, resume=True)


@pytest.mark.parametrize("damage", ["empty", "truncated"])
def test_corrupt_run_file_is_named_and_recomputed_once_deleted(finished, tmp_path, damage):
    _parquet()
    out = _copy(finished[0], tmp_path / "o")
    p = out / "runs" / "run-00007.parquet"
    p.write_bytes(b"" if damage == "empty" else p.read_bytes()[:200])
    with pytest.raises(CampaignError, match=r"run-00007\.parquet is not a readable run file .*delete it: "
                                            r"--resume computes that run again"):
        _run(out, resume=True)
    p.unlink()
    again = _run(out, resume=True)
    pd.testing.assert_frame_equal(_frame(again), _frame(finished[1]))


def test_csv_store_carries_the_fingerprint_too(tmp_path, monkeypatch):
    monkeypatch.setattr(_store, "default_format", lambda: "csv")
    out = tmp_path / "o"
    ref = _run(out)
    first = (out / "runs" / "run-00003.csv").read_text().splitlines()[0]
    fp = json.loads((out / "campaign.json").read_text())["fingerprint"]
    assert first == f"# granchute campaign={fp} run=3 version={_store.numbers_version()}"
    again = _run(out, resume=True)
    pd.testing.assert_frame_equal(_frame(again), _frame(ref))
    (out / "campaign.json").unlink()
    with pytest.raises(CampaignError, match=r"run-00000\.csv belongs to another campaign"):
        _run(out, _other(), resume=True)


@pytest.mark.parametrize("name", ["thresholds.csv", "result.json", "flows.csv"])
def test_a_users_result_file_is_never_overwritten(tmp_path, name):
    out = tmp_path / "o"
    out.mkdir()
    (out / name).write_text("my own numbers\n")
    (out / "notes.txt").write_text("kept\n")
    with pytest.raises(CampaignError, match=rf"{name} was not written by this campaign and is never overwritten; "
                                            r"move it away"):
        _run(out)
    assert _snapshot(out) == {name: b"my own numbers\n", "notes.txt": b"kept\n"}


def test_resume_replaces_only_its_own_result_files(finished, tmp_path):
    out = _copy(finished[0], tmp_path / "o")
    (out / "notes.txt").write_text("kept\n")
    _run(out, resume=True)  # its own result.json, thresholds.csv, flows.csv: replaced (same bytes)
    assert (out / "notes.txt").read_text() == "kept\n"
    assert (out / "result.json").read_bytes() == (finished[0] / "result.json").read_bytes()
    (out / "result.json").write_text('{"edited": true}')
    with pytest.raises(CampaignError, match=r"result\.json was not written by this campaign"):
        _run(out, resume=True)
    assert (out / "result.json").read_text() == '{"edited": true}'


def test_corrupt_campaign_json_is_refused(finished, tmp_path):
    out = _copy(finished[0], tmp_path / "o")
    (out / "campaign.json").write_text("{not json")
    with pytest.raises(CampaignError, match=r"campaign\.json is not a campaign file granchute wrote .*move it away"):
        _run(out, resume=True)


def test_another_granchute_version_is_refused(finished, tmp_path, monkeypatch):
    out = _copy(finished[0], tmp_path / "o")
    monkeypatch.setattr(_store, "numbers_version", lambda: "99.0")
    with pytest.raises(CampaignError, match=r"holds this campaign as computed by granchute 0\.1\.0, whose numbers"):
        _run(out, resume=True)


def test_a_live_writer_is_refused_with_its_pid_and_host(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock = out / _store.LOCK_NAME
        lock.write_text(json.dumps({"pid": holder.pid, "host": os.uname().nodename, "start": _store._proc_start(
            holder.pid), "since": "now"}))
        with pytest.raises(CampaignError, match=rf"in use by granchute pid {holder.pid} on .*\.granchute\.lock"):
            _run(out)
        assert sorted(p.name for p in out.iterdir()) == [_store.LOCK_NAME]
    finally:
        holder.kill()
        holder.wait()


def test_a_dead_writers_lock_is_taken_over_with_a_warning(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / _store.LOCK_NAME).write_text(json.dumps({"pid": dead.pid, "host": os.uname().nodename, "start": None,
                                                    "since": "then"}))
    with pytest.warns(GranchuteWarning, match=rf"taking over the lock of granchute pid {dead.pid}"):
        _run(out)
    assert not (out / _store.LOCK_NAME).exists() and (out / "result.json").exists()


def test_two_campaigns_started_together_into_one_folder(tmp_path):
    """One writes, the other is refused by the lock (or, once the first is done, by its results)."""
    out = tmp_path / "o"
    (tmp_path / "c.json").write_text(json.dumps(DOC))
    code = (f"import json, sys; sys.path.insert(0, {str(ROOT)!r}); from data_synth.theory_runs import planted_run; "
            f"from granchute.campaign import load_campaign, run_campaign; "
            f"run_campaign(load_campaign(json.load(open({str(tmp_path / 'c.json')!r}))), {str(out)!r}, "
            f"experiment=planted_run, workers=1, progress=False)")
    env = {**os.environ, "GRANCHUTE_FAKE_RUN_S": "0.02"}
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    errs = [p.communicate(timeout=300)[1] for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 1], (codes, errs)
    loser = errs[[p.returncode for p in procs].index(1)]
    assert "is in use by granchute pid" in loser or "already holds campaign results" in loser
    assert len(list((out / "runs").iterdir())) == 45 and not (out / _store.LOCK_NAME).exists()


@pytest.mark.parametrize("exists", [False, True])
def test_a_failed_start_leaves_the_folder_as_it_was(tmp_path, exists):
    pytest.importorskip("distributed")
    out = tmp_path / "parent" / "o"
    if exists:
        out.mkdir(parents=True)
    t = time.time()
    with pytest.raises(CampaignError, match="cannot reach the Dask scheduler"):
        _run(out, scheduler="tcp://127.0.0.1:9", scheduler_timeout_s=1.0)
    assert time.time() - t < 30
    assert (sorted(out.iterdir()) == []) if exists else not (tmp_path / "parent").exists()
    res = _run(out)  # the retry is not refused
    assert res.thresholds
