"""A given forcing frequency is checked against the record (granchute.signal.refine_forcing_hz).

A forcing that wanders by ±0.5 % (the lab-like generator's ``frequency_wander_rel``) puts its lines at
the record's mean frequency, up to 0.3 % from the nominal one the lab writes down. The phase delay
between two probes is that of the mean frequency, so v_φ = 2π f Δx / Δφ computed with the nominal f
was off by their relative difference: over 20 reseeded far60-wander records the RMS pull of v_φ was
2.29, up to 6.4 (errors too small). The record's mean frequency is now measured near the given one and
used when the two differ by more than a DAQ clock's error and 3σ.
"""

import dataclasses
import math

import numpy as np
import pytest

from granchute import dispersion
from granchute.dispersion._analyze import _with_frequency_error
from granchute.signal import extract_harmonics, refine_forcing_hz
from tests.labsynth import corpus
from tests.test_corpus import _analyse


def _case(name, s):
    c = next(c for c in corpus.CASES if c.name == name)
    return dataclasses.replace(c, gen={**c.gen, "seed": c.gen["seed"] + 1000 * s})


def _v_pulls(rec, tab):
    t = rec["truth"]
    return [(e.phase_velocity_m_s - t["phase_velocity_m_s"][e.harmonic - 1]) / e.phase_velocity_err_m_s
            for e in tab.entries if e.phase_velocity_m_s is not None and e.harmonic <= t["sigma_per_m"].size]


def test_a_wandering_forcing_gives_v_phi_within_its_errors():
    pulls, measured = [], 0
    for s in range(10):
        rec, tab = _analyse(_case("far60-wander", s))
        measured += tab.forcing_hz_source == "measured"
        pulls += _v_pulls(rec, tab)
        if tab.forcing_hz_source == "measured":
            w = [w for w in tab.warnings if "mean frequency over the record" in w]
            assert len(w) == 1 and "3 Hz" in w[0] and "ppm" in w[0], tab.warnings
    pulls = np.array(pulls)
    assert pulls.size >= 25 and measured >= 7, (pulls.size, measured)
    assert np.abs(pulls).max() < 4.0, pulls
    assert np.sqrt(np.mean(pulls**2)) < 1.5, pulls


@pytest.mark.parametrize("name", ["far60-clock+100ppm", "far60-noise0.02", "far60-jitter"])
def test_a_given_forcing_within_a_clock_error_is_kept(name):
    for s in range(3):
        _, tab = _analyse(_case(name, s))
        assert tab.forcing_hz_source == "given" and tab.forcing_hz == 3.0, (s, tab.forcing_hz)


def test_refine_forcing_hz_finds_the_line_near_the_given_value():
    fs, f = 2000.0, 3.006
    t = np.arange(int(10 * fs)) / fs
    pulls = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        y = np.vstack([1e-4 * np.cos(2 * np.pi * f * t + p) + 3e-5 * np.cos(4 * np.pi * f * t + 2 * p)
                       + rng.normal(0, 1e-5, t.size) for p in (0.2, 1.3)])
        est = refine_forcing_hz(extract_harmonics(y, fs, 3.0, harmonics=3))
        assert est.coarse_hz == 3.0 and est.frequency_err_hz < 3e-4
        pulls.append((est.frequency_hz - f) / est.frequency_err_hz)
    assert np.abs(pulls).max() < 4.0 and 0.3 < np.sqrt(np.mean(np.square(pulls))) < 1.5, pulls
    # nothing above the noise: the given value, with an infinite error
    quiet = refine_forcing_hz(extract_harmonics(rng.normal(0, 1e-5, (2, t.size)), fs, 3.0, harmonics=3))
    assert quiet.frequency_hz == 3.0 and quiet.frequency_err_hz == np.inf


