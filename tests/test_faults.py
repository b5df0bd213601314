"""Faults of the campaign store and of a running campaign, through the command line.

Signals: a campaign SIGTERMed or SIGKILLed leaves no worker process behind, and ``--resume`` then
gives the same bytes as an uninterrupted run. The corpus: each case sets up a folder, runs one
command, and asserts its exit status, a one-line message naming the value and the way out, no
traceback, no partial output, and no change to the inputs or to the folder.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from data_synth.theory_runs import planted_run
from granchute.campaign import load_campaign, run_campaign

ROOT = Path(__file__).resolve().parents[1]
TINY = """[base]
flow = {{ material = "glass-beads", model = "viscous" }}
forcing = {{ amplitude_mm = 0.05 }}
probes = {{ x_m = [0.06, 0.16, 0.66] }}
record = {{ duration_s = {duration}, fs_hz = 20000, seed = 1 }}

[sweep]
theta_deg = {theta}
froude = {froude}
frequency_hz = {freqs}
"""


def _tiny(path: Path, *, duration=2.0, theta="[29.0]", froude="[0.9, 1.1]", freqs="[2.0, 4.0]") -> Path:
    path.write_text(TINY.format(duration=duration, theta=theta, froude=froude, freqs=freqs))
    return path


def _cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "granchute", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})


def _snapshot(*paths: Path) -> dict[str, bytes]:
    snap: dict[str, bytes] = {}
    for base in paths:
        if base.is_file():
            snap[str(base)] = base.read_bytes()
        elif base.is_dir():
            snap[str(base)] = b"<dir>"
            snap.update({str(p): p.read_bytes() if p.is_file() else b"<dir>" for p in sorted(base.rglob("*"))})
    return snap


# ============================================================================ processes
def _children(pid: int) -> set[int]:
    """Live (non-zombie) child processes of ``pid``, from /proc."""
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.add(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) != "Z"
    except OSError:
        return False


def _wait_gone(pids, timeout=15.0) -> set[int]:
    deadline = time.time() + timeout
    while time.time() < deadline:
        left = {p for p in pids if _alive(p)}
        if not left:
            return left
        time.sleep(0.1)
    return {p for p in pids if _alive(p)}


DOC = {
    "base": {"flow": {"material": "glass-beads", "model": "viscous"}, "forcing": {"amplitude_mm": 0.05},
             "probes": {"x_m": [0.06, 0.16, 0.66]}, "record": {"duration_s": 10.0, "fs_hz": 100000, "seed": 1}},
    "sweep": {"theta_deg": [29.0], "froude": [0.75, 0.85, 0.95, 1.05, 1.15],
              "frequency_hz": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0]},
}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_signalled_campaign_leaves_no_workers_and_resumes_bit_identically(tmp_path, sig):
    ref = run_campaign(load_campaign(DOC), tmp_path / "ref", experiment=planted_run, workers=1, progress=False)
    out = tmp_path / "killed"
    (tmp_path / "c.json").write_text(json.dumps(DOC))
    code = (f"import json, sys; sys.path.insert(0, {str(ROOT)!r}); from data_synth.theory_runs import planted_run; "
            f"from granchute.campaign import load_campaign, run_campaign; "
            f"run_campaign(load_campaign(json.load(open({str(tmp_path / 'c.json')!r}))), {str(out)!r}, "
            f"experiment=planted_run, workers=2, progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "GRANCHUTE_FAKE_RUN_S": "0.3"},
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    workers: set[int] = set()
    while time.time() < deadline:
        workers |= _children(proc.pid)
        if (out / "runs").is_dir() and len(list((out / "runs").glob("run-*"))) >= 3:
            break
        time.sleep(0.05)
    workers |= _children(proc.pid)
    assert len(workers) == 2, workers  # the pool's two workers, seen running
    proc.send_signal(sig)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode != 0
    assert _wait_gone(workers) == set(), f"orphaned workers after {sig.name}"
    n_before = len(list((out / "runs").glob("run-*")))
    assert 3 <= n_before < 45 and not (out / "result.json").exists()
    assert (out / ".granchute.lock").exists() == (sig == signal.SIGKILL), err  # SIGTERM releases the lock
    resumed = run_campaign(load_campaign(DOC), out, resume=True, experiment=planted_run, workers=1, progress=False)
    pd.testing.assert_frame_equal(resumed.runs.drop(columns="compute_s"), ref.runs.drop(columns="compute_s"))
    assert (out / "result.json").read_bytes() == (tmp_path / "ref" / "result.json").read_bytes()
    assert (out / "thresholds.csv").read_bytes() == (tmp_path / "ref" / "thresholds.csv").read_bytes()


def test_cli_sigterm_is_one_line_and_resume_gives_the_same_bytes(tmp_path):
    toml = _tiny(tmp_path / "c.toml", froude="[0.85, 0.95, 1.05, 1.15]", freqs="[2.0, 3.0, 4.0]")
    assert _cli("campaign", toml, "-o", tmp_path / "ref", "--no-progress", "--workers", "2").returncode == 0
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "granchute", "campaign", str(toml), "-o", str(out),
                             "--no-progress", "--workers", "2"], stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    deadline = time.time() + 120
    workers: set[int] = set()
    while time.time() < deadline and not ((out / "runs").is_dir() and any((out / "runs").glob("run-*"))):
        workers |= _children(proc.pid)
        time.sleep(0.02)
    workers |= _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the campaign finished before the signal")
    assert proc.returncode == 143, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "interrupted by SIGTERM" in lines[0] and "--resume" in lines[0], err
    assert _wait_gone(workers) == set()
    p = _cli("campaign", toml, "-o", out, "--no-progress", "--resume")
    assert p.returncode == 0, p.stderr
    for name in ("result.json", "thresholds.csv", "flows.csv"):
        assert (out / name).read_bytes() == (tmp_path / "ref" / name).read_bytes(), name


# ============================================================================ the corpus
@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A finished tiny virtual campaign (real runs), and a second campaign's folder."""
    base = tmp_path_factory.mktemp("faults")
    toml = _tiny(base / "c.toml")
    other = _tiny(base / "other.toml", froude="[0.95, 1.15]")
    for t, o in ((toml, base / "done"), (other, base / "other-done")):
        p = _cli("campaign", t, "-o", o, "--no-progress", "--workers", "1")
        assert p.returncode == 0, p.stderr
    return base


