"""What a bench's noise does to the chain: common lamp noise, broadband natural noise, no natural noise.

Each test is built on the independent generator of ``tests/labsynth`` (or on plain noise made here)
and guards one failure seen on lab-like recordings:

- the bulk delay of the broadband content is found under common lamp noise stronger than the wave
  (the lamp is coherent at zero delay and won the correlation search at 1.5x the wave);
- a multi-probe fit's σ error holds when the probes share lamp noise and no natural noise (the
  generalised least squares trusted a nearly singular measured covariance: 57σ off);
- the harmonics chosen from the data are the planted ones under broadband natural noise (at 3σ one
  noise amplitude among 20 looked at passed in about one record in five).
"""

from __future__ import annotations

import warnings

import numpy as np

from granchute import dispersion
from granchute.recording import Recording
from granchute.signal import cross_spectral_phase
from tests.labsynth.generator import lab_recording


def _noise_pair(seed: int, *, delay_s: float, lamp_rms: float, fs: float = 1000.0, T: float = 8.0):
    """Pink noise seen at b delay_s after a (cut from a longer record), plus pink lamp noise common to
    both, lamp_rms times the wave's RMS, and a little detector noise."""
    rng = np.random.default_rng(seed)
    n_long = int((T + delay_s + 2.0) * fs)
    f = np.fft.rfftfreq(n_long, 1 / fs)

    def pink(lo: float, hi: float) -> np.ndarray:
        spec = (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) / np.sqrt(np.maximum(f, lo))
        spec[(f < lo) | (f > hi)] = 0
        x = np.fft.irfft(spec, n_long)
        return x / x.std()

    src, lamp = pink(0.2, 30.0), pink(0.02, 400.0)
    lag = round(delay_s * fs)
    n = int(T * fs)
    common = lamp_rms * lamp[:n]
    a = src[lag + 100: lag + 100 + n] + common + 0.05 * rng.standard_normal(n)
    b = src[100: 100 + n] + common + 0.05 * rng.standard_normal(n)
    return a, b, fs, lag / fs


def test_bulk_delay_is_found_under_lamp_noise_stronger_than_the_wave():
    lines = [3.0, 6.0, 9.0, 50.0, 100.0]
    for seed in range(6):
        a, b, fs, tau = _noise_pair(seed, delay_s=1.33, lamp_rms=1.5)
        cp = cross_spectral_phase(a, b, fs, exclude_hz=lines, f_max_hz=9.0, f_low_hz=0.75, min_delay_s=0.06)
        assert abs(cp.delay_s - tau) < 0.1, (seed, cp.delay_s, tau)


def test_bulk_delay_without_common_noise_is_unchanged():
    for seed in range(4):
        a, b, fs, tau = _noise_pair(seed, delay_s=0.8, lamp_rms=0.0)
        cp = cross_spectral_phase(a, b, fs, exclude_hz=[3.0, 6.0, 9.0], f_max_hz=9.0, f_low_hz=0.75)
        assert abs(cp.delay_s - tau) < 0.05 and cp.significance > 5


def _analyse(gen: dict, **kw) -> dispersion.DispersionTable:
    rec = lab_recording(**gen)
    t = rec["truth"]
    r = Recording(intensity=rec["intensity"], fs_hz=rec["fs_hz"], probe_x_m=rec["probe_x_m"], la_m=t["la_m"],
                  forcing_hz=t["f0_hz"], dark_counts=t["dark"], adc_min_counts=rec["adc_min"],
                  adc_max_counts=rec["adc_max"], source="lab")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return dispersion.analyze_recording(r, **kw), t


BENCH = {"fs_hz": 5000.0, "duration_s": 6.0, "f0_hz": 3.0, "sigma_per_m": (1.5, 2.0, 2.4),
         "phase_velocity_m_s": (0.45, 0.4347, 0.4259), "amplitude_m": (1.0e-4, 3.0e-5, 1.2e-5)}


def test_three_probe_fit_sigma_holds_with_common_lamp_noise_and_no_natural_noise():
    pulls = []
    for seed in range(8):
        tab, t = _analyse({**BENCH, "probe_x_m": (0.10, 0.316, 0.8065), "natural_noise_m": 0.0,
                           "i0_v": (4.0, 3.7, 3.4), "white_noise_v": (1e-3, 1.3e-3, 1.6e-3), "seed": 2025 + seed})
        for e in tab.entries:
            if e.method == "fit" and e.harmonic <= 3:
                pulls.append((e.sigma_per_m - t["sigma_per_m"][e.harmonic - 1]) / e.sigma_err_per_m)
    assert len(pulls) == 24
    assert np.max(np.abs(pulls)) < 4, np.round(pulls, 1)
    assert np.sqrt(np.mean(np.square(pulls))) > 0.5  # the errors are not inflated either


def test_harmonics_from_the_data_are_the_planted_ones_under_natural_noise():
    extra = []
    for seed in range(20):
        tab, _ = _analyse({**BENCH, "probe_x_m": (0.10, 0.70), "natural_noise_m": 2e-5, "seed": 500 + seed})
        extra.append(tab.harmonics.harmonic.size - 3)
    assert min(extra) >= 0
    assert sum(e > 0 for e in extra) <= 2, extra  # a 1 % false-alarm level: 0.2 of 20 records expected
