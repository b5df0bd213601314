"""granchute.dispersion and `granchute analyze`: recovery of a planted σ(f), v_φ(f) from data_synth
recordings (drift, flicker, int16, natural noise, 40 cycles between far probes), the cycle-count
trap of group-delay methods, null-with-warning, bounded memory, and the CLI contract."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from data_synth.planted import planted_recording
from granchute import dispersion
from granchute.recording import Recording, write_recording
from tests._chain_synth import sigma, v_phi

HARM = [(2e-4, 0.3), (1e-4, 1.0), (5e-5, -2.0), (3e-5, 0.5)]


def _planted(x, *, seed=4, noise_mm=0.02, vel=v_phi, duration_s=20.0, fs_hz=20000.0, f0=5.0):
    return planted_recording(f0_hz=f0, harmonics=HARM, sigma_per_m=sigma, phase_velocity_m_s=vel, probe_x_m=x,
                             duration_s=duration_s, fs_hz=fs_hz, noise_mm=noise_mm, noise_band_hz=(0.1, 40.0),
                             seed=seed)


@pytest.mark.parametrize("x", [(0.06, 0.10, 0.66), (0.06, 0.66)], ids=["3-probes", "2-probes"])
def test_recovers_planted_sigma_and_phase_velocity(x):
    rec = _planted(x)
    assert rec.intensity.dtype == np.int16
    tab = dispersion.analyze_recording(rec, harmonics=4)
    assert tab.forcing_hz == rec.forcing_hz == 5.0 and tab.forcing_hz_source == "given"
    assert isinstance(tab.block, int) and tab.block >= 1
    assert tab.n_nonpositive == tab.n_saturated == (0,) * len(x)
    truth = {h["harmonic"]: h for h in rec.truth()["harmonics"]}
    assert {e.harmonic for e in tab.entries} == {1, 2, 3, 4}
    far = [e for e in tab.entries if e.method == "pair" and e.probe_indices == (0, len(x) - 1)]
    assert max(e.cycles for e in far) >= 40  # 40 whole cycles between the far probes at harmonic 4
    for e in tab.entries:
        h = truth[e.harmonic]
        assert e.cycle_resolution is not None and e.cycle_margin > 0  # the margin carries the estimate's uncertainty
        assert abs(e.sigma_per_m - h["sigma_per_m"]) <= 3 * e.sigma_err_per_m, e
        assert abs(e.phase_velocity_m_s / h["phase_velocity_m_s"] - 1) <= 2e-3, e
        assert np.isfinite(e.phase_velocity_err_m_s) and e.phase_velocity_err_m_s > 0


def _group_delay_cycles(rec, tab):
    """What a cross-correlation (group-delay) method would take as the cycle count, per harmonic."""
    from granchute.signal import recording_to_dh

    d = recording_to_dh(rec)
    a, b = d.dh[0].astype(float), d.dh[1].astype(float)
    A, B = np.fft.rfft(a * np.hanning(a.size)), np.fft.rfft(b * np.hanning(b.size))
    f = np.fft.rfftfreq(a.size, 1 / d.fs_hz)
    S = np.conj(A * np.conj(B))
    keep = (f > 0.2) & (f < 40)
    for fh in [*tab.harmonics.frequency_hz, 50.0]:
        keep &= np.abs(f - fh) > 1.0
    G = np.where(keep, S / np.abs(S), 0)
    lag = np.argmax(np.fft.irfft(G, a.size)[: a.size // 2]) / d.fs_hz
    out = []
    for k, fh in enumerate(tab.harmonics.frequency_hz):
        dw = tab.harmonics.phase_rad[1, k] - tab.harmonics.phase_rad[0, k]
        out.append(round((2 * np.pi * fh * lag - dw) / (2 * np.pi)))
    return out, lag


def test_group_delay_method_picks_the_wrong_cycle_granchute_does_not():
    """Strong dispersion: the group velocity differs from v_φ by 10-25 % at 1-5 Hz, so the
    cross-correlation delay predicts the wrong whole number of cycles at 40 cycles."""
    def vel(f):
        return v_phi(f, b=0.3, f1=3.0)

    x = (0.06, 0.66)
    rec = _planted(x, vel=vel, seed=11)
    tab = dispersion.analyze_recording(rec, harmonics=4)
    gd, lag = _group_delay_cycles(rec, tab)
    true_cycles = []
    for e in tab.entries:
        f = e.frequency_hz
        true_dphi = 2 * np.pi * f * 0.6 / float(vel(f))
        dw = tab.harmonics.phase_rad[1, e.harmonic - 1] - tab.harmonics.phase_rad[0, e.harmonic - 1]
        true_cycles.append(round((true_dphi - dw) / (2 * np.pi)))
        # the broadband phase delay is 0.2 cycles off here with a 3σ uncertainty of 0.4 cycles: an
        # entry is either left unresolved or resolved right, never given the group delay's count
        assert e.cycle_resolution in ("broadband", None)
        if e.cycle_resolution is not None:
            assert abs(e.phase_velocity_m_s / float(vel(f)) - 1) < 2e-3
    assert any(g != t for g, t in zip(gd, true_cycles, strict=True)), (gd, true_cycles, lag)


def test_unresolved_cycle_count_is_null_with_a_warning_and_a_guess_resolves_it():
    rec = _planted((0.06, 0.66), noise_mm=0.0, duration_s=10.0)
    tab = dispersion.analyze_recording(rec, harmonics=2)
    for e in tab.entries:
        assert e.phase_velocity_m_s is None and e.cycle_resolution is None
        assert e.sigma_per_m is not None  # σ never needs the cycle count
    assert any("unresolved" in w for w in tab.warnings)
    v1 = float(v_phi(5.0))
    tab = dispersion.analyze_recording(rec, harmonics=2, speed_guess_m_s=1.005 * v1, speed_guess_rel_err=0.01)
    e = tab.entries[0]
    assert e.cycle_resolution == "speed-guess" and e.phase_velocity_m_s == pytest.approx(v1, rel=2e-3)


def test_bounded_memory_equals_in_memory(tmp_path):
    """A 120 MB recording (3 probes: cycles fixed progressively) analysed by a child whose data
    segment is limited to 90 MB above its imports (it cannot even load the samples) gives the
    in-memory numbers."""
    base = _planted((0.06, 0.10, 0.66), duration_s=20.0, fs_hz=10000.0)
    big = np.tile(base.intensity, (1, 100))  # 100 whole cycles per tile: harmonics stay continuous
    rec = Recording(intensity=big, fs_hz=base.fs_hz, probe_x_m=base.probe_x_m, la_m=base.la_m, forcing_hz=5.0)
    path = tmp_path / "big.npz"
    write_recording(rec, path)
    assert path.stat().st_size > 110e6
    mem = dispersion.analyze_recording(rec, harmonics=3, block=50, broadband=False,
                                      chunk_samples=1 << 18).to_dict()
    del big, rec
    child = textwrap.dedent(f"""
        import json, resource, sys
        import numpy as np
        from granchute import dispersion
        from granchute.recording import read_recording
        def vmdata():
            for line in open('/proc/self/status'):
                if line.startswith('VmData:'):
                    return int(line.split()[1]) * 1024
        lim = vmdata() + 90 * 2**20
        resource.setrlimit(resource.RLIMIT_DATA, (lim, lim))
        if sys.argv[1] == 'load':
            try:
                read_recording({str(path)!r})
            except MemoryError:
                print('MemoryError'); sys.exit(0)
            print('loaded'); sys.exit(0)
        t = dispersion.analyze_file({str(path)!r}, harmonics=3, block=50, broadband=False, chunk_samples=1 << 18)
        print(json.dumps(t.to_dict()))
    """)
    load = subprocess.run([sys.executable, "-c", child, "load"], capture_output=True, text=True)
    assert "MemoryError" in load.stdout + load.stderr, (load.stdout, load.stderr[-500:])
    out = subprocess.run([sys.executable, "-c", child, "analyze"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-1000:]
    rows = json.loads(out.stdout)
    assert len(rows) == len(mem) and all(m["phase_velocity_m_s"] is not None for m in mem)
    for r, m in zip(rows, mem, strict=True):
        for key in ("sigma_per_m", "sigma_err_per_m", "phase_velocity_m_s", "phase_velocity_err_m_s"):
            assert r[key] == pytest.approx(m[key], rel=1e-9, abs=1e-12), key


# ------------------------------------------------------------------ CLI
def _cli(*args):
    return subprocess.run([sys.executable, "-m", "granchute", "analyze", *map(str, args)],
                          capture_output=True, text=True)


@pytest.fixture(scope="module")
def two_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("analyze")
    paths = []
    for i, x in enumerate([(0.06, 0.10, 0.66), (0.06, 0.66)]):
        rec = _planted(x, seed=20 + i, duration_s=10.0, fs_hz=10000.0)
        if i == 1:
            rec = Recording(intensity=rec.intensity, fs_hz=rec.fs_hz, probe_x_m=rec.probe_x_m,
                            truth_json=rec.truth_json)  # no L_a, no forcing frequency: estimated
        paths.append(d / f"r{i}.npz")
        write_recording(rec, paths[-1])
    return paths


def test_cli_json_contract_for_several_recordings(two_files, tmp_path):
    out = _cli(*two_files, "--harmonics", "3", "--json", "-o", tmp_path / "t.csv")
    assert out.returncode == 0, out.stderr
    assert "NaN" not in out.stdout and "Infinity" not in out.stdout
    doc = json.loads(out.stdout)
    keys = {"recording", "harmonic", "frequency_hz", "probe_indices", "method", "extraction", "sigma_per_m",
            "sigma_err_per_m", "phase_velocity_m_s", "phase_velocity_err_m_s", "cycle_resolution", "cycle_margin"}
    assert all(keys <= set(r) for r in doc["dispersion"])
    assert {r["recording"] for r in doc["dispersion"]} == {str(p) for p in two_files}
    assert {r["method"] for r in doc["dispersion"]} == {"pair", "fit"}
    assert len(doc["dispersion"]) == 3 * 4 + 3 * 1
    probes = doc["probes"]
    assert len(probes) == 5 and all({"recording", "x_m", "amplitude_m", "phase_rad"} <= set(p) for p in probes)
    assert all(a is not None for a in probes[0]["amplitude_m"])  # L_a from the file
    assert all(a is None for a in probes[4]["amplitude_m"])  # unknown L_a: null, with a warning
    assert any("L_a is unknown" in w for w in doc["warnings"])
    assert any("estimated" in w for w in doc["warnings"])
    assert all(-math.pi <= v <= math.pi for p in probes for v in p["phase_rad"])
    csv = (tmp_path / "t.csv").read_text().splitlines()
    assert csv[0].startswith("recording,harmonic,frequency_hz") and len(csv) == 1 + len(doc["dispersion"])


def test_cli_table_and_flags(two_files):
    out = _cli(two_files[1], "--harmonics", "2", "--forcing-hz", "5", "--la-mm", "3.7",
               "--probe-x-m", "0.06,0.66", "--speed-guess-m-s", "0.29")
    assert out.returncode == 0, out.stderr
    assert "f0 = 5 Hz (given)" in out.stdout and "0-1 pair" in out.stdout


def test_cli_missing_and_corrupt_files_exit_1_in_one_line(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    for p in (tmp_path / "missing.npz", bad):
        out = _cli(p, "--json")
        assert out.returncode == 1 and "Traceback" not in out.stderr
        assert len(out.stderr.strip().splitlines()) == 1 and str(p) in out.stderr


def test_analyze_imports_no_simulator_and_no_fft_planning_library():
    code = ("import sys; from granchute.cli import main; "
            "sys.argv=['granchute']; "
            "import granchute.dispersion, granchute.cli.analyze; "
            "bad=[m for m in ('granchute.optics','granchute.scene','granchute.chute','pyfftw') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
