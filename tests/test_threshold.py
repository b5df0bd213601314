"""Threshold extrapolation: cutoff from sigma(f), neutral-curve fits, F_c and h_c, with calibrated errors."""

import math

import numpy as np
import pytest

from granchute import theory as T
from granchute.materials import GLASS_BEADS, SAND
from granchute.threshold import cutoff_frequency, extrapolate_threshold, fit_neutral_curve

FREQS = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0])  # the minimal campaign's frequencies
FROUDES = np.array([0.75, 0.85, 0.95, 1.05, 1.15])


def _truth(F, theta=29.0, alpha=1.0):
    st = T.flow_state(GLASS_BEADS, theta, froude=F, alpha=alpha)
    return st, T.dispersion(st, FREQS).sigma_per_m, T.cutoff_frequency_hz(st)


@pytest.mark.parametrize("F", FROUDES)
def test_cutoff_from_exact_sigma_is_close_to_theory(F):
    _, sigma, fc = _truth(F)
    c = cutoff_frequency(FREQS, sigma, np.full(FREQS.size, 0.05))
    assert c.frequency_hz == pytest.approx(fc, rel=0.01)
    lin = cutoff_frequency(FREQS, sigma, method="linear")
    assert lin.frequency_hz == pytest.approx(fc, rel=0.06)


def test_cutoff_error_is_calibrated_by_monte_carlo():
    _, sigma, fc = _truth(0.95)
    err = np.full(FREQS.size, 0.08)
    rng = np.random.default_rng(3)
    z = []
    for _ in range(2000):
        c = cutoff_frequency(FREQS, sigma + rng.normal(0, err), err)
        z.append((c.frequency_hz - fc) / c.frequency_err_hz)
    z = np.array(z)
    coverage = np.mean(np.abs(z) < 1)
    assert 0.65 <= coverage <= 0.71, coverage
    assert abs(np.median(z)) < 0.1


def test_no_cutoff_when_stable_or_beyond_the_range():
    st = T.flow_state(GLASS_BEADS, 29.0, froude=0.5)
    c = cutoff_frequency(FREQS, T.dispersion(st, FREQS).sigma_per_m)
    assert c.frequency_hz is None and "stable" in c.reason
    st = T.flow_state(GLASS_BEADS, 29.0, froude=2.5)
    c = cutoff_frequency(FREQS[:4], T.dispersion(st, FREQS[:4]).sigma_per_m)
    assert c.frequency_hz is None and "above the measured range" in c.reason
    c = cutoff_frequency([1.0, 2.0], [np.nan, 1.0])
    assert c.frequency_hz is None


# The even form F = a + b f_c^2 is exact only as f_c -> 0; over these ranges its own bias is 0.0011 for
# alpha = 1 and 0.0073 for alpha = 5/4 (far from threshold): well inside the campaign's 0.015 and 0.02.
# The thickness fits' biases are 0.16% and 0.8%. The tolerances sit just above those biases.
@pytest.mark.parametrize("theta,alpha,tol,tol_h", [(29.0, 1.0, 0.0015, 0.003), (26.0, 1.0, 0.0015, 0.003),
                                                   (24.0, 1.0, 0.0015, 0.003), (29.0, 1.25, 0.009, 0.01)])
def test_even_fit_of_exact_neutral_curve_recovers_threshold(theta, alpha, tol, tol_h):
    Fs = FROUDES if alpha == 1.0 else FROUDES + 0.2
    fc = np.array([_truth(F, theta, alpha)[2] for F in Fs])
    h = np.array([_truth(F, theta, alpha)[0].h_m for F in Fs])
    thr = extrapolate_threshold(theta, Fs, h, fc)
    Fc_true = T.critical_froude(alpha=alpha)
    hc_true = T.critical_thickness_m(GLASS_BEADS, theta, alpha=alpha)
    assert thr.critical_froude == pytest.approx(Fc_true, abs=tol)
    assert thr.critical_thickness_m == pytest.approx(hc_true, rel=tol_h)
    assert set(thr.fits) == {f"{y}_{form}" for y in ("froude", "thickness")
                             for form in ("even", "quadratic", "even-quartic")}
    assert thr.n_flows == thr.n_with_cutoff == 5
    # exact data: the error bar (the misfit scatter and the truncation estimate) covers the truth
    assert abs(thr.critical_froude - Fc_true) <= 2 * thr.critical_froude_err
    assert abs(thr.critical_thickness_m - hc_true) <= 2 * thr.critical_thickness_err_m


def test_neutral_fit_errors_are_calibrated_with_errors_in_f_c():
    fc = np.array([_truth(F)[2] for F in FROUDES])
    ef = 0.03 * fc
    fit0 = fit_neutral_curve(fc, FROUDES, form="even")
    rng = np.random.default_rng(7)
    z = []
    for _ in range(2000):
        fit = fit_neutral_curve(fc + rng.normal(0, ef), FROUDES, cutoff_err_hz=ef, form="even")
        z.append((fit.intercept - fit0.intercept) / fit.intercept_err)
    z = np.array(z)
    assert 0.63 <= np.mean(np.abs(z) < 1) <= 0.73
    assert abs(np.mean(z)) < 0.15


def test_runs_without_cutoff_are_reported_not_fitted():
    Fs = np.array([0.5, 0.75, 0.85, 0.95, 1.05])
    fc = [None] + [_truth(F)[2] for F in Fs[1:]]
    thr = extrapolate_threshold(29.0, Fs, [1e-3] * 5, fc)
    assert thr.n_runs == 5 and thr.n_with_cutoff == 4
    assert any("no measured cutoff" in w for w in thr.warnings)
    thr2 = extrapolate_threshold(29.0, Fs[:2], [1e-3, 2e-3], [None, 3.0])
    assert thr2.critical_froude is None and any("at least 2 runs" in w for w in thr2.warnings)


def test_sand_sigma_max_equation_peaks_near_froude_0_6():
    # Forterre & Pouliquen (2003): the text says sigma_max decreases with F for F >~ 0.25, but eq. 6.3 peaks near 0.6.
    F = np.linspace(0.15, 1.5, 136)
    for theta in (32.0, 34.0, 36.0):
        s = T.sigma_max_per_m(SAND, theta, F)
        assert np.all(s > 0)
        assert 0.5 <= F[np.argmax(s)] <= 0.7
        assert s[np.searchsorted(F, 0.25)] < s.max()
    assert math.isfinite(float(T.sigma_max_per_m(SAND, 35.0, 0.2)[0]))


def test_theory_stability_diagram_matches_closed_forms():
    df = T.stability_diagram(GLASS_BEADS, [24.0, 26.0, 29.0])
    np.testing.assert_allclose(df["critical_froude"], 2 / 3)
    assert df["critical_thickness_m"].iloc[1] * 1e3 == pytest.approx(5.64, abs=5e-3)


def test_misused_options_are_option_errors():
    from granchute.errors import OptionError

    f, s = [1.0, 2.0, 3.0, 4.0], [0.3, 0.1, -0.1, -0.3]
    with pytest.raises(OptionError, match="local-quadratic"):
        cutoff_frequency(f, s, method="spline")  # type: ignore[arg-type]
    with pytest.raises(OptionError, match="even"):
        fit_neutral_curve([1.0, 2.0, 3.0], [0.5, 0.6, 0.7], form="cubic")  # type: ignore[arg-type]
