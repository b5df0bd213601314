"""A photodetector recording of a forced granular layer, with the answer planted and a bench's imperfections.

The layer thickness at probe ``p`` (position ``x_p`` downstream of the nozzle) is

    h_p(t) = h0 + sum_k a_k exp(sigma_k x_p) cos(k theta(t - x_p / v_k) + phi_k) + n_p(t)

with ``theta`` the forcing phase (``2 pi f0 t`` for a steady forcing) and ``v_k`` the planted phase
velocity of harmonic ``k`` (so its wavenumber is ``2 pi k f0 / v_k``); ``n_p`` is broadband natural
noise that propagates with the same dispersion (interpolated between the harmonics). The light on
the detector is ``I0_p exp(-h / L_a)`` (Beer–Lambert), times a common lamp term; the detector adds a
dark offset and white noise, and an ADC quantises, clips at its range and returns volts (float64) or
int16 counts. Time runs on the true sampling clock, which may differ from the nominal ``fs_hz``
written in the file.

Everything is returned as a plain dict (numpy arrays and numbers), with the truth under ``"truth"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

Floats = float | Sequence[float]


def _per_probe(value: Floats, n_probes: int, name: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.size == 1:
        arr = np.full(n_probes, float(arr[0]))
    if arr.shape != (n_probes,):
        raise ValueError(f"{name}: one value or one per probe ({n_probes}), got {arr.size}")
    return arr


def _coloured_noise(rng: np.random.Generator, n: int, fs_hz: float, *, exponent: float,
                    band_hz: tuple[float, float], rms: float) -> np.ndarray:
    """Gaussian noise of power spectrum ``f**-exponent`` inside ``band_hz`` and the given RMS."""
    if rms == 0.0:
        return np.zeros(n)
    freqs = np.fft.rfftfreq(n, 1.0 / fs_hz)
    spectrum = rng.standard_normal(freqs.size) + 1j * rng.standard_normal(freqs.size)
    inside = (freqs >= band_hz[0]) & (freqs <= band_hz[1])
    spectrum[~inside] = 0.0
    spectrum[inside] *= freqs[inside] ** (-exponent / 2.0)
    series = np.fft.irfft(spectrum, n)
    return series * (rms / series.std())


def _forcing_phase(rng: np.random.Generator, duration_s: float, f0_hz: float, wander_rel: float,
                   jitter_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """The forcing phase theta(t) [rad] on a 1 kHz grid that spans the record and its delays."""
    grid_hz = 1000.0
    t = np.arange(-20.0, duration_s + 1.0, 1.0 / grid_hz)
    rel = np.zeros(t.size)
    if wander_rel > 0.0:
        walk = np.cumsum(rng.standard_normal(t.size))
        walk -= walk.mean()
        rel = wander_rel * walk / np.max(np.abs(walk))       # a slow random walk, within +-wander_rel
    theta = 2.0 * np.pi * f0_hz * np.concatenate([[0.0], np.cumsum((1.0 + 0.5 * (rel[1:] + rel[:-1])) / grid_hz)])
    theta += 2.0 * np.pi * f0_hz * t[0]
    if jitter_rad > 0.0:
        # cycle-to-cycle timing jitter: a phase error held over ~one forcing cycle
        hold = max(1, int(grid_hz / f0_hz))
        steps = rng.normal(0.0, jitter_rad, t.size // hold + 1)
        theta += np.repeat(steps, hold)[: t.size]
    return t, theta


def _dispersion_at(freqs: np.ndarray, f0_hz: float, sigma: np.ndarray, v_phi: np.ndarray) -> tuple[np.ndarray,
                                                                                                    np.ndarray]:
    """sigma(f), v(f) between the harmonics (sigma -> 0 and v -> v_1 at f -> 0, flat beyond the last)."""
    f_k = f0_hz * np.arange(1, sigma.size + 1)
    sig = np.interp(freqs, np.concatenate([[0.0], f_k]), np.concatenate([[0.0], sigma]))
    vel = np.interp(freqs, f_k, v_phi)
    return sig, vel


def _propagating_noise(rng: np.random.Generator, t: np.ndarray, x_m: np.ndarray, *, f0_hz: float,
                       sigma: np.ndarray, v_phi: np.ndarray, rms_m: float, band_hz: tuple[float, float]
                       ) -> np.ndarray:
    """Pink broadband thickness noise made at x = 0 and carried to every probe by the planted dispersion.

    The noise is made on a longer grid that starts well before the record (by twice the slowest
    delay to the last probe plus 2 s) and only the record's own stretch is kept: the downstream
    probes see noise that entered the flow before the record began, and no probe's noise wraps
    round the record (a lab record is never periodic).
    """
    n = t.size
    out = np.zeros((x_m.size, n))
    if rms_m == 0.0:
        return out
    fs = 1.0 / (t[1] - t[0])
    pad = int(np.ceil((2.0 * float(np.max(x_m)) / float(np.min(v_phi)) + 2.0) * fs))
    m = n + pad
    freqs = np.fft.rfftfreq(m, 1.0 / fs)
    inside = (freqs >= band_hz[0]) & (freqs <= band_hz[1])
    source = np.zeros(freqs.size, complex)
    source[inside] = (rng.standard_normal(inside.sum()) + 1j * rng.standard_normal(inside.sum())) \
        * freqs[inside] ** -0.5
    scale = rms_m / np.fft.irfft(source, m).std()
    sig, vel = _dispersion_at(freqs[inside], f0_hz, sigma, v_phi)
    for p, x in enumerate(x_m):
        spec = np.zeros(freqs.size, complex)
        spec[inside] = source[inside] * np.exp(sig * x - 2j * np.pi * freqs[inside] * x / vel)
        out[p] = scale * np.fft.irfft(spec, m)[pad:]
    return out


def lab_recording(
    *,
    probe_x_m: Sequence[float] = (0.10, 0.70),
    fs_hz: float = 20_000.0,
    duration_s: float = 5.3,
    f0_hz: float = 3.0,
    sigma_per_m: Sequence[float] = (1.5, 2.2),
    phase_velocity_m_s: Sequence[float] = (0.46, 0.43),
    amplitude_m: Sequence[float] = (1.0e-4, 2.0e-5),
    phase_rad: Sequence[float] | None = None,
    h0_m: float = 3.0e-3,
    la_m: float = 3.7e-3,
    i0_v: Floats = (4.2, 3.6),
    unit: str = "V",
    adc_range_v: tuple[float, float] = (0.0, 5.0),
    adc_bits: int | None = 16,
    white_noise_v: Floats = (1.5e-3, 3.0e-3),
    lamp_noise_rel: float = 1.0e-3,
    flicker_rel: float = 2.0e-3,
    flicker_hz: float = 100.0,
    dark_v: Floats = 0.0,
    clip_v: float | None = None,
    clip_fraction: dict[int, float] | None = None,
    frequency_wander_rel: float = 0.0,
    phase_jitter_rad: float = 0.0,
    clock_error_ppm: float = 0.0,
    natural_noise_m: float = 5.0e-6,
    natural_noise_band_hz: tuple[float, float] = (0.2, 30.0),
    lamp_off: bool = False,
    seed: int = 0,
) -> dict[str, Any]:
    """A lab-like recording of a forced layer with a planted growth rate and phase velocity.

    Parameters
    ----------
    probe_x_m : sequence of float
        Probe positions downstream of the nozzle [m], upstream first (2 to 5 probes).
    fs_hz : float
        Nominal sampling rate written in the file [Hz].
    duration_s : float
        Record length [s] (need not be a whole number of forcing cycles).
    f0_hz : float
        Mean forcing frequency [Hz].
    sigma_per_m, phase_velocity_m_s, amplitude_m : sequence of float
        Per harmonic k = 1, 2, ...: spatial growth rate [1/m], phase velocity [m/s], amplitude of the
        thickness wave at the nozzle x = 0 [m].
    phase_rad : sequence of float, optional
        Forcing phase per harmonic [rad]; random by default.
    h0_m, la_m : float
        Mean layer thickness and light attenuation length [m].
    i0_v : float or sequence of float
        Detector output above dark on a bare plate, per probe [V] (the probes' gains differ).
    unit : {"V", "counts"}
        ADC output: float64 volts or int16 counts.
    adc_range_v : (float, float)
        ADC input range [V]; the signal is clipped there (e.g. (0, 3.75) for a clipping amplifier).
    adc_bits : int or None
        ADC resolution (volts are quantised too); None for no quantisation (volts only).
    white_noise_v : float or sequence of float
        Independent white detector noise RMS per probe [V].
    lamp_noise_rel : float
        RMS of the common, multiplicative, 1/f lamp noise (relative).
    flicker_rel, flicker_hz : float
        Relative amplitude and frequency [Hz] of the mains lamp flicker (with a harmonic at twice it).
    dark_v : float or sequence of float
        Dark offset, per probe or common [V].
    clip_v : float, optional
        Analog clipping level [V] of the amplifier (e.g. 3.75), applied before the ADC; a level on
        the ADC's grid (3.75 V with a 0-5 V 16-bit ADC) is kept exactly.
    clip_fraction : dict of int to float, optional
        ``{probe: fraction}``: that probe's gain is raised so that this fraction of its samples lies
        at the clipping level (``clip_v``, else the ADC top).
    frequency_wander_rel : float
        Peak relative excursion of a slow random walk of the forcing frequency (e.g. 0.005).
    phase_jitter_rad : float
        RMS of a cycle-to-cycle forcing phase jitter [rad].
    clock_error_ppm : float
        True sampling rate minus nominal, in parts per million of the nominal.
    natural_noise_m, natural_noise_band_hz
        RMS [m] at the nozzle and band [Hz] of the pink natural thickness noise (it propagates).
    lamp_off : bool
        Record with the lamp off (a dark file): only the dark offset and detector noise.
    seed : int
        Seed of every random part.

    Returns
    -------
    dict
        ``intensity`` (n_probes, n_samples) float64 volts or int16 counts; ``fs_hz`` (nominal);
        ``probe_x_m``; ``unit``; ``adc_min``/``adc_max`` (ADC limits in the file's unit);
        ``volts_per_count`` (counts only); ``truth``: ``f0_hz``, ``sigma_per_m``,
        ``phase_velocity_m_s``, ``wavenumber_per_m``, ``amplitude_m``, ``mean_thickness_m``,
        ``la_m``, ``i0`` and ``dark`` per probe (file unit), ``true_fs_hz``, ``apparent_f0_hz``
        (the forcing frequency on the file's nominal time base), ``clipped_fraction`` per probe,
        ``cycles_between_probes`` (fundamental, relative to the first probe).
    """
    if unit not in ("V", "counts"):
        raise ValueError(f"unit must be 'V' or 'counts', got {unit!r}")
    rng = np.random.default_rng(seed)
    x = np.asarray(probe_x_m, dtype=float)
    n_probes = x.size
    if not 2 <= n_probes <= 5:
        raise ValueError(f"2 to 5 probes, got {n_probes}")
    sigma = np.asarray(sigma_per_m, dtype=float)
    v_phi = np.asarray(phase_velocity_m_s, dtype=float)
    amp = np.asarray(amplitude_m, dtype=float)
    n_harm = sigma.size
    if v_phi.size != n_harm or amp.size != n_harm:
        raise ValueError("sigma_per_m, phase_velocity_m_s and amplitude_m need one value per harmonic")
    phases = rng.uniform(0, 2 * np.pi, n_harm) if phase_rad is None else np.asarray(phase_rad, dtype=float)
    i0 = _per_probe(i0_v, n_probes, "i0_v")
    white = _per_probe(white_noise_v, n_probes, "white_noise_v")
    dark = _per_probe(dark_v, n_probes, "dark_v")

    true_fs = fs_hz * (1.0 + clock_error_ppm * 1e-6)
    n = round(duration_s * fs_hz)
    t = np.arange(n) / true_fs                                   # true time of each sample [s]

    grid_t, grid_theta = _forcing_phase(rng, duration_s * 1.01, f0_hz, frequency_wander_rel, phase_jitter_rad)
    h = np.full((n_probes, n), h0_m)
    for k in range(n_harm):
        for p in range(n_probes):
            theta = np.interp(t - x[p] / v_phi[k], grid_t, grid_theta)
            h[p] += amp[k] * np.exp(sigma[k] * x[p]) * np.cos((k + 1) * theta + phases[k])
    h += _propagating_noise(rng, t, x, f0_hz=f0_hz, sigma=sigma, v_phi=v_phi, rms_m=natural_noise_m,
                            band_hz=natural_noise_band_hz)

    lamp = 1.0 + _coloured_noise(rng, n, true_fs, exponent=1.0, band_hz=(0.02, true_fs / 2), rms=lamp_noise_rel)
    psi = rng.uniform(0, 2 * np.pi, 2)
    lamp *= (1.0 + flicker_rel * np.cos(2 * np.pi * flicker_hz * t + psi[0])
             + 0.25 * flicker_rel * np.cos(4 * np.pi * flicker_hz * t + psi[1]))
    light = np.exp(-h / la_m) * lamp                             # relative transmitted light
    v_min, v_max = adc_range_v
    top = v_max if clip_v is None else float(clip_v)
    if clip_fraction:
        for p, frac in clip_fraction.items():
            # gain so that `frac` of the samples exceed the clipping level
            i0[p] = (top - dark[p]) / np.quantile(light[p], 1.0 - frac)
    volts = dark[:, None] + (0.0 if lamp_off else i0[:, None] * light)
    volts = volts + white[:, None] * rng.standard_normal((n_probes, n))
    if clip_v is not None:
        volts = np.minimum(volts, top)
    bits = 16 if unit == "counts" else adc_bits
    out: dict[str, Any] = {"fs_hz": float(fs_hz), "probe_x_m": x.copy(), "unit": unit}
    if bits is None:
        out["intensity"] = np.clip(volts, v_min, v_max)
        out["adc_min"], out["adc_max"] = float(v_min), float(v_max)
        scale, offset = 1.0, 0.0
    else:
        lsb = (v_max - v_min) / 2**bits
        code = np.clip(np.round((volts - v_min) / lsb), 0, 2**bits - 1)
        if unit == "counts":
            out["intensity"] = (code - 2 ** (bits - 1)).astype(np.int16)
            out["adc_min"], out["adc_max"] = float(-(2 ** (bits - 1))), float(2 ** (bits - 1) - 1)
            out["volts_per_count"] = lsb
            scale, offset = 1.0 / lsb, -v_min / lsb - 2 ** (bits - 1)
        else:
            out["intensity"] = v_min + code * lsb
            out["adc_min"], out["adc_max"] = float(v_min), float(v_min + (2**bits - 1) * lsb)
            scale, offset = 1.0, 0.0
    level = out["adc_max"] if clip_v is None else top * scale + offset
    clipped = np.mean(out["intensity"] >= level, axis=1)
    wavenumber = 2 * np.pi * f0_hz * np.arange(1, n_harm + 1) / v_phi
    out["truth"] = {
        "f0_hz": float(f0_hz),
        "apparent_f0_hz": float(f0_hz * fs_hz / true_fs),
        "sigma_per_m": sigma.copy(),
        "phase_velocity_m_s": v_phi.copy(),
        "wavenumber_per_m": wavenumber,
        "amplitude_m": amp.copy(),
        "phase_rad": phases,
        "mean_thickness_m": float(h0_m),
        "la_m": float(la_m),
        "i0": i0 * scale,                                   # above dark, file unit
        "dark": dark * scale + offset,                      # file unit
        "true_fs_hz": float(true_fs),
        "clipped_fraction": clipped,
        "cycles_between_probes": wavenumber[0] * (x - x[0]) / (2 * np.pi),
        "lamp_off": bool(lamp_off),
    }
    return out


def lab_dark_recording(**kwargs: Any) -> dict[str, Any]:
    """The same bench with the lamp off (or the plate covered): dark offset and detector noise only."""
    kwargs["lamp_off"] = True
    return lab_recording(**kwargs)


def calibration_table(thickness_m: Sequence[float], *, la_m: float = 3.7e-3, i0: Floats = (4.2, 3.6),
                      dark: Floats = 0.0, rel_noise: float = 1e-3, seed: int = 0) -> dict[str, Any]:
    """Mean detector output of each probe over layers of known thickness (paper figure 4).

    Parameters
    ----------
    thickness_m : sequence of float
        Layer thicknesses [m].
    la_m : float
        Attenuation length [m].
    i0 : float or sequence of float
        Output above dark on a bare plate, per probe (the file's unit).
    dark : float or sequence of float
        Dark offset, added to every mean (the file's unit).
    rel_noise : float
        Relative scatter of each mean (Gaussian).
    seed : int
        Random seed.

    Returns
    -------
    dict
        ``h_m`` (n_layers,), ``mean`` (n_layers, n_probes), ``la_m``, ``i0``, ``dark``.
    """
    rng = np.random.default_rng(seed)
    h = np.asarray(thickness_m, dtype=float)
    gains = np.atleast_1d(np.asarray(i0, dtype=float))
    offsets = _per_probe(dark, gains.size, "dark")
    clean = gains[None, :] * np.exp(-h[:, None] / la_m)
    mean = offsets[None, :] + clean * (1.0 + rel_noise * rng.standard_normal(clean.shape))
    return {"h_m": h, "mean": mean, "la_m": float(la_m), "i0": gains, "dark": offsets}


def lock_in(signal: np.ndarray, fs_hz: float, freq_hz: float) -> np.ndarray:
    """Complex amplitude of ``signal`` (..., n) at ``freq_hz`` by a Hann-windowed lock-in.

    The sign convention is that of ``A cos(2 pi f t + phi)`` -> ``A exp(i phi)``.
    """
    n = signal.shape[-1]
    t = np.arange(n) / fs_hz
    window = np.hanning(n)
    centred = signal - np.sum(signal * window, axis=-1, keepdims=True) / window.sum()
    return 2.0 * np.sum(centred * window * np.exp(-2j * np.pi * freq_hz * t), axis=-1) / window.sum()
