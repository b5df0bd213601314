"""Scenes: TOML -> plan of the needed stages -> run, and `granchute simulate` (granchute.scene)."""

import json
import logging
import time
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from granchute import scene as scene_mod
from granchute._fileio import dump_toml
from granchute.chute import solver as solver_mod
from granchute.cli import main
from granchute.errors import OptionError, SceneError
from granchute.recording import read_recording
from granchute.theory import dispersion

MINIMAL = """[flow]
material = "glass-beads"
theta_deg = 29.0
froude = 1.02
model = "viscous"
[forcing]
frequency_hz = 3.0
amplitude_mm = 0.25
[probes]
x_m = [0.06, 0.16, 0.66]
[record]
duration_s = 20.0
fs_hz = 100000
seed = 1
"""


def tables(**changes):
    doc = {"flow": {"material": "glass-beads", "theta_deg": 29.0, "froude": 1.02, "model": "viscous"},
           "forcing": {"frequency_hz": 3.0, "amplitude_mm": 0.001},
           "probes": {"x_m": [0.06, 0.66]},
           "record": {"duration_s": 2.0, "fs_hz": 20000, "seed": 3}}
    for k, v in changes.items():
        table, key = k.split("__")
        doc[table][key] = v
    return doc


def test_minimal_scene_of_the_design_loads_and_plans(tmp_path):
    p = tmp_path / "scene.toml"
    p.write_text(MINIMAL)
    sc = scene_mod.load_scene(p)
    assert sc.material.name == "glass-beads" and sc.solver == "auto" and sc.waveform == "air-jet"
    assert sc.alpha == 1.0 and sc.noise_m == 0.0
    pl = scene_mod.plan(sc)
    # 0.25 mm at 3 Hz grows past 0.05 h0 by 0.66 m: the finite-volume solver, and the plan says why
    assert pl.path == "nonlinear" and "finite-volume solver" in pl.reason and ">=" in pl.reason
    assert pl.grid is not None and pl.grid.length_m > 0.66
    assert pl.n_flow_samples == round(20.0 * pl.flow_fs_hz)
    assert (100_000 / pl.flow_fs_hz).is_integer()


def test_linear_scene_never_builds_the_solver_grid_and_computes_only_probe_series(monkeypatch, caplog):
    def forbidden(*a, **k):
        raise AssertionError("the solver must not run for a linear scene")

    monkeypatch.setattr(solver_mod, "solve", forbidden)
    monkeypatch.setattr(solver_mod, "Problem", forbidden)
    sc = scene_mod.load_scene(tables())
    pl = scene_mod.plan(sc)
    assert pl.path == "linear" and pl.grid is None
    assert "exact linear propagator" in pl.reason
    with caplog.at_level(logging.INFO, logger="granchute.scene"):
        series = scene_mod.run_flow(pl)
    assert "exact linear propagator" in caplog.text
    assert series.h_m.shape == (2, pl.n_flow_samples)  # two series, not a field
    rec = scene_mod.run_scene(pl)
    assert rec.intensity.shape == (2, round(2.0 * 20000)) and rec.intensity.dtype == np.int16
    truth = rec.truth()
    assert truth["flow_path"] == "linear"
    th = dispersion(pl.state, [3.0, 6.0])
    assert truth["harmonics"][0]["sigma_per_m"] == pytest.approx(th.sigma_per_m[0])
    assert truth["harmonics"][1]["phase_velocity_m_s"] == pytest.approx(th.phase_velocity_m_s[1])
    assert truth["scene"]["probes"]["x_m"] == [0.06, 0.66]


def test_linear_path_cost_fits_the_campaign_budget():
    """45 runs of 10 s x 3 probes at 100 kHz in ~60 s on 2 cores: the flow part must cost well under 0.5 s."""
    sc = scene_mod.load_scene(tables(forcing__amplitude_mm=0.05, probes__x_m=[0.06, 0.16, 0.66],
                                     record__duration_s=10.0, record__fs_hz=100000, flow__froude=0.75))
    t0 = time.perf_counter()
    pl = scene_mod.plan(sc)
    series = scene_mod.run_flow(pl)
    dt = time.perf_counter() - t0
    assert pl.path == "linear"
    assert series.h_m.shape[0] == 3
    assert dt < 0.3