def _rm(p):
    shutil.rmtree(p) if p.is_dir() else p.unlink()


def _setup(case, base: Path, tmp: Path):
    """Build the case's folder; return the command's arguments."""
    toml, other = tmp / "c.toml", tmp / "other.toml"
    shutil.copy(base / "c.toml", toml)
    shutil.copy(base / "other.toml", other)
    out = tmp / "o"
    if case.get("from_done", True):
        shutil.copytree(base / "done", out)
    runs = out / "runs"
    prep = case.get("prep")
    if prep:
        prep(out, runs, base)
    return [a.format(toml=toml, other=other, out=out, tmp=tmp) for a in case["args"]]


def _stray(out, runs, base):
    shutil.copy(runs / "run-00003.parquet", runs / "run-00099.parquet")


def _renamed(out, runs, base):
    (runs / "run-00003.parquet").unlink()
    (runs / "run-00002.parquet").rename(runs / "run-00003.parquet")


def _holder(out, runs, base):
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    st = Path(f"/proc/{holder.pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    (out / ".granchute.lock").write_text(json.dumps({"pid": holder.pid, "host": os.uname().nodename, "start": st,
                                                     "since": "now"}))
    _HOLDERS.append(holder)


_HOLDERS: list[subprocess.Popen] = []


def _user_file(name, text="my own\n"):
    def prep(out, runs, base):
        out.mkdir(exist_ok=True)
        (out / name).write_text(text)
    return prep


