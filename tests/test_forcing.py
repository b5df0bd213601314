"""Forcing at the nozzle: the air jet, sines, user waveforms and natural noise (granchute.chute.forcing)."""

import itertools
import math

import numpy as np
import pytest

from granchute.chute import forcing as fz
from granchute.errors import PhysicsDomainError


@pytest.mark.parametrize("name", sorted(k for k in fz.WAVEFORMS if k != "user"))
@pytest.mark.parametrize("f_hz", [1.0, 3.0, 12.0])
def test_registered_waveforms_have_the_requested_fundamental(name, f_hz):
    """amplitude_mm is the amplitude of the fundamental of dh at x = 0 (docs/cli.md, scene TOML)."""
    s = fz.make_forcing(name, f_hz, 2.5e-4)
    t = np.arange(4000) / (4000 * f_hz)  # one period
    y = s.evaluate(t)
    c1 = 2.0 * np.mean(y * np.exp(2j * math.pi * f_hz * t))  # y = Re[c1 exp(-i w t)] + ...
    assert abs(c1) == pytest.approx(2.5e-4, rel=1e-9)
    assert abs(np.mean(y)) < 1e-12  # the base thickness is kept: no mean
    assert s.amplitude_m == pytest.approx(2.5e-4)


def test_sine_is_a_cosine_with_the_paper_phase_convention():
    s = fz.sine(5.0, 1e-4, phase_rad=0.3)
    t = np.linspace(0, 1, 101)
    np.testing.assert_allclose(s.evaluate(t), 1e-4 * np.cos(2 * math.pi * 5 * t - 0.3), atol=1e-18)


def test_air_jet_is_blow_only_and_asymmetric():
    for f in (3.0, 10.0):
        s = fz.air_jet(f, 1e-4)
        y = s.evaluate(np.arange(6000) / (6000 * f))
        # the dent (blow) is deeper than the rebound: the response is not symmetric like a sine
        assert (y.max() + y.min()) / (y.max() - y.min()) < -0.05
        assert s.coefficients_m.size > 10  # rich in harmonics
    y = fz.sine(3.0, 1e-4).evaluate(np.arange(6000) / 18000)
    assert abs(y.max() + y.min()) < 1e-12


def test_air_jet_harmonics_exceed_the_fundamental_more_at_low_frequency():
    """Paper §3.1: harmonics can exceed the fundamental, the more so at low forcing frequency."""
    ratios = [float(np.abs(fz.air_jet(f, 1e-4).coefficients_m[1:]).max() / 1e-4) for f in (1, 2, 3, 5, 10, 20)]
    assert ratios[0] > 1.2  # at 1 Hz a harmonic is clearly above the fundamental
    assert ratios[-1] < 1.0  # at 20 Hz the fundamental dominates
    assert all(a > b for a, b in itertools.pairwise(ratios))


def test_user_waveform_square_wave_harmonics():
    sq = np.where(np.arange(1000) < 500, 1.0, -1.0)
    s = fz.user_waveform(2.0, 1e-4, sq, n_harmonics=9)
    amps = np.abs(s.coefficients_m) / 1e-4
    np.testing.assert_allclose(amps[[0, 2, 4, 6, 8]], [1, 1 / 3, 1 / 5, 1 / 7, 1 / 9], rtol=2e-3)
    np.testing.assert_allclose(amps[[1, 3, 5, 7]], 0, atol=1e-12)
    s2 = fz.user_waveform(2.0, 1e-4, lambda ph: np.sin(2 * np.pi * ph), n_harmonics=5)
    assert s2.amplitude_m == pytest.approx(1e-4)
    np.testing.assert_allclose(np.abs(s2.coefficients_m[1:]), 0, atol=1e-16)


def test_noise_is_seeded_at_the_requested_level_and_band():
    a = fz.natural_noise(2e-5, duration_s=20.0, fs_hz=200.0, seed=7, spectrum="pink", band_hz=(0.5, 30.0))
    b = fz.natural_noise(2e-5, duration_s=20.0, fs_hz=200.0, seed=7, spectrum="pink", band_hz=(0.5, 30.0))
    c = fz.natural_noise(2e-5, duration_s=20.0, fs_hz=200.0, seed=8, spectrum="pink", band_hz=(0.5, 30.0))
    np.testing.assert_array_equal(a.samples_m, b.samples_m)
    assert not np.allclose(a.samples_m, c.samples_m)
    assert np.sqrt(np.mean(a.samples_m**2)) == pytest.approx(2e-5, rel=1e-12)
    f, spec = a.spectrum()
    out = (f < 0.5) | (f > 30.0)
    assert np.abs(spec[out]).max() < 1e-12 * np.abs(spec).max()
    # the spectrum has the requested slope: PSD ~ f^-1 (mean over many random bins)
    sel = (f > 1) & (f < 25)
    slope = np.polyfit(np.log(f[sel]), np.log(np.abs(spec[sel]) ** 2), 1)[0]
    assert slope == pytest.approx(-1.0, abs=0.25)
    white = fz.natural_noise(1e-5, duration_s=20.0, fs_hz=200.0, seed=1, spectrum="white", band_hz=(1.0, 30.0))
    f, spec = white.spectrum()
    sel = (f > 1) & (f < 25)
    assert abs(np.polyfit(np.log(f[sel]), np.log(np.abs(spec[sel]) ** 2), 1)[0]) < 0.25


def test_noise_evaluate_is_periodic_and_exact_on_its_grid():
    n = fz.natural_noise(1e-5, duration_s=4.0, fs_hz=100.0, seed=3)
    t = np.arange(400) / 100.0
    np.testing.assert_allclose(n.evaluate(t), n.samples_m, atol=1e-20)
    np.testing.assert_allclose(n.evaluate(t + n.period_s), n.samples_m, atol=1e-18)


def test_inlet_signal_sums_parts():
    per = fz.sine(3.0, 1e-4)
    nz = fz.natural_noise(1e-5, duration_s=4.0, fs_hz=100.0, seed=3)
    sig = fz.InletSignal(periodic=per, noise=nz)
    t = np.arange(50) / 100.0
    np.testing.assert_allclose(sig.evaluate(t), per.evaluate(t) + nz.evaluate(t))
    assert sig.peak_m == pytest.approx(1e-4 + 4e-5)


@pytest.mark.parametrize(("call", "match"), [
    (lambda: fz.sine(-1.0, 1e-4), "frequency_hz"),
    (lambda: fz.sine(3.0, -1e-4), "amplitude"),
    (lambda: fz.air_jet(3.0, 1e-4, threshold=1.0), "threshold"),
    (lambda: fz.air_jet(3.0, 1e-4, response_hz=0.0), "response_hz"),
    (lambda: fz.make_forcing("square", 3.0, 1e-4), "unknown"),
    (lambda: fz.user_waveform(3.0, 1e-4, np.cos(4 * np.pi * np.arange(64) / 64)), "no fundamental"),
    (lambda: fz.natural_noise(1e-5, duration_s=1.0, fs_hz=100.0, seed=1, spectrum="blue"), "spectrum"),
    (lambda: fz.natural_noise(1e-5, duration_s=1.0, fs_hz=100.0, seed=1, band_hz=(60.0, 80.0)), "band_hz"),
])
def test_bad_forcing_input(call, match):
    with pytest.raises(PhysicsDomainError, match=match):
        call()
