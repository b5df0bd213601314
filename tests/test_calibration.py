"""granchute.calibration: Beer–Lambert's law, its inverse, and the calibration fit of figure 4."""

import json
import math

import numpy as np
import pytest

from data_synth.calibration import calibration_points
from granchute.calibration import fit_calibration, thickness_from_intensity, transmitted_intensity
from granchute.errors import OptionError, PhysicsDomainError
from granchute.materials import GLASS_BEADS, SAND

LA_BEADS = GLASS_BEADS.la_m  # 7.40 d = 3.70 mm


# ------------------------------------------------------------------ Beer–Lambert
def test_beer_lambert_and_its_inverse():
    h = np.linspace(0, 8e-3, 9)
    i = transmitted_intensity(h, i0=1000.0, la_m=LA_BEADS)
    assert i[0] == 1000.0
    assert i[1] / i[0] == pytest.approx(math.exp(-1e-3 / LA_BEADS), rel=1e-15)
    np.testing.assert_allclose(thickness_from_intensity(i, i0=1000.0, la_m=LA_BEADS), h, atol=1e-18)
    with pytest.raises(PhysicsDomainError, match="negative"):
        transmitted_intensity([-1e-3], i0=1.0, la_m=LA_BEADS)
    with pytest.raises(PhysicsDomainError, match="dark"):
        thickness_from_intensity([0.0, 1.0], i0=1.0, la_m=LA_BEADS)


# ------------------------------------------------------------------ calibration
H_STATIC = np.linspace(0.5e-3, 8e-3, 8)
H_FLOWING = np.linspace(1.5e-3, 7e-3, 6)


def _calibration(seed, *, la_m=LA_BEADS, h_err_mm=0.0):
    st = calibration_points(H_STATIC, la_m=la_m, layer="static", seed=seed, h_err_mm=h_err_mm)
    fl = calibration_points(H_FLOWING, la_m=la_m, layer="flowing", seed=seed + 10_000, h_err_mm=h_err_mm)
    return (np.concatenate([st.h_m, fl.h_m]), np.concatenate([st.intensity, fl.intensity]),
            np.concatenate([st.intensity_err, fl.intensity_err]), st.layer + fl.layer, st.i0_counts)


@pytest.mark.parametrize("method", ["nonlinear", "log-linear"])
def test_calibration_recovers_la_within_one_percent_and_its_error_covers_the_truth(method):
    h, i, err, layer, i0 = _calibration(3)
    cal = fit_calibration(h, i, intensity_err=err, method=method, layer=layer)
    assert abs(cal.la_m / LA_BEADS - 1) < 0.01
    assert abs(cal.la_m - LA_BEADS) < 3 * cal.la_err_m
    assert abs(cal.i0 - i0) < 3 * cal.i0_err
    assert 0 < cal.la_err_m < 0.01 * LA_BEADS
    # the paper's collapse: static and flowing layers give the same L_a within their errors
    (la_s, e_s), (la_f, e_f) = cal.by_layer["static"], cal.by_layer["flowing"]
    assert abs(la_s - la_f) < 3 * math.hypot(e_s, e_f)
    d = cal.to_dict()
    assert d["la_mm"] == pytest.approx(cal.la_m * 1e3) and len(d["covariance"]) == 2
    json.dumps(d)


def test_calibration_uncertainty_has_the_right_coverage():
    """Over 30 independent calibrations, |L_a - truth| < 1 sigma about 68% of the time and < 2 sigma ~95%."""
    pulls = []
    for seed in range(30):
        h, i, err, _layer, _ = _calibration(100 + seed, h_err_mm=0.01)
        cal = fit_calibration(h, i, intensity_err=err)
        assert abs(cal.la_m / LA_BEADS - 1) < 0.01
        pulls.append((cal.la_m - LA_BEADS) / cal.la_err_m)
    pulls = np.abs(pulls)
    assert 0.45 <= np.mean(pulls < 1) <= 0.9
    assert np.mean(pulls < 2) >= 0.8


def test_calibration_for_sand_and_without_errors():
    h = np.linspace(0.5e-3, 5e-3, 10)
    data = calibration_points(h, la_m=SAND.la_m, seed=5)
    cal = fit_calibration(data.h_m, data.intensity)
    assert abs(cal.la_m / SAND.la_m - 1) < 0.01
    assert abs(cal.la_m - SAND.la_m) < 3 * cal.la_err_m


def test_calibration_bad_input():
    with pytest.raises(PhysicsDomainError, match="at least 3"):
        fit_calibration([1e-3, 2e-3], [10.0, 5.0])
    with pytest.raises(PhysicsDomainError, match="dark"):
        fit_calibration([1e-3, 2e-3, 3e-3], [10.0, 5.0, 1.0], dark=2.0)
    with pytest.raises(PhysicsDomainError, match="not negative"):
        fit_calibration([1e-3, 2e-3, 3e-3], [1.0, 2.0, 4.0])
    with pytest.raises(PhysicsDomainError, match="one intensity per layer"):
        fit_calibration([1e-3, 2e-3, 3e-3], [1.0, 2.0])

def test_misused_options_are_option_errors():
    h, i = [1e-3, 2e-3, 3e-3], [10.0, 5.0, 2.5]
    with pytest.raises(OptionError, match="log-linear"):
        fit_calibration(h, i, method="simplex")  # type: ignore[arg-type]
    with pytest.raises(OptionError, match="scatter"):
        fit_calibration(h, i, intensity_err=[0.1] * 3, scatter="absolute")  # type: ignore[arg-type]
    with pytest.raises(OptionError, match="intensity_err"):
        fit_calibration(h, i, absolute_sigma=True)


def test_calibration_module_never_loads_the_simulator():
    import subprocess
    import sys

    code = ("import sys, granchute.calibration; "
            "bad = [m for m in sys.modules if m.split('.')[:2] in "
            "[['granchute', s] for s in ('chute', 'scene', 'optics')]]; sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0
