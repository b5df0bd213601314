"""The forcing estimate's error holds when slow natural noise, shared by the probes, dominates.

The least-squares fit's own error assumes white residuals; red noise that both probes see (delayed)
made it 1.8 times too small (RMS pull 1.84, up to 5.8). The error is now at least the phase wander
of the record's strongest harmonic (granchute.signal._forcing._phase_wander_err).
"""

import numpy as np
from scipy.signal import lfilter

from granchute.signal import estimate_forcing_hz


def _record(seed, fs=2000.0, duration=10.0, f0=3.0, noise_m=1e-5, tau_s=0.3, delay_s=0.6):
    rng = np.random.default_rng(seed)
    n, lag = int(fs * duration), int(fs * delay_s)
    a = np.exp(-1.0 / (fs * tau_s))
    red = lfilter([1.0], [1.0, -a], rng.standard_normal(n + lag + 4000))[4000:]
    red *= noise_m / red.std()
    t = np.arange(n) / fs
    y0 = 2e-5 * np.cos(2 * np.pi * f0 * t + 0.3) + red[lag:] + rng.normal(0, 2e-6, n)
    y1 = 3e-5 * np.cos(2 * np.pi * f0 * t - 1.0) + red[:n] + rng.normal(0, 2e-6, n)
    return np.vstack([y0, y1]), fs, f0


def test_forcing_error_covers_shared_red_noise():
    pulls = []
    for seed in range(30):
        y, fs, f0 = _record(seed)
        est = estimate_forcing_hz(y, fs)
        pulls.append((est.frequency_hz - f0) / est.frequency_err_hz)
    pulls = np.array(pulls)
    rms = float(np.sqrt(np.mean(pulls**2)))
    assert 0.5 <= rms <= 1.4, rms  # neither too small (was 1.84) nor more than 2x too large
    assert np.abs(pulls).max() < 4.0, pulls