CASES = {
    # resume against run files that do not belong
    "foreign-resume-no-campaign-json": dict(
        prep=lambda o, r, b: (o / "campaign.json").unlink(), args=["campaign", "{other}", "-o", "{out}", "--resume"],
        msg=r"run-00000\.parquet belongs to another campaign \(fingerprint \w+, this campaign's is \w+\); give that "
            r"campaign's CAMPAIGN\.toml"),
    "foreign-run-file-mixed-in": dict(
        prep=lambda o, r, b: shutil.copy(b / "other-done" / "runs" / "run-00001.parquet", r / "run-00001.parquet"),
        args=["campaign", "{toml}", "-o", "{out}", "--resume"], msg=r"run-00001\.parquet belongs to another campaign"),
    "stray-run-index": dict(prep=_stray, args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                            msg=r"run-00099\.parquet is run 99, outside this campaign's runs \(0-3\).*move it away"),
    "empty-run-file": dict(prep=lambda o, r, b: (r / "run-00002.parquet").write_bytes(b""),
                           args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                           msg=r"run-00002\.parquet is not a readable run file \(ValueError: the file is empty\); "
                               r"delete it: --resume computes that run again"),
    "truncated-run-file": dict(
        prep=lambda o, r, b: (r / "run-00002.parquet").write_bytes((r / "run-00001.parquet").read_bytes()[:300]),
        args=["campaign", "{toml}", "-o", "{out}", "--resume"],
        msg=r"run-00002\.parquet is not a readable run file \(.*\); delete it"),
    "garbage-run-file": dict(prep=lambda o, r, b: (r / "run-00002.parquet").write_bytes(b"PAR1" + b"\0" * 64),
                             args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                             msg=r"run-00002\.parquet is not a readable run file"),
    "renamed-run-file": dict(prep=_renamed, args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                             msg=r"run-00003\.parquet holds run 2, not run 3 \(a renamed file\?\); delete it"),
    "run-stored-twice": dict(prep=lambda o, r, b: (r / "run-00001.csv").write_text("run\n1\n"),
                             args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                             msg=r"run 1 is stored twice \(run-00001\.csv and run-00001\.parquet\).*delete one"),
    "untagged-csv-run": dict(prep=lambda o, r, b: ((r / "run-00001.parquet").unlink(),
                                                   (r / "run-00001.csv").write_text("run\n1\n")),
                             args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                             msg=r"run-00001\.csv carries no campaign fingerprint.*another -o OUTDIR"),
    "unknown-file-in-runs": dict(prep=lambda o, r, b: (r / "notes.txt").write_text("x"),
                                 args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                                 msg=r"runs/notes\.txt is not a run file granchute writes; move it out"),
    "folder-in-runs": dict(prep=lambda o, r, b: (r / "run-00007.parquet").mkdir(),
                           args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                           msg=r"run-00007\.parquet is not a run file granchute writes"),
    "runs-is-a-file": dict(prep=lambda o, r, b: (shutil.rmtree(r), r.write_text("x")),
                           args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                           msg=r"runs is not a folder of run files.*move it away"),
    # campaign.json
    "campaign-json-not-json": dict(prep=lambda o, r, b: (o / "campaign.json").write_text("{not json"),
                                   args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                                   msg=r"campaign\.json is not a campaign file granchute wrote \(JSONDecodeError.*"
                                       r"move it away"),
    "campaign-json-a-list": dict(prep=lambda o, r, b: (o / "campaign.json").write_text("[1, 2]"),
                                 args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                                 msg=r"campaign\.json is not a campaign file granchute wrote; move it away"),
    "campaign-json-a-folder": dict(prep=lambda o, r, b: ((o / "campaign.json").unlink(), (o / "campaign.json").mkdir()),
                                   args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                                   msg=r"campaign\.json is not a campaign file granchute wrote \(IsADirectoryError"),
    "campaign-json-not-utf8": dict(prep=lambda o, r, b: (o / "campaign.json").write_bytes(b"\xff\xfe{"),
                                   args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                                   msg=r"campaign\.json is not a campaign file granchute wrote \(UnicodeDecodeError"),
    "different-campaign": dict(args=["campaign", "{other}", "-o", "{out}", "--resume"],
                               msg=r"holds a different campaign than the one given; --resume needs the same "
                                   r"CAMPAIGN\.toml"),
    "results-without-resume": dict(args=["campaign", "{toml}", "-o", "{out}"],
                                   msg=r"already holds campaign results; nothing is overwritten: give --resume"),
    # files granchute did not write
    "user-thresholds-csv": dict(from_done=False, prep=_user_file("thresholds.csv"),
                                args=["campaign", "{toml}", "-o", "{out}"],
                                msg=r"o/thresholds\.csv was not written by this campaign and is never overwritten; "
                                    r"move it away"),
    "user-result-json": dict(from_done=False, prep=_user_file("result.json"),
                             args=["campaign", "{toml}", "-o", "{out}"],
                             msg=r"o/result\.json was not written by this campaign"),
    "user-flows-csv": dict(from_done=False, prep=_user_file("flows.csv"), args=["campaign", "{toml}", "-o", "{out}"],
                           msg=r"o/flows\.csv was not written by this campaign"),
    "user-flows-csv-resume": dict(from_done=False, prep=_user_file("flows.csv"),
                                  args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                                  msg=r"o/flows\.csv was not written by this campaign"),
    "edited-result-json-on-resume": dict(prep=lambda o, r, b: (o / "result.json").write_text('{"mine": 1}'),
                                         args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                                         msg=r"o/result\.json was not written by this campaign"),
    "result-json-a-folder": dict(from_done=False, prep=lambda o, r, b: (o / "result.json").mkdir(parents=True),
                                 args=["campaign", "{toml}", "-o", "{out}"],
                                 msg=r"o/result\.json was not written by this campaign"),
    # the lock and the folder
    "live-writer": dict(prep=_holder, args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                        msg=r"o is in use by granchute pid \d+ on \S+ \(since now\); wait for it to finish, or"),
    "garbage-lock": dict(prep=lambda o, r, b: (o / ".granchute.lock").write_text("hello"),
                         args=["campaign", "{toml}", "-o", "{out}", "--resume"],
                         msg=r"which is not a lock granchute writes; if no campaign writes into .*, delete"),
    "outdir-is-a-file": dict(from_done=False, prep=lambda o, r, b: o.write_text("x"),
                             args=["campaign", "{toml}", "-o", "{out}"],
                             msg=r"cannot create -o .*o \(FileExistsError.*choose another -o OUTDIR"),
    "outdir-under-a-file": dict(from_done=False, prep=lambda o, r, b: o.write_text("x"),
                                args=["campaign", "{toml}", "-o", "{out}/sub"],
                                msg=r"cannot create -o .*o/sub \(.*\); choose another -o OUTDIR"),
    # a failed start leaves nothing
    "unreachable-scheduler": dict(from_done=False, args=["campaign", "{toml}", "-o", "{out}", "--scheduler",
                                                         "tcp://127.0.0.1:9"],
                                  msg=r"cannot reach the Dask scheduler at 'tcp://127\.0\.0\.1:9'.*drop --scheduler"),
    "scheduler-not-a-url": dict(from_done=False, args=["campaign", "{toml}", "-o", "{out}", "--scheduler", "notaurl"],
                                msg=r"cannot reach the Dask scheduler at 'notaurl'"),
    "scheduler-tls-without-security": dict(from_done=False, args=["campaign", "{toml}", "-o", "{out}",
                                                                  "--scheduler", "tls://127.0.0.1:9"],
                                           msg=r"cannot reach the Dask scheduler at 'tls://127\.0\.0\.1:9'"),
    "scheduler-inproc": dict(from_done=False, args=["campaign", "{toml}", "-o", "{out}", "--scheduler", "inproc://x"],
                             msg=r"cannot reach the Dask scheduler at 'inproc://x'"),
    "scheduler-on-resume-leaves-folder": dict(args=["campaign", "{toml}", "-o", "{out}", "--resume", "--scheduler",
                                                    "tcp://127.0.0.1:9"], msg=r"cannot reach the Dask scheduler"),
}
NEEDS_DASK = {k for k in CASES if "scheduler" in k}


