"""granchute.dispersion._coherent_fit: the magnitude-weighted fit of the whole record's cross-spectrum."""

from __future__ import annotations

import numpy as np
import pytest

from granchute.dispersion._coherent_fit import common_power_law, fit_coherent_delay
from granchute.dispersion._delay_fit import fit_phase_delay
from granchute.dispersion._strategies import fit_usable
from tests.test_delay_fit import _pair as delayed_pair

FS = 500.0
HARMONICS = np.array([3.0, 6.0, 9.0])


def _pair(seed: int, *, delay_s: float = 1.33, T: float = 8.0, lamp: float = 0.0):
    """test_delay_fit's pair (pink noise seen at b ``delay_s`` after a, detector noise per probe), plus
    a common 1/f lamp drift of RMS ``lamp`` (the natural noise's is 1)."""
    a, b, _, tau = delayed_pair(seed, delay_s=delay_s, fs=FS, T=T)
    if lamp > 0:
        rng = np.random.default_rng([seed, 1])
        g = np.fft.rfftfreq(a.size, 1 / FS)
        drift = (rng.standard_normal(g.size) + 1j * rng.standard_normal(g.size)) / np.sqrt(np.maximum(g, 0.02))
        drift[g < 0.02] = 0
        common = np.fft.irfft(drift, a.size)
        a, b = a + lamp * common / common.std(), b + lamp * common / common.std()
    return a, b, tau


def _fit(a, b, tau, **kw):
    return fit_coherent_delay(a, b, FS, delay_s=tau + 0.04, f0_hz=3.0, targets_hz=HARMONICS, lines_hz=HARMONICS,
                              line_phase_rad=np.mod(2 * np.pi * HARMONICS * tau, 2 * np.pi), **kw)


def test_phase_delay_of_a_pure_delay_within_its_error_and_on_the_right_cycle():
    pulls = []
    for seed in range(8):
        a, b, tau = _pair(seed)
        for fit in _fit(a, b, tau):
            assert fit is not None and fit.coherent and fit_usable(fit)
            truth = 2 * np.pi * fit.frequency_hz * tau
            assert abs(fit.phase_rad - truth) < np.pi  # the right cycle
            pulls.append((fit.phase_rad - truth) / fit.err_rad)
    assert np.max(np.abs(pulls)) < 4
    assert 0.5 < np.sqrt(np.mean(np.square(pulls))) < 1.5  # errors neither too small nor too large


@pytest.mark.parametrize("lamp", [1.0, 3.0])
def test_a_common_lamp_drift_that_defeats_the_aligned_fit_leaves_the_right_counts(lamp):
    """A common 1/f lamp drift as strong as the natural noise (RMS): the fit of the aligned overlap is
    refused for its quality at nearly every harmonic, the magnitude-weighted fit is used at most of them;
    three times as strong, too little is left and it is not used. Where used, never a cycle off."""
    refused = used = 0
    for seed in range(10):
        a, b, tau = _pair(seed, lamp=lamp, T=10.0)
        aligned = fit_phase_delay(a, b, FS, delay_s=tau + 0.04, f0_hz=3.0, targets_hz=HARMONICS, lines_hz=HARMONICS)
        refused += sum(d is None or not fit_usable(d) for d in aligned)
        for fit in _fit(a, b, tau):
            if fit is not None and fit_usable(fit):
                used += 1
                assert abs(fit.phase_rad - 2 * np.pi * fit.frequency_hz * tau) < np.pi
    assert refused >= 25
    assert used >= 15 if lamp == 1.0 else used <= 3


def test_no_count_from_probes_between_which_nothing_travels():
    """The downstream record reversed in time shares no travelling content with the upstream one."""
    for seed in range(10):
        a, b, tau = _pair(seed, lamp=1.0)
        assert not any(fit is not None and fit_usable(fit) for fit in _fit(a, b[::-1].copy(), tau))


def test_a_fit_that_misses_a_forced_line_by_far_gives_no_count():
    a, b, tau = _pair(1)
    line = np.mod(2 * np.pi * HARMONICS * tau, 2 * np.pi)
    line[0] += np.pi  # the fundamental's line half a cycle away from the noise's phase delay
    fits = fit_coherent_delay(a, b, FS, delay_s=tau + 0.04, f0_hz=3.0, targets_hz=HARMONICS, lines_hz=HARMONICS,
                              line_phase_rad=line)
    assert all(fit is None or fit.count_lr == -np.inf for fit in fits)


@pytest.mark.parametrize("alpha", [0.5, 1.0, 1.7])
def test_common_power_law_recovers_a_zero_delay_spectrum(alpha):
    rng = np.random.default_rng(4)
    n = 40000
    f = np.fft.rfftfreq(n, 1 / 5000.0)
    spec = (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) * np.maximum(f, 0.05) ** (-alpha / 2)
    common = np.fft.irfft(spec, n)
    Xa = np.fft.rfft(common + 0.02 * common.std() * rng.standard_normal(n))
    Xb = np.fft.rfft(common + 0.02 * common.std() * rng.standard_normal(n))
    law = common_power_law(f, Xb * np.conj(Xa), f0_hz=3.0, lines_hz=np.array([50.0]), f_lo=35.0, f_hi=1500.0)
    truth = np.mean(np.abs(np.fft.rfft(common)[(f > 100) & (f < 120)]) ** 2 * (f[(f > 100) & (f < 120)] / 110) ** alpha)
    assert law(np.array([110.0]))[0] == pytest.approx(truth, rel=0.2)
    assert law(np.array([2 * 110.0]))[0] / law(np.array([110.0]))[0] == pytest.approx(2.0**-alpha, rel=0.15)


def test_bessel_ratio_matches_scipy_across_both_branches():
    from scipy.special import i0e, i1e

    from granchute.dispersion._coherent_fit import _bessel_ratio

    w = np.concatenate([[0.0, 1e-9], np.geomspace(1e-4, 1e6, 3000), [49.999, 50.0, 50.001]])
    assert np.max(np.abs(_bessel_ratio(w) - i1e(w) / i0e(w))) < 5e-8
