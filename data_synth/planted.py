"""Recordings with a planted dispersion relation, independent of any flow solver.

Each harmonic k of a forcing at f0 grows downstream as exp(σ_k x) and travels at v_φ,k:

    δh_k(x, t) = A_k exp(σ_k x) cos(2π k f0 τ - φ_k - 2π k f0 x / v_φ,k),   τ = t - t0_s,

the paper's convention δh_f = a_f cos(2π f t - φ_f) with φ growing downstream (``docs/signal.md``).
Broadband natural noise (Gaussian, white in a band, ``noise_mm`` rms at x = 0) is propagated with
the same dispersion relation, σ(f) and v_φ(f) at every frequency, so that its cross-spectral
phase between probes is the phase delay 2π f Δx / v_φ(f) itself: this is what lets an analysis
fix the integer cycle count between far probes. The layer h0 + Σ δh then goes through the
photodetector model :func:`granchute.optics.detect` (Beer–Lambert, lamp drift and flicker, shot
and electronic noise, int16 ADC), and the Recording carries the answer in ``truth_json``::

    {"generator": "data_synth.planted", "f0_hz": 3.0,
     "harmonics": [{"harmonic": 1, "frequency_hz": 3.0, "sigma_per_m": 2.08, "phase_velocity_m_s": 0.33,
                    "amplitude_m": 5e-05, "phase_rad": 0.0}, ...],
     "noise_mm": ..., "noise_band_hz": [...], "h0_m": ..., "la_m": ..., "probe_x_m": [...], "seed": ...}

:func:`planted_from_theory` plants granchute's viscous theory curve for a material, angle and
Froude number. Run ``python -m data_synth.planted`` for a one-line demonstration.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.chute.forcing import periodic_gaussian_noise
from granchute.errors import PhysicsDomainError
from granchute.optics import Detector, detect
from granchute.recording import Recording

__all__ = ["planted_from_theory", "planted_recording", "theory_curves"]

Curve = Callable[[NDArray[np.float64]], NDArray[np.float64]] | ArrayLike


def _as_curve(name: str, curve: Curve, harmonic_f: NDArray[np.float64], *, at_zero: float | None) -> tuple[
        NDArray[np.float64], Callable[[NDArray[np.float64]], NDArray[np.float64]]]:
    """Values at the harmonics and a callable for every frequency (linear interpolation of an array)."""
    if callable(curve):
        fn = curve
        vals = np.asarray(fn(harmonic_f), dtype=np.float64).reshape(harmonic_f.shape)
        return vals, lambda f: np.asarray(fn(f), dtype=np.float64)
    vals = np.asarray(curve, dtype=np.float64).ravel()
    if vals.shape != harmonic_f.shape:
        raise PhysicsDomainError(f"{name} has {vals.size} values for {harmonic_f.size} harmonics; give one per "
                                 f"harmonic or a callable of the frequency [Hz]")
    fk = np.concatenate([[0.0], harmonic_f]) if at_zero is not None else harmonic_f
    vk = np.concatenate([[at_zero], vals]) if at_zero is not None else vals
    return vals, lambda f: np.interp(f, fk, vk)


def planted_recording(*, f0_hz: float, harmonics: Sequence[tuple[float, float]] = ((5e-5, 0.0),),
                      sigma_per_m: Curve, phase_velocity_m_s: Curve,
                      probe_x_m: ArrayLike = (0.06, 0.16, 0.66), duration_s: float = 10.0,
                      fs_hz: float = 100_000.0, flow_fs_hz: float = 2_000.0, h0_m: float = 3e-3,
                      la_m: float = 3.7e-3, noise_mm: float = 0.0, noise_band_hz: tuple[float, float] = (0.1, 40.0),
                      detector: Detector | None = None, seed: int | np.random.Generator | None = None,
                      t0_s: float = 0.0, truth_extra: dict[str, Any] | None = None, **metadata: Any) -> Recording:
    """A photodetector recording of waves with a planted σ(f) and v_φ(f).

    Parameters
    ----------
    f0_hz : float
        Forcing frequency f0 [Hz].
    harmonics : sequence of (amplitude_m, phase_rad)
        For k = 1, 2, ...: amplitude A_k [m] and phase φ_k [rad] of harmonic k at x = 0.
    sigma_per_m : callable or array_like
        Spatial growth rate σ [1/m]: a function of frequency [Hz] (used for the harmonics and the
        noise), or one value per harmonic (the noise then uses a linear interpolation through
        σ(0) = 0 and the harmonics, held constant beyond).
    phase_velocity_m_s : callable or array_like
        Phase velocity v_φ [m/s], likewise (an array is held constant below the first harmonic).
    probe_x_m : array_like
        Probe positions downstream of the nozzle [m].
    duration_s : float
        Record length [s].
    fs_hz : float
        Acquisition rate [Hz].
    flow_fs_hz : float
        Rate at which h is synthesised before the detector interpolates it to ``fs_hz`` [Hz].
    h0_m : float
        Mean thickness h0 [m].
    la_m : float
        Light attenuation length L_a [m].
    noise_mm : float
        Rms of the broadband natural noise at x = 0 [mm] (0 for none).
    noise_band_hz : (float, float)
        Band of that noise [Hz].
    detector : Detector, optional
        Detector settings; default: :class:`~granchute.optics.Detector` with its gain set so that
        h0 sits at half the ADC range (:meth:`~granchute.optics.Detector.for_layer`).
    seed : int or Generator, optional
        Seed of the natural noise and of the detector (noise, drift, flicker phases).
    t0_s : float
        Time of the first sample [s]; phases are referred to it.
    truth_extra : dict, optional
        More entries for ``truth_json`` (e.g. the theory's parameters).
    **metadata
        Recording metadata (``theta_deg``, ``material``, ...); ``forcing_hz`` and ``h_m`` default
        to ``f0_hz`` and ``h0_m``.

    Returns
    -------
    Recording
        int16 counts with ``truth_json`` holding the planted σ and v_φ per harmonic.
    """
    f0 = float(f0_hz)
    if not (math.isfinite(f0) and f0 > 0):
        raise PhysicsDomainError(f"f0_hz={f0_hz!r} must be a positive frequency")
    harm = [(float(a), float(p)) for a, p in harmonics]
    if not harm:
        raise PhysicsDomainError("harmonics is empty; give at least the fundamental's (amplitude_m, phase_rad)")
    fk = f0 * np.arange(1, len(harm) + 1)
    if fk[-1] >= 0.4 * flow_fs_hz:
        raise PhysicsDomainError(f"harmonic {len(harm)} at {fk[-1]:g} Hz is above 0.4 flow_fs_hz = "
                                 f"{0.4 * flow_fs_hz:g} Hz; raise flow_fs_hz")
    x = np.atleast_1d(np.asarray(probe_x_m, dtype=np.float64))
    sig_k, sig_fn = _as_curve("sigma_per_m", sigma_per_m, fk, at_zero=0.0)
    v_k, v_fn = _as_curve("phase_velocity_m_s", phase_velocity_m_s, fk, at_zero=None)
    if np.any(~(v_k > 0)):
        raise PhysicsDomainError(f"phase_velocity_m_s={v_k.tolist()} must be > 0 (waves travel downstream)")
    rng = np.random.default_rng(seed)
    n = round(duration_s * flow_fs_hz)
    if n < 16:
        raise PhysicsDomainError(f"duration_s={duration_s!r} gives {n} flow samples; record longer")
    tau = np.arange(n) / flow_fs_hz
    h = np.full((x.size, n), float(h0_m))
    for (a, ph), f, s, v in zip(harm, fk, sig_k, v_k, strict=True):
        amp = a * np.exp(s * x)
        phase = ph + 2.0 * math.pi * f * x / v
        h += amp[:, None] * np.cos(2.0 * math.pi * f * tau[None, :] - phase[:, None])
    noise_info: dict[str, Any] = {"noise_mm": float(noise_mm), "noise_band_hz": [float(b) for b in noise_band_hz]}
    if noise_mm > 0:
        h += _propagated_noise(n, flow_fs_hz, x, rms_m=noise_mm * 1e-3, band=noise_band_hz, sig_fn=sig_fn, v_fn=v_fn,
                               rng=rng)
    det = detector if detector is not None else Detector().for_layer(h0_m, la_m=la_m)
    truth: dict[str, Any] = {
        "generator": "data_synth.planted", "f0_hz": f0,
        "harmonics": [{"harmonic": k + 1, "frequency_hz": float(fk[k]), "sigma_per_m": float(sig_k[k]),
                       "phase_velocity_m_s": float(v_k[k]), "amplitude_m": harm[k][0], "phase_rad": harm[k][1]}
                      for k in range(len(harm))],
        **noise_info, "h0_m": float(h0_m), "la_m": float(la_m), "probe_x_m": x.tolist(),
        "seed": seed if isinstance(seed, int) else None,
    }
    if truth_extra:
        truth.update(truth_extra)
    metadata.setdefault("forcing_hz", f0)
    metadata.setdefault("h_m", float(h0_m))
    return detect(h, flow_fs_hz, x, la_m=la_m, fs_hz=fs_hz, detector=det, seed=rng, t0_s=t0_s,
                  truth_json=json.dumps(truth), **metadata)


def _propagated_noise(n: int, flow_fs_hz: float, x: NDArray[np.float64], *, rms_m: float, band: tuple[float, float],
                      sig_fn: Callable[[NDArray[np.float64]], NDArray[np.float64]],
                      v_fn: Callable[[NDArray[np.float64]], NDArray[np.float64]],
                      rng: np.random.Generator) -> NDArray[np.float64]:
    """Band-limited Gaussian noise of rms ``rms_m`` at x = 0, propagated to each probe.

    Made on a longer grid (the longest travel time ahead) so that the far probes see noise that
    left x = 0 before the record starts, not the record's own end wrapped around.
    """
    lo, hi = float(band[0]), float(band[1])
    if not 0 <= lo < hi < flow_fs_hz / 2:
        raise PhysicsDomainError(f"noise_band_hz={band!r} must satisfy 0 <= low < high < flow_fs_hz/2")
    fb = np.linspace(max(lo, 1e-3), hi, 64)
    delay = float(np.max(x, initial=0.0) / np.min(v_fn(fb))) if x.size else 0.0
    pad = math.ceil((delay + 1.0) * flow_fs_hz)
    m = n + pad
    f = np.fft.rfftfreq(m, 1.0 / flow_fs_hz)
    inband = (f >= lo) & (f <= hi) & (f > 0)
    spec, _ = periodic_gaussian_noise(rng, inband.astype(np.float64), m, rms=rms_m, draw="weighted-bins",
                                      level="std")
    fi = f[inband]
    s, v = np.asarray(sig_fn(fi), dtype=np.float64), np.asarray(v_fn(fi), dtype=np.float64)
    out = np.empty((x.size, n))
    for j, xp in enumerate(x):
        tr = np.zeros(f.size, dtype=np.complex128)
        tr[inband] = spec[inband] * np.exp(s * xp - 2j * np.pi * fi * xp / v)
        out[j] = np.fft.irfft(tr, m)[pad:]
    return out


def theory_curves(material: str = "glass-beads", theta_deg: float = 29.0, *, froude: float = 1.02,
                  model: str = "viscous", f_max_hz: float = 60.0) -> tuple[
        Callable[[NDArray[np.float64]], NDArray[np.float64]],
        Callable[[NDArray[np.float64]], NDArray[np.float64]], Any]:
    """σ(f) and v_φ(f) of granchute's theory (interpolated from 600 frequencies) and the base state."""
    from granchute.theory import dispersion, flow_state

    state = flow_state(material, theta_deg, froude=froude, model=model)  # type: ignore[arg-type]
    grid = np.linspace(0.0, f_max_hz, 601)
    curve = dispersion(state, grid)
    sig, vph = curve.sigma_per_m, curve.phase_velocity_m_s

    def sigma(f: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.interp(f, grid, sig)

    def velocity(f: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.interp(f, grid, vph)

    return sigma, velocity, state


def planted_from_theory(*, material: str = "glass-beads", theta_deg: float = 29.0, froude: float = 1.02,
                        f0_hz: float = 3.0, amplitude_mm: float = 0.05, n_harmonics: int = 3,
                        harmonic_ratio: float = 0.4, noise_mm: float = 0.0, model: str = "viscous",
                        **kwargs: Any) -> Recording:
    """A planted recording whose σ(f) and v_φ(f) are the theory's (viscous by default).

    Harmonic k has amplitude ``amplitude_mm`` × ``harmonic_ratio``**(k-1) at x = 0 and phase 0.
    Other keyword arguments go to :func:`planted_recording` (``probe_x_m``, ``duration_s``,
    ``seed``, ``detector``, ...). The recording's metadata carry the material, angle and the
    base state's thickness; ``truth_json`` also holds the theory's parameters.
    """
    from granchute.materials import get_material

    mat = get_material(material)
    sigma, velocity, state = theory_curves(material, theta_deg, froude=froude, model=model,
                                           f_max_hz=max(60.0, 3 * n_harmonics * f0_hz))
    harm = [(amplitude_mm * 1e-3 * harmonic_ratio**k, 0.0) for k in range(n_harmonics)]
    extra = {"theory": {"material": mat.name, "theta_deg": float(theta_deg), "froude": float(state.froude),
                        "model": model, "h0_m": state.h_m, "u0_m_s": state.u_m_s}}
    kwargs.setdefault("h0_m", state.h_m)
    kwargs.setdefault("la_m", mat.la_m)
    return planted_recording(f0_hz=f0_hz, harmonics=harm, sigma_per_m=sigma, phase_velocity_m_s=velocity,
                             noise_mm=noise_mm, truth_extra=extra, theta_deg=float(theta_deg), material=mat.name,
                             **kwargs)


if __name__ == "__main__":
    rec = planted_from_theory(duration_s=2.0, seed=1, noise_mm=0.02)
    print(rec.intensity.shape, rec.intensity.dtype, json.dumps(rec.truth()["harmonics"][0]))
