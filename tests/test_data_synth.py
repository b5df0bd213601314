"""data_synth: the planted recordings carry the dispersion relation they say they carry."""

import math

import numpy as np
import pytest
from scipy.signal import csd, welch

from data_synth.make_samples import SAMPLES, make_samples
from data_synth.planted import planted_from_theory, planted_recording, theory_curves
from granchute.errors import PhysicsDomainError
from granchute.recording import read_recording
from granchute.theory import dispersion, flow_state

X = np.array([0.06, 0.16, 0.66])


def _dh(rec, block=100):
    """Counts -> δh [m] at fs/block, and the block-centre times since t0 (Beer–Lambert inverted, the paper's §3.2)."""
    c = rec.intensity.astype(np.float64) - rec.dark_counts
    n = c.shape[1] // block * block
    c = c[:, :n].reshape(c.shape[0], -1, block).mean(axis=2)
    lnI = np.log(c)
    dh = -rec.la_m * (lnI - lnI.mean(axis=1, keepdims=True))
    t = (np.arange(dh.shape[1]) * block + (block - 1) / 2) / rec.fs_hz
    return dh, t


def _harmonic(dh, t, f):
    """Least squares of DC + trend + cos + sin: amplitude a and phase φ of a cos(2π f t - φ)."""
    A = np.column_stack([np.ones_like(t), t, np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)])
    coef = np.linalg.lstsq(A, dh.T, rcond=None)[0]
    return np.hypot(coef[2], coef[3]), np.arctan2(coef[3], coef[2])


def test_planted_harmonics_grow_and_travel_as_planted():
    sig, vph = [2.0, 1.2], [0.33, 0.32]
    rec = planted_recording(f0_hz=3.0, harmonics=[(5e-5, 0.3), (2e-5, 1.0)], sigma_per_m=sig,
                            phase_velocity_m_s=vph, probe_x_m=X, duration_s=4.0, seed=11, t0_s=2.0)
    truth = rec.truth()
    assert [h["harmonic"] for h in truth["harmonics"]] == [1, 2]
    assert truth["harmonics"][1] == pytest.approx({"harmonic": 2, "frequency_hz": 6.0, "sigma_per_m": 1.2,
                                                   "phase_velocity_m_s": 0.32, "amplitude_m": 2e-5, "phase_rad": 1.0})
    assert rec.forcing_hz == 3.0 and rec.h_m == 3e-3 and rec.intensity.dtype == np.int16
    dh, t = _dh(rec)
    for k, (s, v, (a0, p0)) in enumerate(zip(sig, vph, [(5e-5, 0.3), (2e-5, 1.0)], strict=True)):
        f = 3.0 * (k + 1)
        a, phi = _harmonic(dh, t, f)
        np.testing.assert_allclose(a, a0 * np.exp(s * X), rtol=0.01)
        planted = p0 + 2 * np.pi * f * X / v
        assert np.abs(np.angle(np.exp(1j * (phi - planted)))).max() < 0.01
        # growth rate and phase velocity from the far pair, the cycle count taken from the planted phase
        sigma = math.log(a[2] / a[0]) / (X[2] - X[0])
        dphi = phi[2] - phi[0]
        dphi += 2 * np.pi * round((planted[2] - planted[0] - dphi) / (2 * np.pi))
        assert sigma == pytest.approx(s, abs=0.02)
        assert 2 * np.pi * f * (X[2] - X[0]) / dphi == pytest.approx(v, rel=2e-4)


