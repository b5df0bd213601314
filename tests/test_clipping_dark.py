"""Clipped probes (with and without an ADC range) and an unknown dark level, on planted volt recordings.

The data are made here: two probes 10 cm apart, a wave growing as e^{σx} with two harmonics of
3 Hz, independent noise per probe (in δh and at the detector), through I = I0 exp(−h/L_a) in float
volts, optionally clipped at a level or offset by a dark level.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from granchute import dispersion, signal
from granchute.errors import DataQualityWarning
from granchute.recording import Recording

SIGMA, VPHI, F0, LA, FS = 1.5, 0.8, 3.0, 3e-3, 10000.0
X = np.array([0.10, 0.20])
A0 = (3.0e-4, 0.6e-4)


def truth_amplitude(p: int, k: int) -> float:
    return A0[k] * float(np.exp(SIGMA * X[p]))


def volts(seed: int = 0, *, duration: float = 6.0, noise_m: float = 1e-5, det_v: float = 2e-3,
          i_mean: tuple[float, float] = (3.0, 3.5), offset_v: float = 0.0,
          clip_v: float | None = None) -> np.ndarray:
    """Float32 volts (2, n): the planted wave through Beer–Lambert, noise independent per probe."""
    rng = np.random.default_rng(seed)
    n = round(FS * duration)
    t = np.arange(n) / FS
    phi0 = rng.uniform(-np.pi, np.pi, len(A0))
    rows = []
    for p, xp in enumerate(X):
        dh = rng.normal(0.0, noise_m, n)
        for k, a in enumerate(A0, start=1):
            f = k * F0
            dh += a * np.exp(SIGMA * xp) * np.cos(2 * np.pi * f * t - phi0[k - 1] - 2 * np.pi * f * xp / VPHI)
        v = i_mean[p] * np.exp(-dh / LA) + rng.normal(0.0, det_v, n) + offset_v
        rows.append(v if clip_v is None else np.minimum(v, clip_v))
    return np.asarray(rows, dtype=np.float32)


def analyse(intensity: np.ndarray, *, harmonics: int = 2, **meta):
    rec = Recording(intensity=intensity, fs_hz=FS, probe_x_m=X, forcing_hz=F0, la_m=LA, **meta)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataQualityWarning)
        return dispersion.analyze_recording(rec, harmonics=harmonics, speed_guess_m_s=VPHI)


def pair(tab, k: int = 1):
    return next(e for e in tab.entries if e.harmonic == k and e.method == "pair")


@pytest.mark.parametrize("with_range", [True, False])
def test_clipped_volt_channel_is_flagged_masked_and_sigma_recovered(with_range):
    v = volts(0, clip_v=3.75)
    frac = float(np.mean(v[1] >= 3.75))
    assert 0.25 < frac < 0.35
    meta = {"dark_counts": 0.0}
    if with_range:
        meta |= {"adc_min_counts": -10.0, "adc_max_counts": 3.75}
    tab = analyse(v, **meta)
    assert tab.n_saturated[0] == 0 and tab.n_saturated[1] == int(np.sum(v[1] >= 3.75))
    word = "saturated the ADC" if with_range else "flat runs at the channel's maximum 3.75"
    msg = [w for w in tab.warnings if word in w]
    assert len(msg) == 1 and "probe 1 (x = 0.2 m)" in msg[0] and f"{100 * frac:.3g}%" in msg[0]
    H = tab.harmonics
    assert np.all(H.amplitude_err > 0) and np.all(H.phase_err_rad > 0)
    assert H.amplitude_err[1, 0] > 1.5 * H.amplitude_err[0, 0] * np.exp(SIGMA * 0.1)  # fewer samples, gaps
    for k in (1, 2):
        e = pair(tab, k)
        assert abs(e.sigma_per_m - SIGMA) < 5 * e.sigma_err_per_m, (k, e.sigma_per_m, e.sigma_err_per_m)
        assert e.phase_velocity_m_s is not None and e.phase_velocity_err_m_s > 0
        assert abs(e.phase_velocity_m_s - VPHI) < 5 * e.phase_velocity_err_m_s


def test_clipped_channel_without_range_is_biased_no_more():
    """The unmasked clipped channel gives σ off by many errors; the flat-top mask removes that."""
    v = volts(1, clip_v=3.75)
    rec = Recording(intensity=v, fs_hz=FS, probe_x_m=X, forcing_hz=F0, la_m=LA, dark_counts=0.0,
                    adc_min_counts=-10.0, adc_max_counts=10.0)  # a range that hides the clipping
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataQualityWarning)
        biased = pair(dispersion.analyze_recording(rec, harmonics=2, speed_guess_m_s=VPHI))
    masked = pair(analyse(v, dark_counts=0.0))
    assert abs(biased.sigma_per_m - SIGMA) > 20 * biased.sigma_err_per_m
    assert abs(masked.sigma_per_m - SIGMA) < 5 * masked.sigma_err_per_m


def coverage(n_seeds: int = 50, *, with_range: bool = False) -> dict[str, float]:
    """Fraction of seeds whose 1σ error covers the truth: masked probe's amplitudes, pair σ.

    Pooled over the two harmonics (``"amplitude"``, ``"sigma"``, and their rms z), and per
    harmonic k: the mean and rms of z = (estimate − truth)/error (``"amplitude_k1_mean_z"``, ...).
    """
    z: dict[str, list[list[float]]] = {"amplitude": [[], []], "sigma": [[], []]}
    for seed in range(n_seeds):
        meta = {"dark_counts": 0.0} | ({"adc_min_counts": -10.0, "adc_max_counts": 3.75} if with_range else {})
        tab = analyse(volts(100 + seed, clip_v=3.75), **meta)
        H = tab.harmonics
        for k in range(2):
            z["amplitude"][k].append((H.amplitude[1, k] - truth_amplitude(1, k)) / H.amplitude_err[1, k])
            e = pair(tab, k + 1)
            z["sigma"][k].append((e.sigma_per_m - SIGMA) / e.sigma_err_per_m)
    out: dict[str, float] = {}
    for key, zk in z.items():
        za = np.abs(np.concatenate(zk))
        out[key] = float(np.mean(za < 1))
        out[f"{key}_rms_z"] = float(np.sqrt(np.mean(za**2)))
    for key, zk in z.items():
        for k, v in enumerate(zk, start=1):
            out[f"{key}_k{k}_mean_z"] = float(np.mean(v))
            out[f"{key}_k{k}_rms_z"] = float(np.sqrt(np.mean(np.square(v))))
    return out


@pytest.mark.slow
def test_masked_errors_cover_the_truth_at_the_nominal_rate():
    """1σ errors of the masked probe cover the truth at the nominal 68.3 %, with no bias.

    The bands are 3 standard errors of the statistics over the seeds: coverage of the 100 pooled z
    within 0.683 ± 3·√(0.683·0.317/100) (the former upper bound, 1.0, let errors of any size pass),
    each harmonic's mean z within ±3/√50 and its rms z within 1 ± 3/√(2·50). Before the clip band
    (docs/signal.md, "Clipping") the fundamental's mean z was −1.8 and the second harmonic's rms z 1.6.
    """
    cov = coverage(50)
    half = 3 * np.sqrt(0.683 * 0.317 / 100)
    for key in ("amplitude", "sigma"):
        assert 0.683 / 1.5 <= cov[key] <= min(1.0, 0.683 * 1.5), cov
        assert 0.683 - half <= cov[key] <= 0.683 + half, cov
        for k in (1, 2):
            assert abs(cov[f"{key}_k{k}_mean_z"]) <= 3 / np.sqrt(50), cov
            assert abs(cov[f"{key}_k{k}_rms_z"] - 1) <= 3 / np.sqrt(100), cov


def test_int16_counts_clipped_at_the_dtype_limits_are_masked_without_a_range():
    v = volts(2, i_mean=(3.0, 3.5))
    c = np.clip(np.round(v * 9000.0), -32768, 32767).astype(np.int16)  # 3.64 V -> 32767
    n_clip = int(np.sum(c[1] == 32767))
    assert n_clip > 0.1 * c.shape[1]
    with pytest.warns(DataQualityWarning, match=r"probe 1 \(x = 0.2 m\).*saturated the ADC and were masked"):
        d = signal.recording_to_dh(Recording(intensity=c, fs_hz=FS, probe_x_m=X, la_m=LA, dark_counts=0.0))
    assert d.n_saturated.tolist() == [0, n_clip]
    tab = analyse(c, dark_counts=0.0)
    e = pair(tab)
    assert abs(e.sigma_per_m - SIGMA) < 5 * e.sigma_err_per_m
    assert np.all(tab.harmonics.amplitude_err > 0)


def test_ten_harmonics_on_a_masked_probe_drop_what_the_gaps_cannot_determine():
    tab = analyse(volts(3, clip_v=3.75), harmonics=10, dark_counts=0.0)
    H = tab.harmonics
    finite = np.isfinite(H.amplitude)
    assert finite[0].all()  # the unclipped probe keeps every harmonic
    assert finite[1, :2].all() and not finite[1].all()  # the masked one keeps the strong ones
    assert np.all(H.amplitude_err[finite] > 0) and np.all(H.phase_err_rad[finite] > 0)
    assert not np.any(H.amplitude_err == 0)
    kept = int(finite[1].sum())
    dropped = [w for w in tab.warnings if "cannot be determined" in w]
    assert len(dropped) == 1 and f"lower --harmonics to {kept}" in dropped[0]
    assert ", ".join(str(k) for k in range(kept + 1, 11)) in dropped[0]
    assert pair(tab, 1).phase_velocity_m_s is not None
    assert abs(pair(tab, 1).sigma_per_m - SIGMA) < 5 * pair(tab, 1).sigma_err_per_m


def test_unknown_dark_level_warns_with_a_bias_at_least_the_planted_one():
    v = volts(4, i_mean=(3.0, 1.5), offset_v=0.08)
    tab = analyse(v)
    msg = [w for w in tab.warnings if "dark level is unknown" in w]
    assert len(msg) == 1 and "--dark-counts" in msg[0] and "--dark-file" in msg[0]
    stated = float(re.search(r"bias the pair σ by up to ([0-9.eE+-]+) 1/m", msg[0]).group(1))
    fixed = analyse(v, dark_counts=0.08)
    assert not any("dark level is unknown" in w for w in fixed.warnings)
    for k in (1, 2):
        actual = pair(tab, k).sigma_per_m - pair(fixed, k).sigma_per_m
        assert abs(actual) > 10 * pair(fixed, k).sigma_err_per_m  # the offset does bias σ
        assert stated >= abs(actual)
        e = pair(fixed, k)
        assert abs(e.sigma_per_m - SIGMA) < 3 * e.sigma_err_per_m


def test_no_flat_top_on_an_unclipped_noisy_or_quantised_channel():
    v = volts(5)
    tab = analyse(v, dark_counts=0.0)
    assert tab.n_saturated == (0, 0) and not any("flat runs" in w for w in tab.warnings)
    # a noiseless quantised sine: its crests repeat one level, but never pile up on it
    t = np.arange(40000) / 2000.0
    c = np.round(100 + 10000 * np.exp(-0.05 * np.cos(2 * np.pi * 5.0 * t)))
    d = signal.counts_to_dh(np.vstack([c, c]).astype(np.int16), 2000.0, dark_counts=100.0, block=1)
    assert d.mask is None and d.n_saturated.tolist() == [0, 0]


@pytest.mark.parametrize("seed", range(6))
def test_flat_top_shortcut_decides_as_the_full_bookkeeping(seed):
    """Pieces skipped by the streaming shortcut cannot change the flat-top decision.

    Channels clipped only late in the record, clipped from the start, clipped at a level the noise
    also reaches, or not clipped: the tracker gives the same corrections and flat tops as one whose
    next-level candidates are forgotten before every piece (so that it books every piece in full).
    """
    from granchute.signal._clipping import FlatTopTracker

    rng = np.random.default_rng(seed)
    P, block, n_pieces, m = 3, 50, 24, 2000
    start = rng.integers(0, n_pieces)
    level = rng.choice([1500, 1990, 5000])  # clips often, clips at the crest only, never clips
    pieces = []
    for i in range(n_pieces):
        x = rng.normal(0, 5, (P, m)) + 2000 * np.sin(np.arange(m) * 2 * np.pi / 700 + i)[None, :]
        if i >= start:
            x[0] = np.minimum(x[0], level)  # probe 0 clipped from piece `start` on
        x[2] = np.maximum(x[2], -1500)  # probe 2 clipped from below throughout
        pieces.append(np.round(x).astype(np.int16))
    fast, full = FlatTopTracker(P, block), FlatTopTracker(P, block)
    for raw in pieces:
        fast.update(raw, None)
        for side in (True, False):
            full._candidate[side][:] = -np.inf
        full.update(raw, None)
    (c_fast, t_fast), (c_full, t_full) = fast.finish(n_pieces * m, None), full.finish(n_pieces * m, None)
    assert t_fast == t_full and any(t.probe == 2 for t in t_full)  # the always-clipped probe is found
    assert [c is None for c in c_fast] == [c is None for c in c_full]
    for a, b in zip(c_fast, c_full, strict=True):
        if a is not None and b is not None:
            np.testing.assert_array_equal(a[0], b[0])
            np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("seed", range(8))
def test_flat_tops_by_segments_book_as_sample_by_sample(seed):
    """The segment shortcut (a piece without masked samples is read only where its extremes lie)
    books every piece as the sample-by-sample bookkeeping does, runs across segment edges included.

    Pieces of random whole-block lengths (segments that do not divide them), clipped at a level the
    noise also reaches, clipped in runs that straddle segment edges, or not clipped; the reference
    tracker is fed an all-False mask, which takes the sample-by-sample path.
    """
    from granchute.signal._clipping import FlatTopTracker

    rng = np.random.default_rng(100 + seed)
    P, block = 3, int(rng.choice([1, 7, 50]))
    fast, full = FlatTopTracker(P, block), FlatTopTracker(P, block)
    level = rng.choice([1500, 1990, 5000])
    n_read = 0
    for i in range(12):
        m = block * int(rng.integers(1, 3 * fast.segment // block + 2))
        x = rng.normal(0, 5, (P, m)) + 2000 * np.sin(np.arange(m) * 2 * np.pi / rng.uniform(300, 9000) + i)
        x[0] = np.minimum(x[0], level)
        x[2] = np.maximum(x[2], -1500)
        e = fast.segment * (1 + np.arange(m // fast.segment))  # a clipped run across every segment edge
        for k in e[e < m - 3]:
            x[1, k - 3:k + 3] = x[1].max() + 1
        raw = np.round(x).astype(np.int16)
        n_read += m
        fast.update(raw, None)
        full.update(raw, np.zeros(raw.shape, dtype=bool))
        for side in (True, False):
            a, b = getattr(fast, "top" if side else "bottom")[-1], getattr(full, "top" if side else "bottom")[-1]
            np.testing.assert_array_equal(a.value, b.value)
            np.testing.assert_array_equal(a.n_value, b.n_value)
            np.testing.assert_array_equal(a.n_runs, b.n_runs)
            booked = a.n_value > 0  # the shortcut leaves the next level of a light piece unbooked
            np.testing.assert_array_equal(a.next_value[booked], b.next_value[booked])
            np.testing.assert_array_equal(a.n_next[booked], b.n_next[booked])
    (c_fast, t_fast), (c_full, t_full) = fast.finish(n_read, None), full.finish(n_read, None)
    assert t_fast == t_full and any(t.probe == 2 for t in t_full)
    for a, b in zip(c_fast, c_full, strict=True):
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            np.testing.assert_array_equal(a[0], b[0])
            np.testing.assert_array_equal(a[1], b[1])


def test_short_runs_in_separate_segments_are_not_joined():
    """Two 2-sample stretches at the extreme, at the end of one segment and the start of a
    non-adjacent one, are two short runs (not one of 4) for the segment shortcut too."""
    from granchute.signal._clipping import FlatTopTracker

    fast, full = FlatTopTracker(1, 1), FlatTopTracker(1, 1)
    L = fast.segment
    x = np.zeros((1, 4 * L), dtype=np.int16)
    x[0, ::2] = 1  # a level below the top, everywhere
    x[0, L - 2:L] = 9
    x[0, 2 * L:2 * L + 2] = 9
    fast.update(x, None)
    full.update(x, np.zeros(x.shape, dtype=bool))
    assert full.top[0].n_runs[0] == 0 and fast.top[0].n_runs[0] == 0
    assert fast.top[0].n_value[0] == full.top[0].n_value[0] == 4


def test_harmonics_under_the_noise_do_not_inflate_a_clipped_probes_errors():
    """On a probe clipped in 2 % of its samples (the lab-like generator, no ADC range) the clip band
    masks about a quarter of every cycle; fitted with the 10 harmonics looked at, the 7 under the
    noise trade off with the 3 above it in the gaps, and the phase errors at the clipped probe were
    4-16 times those of the same record unclipped (2.2 and 2.9 rad off at the 3rd harmonic in two
    of six draws). The record is now fitted again with the harmonics it holds: at most 3 times the
    unclipped errors (2.3 at most in these draws: the gaps do cost information)."""
    import dataclasses

    from tests.labsynth import corpus
    from tests.test_corpus import _analyse

    case = next(c for c in corpus.CASES if c.name == "clipped-no-range")
    for s in range(6):
        clipped = dataclasses.replace(case, gen={**case.gen, "seed": case.gen["seed"] + 1000 * s})
        plain = dataclasses.replace(clipped, gen={k: v for k, v in clipped.gen.items()
                                                  if k not in ("clip_v", "clip_fraction")})
        hc, hp = _analyse(clipped)[1].harmonics, _analyse(plain)[1].harmonics
        assert hc.harmonic.size == hp.harmonic.size == 3
        assert np.all(hc.phase_err_rad[0] < 3.0 * hp.phase_err_rad[0]), (s, hc.phase_err_rad[0], hp.phase_err_rad[0])
        off = np.angle(np.exp(1j * (hc.phase_rad[0] - hp.phase_rad[0])))
        assert np.all(np.abs(off) < 4.0 * hc.phase_err_rad[0]), (s, off, hc.phase_err_rad[0])
