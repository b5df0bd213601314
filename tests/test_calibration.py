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


# ------------------------------------------------------------------ a bench's calibration (CALIBRATION.toml)
from granchute.calibration import (  # noqa: E402
    CalibrationError,
    CalibrationSet,
    ProbeCalibration,
    calibrate_from_recordings,
    calibrate_from_table,
    load_calibration,
    mean_light,
)
from granchute.recording import Recording, write_recording  # noqa: E402

LA_TRUE = 3.7e-3
H_TABLE = np.linspace(2e-3, 8e-3, 6)  # six layers of 2-8 mm
V0 = (2.1, 1.8)  # the probes' light with no layer [V]


def write_table(path, rng, *, rel=0.007, h_m=H_TABLE, i0=V0, la_m=LA_TRUE, errors=None, dark=0.0):
    """A table of mean intensities with relative scatter ``rel`` (lamp drift, thickness errors) per layer and probe."""
    intensity = np.array(i0)[None, :] * np.exp(-h_m[:, None] / la_m) * (1 + rel * rng.standard_normal((h_m.size,
                                                                                                       len(i0))))
    names = [f"p{k}" for k in range(len(i0))]
    cols = names + ([f"{n}_err" for n in names] if errors is not None else [])
    lines = ["# unit = V", "h_mm," + ",".join(cols)]
    for k, h in enumerate(h_m):
        vals = list(intensity[k] + dark) + ([errors * v for v in intensity[k]] if errors is not None else [])
        lines.append(f"{h * 1e3:.6f}," + ",".join(f"{v:.9g}" for v in vals))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_table_calibration_recovers_la_and_its_error_covers_the_truth(tmp_path):
    """500 seeded calibrations of two probes, six layers, 0.7% relative scatter: L_a within 1%, 1σ coverage >= 60%."""
    rng = np.random.default_rng(2026)
    la, err = [], []
    for _ in range(500):
        cal = calibrate_from_table(write_table(tmp_path / "t.csv", rng))
        la.append(cal.la_m)
        err.append(cal.la_err_m)
    dev = np.array(la) / LA_TRUE - 1
    pull = np.abs(np.array(la) - LA_TRUE) / np.array(err)
    assert abs(dev[0]) < 0.01 and np.mean(np.abs(dev) < 0.01) > 0.95
    assert abs(dev.mean()) < 1e-3  # no bias
    assert np.mean(pull < 1) >= 0.60 and np.mean(pull < 2) >= 0.90
    assert cal.unit == "V" and cal.n_probes == 2


def test_table_with_errors_and_dark(tmp_path):
    rng = np.random.default_rng(3)
    cal = calibrate_from_table(write_table(tmp_path / "t.csv", rng, errors=0.002, dark=0.08), dark=0.08)
    assert abs(cal.la_m / LA_TRUE - 1) < 0.01
    for p, v0 in zip(cal.probes, V0, strict=True):
        assert abs(p.i0 - v0) < 3 * p.i0_err and p.dof == 4
    with pytest.raises(CalibrationError, match="not positive after the dark subtraction"):
        calibrate_from_table(tmp_path / "t.csv", dark=5.0)
    with pytest.raises(CalibrationError, match="3 dark values for 2 probes"):
        calibrate_from_table(tmp_path / "t.csv", dark=[0.1, 0.1, 0.1])  # 3 for 2 probes


def test_common_la_is_the_weighted_mean_and_birge_inflated_when_probes_disagree():
    def probe(la, err):
        return ProbeCalibration(1.0, 0.01, la, err, 4.0, 4, ((1e-4, 0.0), (0.0, err**2)))

    agree = CalibrationSet.from_probes([probe(3.70e-3, 1e-5), probe(3.72e-3, 2e-5)])
    w = np.array([1e10, 0.25e10])
    assert agree.la_m == pytest.approx((w @ [3.70e-3, 3.72e-3]) / w.sum(), rel=1e-12)
    assert agree.la_err_m == pytest.approx(1 / math.sqrt(w.sum()), rel=1e-12)
    disagree = CalibrationSet.from_probes([probe(3.70e-3, 1e-5), probe(3.80e-3, 1e-5)])  # 7 sigma apart
    assert disagree.la_err_m == pytest.approx(1e-5 / math.sqrt(2) * math.sqrt(50), rel=1e-9)


def test_mean_thickness_and_its_propagated_error():
    p = ProbeCalibration(2.0, 0.004, LA_TRUE, 1e-5, 4.0, 4, ((1.6e-5, -1e-8), (-1e-8, 1e-10)))
    cal = CalibrationSet((p,), LA_TRUE, 1e-5, "V")
    i = 2.0 * math.exp(-3e-3 / LA_TRUE)
    h, err = cal.mean_thickness_m(0, i, 1e-3)
    assert h == pytest.approx(3e-3, rel=1e-12)
    jac = np.array([LA_TRUE / 2.0, h / LA_TRUE])
    expected = math.sqrt(jac @ np.array(p.cov) @ jac + (LA_TRUE * 1e-3 / i) ** 2)
    assert err == pytest.approx(expected, rel=1e-12)
    with pytest.raises(CalibrationError, match="not positive"):
        cal.mean_thickness_m(0, -0.1, 1e-3)
    with pytest.raises(CalibrationError, match="holds 1 probes"):
        cal.mean_thickness_m(1, i, 1e-3)


