"""Exact linear propagation of the nozzle signal to the probes (granchute.chute.linear)."""

import math
import time

import numpy as np
import pytest

from granchute.chute import forcing as fz
from granchute.chute.linear import discharge_ratio_m_s, propagate, transfer
from granchute.errors import NumericalError
from granchute.materials import GLASS_BEADS
from granchute.theory import dispersion, flow_state, sigma_max_dimless, spatial_polynomial


@pytest.fixture(scope="module")
def beads():
    return flow_state(GLASS_BEADS, 29.0, froude=1.02, model="viscous")


def test_x0_returns_the_inlet_signal(beads):
    s = fz.air_jet(3.0, 1e-4)
    t = np.arange(1000) / 1000.0
    inlet = fz.InletSignal(periodic=s)
    np.testing.assert_allclose(propagate(inlet, beads, [0.0], t)[0], s.evaluate(t), atol=1e-15)


@pytest.mark.parametrize("model", ["inviscid", "viscous"])
def test_single_mode_grows_and_travels_as_the_theory_says(model):
    st = flow_state(GLASS_BEADS, 29.0, froude=1.02, model=model)
    f = 4.0
    th = dispersion(st, [f])
    x = np.array([0.1, 0.5])
    t = np.arange(2000) / 400.0
    y = propagate(fz.InletSignal(periodic=fz.sine(f, 1e-5)), st, x, t)
    c = 2 * np.mean(y * np.exp(2j * math.pi * f * t), axis=1)  # y = Re[c exp(-i w t)]
    sigma = math.log(abs(c[1]) / abs(c[0])) / 0.4
    dphi = (np.angle(c[1]) - np.angle(c[0])) % (2 * math.pi)
    k_r = th.k_per_m.real[0]
    n_cyc = round((k_r * 0.4 - dphi) / (2 * math.pi))
    v_phi = 2 * math.pi * f * 0.4 / (dphi + 2 * math.pi * n_cyc)
    assert sigma == pytest.approx(th.sigma_per_m[0], rel=1e-9)
    assert v_phi == pytest.approx(th.phase_velocity_m_s[0], rel=1e-9)
    assert abs(c[0]) == pytest.approx(1e-5 * math.exp(th.sigma_per_m[0] * 0.1), rel=1e-9)


def test_noise_propagates_bin_by_bin(beads):
    nz = fz.natural_noise(1e-5, duration_s=8.0, fs_hz=100.0, seed=4, band_hz=(0.5, 20.0))
    t = np.arange(800) / 100.0
    y = propagate(fz.InletSignal(noise=nz), beads, [0.0, 0.3], t)
    np.testing.assert_allclose(y[0], nz.samples_m, atol=1e-18)
    f, c0 = nz.spectrum()
    _, c1 = fz.NoiseSignal(y[1], 100.0, 1e-5).spectrum()
    sel = (f > 0.5) & (f < 20)
    k = transfer(beads, f[sel]).k_per_m
    np.testing.assert_allclose(c1[sel], c0[sel] * np.exp(1j * k * 0.3), rtol=1e-9, atol=1e-20)


def test_branch_is_the_downstream_kinematic_root_never_the_upstream_growing_one(beads):
    """The cubic has three roots; the propagator uses the continuation of k = w/c0 (docs/physics.md)."""
    f = np.array([0.01, 0.5, 2.0, 8.0, 30.0, 200.0])
    tr = transfer(beads, f)
    w = beads.omega_dimless(f)
    c = spatial_polynomial(w, froude=beads.froude, a=beads.coeffs.a, b=beads.coeffs.b, alpha=1.0,
                           inv_re=beads.inv_reynolds)
    for i in range(f.size):
        roots = np.roots(c[i])
        k = tr.k_per_m[i] * beads.h_m
        others = roots[np.argsort(np.abs(roots - k))[1:]]
        assert np.min(np.abs(roots - k)) < 1e-8 * abs(k)
        assert k.real > 0  # travels downstream
        # no other root is taken: the followed one grows at most like sigma_max; another grows violently
        assert -k.imag <= max(0.0, sigma_max_dimless(beads.coeffs, beads.froude)) + 1e-12
        assert np.min(np.abs(others - k)) > 1e-3 * abs(k)
    assert (tr.k_per_m[0] * beads.h_m).real == pytest.approx(beads.omega_dimless(0.01) / beads.coeffs.c0, rel=1e-3)


def test_high_frequencies_decay_and_nothing_overflows(beads):
    s = fz.user_waveform(2.0, 1e-4, np.where(np.arange(4096) < 100, 1.0, 0.0), n_harmonics=2000)
    y = propagate(fz.InletSignal(periodic=s), beads, [0.0, 1.0, 10.0], np.arange(2000) / 20000.0, gain_limit=1e300)
    assert np.all(np.isfinite(y))
    tr = transfer(beads, [50.0, 500.0, 4000.0])
    assert np.all(-tr.k_per_m.imag < 0)  # viscous model: damped far above the cutoff


def test_band_limit_drops_components_and_gain_limit_refuses_nonlinear_growth(beads):
    s = fz.air_jet(2.0, 1e-4)
    t = np.arange(500) / 500.0
    full = propagate(fz.InletSignal(periodic=s), beads, [0.0], t)
    low = propagate(fz.InletSignal(periodic=s), beads, [0.0], t, max_frequency_hz=2.5)
    np.testing.assert_allclose(low[0], fz.HarmonicSignal(2.0, s.coefficients_m[:1]).evaluate(t), atol=1e-16)
    assert not np.allclose(full, low)
    with pytest.raises(NumericalError, match="nonlinear solver"):
        propagate(fz.InletSignal(periodic=s), beads, [10.0], t, gain_limit=100.0)


def test_discharge_ratio_is_the_kinematic_speed_at_low_frequency(beads):
    r = discharge_ratio_m_s(beads, [0.0, 1e-4, 3.0])
    assert r[0] == pytest.approx(beads.kinematic_wave_speed_m_s)
    assert r[1] == pytest.approx(beads.kinematic_wave_speed_m_s, rel=1e-4)
    th = dispersion(beads, [3.0])
    assert r[2] == pytest.approx(2 * math.pi * 3.0 / th.k_per_m[0])


def test_cost_per_probe_sample_is_small(beads):
    """The minimal campaign needs well under 0.5 s per run: 10 s at the flow rate x 3 probes."""
    inlet = fz.InletSignal(periodic=fz.air_jet(3.0, 5e-5))
    t = np.arange(10_000) / 1000.0
    propagate(inlet, beads, [0.06, 0.16, 0.66], t)
    t0 = time.perf_counter()
    y = propagate(inlet, beads, [0.06, 0.16, 0.66], t)
    dt = time.perf_counter() - t0
    assert y.shape == (3, 10_000)
    assert dt < 0.25
