"""Test-only synthetic recordings with a planted dispersion relation (until data_synth.planted lands).

The planted relation: v_φ(f) = v_inf (1 − b/(1 + f/f1)), σ(f) = s0 (1 − (f/fc)²); harmonics
A_k e^{σ x} cos(2π k f0 t − φ_k − κ x), κ = 2π f/v_φ, plus broadband natural noise propagated with
the same transfer function e^{(σ − iκ) x}, lamp drift, 100 Hz flicker, detector noise and int16
quantisation through I = I0 exp(−h/L_a).
"""

from __future__ import annotations

import numpy as np


def v_phi(f, v_inf=0.30, b=0.12, f1=2.0):
    return v_inf * (1.0 - b / (1.0 + np.asarray(f, dtype=float) / f1))


def sigma(f, s0=2.0, fc=30.0):
    f = np.asarray(f, dtype=float)
    return s0 * (1.0 - (f / fc) ** 2)


def v_group(f, **kw):
    f = np.asarray(f, dtype=float)
    h = 1e-4
    kap = lambda ff: 2 * np.pi * ff / v_phi(ff, **kw)  # noqa: E731
    return 2 * np.pi * 2 * h / (kap(f + h) - kap(f - h))


def dh_signals(x_m, *, f0=5.0, fs=2000.0, duration=20.0, amps=(2e-4, 1e-4, 5e-5, 3e-5), noise_rms=2e-5,
               noise_band=(0.05, 40.0), seed=0, t0=0.0):
    """δh [m] at the probes: (dh (P, n), truth dict)."""
    rng = np.random.default_rng(seed)
    x = np.asarray(x_m, dtype=float)
    n = round(duration * fs)
    t = t0 + np.arange(n) / fs
    out = np.zeros((x.size, n))
    phis = rng.uniform(-np.pi, np.pi, len(amps))
    for k, A in enumerate(amps, start=1):
        f = k * f0
        kap = 2 * np.pi * f / v_phi(f)
        for p, xp in enumerate(x):
            out[p] += A * np.exp(sigma(f) * xp) * np.cos(2 * np.pi * f * t - phis[k - 1] - kap * xp)
    if noise_rms > 0:
        fr = np.fft.rfftfreq(n, 1 / fs)
        band = (fr > noise_band[0]) & (fr < noise_band[1])
        spec = np.zeros(fr.size, complex)
        spec[band] = rng.normal(size=band.sum()) + 1j * rng.normal(size=band.sum())
        with np.errstate(divide="ignore", invalid="ignore"):
            kap = np.where(fr > 0, 2 * np.pi * fr / v_phi(np.maximum(fr, 1e-9)), 0.0)
        base = np.fft.irfft(spec, n)
        scale = noise_rms / base.std()
        for p, xp in enumerate(x):
            tf = np.exp((sigma(fr) - 1j * kap) * xp)
            out[p] += scale * np.fft.irfft(spec * tf, n)
    truth = {"f0": f0, "x_m": x.tolist(), "harmonics": [
        {"harmonic": k, "frequency_hz": k * f0, "sigma_per_m": float(sigma(k * f0)),
         "phase_velocity_m_s": float(v_phi(k * f0))} for k in range(1, len(amps) + 1)]}
    return out, truth


def counts(dh, *, la_m=3.7e-3, h0_m=3e-3, fs=2000.0, i0_counts=20000.0, dark=300.0, read_noise=3.0,
           drift=0.02, flicker=0.003, seed=1, attenuation=None):
    """int16 counts through I = I0 exp(−(h0 + δh)/L_a) with drift, 100 Hz flicker and read noise.

    ``attenuation`` overrides exp(−h0/L_a) (e.g. 0.015 for sand-like layers).
    """
    rng = np.random.default_rng(seed)
    P, n = dh.shape
    t = np.arange(n) / fs
    att = np.exp(-h0_m / la_m) if attenuation is None else attenuation
    lamp = (1 + drift * (t / t[-1] - 0.5) + 0.5 * drift * np.sin(2 * np.pi * t / t[-1])) * (
        1 + flicker * np.cos(2 * np.pi * 100 * t + 0.3))
    I = i0_counts * att * lamp * np.exp(-dh / la_m)
    c = dark + I + rng.normal(0, read_noise, size=(P, n))
    return np.clip(np.round(c), -32768, 32767).astype(np.int16)


def propagating_trials(trials, x_m, *, fs=200.0, duration=20.0, f0=3.37, amps=(3e-4,), natural_rms=3e-5,
                       detector_rms=3e-6, seed=0):
    """δh (trials, P, n) of planted harmonics plus broadband natural noise (0.1–40 Hz, rms at x = 0)
    propagated with the planted σ(f), v_φ(f) from upstream of the record (no wrap-around), plus
    independent white detector noise at each probe: the Monte Carlo of correlated probe noise."""
    rng = np.random.default_rng(seed)
    x = np.asarray(x_m, dtype=float)
    n = round(duration * fs)
    t = np.arange(n) / fs
    Y = np.zeros((trials, x.size, n))
    for k, A in enumerate(amps, start=1):
        f = k * f0
        for p, xp in enumerate(x):
            Y[:, p] += A * np.exp(sigma(f) * xp) * np.cos(2 * np.pi * f * t - 0.4 * k - 2 * np.pi * f * xp / v_phi(f))
    if natural_rms > 0:
        pad = int(4 * fs)
        m = n + pad
        fr = np.fft.rfftfreq(m, 1 / fs)
        band = (fr > 0.1) & (fr < 40)
        spec = np.zeros((trials, fr.size), complex)
        spec[:, band] = rng.normal(size=(trials, band.sum())) + 1j * rng.normal(size=(trials, band.sum()))
        spec *= natural_rms / np.fft.irfft(spec, m, axis=-1).std()
        kap = np.where(fr > 0, 2 * np.pi * fr / v_phi(np.maximum(fr, 1e-9)), 0.0)
        for p, xp in enumerate(x):
            Y[:, p] += np.fft.irfft(spec * np.exp((sigma(fr) - 1j * kap) * xp), m, axis=-1)[:, pad:]
    Y += rng.normal(0, detector_rms, Y.shape)
    return Y