def test_overrides_for_campaigns():
    sc = scene_mod.load_scene(tables())
    sc2 = sc.with_overrides(theta_deg=28.0, froude=0.9, frequency_hz=5.0, seed=11)
    assert (sc2.theta_deg, sc2.froude, sc2.frequency_hz, sc2.seed) == (28.0, 0.9, 5.0, 11)
    sc3 = sc.with_overrides(h_mm=3.5)
    assert sc3.h_m == pytest.approx(3.5e-3) and sc3.froude is None
    assert scene_mod.plan(sc3).state.h_m == pytest.approx(3.5e-3)
    with pytest.raises(SceneError):
        sc.with_overrides(froude=1.0, h_mm=3.0)


def test_seeded_noise_scene_is_reproducible_and_linear_and_nonlinear_paths_agree():
    base = tables(forcing__waveform="sine", forcing__noise_mm=0.0002, record__duration_s=1.0,
                  probes__x_m=[0.06, 0.16], flow__dx_mm=0.5)
    sc = scene_mod.load_scene(base)
    a = scene_mod.run_flow(scene_mod.plan(sc))
    b = scene_mod.run_flow(scene_mod.plan(sc))
    np.testing.assert_array_equal(a.h_m, b.h_m)
    c = scene_mod.run_flow(scene_mod.plan(sc.with_overrides(seed=4)))
    assert not np.allclose(a.h_m, c.h_m)
    nl = scene_mod.run_flow(scene_mod.plan(sc.with_overrides(solver="nonlinear")))
    assert nl.path == "nonlinear" and nl.solution.final_h_m is None
    amp = np.abs(a.h_m - a.h_m.mean(axis=1, keepdims=True)).max()
    assert np.abs(nl.h_m - a.h_m).max() < 0.02 * amp  # same noise samples, same times: the paths agree


@pytest.mark.parametrize(("doc", "match"), [
    (tables(flow__solver="fast"), "solver"),
    (tables(flow__model="turbulent"), "model"),
    (tables(flow__colour="red"), "unknown keys"),
    (tables(forcing__waveform="square"), "waveform"),
    (tables(flow__theta_deg=19.0), "delta1"),
    (tables(probes__x_m=[-0.1]), "x_m"),
    ({"flow": {"theta_deg": 29.0, "froude": 1.0}, "probes": {"x_m": [0.1]}}, "record"),
    (tables(flow__h_mm=3.0), "exactly one"),
    (tables(record__seed=1.5), "seed"),
])
def test_bad_scenes_are_refused_with_the_key_named(doc, match):
    with pytest.raises(SceneError, match=match):
        scene_mod.plan(scene_mod.load_scene(doc))


