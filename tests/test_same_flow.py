"""Several recordings of one flow (``analyze --same-flow``): the frequency chain and the linearity check.

Recordings from the virtual chute (glass beads, 29°, F = 1.0, two probes 60 cm apart, no natural
noise): the truth is the theory's σ and v_φ per harmonic, carried by each recording.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from granchute import dispersion
from granchute.errors import RecordingError

FREQUENCIES_HZ = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0)
X_M = (0.06, 0.66)
V_TRUE_1HZ = 0.336  # the theory's v_phi at 1 Hz for this flow [m/s], to 1e-3


def _scene(frequency_hz, amplitude_mm, *, solver, seed, x_m=X_M, theta_deg=29.0, duration_s=5.0):
    return {"flow": {"material": "glass-beads", "theta_deg": theta_deg, "froude": 1.0, "model": "viscous",
                     "solver": solver},
            "forcing": {"frequency_hz": frequency_hz, "amplitude_mm": amplitude_mm},
            "probes": {"x_m": list(x_m)}, "record": {"duration_s": duration_s, "fs_hz": 20000, "seed": seed}}


@cache
def _recording(frequency_hz, amplitude_mm, solver="linear", seed=1, theta_deg=29.0):
    from granchute import scene

    rec = scene.run_scene(scene.load_scene(_scene(frequency_hz, amplitude_mm, solver=solver, seed=seed,
                                                  theta_deg=theta_deg, duration_s=5.0 if solver == "linear" else 4.0)))
    return rec.with_overrides(source=f"f{frequency_hz:g}-a{amplitude_mm:g}-{solver}")


@cache
def _chain_tables():
    recs = [_recording(f, 0.05, seed=int(f)) for f in FREQUENCIES_HZ]
    return recs, [dispersion.analyze_recording(r, harmonics=4) for r in recs]


def _truth(rec):
    return {h["harmonic"]: h for h in rec.truth()["harmonics"]}


def _strong(table, k):
    """Harmonic k (1-based) is well above the noise at both probes (amplitude > 10 of its errors)."""
    h = table.harmonics
    return bool(np.all(h.amplitude[:, k - 1] > 10 * h.amplitude_err[:, k - 1]))


def test_the_chain_resolves_every_harmonic_above_the_noise_to_a_tenth_of_a_percent():
    recs, tables = _chain_tables()
    res = dispersion.analyze_same_flow(tables, recordings=recs, speed_guess_m_s=1.1 * V_TRUE_1HZ)
    checked = 0
    for rec, table in zip(recs, res.tables, strict=True):
        truth = _truth(rec)
        for e in table.entries:
            if not _strong(table, e.harmonic) or e.harmonic not in truth:
                continue
            assert e.cycle_resolution in ("speed-guess", "frequency-chain"), (table.recording, e)
            assert e.phase_velocity_m_s is not None, (table.recording, e.harmonic)
            rel = e.phase_velocity_m_s / truth[e.harmonic]["phase_velocity_m_s"] - 1
            assert abs(rel) < 1e-3, (table.recording, e.harmonic, rel)
            assert 0 < e.cycle_margin <= 0.5
            checked += 1
    # every fundamental, and the harmonics of the lower frequencies
    assert checked >= len(FREQUENCIES_HZ) + 6
    assert all(t.entries[0].cycle_resolution is not None for t in res.tables)
    assert any("--speed-guess-m-s" in w for w in res.warnings)  # the chain says what it rests on


def test_at_22_cycles_the_chain_fixes_a_count_that_the_same_guess_could_not():
    recs, tables = _chain_tables()
    res = dispersion.analyze_same_flow(tables, recordings=recs, speed_guess_m_s=1.1 * V_TRUE_1HZ)
    e12 = res.tables[-1].entries[0]
    assert e12.cycles == 22 and e12.cycle_resolution == "frequency-chain"
    # a 10 % guess predicts 2 cycles fewer at 12 Hz: on its own it cannot fix this count
    predicted = 12.0 * 0.6 / (1.1 * V_TRUE_1HZ)
    assert abs(predicted - e12.delta_phase_rad / (2 * math.pi)) > 1.5


def test_without_a_seed_nothing_is_guessed():
    recs, tables = _chain_tables()
    res = dispersion.analyze_same_flow(tables, recordings=recs)
    assert all(e.phase_velocity_m_s is None for t in res.tables for e in t.entries)
    assert any("unresolved" in w and "--speed-guess-m-s" in w for t in res.tables for w in t.warnings)


def test_a_chained_count_the_recording_contradicts_is_not_reported():
    recs, tables = _chain_tables()
    t3 = tables[2]  # 3 Hz: pretend its own data fixed the fundamental one cycle off
    phase, method, margin = t3.cycles.phase_rad.copy(), t3.cycles.method.copy(), t3.cycles.margin.copy()
    truth_cycles = 3.0 * 0.6 / _truth(recs[2])[1]["phase_velocity_m_s"]
    wrapped = (t3.harmonics.phase_rad[1, 0] - t3.harmonics.phase_rad[0, 0]) % (2 * math.pi)
    phase[1, 0] = wrapped + 2 * math.pi * (math.floor(truth_cycles) + 1)
    method[1, 0], margin[1, 0] = "close-pair", 0.4
    bad = replace(t3, cycles=replace(t3.cycles, phase_rad=phase, method=method, margin=margin))
    res = dispersion.analyze_same_flow([*tables[:2], bad, *tables[3:]], speed_guess_m_s=1.1 * V_TRUE_1HZ)
    e = res.tables[2].entries[0]
    assert e.phase_velocity_m_s is None and e.cycle_resolution is None
    assert any("disagrees with the recording's own (close-pair)" in w for w in res.warnings)
    assert res.tables[-1].entries[0].phase_velocity_m_s is not None  # the chain goes on past it


def test_recordings_of_different_flows_are_refused_naming_the_value():
    a, b = _recording(3.0, 0.05, seed=3), _recording(3.0, 0.05, seed=3, theta_deg=30.0)
    with pytest.raises(RecordingError, match=r"theta_deg=30\.0 but .* theta_deg=29\.0"):
        dispersion.check_same_flow([a, b])
    moved = a.with_overrides(probe_x_m=np.array([0.06, 0.70]), source="moved")
    with pytest.raises(RecordingError, match="probe_x_m"):
        dispersion.check_same_flow([a, moved])


@cache
def _amplitude_tables():
    """3 Hz at three forcing amplitudes, all by the finite-volume solver (so that only the amplitude differs)."""
    recs = [_recording(3.0, a, solver="nonlinear", seed=7) for a in (0.02, 0.05, 0.25)]
    return recs, [dispersion.analyze_recording(r, harmonics=2) for r in recs]


@pytest.mark.slow
def test_the_linearity_check_flags_the_strong_forcing_and_passes_the_weak():
    recs, tables = _amplitude_tables()
    res = dispersion.analyze_same_flow(tables)
    rows = res.to_dict()
    fund = {r["recording"]: r for r in rows if r["harmonic"] == 1 and r["method"] == "pair"}
    weak, mid, strong = (fund[r.source] for r in recs)
    assert strong["linearity"] == "nonlinear"
    assert abs(strong["sigma_amplitude_shift_per_m"]) > 3 * strong["sigma_amplitude_shift_err_per_m"]
    assert mid["linearity"] == "linear" and weak["linearity"] == "linear"
    assert weak["sigma_amplitude_shift_per_m"] == 0.0
    assert any("too strong" in w and recs[2].source in w for w in res.warnings)
    assert recs[0].source not in " ".join(res.warnings)


def _cli(argv):
    from granchute.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(argv)
    return status, out.getvalue(), err.getvalue()


def _no_nan(text):
    def refuse(token):
        raise AssertionError(f"{token} in the JSON")
    return json.loads(text, parse_constant=refuse)


def test_cli_same_flow_keeps_the_analyze_contract(tmp_path):
    from granchute.recording import write_recording

    recs, _ = _chain_tables()
    paths = [str(write_recording(r, tmp_path / f"{r.source}.npz")) for r in recs[:5]]
    status, out, err = _cli(["analyze", *paths, "--same-flow", "--harmonics", "2", "--json",
                             "--speed-guess-m-s", str(1.1 * V_TRUE_1HZ), "-o", str(tmp_path / "table.csv")])
    assert status == 0, err
    doc = _no_nan(out)
    assert {"recordings", "dispersion", "probes", "warnings"} <= doc.keys()
    rows = doc["dispersion"]
    assert len(rows) == 5 * 2 and {r["recording"] for r in rows} == set(paths)
    assert all({"linearity", "sigma_amplitude_shift_per_m", "cycle_resolution"} <= r.keys() for r in rows)
    assert all(r["linearity"] is None for r in rows)  # one amplitude per frequency: nothing to compare
    assert all(r["cycle_resolution"] in ("speed-guess", "frequency-chain") for r in rows if r["harmonic"] == 1)
    header = (tmp_path / "table.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "recording" and header[-3:] == ["linearity", "sigma_amplitude_shift_per_m",
                                                        "sigma_amplitude_shift_err_per_m"]


def test_cli_same_flow_refuses_another_flow_in_one_line(tmp_path):
    from granchute.recording import write_recording

    a = write_recording(_recording(3.0, 0.05, seed=3), tmp_path / "a.npz")
    b = write_recording(_recording(3.0, 0.05, seed=3, theta_deg=30.0), tmp_path / "b.npz")
    status, out, err = _cli(["analyze", str(a), str(b), "--same-flow", "--harmonics", "1"])
    assert status == 1 and out == ""
    assert len(err.strip().splitlines()) == 1 and "theta_deg=30" in err
    status, _, err = _cli(["analyze", str(a), "--same-flow"])
    assert status == 2 and "several recordings" in err