def test_broadband_noise_carries_the_phase_delay_and_the_growth():
    sigma, velocity, _state = theory_curves("glass-beads", 29.0, froude=1.02)
    rec = planted_recording(f0_hz=3.0, harmonics=[(0.0, 0.0)], sigma_per_m=sigma, phase_velocity_m_s=velocity,
                            probe_x_m=X, duration_s=40.0, noise_mm=0.05, noise_band_hz=(0.1, 30.0), seed=5)
    dh, _t = _dh(rec)
    fs = rec.fs_hz / 100
    assert np.std(dh[0]) == pytest.approx(0.05e-3 * np.sqrt(np.mean(np.exp(2 * sigma(np.linspace(0.1, 30, 300))
                                                                             * X[0]))), rel=0.1)
    f, pxy = csd(dh[0], dh[1], fs=fs, nperseg=2000)
    _, pxx = welch(dh[0], fs=fs, nperseg=2000)
    band = (f > 1.0) & (f < 20.0)
    dx = X[1] - X[0]
    planted = 2 * np.pi * f[band] * dx / velocity(f[band])
    assert planted.max() > 2 * np.pi  # several cycles between the probes: the wrapped phase is not enough
    resid = np.angle(pxy[band] * np.exp(1j * planted))  # scipy: Pxy = conj(X) Y, so arg Pxy = -phase delay
    # 10 Welch segments and a coherence ~0.9 (0.3 s of travel in 2 s segments) give ~0.1 rad per bin
    assert abs(resid.mean()) < 0.03 and np.sqrt(np.mean(resid**2)) < 0.12
    # growth from the spectra at the near and far probes (a PSD ratio: blind to the 2 s travel time)
    _, p2 = welch(dh[2], fs=fs, nperseg=2000)
    dx2 = X[2] - X[0]
    low = (f > 1.0) & (f < 9.0)  # above, the far probe's damped waves sink into the detector noise
    err = 0.5 * np.log(p2[low] / pxx[low]) - sigma(f[low]) * dx2
    assert abs(err.mean()) < 0.05 and np.sqrt(np.mean(err**2)) < 0.25  # 20 segments: ~0.2 per bin
    assert np.ptp(sigma(f[low]) * dx2) > 1.0  # the growth varies across the band: a flat gain would fail


def test_planted_from_theory_plants_the_viscous_curve():
    rec = planted_from_theory(material="sand", theta_deg=35.0, froude=1.0, f0_hz=4.0, n_harmonics=3,
                              duration_s=0.5, seed=1)
    state = flow_state("sand", 35.0, froude=1.0)
    curve = dispersion(state, [4.0, 8.0, 12.0])
    truth = rec.truth()
    np.testing.assert_allclose([h["sigma_per_m"] for h in truth["harmonics"]], curve.sigma_per_m, atol=2e-3)
    np.testing.assert_allclose([h["phase_velocity_m_s"] for h in truth["harmonics"]], curve.phase_velocity_m_s,
                               rtol=1e-4)
    assert truth["harmonics"][2]["sigma_per_m"] < 0  # above the cutoff (11.3 Hz)
    assert rec.material == "sand" and rec.theta_deg == 35.0 and rec.h_m == pytest.approx(state.h_m)
    assert rec.la_m == pytest.approx(1.82 * 0.8e-3)
    assert truth["theory"]["froude"] == pytest.approx(1.0)
    assert rec.extra["saturated_fraction"].max() == 0  # the gain is set for the thick, dark sand layer


def test_planted_bad_input():
    with pytest.raises(PhysicsDomainError, match="one per harmonic"):
        planted_recording(f0_hz=3.0, harmonics=[(1e-5, 0.0)], sigma_per_m=[1.0, 2.0], phase_velocity_m_s=[0.3],
                          duration_s=0.1)
    with pytest.raises(PhysicsDomainError, match="raise flow_fs_hz"):
        planted_recording(f0_hz=900.0, harmonics=[(1e-5, 0.0)], sigma_per_m=[1.0], phase_velocity_m_s=[0.3],
                          duration_s=0.1)


def test_make_samples_writes_the_readme_recordings(tmp_path):
    paths = make_samples(tmp_path, duration_s=0.5)
    assert [p.name for p in paths] == [f"{name}.npz" for name in SAMPLES]
    beads, sand = (read_recording(p) for p in paths)
    assert (beads.material, beads.theta_deg, sand.material, sand.theta_deg) == ("glass-beads", 29.0, "sand", 35.0)
    assert beads.truth()["harmonics"][0]["frequency_hz"] == 3.0 and beads.n_probes == 3
    assert sum(p.stat().st_size for p in paths) < 1_000_000
