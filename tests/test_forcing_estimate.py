"""The forcing-frequency estimate (granchute.signal.estimate_forcing_hz) on synthetic records of any length
and sampling rate: sines and blow-only air-jet waveforms whose 2nd or 3rd harmonic can exceed the
fundamental, with white noise, a slow drift and int16-like quantisation."""

import numpy as np
import pytest

from granchute import signal

RATES_HZ = (102_400.0, 51_200.0, 25_600.0, 20_000.0, 50_000.0, 100_000.0, 110_000.0)
PERIOD = np.linspace(0.0, 1.0, 65537)
NOISE = np.random.default_rng(99).standard_normal(7_000_000, dtype=np.float32)  # sliced at random offsets


def _shape(kind: str, rng: np.random.Generator) -> np.ndarray:
    """One period of the waveform on PERIOD, zero mean."""
    x = 2 * np.pi * PERIOD
    if kind == "sine":
        y = np.cos(x)
    elif kind == "rectified":  # half-wave rectified sine: blow only
        y = np.maximum(np.sin(x), 0.0)
    elif kind == "pulses":  # short smooth blow, harmonics decay slowly
        width = rng.uniform(0.06, 0.15)
        y = -np.exp(-0.5 * (np.minimum(PERIOD, 1 - PERIOD) / width) ** 2)
    else:  # "jet": harmonics 2 and 3 stronger than the fundamental
        amps = [0.35, 1.0, rng.uniform(0.5, 1.2), 0.3, 0.15]
        y = sum(a * np.cos((k + 1) * x + rng.uniform(0, 2 * np.pi)) for k, a in enumerate(amps))
    return y - np.mean(y[:-1])


def _record(f_hz, duration_s, fs_hz, kind, rng, *, noise=0.05, drift=0.3, quantise=False):
    """(n,) samples of the waveform at f_hz, unit-ish amplitude, plus white noise and a slow drift."""
    n = round(duration_s * fs_hz)
    shape = _shape(kind, rng)
    table = (shape / np.max(np.abs(shape)))[:-1].astype(np.float32)
    step = f_hz / fs_hz * table.size
    idx = (np.arange(n) * step + rng.uniform(0, table.size)).astype(np.int64) & (table.size - 1)
    y = table[idx]
    start = int(rng.integers(0, NOISE.size - n)) if n < NOISE.size else 0
    y += NOISE[start:start + n] * np.float32(noise)
    u = np.linspace(-0.5, 0.5, n, dtype=np.float32)
    u *= np.float32(drift)
    y += u
    u *= u
    y += u  # slow drift: linear plus quadratic
    return np.round(y * 2000.0).astype(np.int16) if quantise else y


def _assert_found(y, fs, f_hz, rel=1e-4):
    est = signal.estimate_forcing_hz(y, fs)
    ratio = est.frequency_hz / f_hz
    assert not (abs(ratio * 2 - round(ratio * 2)) < 0.02 and round(ratio * 2) != 2), f"sub/superharmonic {ratio}"
    assert est.frequency_hz == pytest.approx(f_hz, rel=rel), est
    return est


@pytest.mark.parametrize(("duration_s", "f_hz"), [(4.1, 3.0), (4.0, 2.9), (4.0, 3.1), (5.0, 3.1)])
@pytest.mark.parametrize("fs_hz", [20_000.0, 102_400.0, 25_600.0])
def test_records_that_are_not_whole_cycles(duration_s, f_hz, fs_hz):
    rng = np.random.default_rng(int(duration_s * 10 + f_hz * 100))
    for kind in ("sine", "jet"):
        est = _assert_found(_record(f_hz, duration_s, fs_hz, kind, rng), fs_hz, f_hz)
        assert abs(est.frequency_hz - f_hz) < 6 * est.frequency_err_hz


def test_a_plain_sine_is_not_taken_for_a_third_harmonic():
    """3.1 Hz over 5 s: the fundamental is the line itself, never 3.1/3 Hz."""
    fs = 20_000.0
    t = np.arange(int(5 * fs)) / fs
    est = signal.estimate_forcing_hz(np.sin(2 * np.pi * 3.1 * t), fs)
    assert est.frequency_hz == pytest.approx(3.1, rel=1e-6)
    assert est.harmonic_orders == (1,)


def test_harmonics_stronger_than_the_fundamental_give_the_fundamental():
    fs, f0 = 51_200.0, 1.7
    t = np.arange(int(12 * fs)) / fs
    y = 0.3 * np.cos(2 * np.pi * f0 * t) + np.cos(4 * np.pi * f0 * t + 1) + 0.8 * np.cos(6 * np.pi * f0 * t + 2)
    est = signal.estimate_forcing_hz(y + np.random.default_rng(3).normal(0, 0.05, t.size), fs)
    assert est.frequency_hz == pytest.approx(f0, rel=1e-5)
    assert est.harmonic_orders[:3] == (1, 2, 3)


def test_no_subharmonic_without_its_own_line():
    """Lines at 2 f and 3 f imply f; a line at f alone never implies f/2, f/3."""
    fs = 25_600.0
    t = np.arange(int(8 * fs)) / fs
    for f in (2.0, 7.3, 15.0):
        est = signal.estimate_forcing_hz(np.cos(2 * np.pi * f * t) + 0.5 * np.cos(4 * np.pi * f * t), fs)
        assert est.frequency_hz == pytest.approx(f, rel=1e-6)
    two_three = np.cos(2 * np.pi * 4.0 * t) + np.cos(2 * np.pi * 6.0 * t)
    assert signal.estimate_forcing_hz(two_three, fs).frequency_hz == pytest.approx(2.0, rel=1e-6)


def test_200_random_records():
    rng = np.random.default_rng(20240611)
    worst, subharmonics = 0.0, 0
    kinds = ("sine", "rectified", "pulses", "jet")
    for i in range(200):
        duration = float(rng.uniform(3.0, 60.0))
        f = float(rng.uniform(0.8, 20.0))
        fs = RATES_HZ[i % len(RATES_HZ)] if i % 2 else float(rng.uniform(20_000.0, 110_000.0))
        kind = kinds[i % 4]
        y = _record(f, duration, fs, kind, rng, quantise=bool(i % 3 == 0))
        est = signal.estimate_forcing_hz(y, fs)
        ratio = est.frequency_hz / f
        subharmonics += abs(ratio - 1) > 0.05
        err = abs(ratio - 1)
        worst = max(worst, err)
        assert err < 1e-4, (i, kind, duration, f, fs, est)
    assert subharmonics == 0
    print(f"max relative error {worst:.3g} over 200 records")