def test_cli_simulate_writes_a_recording_and_bad_scenes_exit_1(tmp_path, capsys):
    p = tmp_path / "scene.toml"
    p.write_text(MINIMAL.replace("amplitude_mm = 0.25", "amplitude_mm = 0.001").replace("duration_s = 20.0",
                                                                                      "duration_s = 1.0"))
    out = tmp_path / "rec.npz"
    assert main(["simulate", str(p), "-o", str(out), "--json"]) == 0
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert doc["flow_path"] == "linear"
    assert "linear flow path" in cap.err
    rec = read_recording(out)
    assert rec.intensity.shape == (3, 100_000)
    assert rec.truth()["forcing_hz"] == 3.0
    bad = tmp_path / "bad.toml"
    bad.write_text(MINIMAL.replace('model = "viscous"', 'model = "turbulent"'))
    assert main(["simulate", str(bad), "-o", str(tmp_path / "x.npz")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "model" in err[0]
    assert not (tmp_path / "x.npz").exists()
    bad.write_text("[flow\n")
    assert main(["simulate", str(bad), "-o", str(tmp_path / "x.npz")]) == 1


@pytest.mark.slow
def test_minimal_scene_runs_nonlinear_end_to_end():
    sc = scene_mod.load_scene(tomllib.loads(MINIMAL))
    pl = scene_mod.plan(replace(sc, duration_s=2.0))
    rec = scene_mod.run_scene(pl)
    assert rec.intensity.shape == (3, 200_000)
    truth = rec.truth()
    assert truth["flow_path"] == "nonlinear"
    assert "finite-volume" in truth["flow_path_reason"]


def test_a_nonlinear_scene_slower_than_the_slowest_steady_flow_is_refused_at_plan_time():
    """Sand does not flow steadily below F_min ~ 0.25 (§6.1): the solver's static branch would stop it."""
    doc = {"flow": {"material": "sand", "theta_deg": 35.0, "froude": 0.2, "solver": "nonlinear"},
           "forcing": {"frequency_hz": 5.0, "amplitude_mm": 0.01, "waveform": "sine"},
           "probes": {"x_m": [0.05, 0.1]}, "record": {"duration_s": 1.0, "fs_hz": 1000.0, "seed": 1}}
    with pytest.raises(SceneError, match=r"F_min=0\.25.*static_branch = false"):
        scene_mod.plan(scene_mod.load_scene(doc))
    doc["flow"]["static_branch"] = False
    assert scene_mod.plan(scene_mod.load_scene(doc)).path == "nonlinear"
    doc["flow"].update(static_branch=True, solver="linear")  # the linear theory has no static branch
    assert scene_mod.plan(scene_mod.load_scene(doc)).path == "linear"


def test_the_schema_table_drives_reading_writing_and_overrides():
    doc = tables(flow__dx_mm=0.7, forcing__noise_mm=0.0003, forcing__waveform="sine", forcing__phase_rad=0.2,
                 record__flow_fs_hz=1000.0, forcing__amplitude_mm=0.05)
    sc = scene_mod.load_scene(doc)
    for written in (sc.to_dict(), tomllib.loads(dump_toml(sc.to_dict()))):
        again = scene_mod.load_scene(written)
        for f in scene_mod.Scene.__dataclass_fields__:
            assert getattr(again, f) == getattr(sc, f), f  # bit for bit, mm keys included
    assert {(k.table, k.key) for k in scene_mod.SCENE_KEYS} >= {(t, k) for t in doc for k in doc[t]}
    with pytest.raises(SceneError, match="froude=-1.0 must be positive"):
        sc.with_overrides(froude=-1.0)
    with pytest.raises(OptionError, match="unknown scene keys"):
        scene_mod.load_scene(doc, colour="red")
    base = {k: v for k, v in doc.items()}
    base["flow"] = {"material": "glass-beads"}
    assert scene_mod.load_scene(base, theta_deg=29.0, froude=1.0).froude == 1.0  # a campaign's base scene
    with pytest.raises(SceneError, match=r"\[flow\] needs theta_deg"):
        scene_mod.load_scene(base, froude=1.0)


def test_simulate_never_replaces_an_existing_file_without_force(tmp_path, capsys):
    scene_toml = tmp_path / "s.toml"
    scene_toml.write_text(MINIMAL.replace("amplitude_mm = 0.25", "amplitude_mm = 0.001").replace("duration_s = 20.0",
                                                                                               "duration_s = 1.0"))
    out = tmp_path / "mine.npz"
    out.write_bytes(b"a file granchute did not write")
    assert main(["simulate", str(scene_toml), "-o", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists; give --force" in err[0]
    assert out.read_bytes() == b"a file granchute did not write"
    assert main(["simulate", str(scene_toml), "-o", str(out), "--force"]) == 0
    assert out.read_bytes()[:2] == b"PK"  # an npz now
