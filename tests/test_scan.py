"""A spatial scan (``analyze --scan``): a fixed reference probe and a moved one (Forterre & Pouliquen 2003, fig. 10).

Virtual recordings (glass beads, 29°, F = 1.0, 3 Hz, exact linear propagator, detector noise): the
truth is the theory's σ and v_φ per harmonic. Each run has its own forcing amplitude, which the
normalisation by the reference probe must remove.
"""

from __future__ import annotations

import contextlib
import io
import json
from functools import cache

import numpy as np
import pytest

from granchute import dispersion
from granchute.errors import RecordingError

X_REF_M = 0.06
POSITIONS_M = (0.08, 0.11, 0.16, 0.22, 0.31, 0.40, 0.52, 0.66)
SEEDS = (0, 1, 2, 3)


@cache
def _recording(x_m, seed, amplitude_mm, x_ref_m=X_REF_M):
    from granchute import scene

    sc = {"flow": {"material": "glass-beads", "theta_deg": 29.0, "froude": 1.0, "model": "viscous",
                   "solver": "linear"},
          "forcing": {"frequency_hz": 3.0, "amplitude_mm": amplitude_mm},
          "probes": {"x_m": [x_ref_m, x_m]}, "record": {"duration_s": 4.0, "fs_hz": 20000, "seed": seed}}
    return scene.run_scene(scene.load_scene(sc)).with_overrides(source=f"x{x_m:g}-s{seed}")


@cache
def _scan_tables(seed, positions=POSITIONS_M):
    recs = [_recording(x, 100 * seed + i, 0.02 * (1 + 0.1 * i)) for i, x in enumerate(positions)]
    return recs, [dispersion.analyze_recording(r, harmonics=3) for r in recs]


def test_eight_positions_recover_sigma_and_v_phi_within_errors_that_are_not_too_large():
    pulls_sigma, pulls_v = [], []
    for seed in SEEDS:
        recs, tables = _scan_tables(seed)
        scan = dispersion.analyze_scan(tables)
        truth = {h["harmonic"]: h for h in recs[0].truth()["harmonics"]}
        for e in scan.entries:
            assert e.method == "scan" and e.cycle_resolution == "close-pair+progressive"
            pulls_sigma.append((e.sigma_per_m - truth[e.harmonic]["sigma_per_m"]) / e.sigma_err_per_m)
            pulls_v.append((e.phase_velocity_m_s - truth[e.harmonic]["phase_velocity_m_s"])
                           / e.phase_velocity_err_m_s)
    for pulls in (np.array(pulls_sigma), np.array(pulls_v)):
        assert np.all(np.abs(pulls) < 4), pulls
        rms = float(np.sqrt(np.mean(pulls**2)))
        assert 0.5 <= rms <= 2.0, (rms, pulls)  # errors neither 2x too large nor 2x too small


def test_the_profile_is_normalised_by_each_runs_reference_probe():
    recs, tables = _scan_tables(0)
    scan = dispersion.analyze_scan(tables)
    assert scan.x_m[0] == X_REF_M and np.all(np.diff(scan.x_m) > 0)
    sigma = recs[0].truth()["harmonics"][0]["sigma_per_m"]
    # the forcing differs by up to 70 % between runs; the ratios follow exp(σ Δx) regardless
    expected = np.exp(sigma * (scan.x_m - X_REF_M))
    assert np.allclose(scan.amplitude_ratio[:, 0], expected, rtol=0.05)
    probes = scan.probes()
    assert probes[0]["amplitude_ratio"][0] == 1.0 and probes[0]["phase_rad"][0] == 0.0
    assert np.all(np.diff([p["phase_unwrapped_rad"][0] for p in probes]) > 0)


def test_a_gap_larger_than_the_data_allow_is_not_unwrapped():
    # the first position 10 cm from the reference: 0.94 wavelength at 3 Hz, no safe first step
    _, tables = _scan_tables(0, positions=(0.16, 0.22, 0.31, 0.40, 0.52, 0.66))
    scan = dispersion.analyze_scan(tables)
    e = scan.entries[0]
    assert e.phase_velocity_m_s is None and e.cycle_resolution is None
    assert e.sigma_per_m is not None  # σ needs no cycle count
    assert any("cannot be unwrapped" in w and "add positions in between" in w for w in scan.warnings)


def test_recordings_without_one_fixed_probe_are_refused():
    _, tables = _scan_tables(0)
    other = dispersion.analyze_recording(_recording(0.30, 9, 0.02, x_ref_m=0.10), harmonics=3)
    with pytest.raises(RecordingError, match="exactly one fixed reference probe"):
        dispersion.analyze_scan([*tables[:3], other])


def test_cli_scan_json(tmp_path):
    from granchute.cli import main
    from granchute.recording import write_recording

    recs, _ = _scan_tables(1)
    paths = [str(write_recording(r, tmp_path / f"{r.source}.npz")) for r in recs]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["analyze", *paths, "--scan", "--harmonics", "2", "--json"])
    assert status == 0, err.getvalue()

    def refuse(token):
        raise AssertionError(f"{token} in the JSON")

    doc = json.loads(out.getvalue(), parse_constant=refuse)
    scan_rows = [r for r in doc["dispersion"] if r["method"] == "scan"]
    assert [r["harmonic"] for r in scan_rows] == [1, 2]
    assert all(r["phase_velocity_m_s"] is not None and r["recording"] == " + ".join(paths) for r in scan_rows)
    assert len([r for r in doc["dispersion"] if r["method"] == "pair"]) == len(paths) * 2
    profile = [p for p in doc["probes"] if p.get("scan")]
    assert len(profile) == len(paths) + 1 and profile[0]["x_m"] == X_REF_M