@pytest.mark.parametrize("name", sorted(CASES))
def test_store_fault(name, done, tmp_path):
    pytest.importorskip("pyarrow", reason="the store cases name Parquet run files (the CSV store's identity is "
                        "tested in tests/test_campaign_store.py)")
    case = CASES[name]
    if name in NEEDS_DASK:
        pytest.importorskip("distributed")
    args = _setup(case, done, tmp_path)
    before = _snapshot(*(p for p in tmp_path.iterdir()))
    try:
        p = _cli(*args, timeout=120)
    finally:
        while _HOLDERS:
            h = _HOLDERS.pop()
            h.kill()
            h.wait()
    after = _snapshot(*(q for q in tmp_path.iterdir()))
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr and len(lines) == 1, p.stderr
    assert lines[0].startswith("granchute campaign: error: "), lines
    import re

    assert re.search(case["msg"], lines[0]), lines[0]
    assert p.stdout == ""
    assert after == before  # no partial output, the inputs and the folder unchanged


PRECHECK = {
    "theta-above-delta2": (dict(theta="[29.0, 40.0]"), r"run 4 \(theta_deg=40, froude=0\.9, frequency_hz=2\): "
                                                       r"\[flow\] theta_deg=40 is at or above delta2"),
    "frequency-above-nyquist": (dict(freqs="[2.0, 15000.0]"), r"run 1 .*frequency_hz = 15000 is not below the "
                                                              r"Nyquist frequency 10000 Hz.*raise fs_hz"),
    "record-under-two-periods": (dict(duration=0.1, freqs="[2.0, 4.0]"), r"duration_s = 0\.1 holds fewer than 2 "
                                                                         r"periods of frequency_hz = 2; record longer"),
    "absurd-duration": (dict(duration=1e9), r"3 probes x 2e\+13 samples \(duration_s = 1e\+09, fs_hz = 20000\) needs "
                                            r"about 3\.06e\+03 TiB of memory, above the limit .*--allow-large"),
    "absurd-froude": (dict(froude="[0.9, 1e6]"), r"run 2 .*froude=1e\+06.*\[flow\] froude=1e\+06 is above 10000.*"
                                                 r"give 0 < F <= 10000"),
}


