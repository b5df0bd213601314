"""granchute.optics: the photodetector model (Beer–Lambert and its calibration: tests/test_calibration.py)."""

import json
import math
import warnings

import numpy as np
import pytest

from granchute import calibration, optics
from granchute.errors import DataQualityWarning, OptionError, PhysicsDomainError
from granchute.materials import GLASS_BEADS, SAND
from granchute.optics import Detector, _interpolate, attenuation_length_m, detect

LA_BEADS = GLASS_BEADS.la_m  # 7.40 d = 3.70 mm


# ------------------------------------------------------------------ attenuation length
def test_attenuation_lengths_are_the_papers():
    assert attenuation_length_m("glass-beads") == pytest.approx(7.40 * 0.5e-3)
    assert attenuation_length_m(SAND) == pytest.approx(1.82 * 0.8e-3)
    assert attenuation_length_m(SAND, la_m=2e-3) == 2e-3
    with pytest.raises(PhysicsDomainError, match="la_m"):
        attenuation_length_m()


def test_the_law_and_its_calibration_are_still_importable_from_optics():
    for name in ("Calibration", "fit_calibration", "thickness_from_intensity", "transmitted_intensity"):
        assert getattr(optics, name) is getattr(calibration, name)


# ------------------------------------------------------------------ interpolation
@pytest.mark.parametrize(("p", "q"), [(50, 1), (100, 3)])
@pytest.mark.parametrize("frac_nyquist", [0.05, 0.3, 0.6])
def test_band_limited_interpolation_passes_the_band_exactly(p, q, frac_nyquist):
    fin = 2000.0 * q
    f = frac_nyquist * fin / 2
    y = _interpolate(np.cos(2 * np.pi * f * np.arange(3000) / fin), p, q)
    assert y.size == 3000 * p // q
    t = np.arange(y.size) / (fin * p / q)
    sl = slice(y.size // 8, 7 * y.size // 8)
    A = np.column_stack([np.cos(2 * np.pi * f * t[sl]), np.sin(2 * np.pi * f * t[sl])])
    c = np.linalg.lstsq(A, y[sl], rcond=None)[0]
    assert abs(math.hypot(*c) - 1) < 1e-4           # gain
    assert abs(c[1]) < 1e-4                          # no delay
    assert np.abs(y[sl] - A @ c).max() < 2e-4        # images below -74 dB


# ------------------------------------------------------------------ detector
def _series(n=4000, flow_fs=2000.0, amp=2e-4, h0=3e-3):
    t = np.arange(n) / flow_fs
    return np.stack([h0 + amp * np.cos(2 * np.pi * 3 * t), h0 + amp * np.cos(2 * np.pi * 3 * t - 1.0)])


QUIET = Detector(shot_noise_rel=0, electronic_noise_v=0, flicker_rel=0, flicker_harmonic_rel=0, drift_rel=0)


def test_detector_without_noise_is_beer_lambert_quantised():
    h = _series()
    rec = detect(h, 2000.0, [0.1, 0.5], la_m=LA_BEADS, detector=QUIET, seed=1)
    assert rec.intensity.dtype == np.int16 and rec.intensity.shape == (2, 200_000) and rec.fs_hz == 100_000.0
    t = np.arange(rec.n_samples) / rec.fs_hz
    exact = QUIET.i0_v / QUIET.volts_per_count * np.exp(-(3e-3 + 2e-4 * np.cos(2 * np.pi * 3 * t)) / LA_BEADS)
    exact += QUIET.dark_counts
    # rounding to counts, plus float32 arithmetic (a few 1e-7 of the signal); the interpolation adds < 1e-4 of
    # the 5% light modulation, i.e. < 5e-6 of the light
    err = np.abs(rec.intensity[0] - exact)[1000:-1000].max()
    assert err <= 0.5 + 5e-7 * exact.max()
    assert rec.dark_counts == pytest.approx(0.02 / (20 / 65536))
    assert rec.volts_per_count == 20 / 65536
    assert (rec.adc_min_counts, rec.adc_max_counts) == (-32768, 32767)
    assert rec.la_m == LA_BEADS
    np.testing.assert_array_equal(rec.extra["saturated_fraction"], [0.0, 0.0])
    assert json.loads(rec.extra["detector_json"])["adc_bits"] == 16


@pytest.mark.parametrize("noise", ["quantile-table", "gaussian"])
def test_detector_noise_has_the_documented_level(noise):
    det = Detector(noise=noise, flicker_rel=0, flicker_harmonic_rel=0, drift_rel=0)
    h = np.full((1, 4000), 3e-3)
    rec = detect(h, 2000.0, [0.1], la_m=LA_BEADS, detector=det, seed=2)
    c = rec.intensity[0].astype(float)
    s = c.mean() - det.dark_counts
    i0c = det.i0_v / det.volts_per_count
    expect = math.sqrt((det.electronic_noise_v / det.volts_per_count) ** 2 + det.shot_noise_rel**2 * i0c * s
                       + 1 / 12)  # + quantisation
    assert c.std() == pytest.approx(expect, rel=0.02)
    assert s == pytest.approx(i0c * math.exp(-3e-3 / LA_BEADS), rel=2e-4)
    z = (c - c.mean()) / c.std()
    assert abs(np.mean(z**4) - 3) < 0.1  # Gaussian kurtosis


def test_lamp_flicker_is_at_100_hz_and_common_to_the_probes():
    det = Detector(shot_noise_rel=0, drift_rel=0)
    h = np.full((2, 2000), 3e-3)
    rec = detect(h, 2000.0, [0.1, 0.5], la_m=LA_BEADS, detector=det, seed=3)
    c = rec.intensity.astype(float)
    c -= c.mean(axis=1, keepdims=True)
    spec = np.fft.rfft(c, axis=1)
    f = np.fft.rfftfreq(c.shape[1], 1 / rec.fs_hz)
    k = int(np.argmax(np.abs(spec[0, 1:]))) + 1
    assert f[k] == pytest.approx(100.0)
    mean = rec.intensity[0].mean() - det.dark_counts
    assert 2 * abs(spec[0, k]) / c.shape[1] == pytest.approx(det.flicker_rel * mean, rel=0.02)
    assert abs(np.angle(spec[0, k] / spec[1, k])) < 0.01  # one lamp


def test_slow_drift_moves_the_mean_light():
    det = Detector(drift_rel=0.01, drift_time_s=1.0)
    h = np.full((1, 40_000), 3e-3)
    rec = detect(h, 2000.0, [0.1], la_m=LA_BEADS, detector=det, seed=4, fs_hz=10_000.0)
    blocks = rec.intensity[0].reshape(20, -1).mean(axis=1)
    rel = blocks.std() / blocks.mean()
    assert 0.003 < rel < 0.03


def test_seed_reproduces_and_generator_is_accepted():
    h = _series(n=400)
    a = detect(h, 2000.0, [0.1, 0.5], la_m=LA_BEADS, seed=7)
    b = detect(h, 2000.0, [0.1, 0.5], la_m=LA_BEADS, seed=np.random.default_rng(7))
    c = detect(h, 2000.0, [0.1, 0.5], la_m=LA_BEADS, seed=8)
    np.testing.assert_array_equal(a.intensity, b.intensity)
    assert not np.array_equal(a.intensity, c.intensity)


def test_saturation_and_dark_clipping_are_flagged():
    h = np.stack([np.full(400, 0.1e-3), np.full(400, 8e-3)])
    det = Detector(i0_v=25.0)  # probe 0 (0.1 mm) gives 24 V > 10 V: saturated; probe 1 (8 mm) 2.9 V
    with pytest.warns(DataQualityWarning, match=r"probe 0 .* saturated"):
        rec = detect(h, 2000.0, [0.1, 0.5], la_m=LA_BEADS, detector=det, seed=1)
    assert rec.extra["saturated_fraction"][0] == 1.0 and rec.extra["saturated_fraction"][1] == 0.0
    assert rec.intensity[0].max() == 32767
    det2 = Detector(dark_v=-10.5, i0_v=0.1)
    with pytest.warns(DataQualityWarning, match="dark-clipped"):
        rec2 = detect(h, 2000.0, [0.1, 0.5], la_m=LA_BEADS, detector=det2, seed=1)
    assert rec2.extra["dark_clipped_fraction"][1] > 0.5


def test_metadata_are_forwarded_and_truth_carried():
    h = _series(n=200)
    truth = json.dumps({"harmonics": [{"harmonic": 1, "sigma_per_m": 2.0}]})
    rec = detect(h, 2000.0, [0.1, 0.5], la_m=LA_BEADS, seed=1, theta_deg=29.0, h_m=3e-3, material="glass-beads",
                 forcing_hz=3.0, truth_json=truth, t0_s=1.5, run_index=4, extra={"scene": "x"})
    assert (rec.theta_deg, rec.h_m, rec.material, rec.forcing_hz, rec.t0_s) == (29.0, 3e-3, "glass-beads", 3.0, 1.5)
    assert rec.truth()["harmonics"][0]["sigma_per_m"] == 2.0
    assert rec.extra["run_index"] == 4 and rec.extra["scene"] == "x"


def test_gain_for_a_thick_sand_layer():
    det = Detector().for_layer(5.4e-3, la_m=SAND.la_m)
    rec = detect(np.full((1, 200), 5.4e-3), 2000.0, [0.1], la_m=SAND.la_m, detector=det, seed=1)
    level = (rec.intensity.mean() - det.dark_counts) * det.volts_per_count
    assert level == pytest.approx(0.5 * (10.0 - 0.02), rel=0.01)


def test_detector_bad_input():
    with pytest.raises(PhysicsDomainError, match="negative"):
        detect(np.full((1, 10), -1e-3), 2000.0, [0.1], la_m=LA_BEADS)
    with pytest.raises(PhysicsDomainError, match="one position per probe"):
        detect(np.full((2, 10), 1e-3), 2000.0, [0.1], la_m=LA_BEADS)
    with pytest.raises(PhysicsDomainError, match="ratio"):
        detect(np.full((1, 10), 1e-3), 2999.7, [0.1], la_m=LA_BEADS)
    with pytest.raises(PhysicsDomainError, match="NaN"):
        detect(np.full((1, 10), np.nan), 2000.0, [0.1], la_m=LA_BEADS)
    with pytest.raises(PhysicsDomainError, match="adc_bits"):
        Detector(adc_bits=24)
    with pytest.raises(OptionError, match="noise"):
        Detector(noise="pink")  # type: ignore[arg-type]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        detect(np.full((1, 10), 1e-3), 2000.0, [0.1], la_m=LA_BEADS, seed=1)  # no warning when nothing clips
