"""Campaigns on a real Dask cluster bound to 127.0.0.1, with two-thread workers.

A tiny virtual campaign (real simulation and analysis) on a ``LocalCluster`` gives the local run's
numbers bit for bit; a worker killed mid-campaign changes nothing; the scheduler killed
mid-campaign is exit 1 with a one-line message, and a local ``--resume`` completes the campaign
to the same bytes. Every socket the cluster listens on is on 127.0.0.1 (checked with ``ss``).
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

from data_synth.theory_runs import planted_run
from granchute.campaign import load_campaign, run_campaign

distributed = pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[1]
TINY = """[base]
flow = {{ material = "glass-beads", model = "viscous" }}
forcing = {{ amplitude_mm = 0.05 }}
probes = {{ x_m = [0.06, 0.16, 0.66] }}
record = {{ duration_s = 2.0, fs_hz = 20000, seed = 1 }}

[sweep]
theta_deg = [29.0]
froude = {froude}
frequency_hz = {freqs}
"""
DOC = {
    "base": {"flow": {"material": "glass-beads", "model": "viscous"}, "forcing": {"amplitude_mm": 0.05},
             "probes": {"x_m": [0.06, 0.16, 0.66]}, "record": {"duration_s": 10.0, "fs_hz": 100000, "seed": 1}},
    "sweep": {"theta_deg": [29.0], "froude": [0.75, 0.85, 0.95, 1.05, 1.15],
              "frequency_hz": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0]},
}


def _tiny(path: Path, froude="[0.9, 1.1]", freqs="[2.0, 4.0]") -> Path:
    path.write_text(TINY.format(froude=froude, freqs=freqs))
    return path


def _frame(res):
    return res.runs.drop(columns="compute_s").reset_index(drop=True)


def _listening(pids) -> list[str]:
    """Local addresses of the TCP sockets listened on by ``pids`` (``ss -ltnp``)."""
    if shutil.which("ss") is None:
        pytest.skip("ss is not installed")
    out = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True).stdout
    return [line.split()[3] for line in out.splitlines() if any(f"pid={p}," in line for p in pids)]


def _cluster_pids(cluster) -> list[int]:
    """This process (the scheduler and the nannies of a LocalCluster), and the workers."""
    with distributed.Client(cluster) as c:
        return [os.getpid(), *c.run(os.getpid).values(), *c.run(os.getppid).values()]


@pytest.fixture
def worker_env(monkeypatch):
    """Workers import granchute and data_synth from this checkout."""
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


@pytest.mark.parametrize("n_workers", [1, 2])
def test_local_cluster_of_two_thread_workers_equals_the_local_run(tmp_path, worker_env, n_workers):
    toml = _tiny(tmp_path / "c.toml")
    local = run_campaign(toml, tmp_path / "local", workers=1, progress=False)
    with distributed.LocalCluster(n_workers=n_workers, threads_per_worker=2, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0", worker_dashboard_address="127.0.0.1:0") as cluster:
        pids = _cluster_pids(cluster)
        assert len(set(pids)) == 1 + n_workers  # the nannies run in this process
        addrs = _listening(pids)
        assert addrs and all(a.startswith("127.0.0.1:") for a in addrs), addrs
        dask_res = run_campaign(toml, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    pd.testing.assert_frame_equal(_frame(dask_res), _frame(local))
    for name in ("result.json", "thresholds.csv", "flows.csv"):
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "local" / name).read_bytes(), name


def test_a_worker_killed_mid_campaign_changes_nothing(tmp_path, worker_env, monkeypatch):
    monkeypatch.setenv("GRANCHUTE_FAKE_RUN_S", "0.2")
    local = run_campaign(load_campaign(DOC), tmp_path / "local", experiment=planted_run, workers=1, progress=False)
    out = tmp_path / "dask"
    killed: list[int] = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=2, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as c:
            pids = list(c.run(os.getpid).values())

        def kill_one():
            deadline = time.time() + 120
            while time.time() < deadline:
                if (out / "runs").is_dir() and len(list((out / "runs").glob("run-*"))) >= 8:
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])
                    return
                time.sleep(0.02)

        t = threading.Thread(target=kill_one)
        t.start()
        res = run_campaign(load_campaign(DOC), out, scheduler=cluster.scheduler_address, experiment=planted_run,
                           progress=False)
        t.join()
    assert killed, "the campaign ended before a worker could be killed"
    pd.testing.assert_frame_equal(_frame(res), _frame(local))
    assert (out / "result.json").read_bytes() == (tmp_path / "local" / "result.json").read_bytes()


def _dask(*args, env):
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_" + args[0], *args[1:]], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def test_the_scheduler_killed_mid_campaign_is_one_line_and_local_resume_completes(tmp_path):
    toml = _tiny(tmp_path / "c.toml", froude="[0.85, 0.95, 1.05, 1.15]", freqs="[2.0, 3.0, 4.0]")
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    ref = subprocess.run([sys.executable, "-m", "granchute", "campaign", str(toml), "-o", str(tmp_path / "ref"),
                          "--no-progress", "--workers", "1"], env=env, capture_output=True, text=True, timeout=300)
    assert ref.returncode == 0, ref.stderr
    sched_file = tmp_path / "scheduler.json"
    sched = _dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--dashboard-address", "127.0.0.1:0",
                  "--scheduler-file", str(sched_file), env=env)
    worker = None
    try:
        deadline = time.time() + 60
        while not sched_file.exists() and time.time() < deadline:
            time.sleep(0.1)
        time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        worker = _dask("worker", address, "--host", "127.0.0.1", "--nthreads", "2", "--dashboard-address",
                       "127.0.0.1:0", env=env)
        addrs = _listening([sched.pid])
        assert addrs and all(a.startswith("127.0.0.1:") for a in addrs), addrs
        out = tmp_path / "o"
        camp = subprocess.Popen([sys.executable, "-m", "granchute", "campaign", str(toml), "-o", str(out),
                                 "--no-progress", "--scheduler", address], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 180
        while time.time() < deadline and not ((out / "runs").is_dir() and any((out / "runs").glob("run-*"))):
            time.sleep(0.02)
        sched.kill()
        _, err = camp.communicate(timeout=120)
    finally:
        for p in (sched, worker):
            if p is not None:
                p.kill()
                p.wait()
    if camp.returncode == 0:
        pytest.skip("the campaign finished before the scheduler was killed")
    lines = err.strip().splitlines()
    assert camp.returncode == 1, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "lost the Dask scheduler at" in lines[0] and "--resume" in lines[0], lines[0]
    assert not (out / ".granchute.lock").exists() and not (out / "result.json").exists()
    resumed = subprocess.run([sys.executable, "-m", "granchute", "campaign", str(toml), "-o", str(out),
                              "--no-progress", "--resume", "--workers", "1"], env=env, capture_output=True,
                             text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    for name in ("result.json", "thresholds.csv", "flows.csv"):
        assert (out / name).read_bytes() == (tmp_path / "ref" / name).read_bytes(), name