@pytest.mark.parametrize("name", sorted(PRECHECK))
def test_campaign_precheck_refuses_before_anything_is_written(name, tmp_path):
    kw, msg = PRECHECK[name]
    toml = _tiny(tmp_path / "c.toml", **kw)
    before = toml.read_bytes()
    p = _cli("campaign", toml, "-o", tmp_path / "o", "--no-progress", timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 1 and "Traceback" not in p.stderr and len(lines) == 1, p.stderr
    import re

    assert re.search(msg, lines[0]), lines[0]
    assert not (tmp_path / "o").exists() and toml.read_bytes() == before


SCENE = """[flow]
material = "glass-beads"
theta_deg = 29.0
froude = 1.0
[forcing]
frequency_hz = 3.0
amplitude_mm = 0.05
[probes]
x_m = {x_m}
[record]
duration_s = {duration}
fs_hz = {fs}
"""


@pytest.mark.parametrize("kw,msg", [
    (dict(duration=1e9, fs=20000, x_m="[0.06, 0.16]"), r"2 probes x 2e\+13 samples.*TiB of memory, above the limit"),
    (dict(duration=2.0, fs=1e12, x_m="[0.06, 0.16]"), r"2 probes x 2e\+12 samples \(duration_s = 2, fs_hz = 1e\+12\)"),
    (dict(duration=2.0, fs=20000, x_m=str([0.06 + 1e-6 * i for i in range(200000)])),
     r"200000 probes x 4e\+04 samples .*--allow-large"),
], ids=["duration", "rate", "probes"])
def test_simulate_refuses_absurd_sizes(tmp_path, kw, msg):
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE.format(**kw))
    p = _cli("simulate", scene, "-o", tmp_path / "r.npz", timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 1 and "Traceback" not in p.stderr and len(lines) == 1, p.stderr
    import re

    assert re.search(msg, lines[0]), lines[0]
    assert sorted(q.name for q in tmp_path.iterdir()) == ["s.toml"]


def test_allow_large_lets_a_scene_above_the_time_limit_run(tmp_path, monkeypatch):
    """The flag overrides the limit; the estimate is the same either way."""
    from granchute import scene as scene_mod
    from granchute.scene import _cost

    (tmp_path / "s.toml").write_text(SCENE.format(duration=2.0, fs=20000, x_m="[0.06, 0.16]"))
    sc = scene_mod.load_scene(tmp_path / "s.toml")
    cost = _cost.check_cost(sc)
    assert cost.samples == 40000 and cost.n_probes == 2
    assert cost.memory_bytes >= _cost.BYTES_PER_SAMPLE * 2 * 40000
    monkeypatch.setattr(_cost, "MAX_SECONDS", cost.seconds / 2)
    from granchute.errors import SceneError

    with pytest.raises(SceneError, match=r"takes about .* per run, above the limit .*--allow-large"):
        _cost.check_cost(sc)
    assert _cost.check_cost(sc, allow_large=True) == cost
