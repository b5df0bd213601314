"""granchute.dispersion._delay_fit: the phase delay of propagating broadband noise, through the origin."""

from __future__ import annotations

import math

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


def test_grid_sums_equal_the_inverse_fft_of_the_whole_grid():
    """Bluestein's transform over the delays inside ±0.5 s (a long record's grid) and the plain
    inverse FFT (a short one's) give the grid's own sums."""
    from granchute.dispersion._delay_fit import _grid_sums

    rng = np.random.default_rng(5)
    for L, top, half in ((16384, 700, 136), (8192, 600, 68), (4096, 300, 40), (256, 30, 6)):
        m = np.sort(rng.choice(np.arange(3, top), size=top // 2, replace=False))
        U = np.exp(1j * rng.uniform(0.0, 2 * np.pi, size=(7, m.size))) * rng.uniform(0.1, 1.0, size=(7, m.size))
        n = np.concatenate([np.arange(0, half + 1), np.arange(-half, 0)])
        full = np.zeros((7, L), dtype=complex)
        full[:, m] = U
        want = np.fft.ifft(full, axis=1)[:, n % L] * L
        assert np.max(np.abs(_grid_sums(U, m, L, n) - want)) < 1e-12 * m.size, L


def test_batched_fits_equal_the_fits_one_at_a_time():
    """The two halves fitted as one problem, and the harmonics' fits and count checks as one padded
    problem, give what each alone gives from the same spectrum."""
    from granchute.dispersion import _delay_fit as D

    a, b, fs, tau = _pair(11, delay_s=1.33, T=12.0)
    harmonics = np.array([3.0, 6.0, 9.0])
    kw = {"delay_s": tau + 0.04, "f0_hz": 3.0, "lines_hz": harmonics, "knots_hz": harmonics}
    n = a.size // 2
    parts = [(a[:n], b[:n]), (a[n:], b[n:])]
    halves = D.fit_phase_delay_parts(parts, fs, targets_hz=harmonics, count_lr=False, **kw)
    halves_alone = [D.fit_phase_delay(x, y, fs, targets_hz=harmonics, count_lr=False, **kw) for x, y in parts]
    pairs = [(d, e) for h, g in zip(halves, halves_alone, strict=True) for d, e in zip(h, g, strict=True)]
    # the whole record's harmonics together and one at a time, on the same bins
    lag = round(kw["delay_s"] * fs)
    m = D.fast_length_below(a.size - lag)
    f = np.fft.rfftfreq(m, 1.0 / fs)
    fhi = harmonics + 0.75 * 3.0
    S = D._residual_spectrum(a, b, fs, lag, m, lines_hz=harmonics, f_hi=float(fhi[-1]))
    idx = np.flatnonzero(D.fit_bins(f, f0_hz=3.0, lines_hz=harmonics) & (f <= fhi[-1]))
    ff, ph = f[idx], np.angle(S[idx])[None, :]
    n_bins = np.searchsorted(ff, fhi, side="right")
    opts = {"df": float(f[1] - f[0]), "tau0": lag / fs, "max_dispersion": 0.3, "knots_hz": harmonics, "count_lr": True}
    together = D._fit_targets(ff, ph, n_bins, harmonics, fhi, line_rad=np.full(3, np.nan), **opts)[0]
    alone = [D._fit_targets(ff, ph, n_bins[k:k + 1], harmonics[k:k + 1], fhi[k:k + 1], line_rad=np.full(1, np.nan),
                            **opts)[0][0] for k in range(3)]
    pairs += list(zip(together, alone, strict=True))
    assert sum(math.isfinite(d.count_lr) for d, _ in pairs if d is not None) == 3  # the checks ran
    for d, e in pairs:
        assert d is not None and e is not None
        for x, y in zip(d, e, strict=True):
            assert x == y or abs(x - y) <= 1e-9 * max(abs(x), 1.0), (d, e)


def test_design_caches_keep_small_designs_only_and_read_only():
    """A record's designs are shared while small (the same read-only arrays), and a long record's are
    made afresh each time: the caches stay within about 16 MB an entry."""
    from granchute._numerics import DESIGN_CACHE_ELEMENTS
    from granchute.dispersion._delay_fit import _design
    from granchute.signal._common import legendre_design

    lines = (3.0, 6.0, 9.0)
    small = _design(6000, 500.0, lines)
    assert all(x is y for x, y in zip(small, _design(6000, 500.0, lines), strict=True))
    assert not any(x.flags.writeable for x in small)
    n_big = DESIGN_CACHE_ELEMENTS // 10 + 1  # (4 + 2 × 3) rows: just over the bound
    big = _design(n_big, 500.0, lines)
    assert big[0] is not _design(n_big, 500.0, lines)[0]
    assert legendre_design(5000) is legendre_design(5000)
    assert legendre_design(DESIGN_CACHE_ELEMENTS) is not legendre_design(DESIGN_CACHE_ELEMENTS)


def test_noise_window_spectra_kept_within_their_bound(monkeypatch):
    """The delayed windows' spectra of the noise error factors stay within the design caches' bound:
    the oldest are dropped, and a dropped one is computed again the same."""
    import granchute.signal._noise as N

    monkeypatch.setattr(N, "DESIGN_CACHE_ELEMENTS", 3000)
    rng = np.random.default_rng(2)
    ns = N.NoiseSpectra(offset_hz=np.zeros(1), ratio=np.zeros((2, 1), complex), usable=np.ones((2, 1), bool),
                        bin_hz=0.1, residual=rng.standard_normal((2, 4000)))
    first = ns._spectrum(1, 10, 2000).copy()
    for lag in range(20, 200, 10):
        ns._spectrum(1, lag, 2000)
    delayed = [k for k in ns._spectra if k[1] > 0]
    assert sum(ns._spectra[k].size for k in delayed) <= 3000 and (1, 10, 2000) not in ns._spectra
    assert np.array_equal(ns._spectrum(1, 10, 2000), first)