def test_toml_round_trip_and_validation(tmp_path):
    cal = calibrate_from_table(write_table(tmp_path / "t.csv", np.random.default_rng(1)))
    path = cal.write_toml(tmp_path / "cal.toml")
    assert load_calibration(path) == cal
    import tomllib

    doc = tomllib.loads(path.read_text())
    assert set(doc) == {"granchute_version", "unit", "la_m", "la_err_m", "probes"}
    assert set(doc["probes"][0]) == {"i0", "i0_err", "la_m", "la_err_m", "chi2", "dof", "cov"}
    (tmp_path / "bad.toml").write_text(path.read_text().replace("la_err_m = ", "la_err_m = -", 1))
    with pytest.raises(CalibrationError, match="la_err_m=-"):
        load_calibration(tmp_path / "bad.toml")
    (tmp_path / "other.toml").write_text("[scene]\ntheta_deg = 29\n")
    with pytest.raises(CalibrationError, match="not a granchute calibration"):
        load_calibration(tmp_path / "other.toml")
    with pytest.raises(CalibrationError, match="does not exist"):
        load_calibration(tmp_path / "missing.toml")


def test_table_errors(tmp_path):
    (tmp_path / "a.csv").write_text("thickness,p0\n1,2\n")
    with pytest.raises(CalibrationError, match="no column 'h_mm'"):
        calibrate_from_table(tmp_path / "a.csv")
    (tmp_path / "b.csv").write_text("h_mm,p0\n2,1.0\n4,0.5\n")
    with pytest.raises(CalibrationError, match="2 layers: need at least 3"):
        calibrate_from_table(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text("h_mm,p0\n2,1.0\n4,x\n6,0.2\n")
    with pytest.raises(CalibrationError, match="not a number"):
        calibrate_from_table(tmp_path / "c.csv")


# ------------------------------------------------------------------ recordings: one per layer
FS = 2000.0


def static_layer(path, h_m, rng, *, dark=0.05, drift=0.004, noise=0.01, seconds=2.0, i0=V0, dtype=np.float32):
    """A float-volt recording of a uniform layer: dark + V0 exp(-h/L_a) (1 + lamp drift) + detector noise."""
    n = round(seconds * FS)
    lamp = 1 + drift * rng.standard_normal() + 0.002 * np.sin(2 * np.pi * 0.7 * np.arange(n) / FS)
    light = np.array(i0)[:, None] * math.exp(-h_m / LA_TRUE) * lamp + dark
    v = (light + noise * rng.standard_normal((len(i0), n))).astype(dtype)
    rec = Recording(intensity=v, fs_hz=FS, probe_x_m=np.arange(len(i0)) * 0.1 + 0.06)
    return write_recording(rec, path)


def test_mean_light_subtracts_the_dark_and_its_error_sees_the_block_scatter():
    rng = np.random.default_rng(0)
    n = 40_000
    v = 1.0 + 0.05 + 0.01 * rng.standard_normal((2, n))
    v[1] += 0.02 * np.sin(2 * np.pi * 0.25 * np.arange(n) / FS)  # a slow drift on probe 1
    rec = Recording(intensity=v, fs_hz=FS, probe_x_m=[0.0, 0.1], dark_counts=0.05)
    mean, err = mean_light(rec)
    np.testing.assert_allclose(mean, v.mean(axis=1) - 0.05, rtol=1e-12)
    assert err[0] == pytest.approx(0.01 / math.sqrt(n), rel=0.3)  # white noise: the usual standard error
    assert err[1] > 5 * err[0]  # slow drift counts in the error
    assert mean_light(rec, dark=[0.0, 0.05])[0][0] == pytest.approx(mean[0] + 0.05, rel=1e-12)


def test_calibration_from_recordings(tmp_path):
    rng = np.random.default_rng(11)
    h = [2e-3, 3.5e-3, 5e-3, 6.5e-3, 8e-3]
    paths = [static_layer(tmp_path / f"layer{k}.npz", hk, rng) for k, hk in enumerate(h)]
    cal = calibrate_from_recordings(paths, h, dark=0.05)
    assert abs(cal.la_m / LA_TRUE - 1) < 0.01 and abs(cal.la_m - LA_TRUE) < 3 * cal.la_err_m
    assert cal.unit is None and [p.dof for p in cal.probes] == [3, 3]
    for p, v0 in zip(cal.probes, V0, strict=True):
        assert abs(p.i0 / v0 - 1) < 0.01
    with pytest.warns(UserWarning, match="no dark level"):
        calibrate_from_recordings(paths, h)
    with pytest.raises(CalibrationError, match="5 recordings but 4 thicknesses"):
        calibrate_from_recordings(paths, h[:4], dark=0.05)
    with pytest.raises(CalibrationError, match="need at least 3"):
        calibrate_from_recordings(paths[:2], h[:2], dark=0.05)
    three = static_layer(tmp_path / "three.npz", 4e-3, rng, i0=(2.0, 1.9, 1.7))
    with pytest.raises(CalibrationError, match="different probe counts"):
        calibrate_from_recordings([*paths[:3], three], [*h[:3], 4e-3], dark=0.05)


def test_mean_thickness_refuses_light_in_another_unit_than_the_calibration():
    """Light that no layer can give against I0 (a recording in counts against a calibration in volts,
    or another gain) is one error naming both numbers, not a thickness of -25 mm."""
    from granchute.calibration import CalibrationError, CalibrationSet, ProbeCalibration

    p = ProbeCalibration(i0=3.0, i0_err=0.01, la_m=3.7e-3, la_err_m=2e-5, chi2=1.0, dof=3,
                         cov=((1e-4, 0.0), (0.0, 4e-10)))
    cal = CalibrationSet.from_probes([p], unit="V")
    h, err = cal.mean_thickness_m(0, 3.0 * np.exp(-3.0e-3 / 3.7e-3), 0.001)
    assert h == pytest.approx(3.0e-3, rel=1e-9) and 0 < err < 1e-4
    with pytest.raises(CalibrationError, match=r"mean light 9000 against the calibration's I0 = 3 V .*different units"):
        cal.mean_thickness_m(0, 9000.0, 1.0)