def test_a_given_frequency_with_nothing_at_it_names_the_records_lines():
    from tests.test_corpus import _recording

    case = _case("far60-noise0.02", 0)
    rec = corpus.build(case)
    with pytest.warns(UserWarning):
        tab = dispersion.analyze_recording(_recording(case, rec).with_overrides(forcing_hz=3.3))
    w = [w for w in tab.warnings if "no harmonic of the given forcing frequency 3.3 Hz" in w]
    assert len(w) == 1 and "lines of 2.99" in w[0] and "--forcing-hz" in w[0], tab.warnings
    assert tab.forcing_hz == 3.3 and tab.forcing_hz_source == "given"  # the premise is the user's, and named


def test_a_measured_or_estimated_frequency_widens_v_phi_by_its_error():
    _, tab = _analyse(_case("far60-noise0.02", 0))
    wide = _with_frequency_error(tab, 1e-2)
    for e, w in zip(tab.entries, wide.entries, strict=True):
        assert w.sigma_err_per_m == e.sigma_err_per_m
        if e.phase_velocity_m_s is not None:
            assert w.phase_velocity_err_m_s == pytest.approx(math.hypot(e.phase_velocity_err_m_s,
                                                                        1e-2 * e.phase_velocity_m_s))
    assert _with_frequency_error(tab, 0.0) is tab


def _weak(rng, fs=400.0, T=60.0, a=2e-5):
    """A line 22σ above the noise over the record but 1.6σ in each cycle, at the given frequency."""
    t = np.arange(int(T * fs)) / fs
    return np.vstack([a * np.cos(2 * np.pi * 3.0 * t + 0.4) + rng.normal(0, 1e-4, t.size) for _ in range(2)]), fs


def _jitter(rng, fs=1000.0, T=60.0, jit=1.0):
    """A strong line at the given frequency whose timing jitters by 1 rad from cycle to cycle."""
    t = np.arange(int(T * fs)) / fs
    cyc = np.floor(t * 3.0).astype(int)
    dt = rng.normal(0, jit / (2 * np.pi * 3.0), cyc.max() + 1)[cyc]
    return np.vstack([1e-4 * np.cos(2 * np.pi * 3.0 * (t - dt)) + rng.normal(0, 1e-5, t.size) for _ in range(2)]), fs


@pytest.mark.parametrize("make", [_weak, _jitter])
def test_cycle_phases_that_do_not_hold_on_their_own_do_not_move_a_given_frequency(make):
    """A harmonic above the noise over the record but not in each cycle, or whose timing jitters,
    has cycle-to-cycle increments that wrap at random: their sum walked, and a first version of the
    check moved a right frequency in 9 of 30 and 17 of 20 such records (up to 1.5 % off)."""
    for s in range(12):
        y, fs = make(np.random.default_rng(s))
        est = refine_forcing_hz(extract_harmonics(y, fs, 3.0, harmonics=1))
        assert not abs(est.frequency_hz - 3.0) > max(3 * est.frequency_err_hz, 2e-4 * 3.0), (s, est)


def test_an_offset_forcing_is_found_to_a_small_fraction_of_the_offset():
    """Extracted at the nominal frequency the first slope is biased by about 1 % of the offset; the
    analysis measures once more at the first estimate."""
    fs, T, rel = 2000.0, 30.0, 3e-3
    t = np.arange(int(T * fs)) / fs
    f = 3.0 * (1 + rel)
    for s in range(5):
        rng = np.random.default_rng(s)
        y0 = sum((1e-4 / k) * np.cos(2 * np.pi * k * f * t + 0.3 * k) for k in range(1, 4))
        y = np.vstack([y0 + rng.normal(0, 1e-5, t.size) for _ in range(2)])
        first = refine_forcing_hz(extract_harmonics(y, fs, 3.0, harmonics=3))
        again = refine_forcing_hz(extract_harmonics(y, fs, first.frequency_hz, harmonics=3))
        assert abs(first.frequency_hz - f) < 0.03 * rel * 3.0
        assert abs(again.frequency_hz - f) < 4 * again.frequency_err_hz, (again, f)
