"""granchute.dispersion._delay_fit: the phase delay of propagating broadband noise, through the origin."""

from __future__ import annotations

import numpy as np

from granchute.dispersion._delay_fit import fit_phase_delay


def _pair(seed: int, *, delay_s: float, fs: float = 500.0, T: float = 8.0, white: float = 0.3):
    """Pink noise seen at b delay_s after a (not circular: cut from a longer record), plus detector noise."""
    rng = np.random.default_rng(seed)
    n_long = int((T + delay_s + 2.0) * fs)
    f = np.fft.rfftfreq(n_long, 1 / fs)
    spec = (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) / np.sqrt(np.maximum(f, 0.2))
    spec[(f < 0.2) | (f > 30)] = 0
    src = np.fft.irfft(spec, n_long)
    src /= src.std()
    lag = round(delay_s * fs)
    n = int(T * fs)
    a = src[lag + 100: lag + 100 + n] + white * rng.standard_normal(n)
    b = src[100: 100 + n] + white * rng.standard_normal(n)  # b's sample j is a's sample j - lag: it lags
    return a, b, fs, lag / fs


def test_phase_delay_of_a_pure_delay_within_its_error_and_no_wrong_cycle():
    pulls = []
    for seed in range(6):
        a, b, fs, tau = _pair(seed, delay_s=1.33)
        fits = fit_phase_delay(a, b, fs, delay_s=tau + 0.04, f0_hz=3.0, targets_hz=np.array([3.0, 6.0, 9.0]),
                               lines_hz=np.array([3.0, 6.0, 9.0]))
        for fit in fits:
            assert fit is not None and fit.quality > 0.7 and fit.misfit_rad < 0.5
            truth = 2 * np.pi * fit.frequency_hz * tau
            assert abs(fit.phase_rad - truth) < np.pi  # the right cycle
            pulls.append((fit.phase_rad - truth) / fit.err_rad)
    assert np.max(np.abs(pulls)) < 4
    assert 0.3 < np.sqrt(np.mean(np.square(pulls))) < 2.0  # errors neither much too small nor too large


def test_incoherent_probes_give_a_poor_fit():
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal(4000), rng.standard_normal(4000)
    fits = fit_phase_delay(a, b, 500.0, delay_s=1.0, f0_hz=3.0, targets_hz=np.array([3.0]), lines_hz=np.array([3.0]))
    assert fits[0] is None or fits[0].quality < 0.7 or fits[0].misfit_rad > 0.5


def test_line_rows_by_recurrence_are_the_lines_own_cos_and_sin():
    from granchute.dispersion._delay_fit import _fill_line_rows

    w = 2 * np.pi * np.arange(30000) / 2500.0
    for lines in ([3.0, 6.0, 9.0], [2.9 * k for k in range(1, 11)], [3.0, 6.0, 50.0, 9.0, 100.0], [7.3],
                  [0.0, 3.0, 6.0], [3.0, 3.0, 6.0], [9.0, 6.0, 3.0]):
        L = np.array(lines)
        rows = np.full((2 * L.size, w.size), np.nan)
        _fill_line_rows(rows, w, L)
        own = np.concatenate([[np.cos(f * w), np.sin(f * w)] for f in L])
        assert np.max(np.abs(rows - own)) < 1e-12, lines
