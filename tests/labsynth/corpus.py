"""A corpus of lab-like recordings with a planted answer, for the cycle-count and error checks.

Built from :func:`tests.labsynth.generator.lab_recording` alone (no granchute code): far pairs at
several natural-noise levels, close pairs just under and over half a wavelength, a closest pair
1.44 wavelengths apart, 3-5 uneven probes, wandering and jittering forcing, clock errors of
+-100 ppm, 3-60 s records, sigma from -5 to +4 1/m, clipping with and without an ADC range, strong
dispersion (group velocity 0.8 x phase velocity), low light, and speed guesses good and bad.

Each case is a :class:`Case`: the generator's keyword arguments, and how the lab would analyse the
file (the forcing frequency given or not, the ADC range given or not, a speed guess).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tests.labsynth.generator import lab_recording

V1 = 0.45          # phase velocity of the fundamental [m/s]
F0 = 3.0           # forcing frequency [Hz]
LAMBDA = V1 / F0   # wavelength of the fundamental [m]


@dataclass(frozen=True)
class Case:
    """One recording of the corpus and how it is analysed."""

    name: str
    gen: dict[str, Any]
    give_forcing: bool = True
    give_adc_range: bool = True
    speed_guess_m_s: float | None = None
    speed_guess_rel_err: float | None = None
    notes: dict[str, Any] = field(default_factory=dict)


def _harm(f0: float = F0, *, v1: float = V1, sigma: tuple[float, ...] = (1.5, 2.0, 2.4), beta: float = -0.05,
          amp: tuple[float, ...] = (1.0e-4, 3.0e-5, 1.2e-5)) -> dict[str, Any]:
    """Per-harmonic sigma, v_phi = v1 k^beta and amplitudes (beta = -0.25: group velocity 0.8 v_phi)."""
    k = np.arange(1, len(sigma) + 1)
    return {"f0_hz": f0, "sigma_per_m": list(sigma), "phase_velocity_m_s": list(v1 * k**beta),
            "amplitude_m": list(amp[: len(sigma)])}


BASE = {"fs_hz": 5000.0, "duration_s": 6.0, "white_noise_v": (1.0e-3, 1.5e-3), "i0_v": (4.0, 3.6)}


def _g(seed: int, x: tuple[float, ...], **kw: Any) -> dict[str, Any]:
    n = len(x)
    base = {**BASE, "i0_v": tuple(np.linspace(4.0, 3.4, n)), "white_noise_v": tuple(np.linspace(1e-3, 1.6e-3, n))}
    return {**base, **_harm(), "probe_x_m": x, "seed": seed, **kw}


FAR = (0.10, 0.70)
C_UNDER = (0.10, 0.10 + 0.45 * LAMBDA, 0.70)
C_OVER = (0.10, 0.10 + 0.55 * LAMBDA, 0.70)
C_144 = (0.10, 0.10 + 1.44 * LAMBDA, 0.10 + 4.71 * LAMBDA)

CASES: tuple[Case, ...] = (
    Case("far60-noise0.002", _g(1, FAR, natural_noise_m=2e-6)),
    Case("far60-noise0.005", _g(2, FAR, natural_noise_m=5e-6)),
    Case("far60-noise0.02", _g(3, FAR, natural_noise_m=2e-5)),
    Case("far60-noise0.05", _g(4, FAR, natural_noise_m=5e-5)),
    Case("far40-noise0.01", _g(5, (0.10, 0.50), natural_noise_m=1e-5)),
    Case("far100-noise0.01", _g(6, (0.10, 1.10), natural_noise_m=1e-5, duration_s=8.0)),
    Case("far60-no-noise", _g(7, FAR, natural_noise_m=0.0)),
    Case("far60-wander", _g(8, FAR, natural_noise_m=1e-5, frequency_wander_rel=0.005)),
    Case("far60-jitter", _g(9, FAR, natural_noise_m=1e-5, phase_jitter_rad=0.05)),
    Case("far60-clock+100ppm", _g(10, FAR, natural_noise_m=1e-5, clock_error_ppm=100.0)),
    Case("far60-clock-100ppm-f-est", _g(11, FAR, natural_noise_m=1e-5, clock_error_ppm=-100.0), give_forcing=False),
    Case("far60-60s", _g(12, FAR, natural_noise_m=5e-6, duration_s=60.0, fs_hz=2000.0)),
    Case("far60-3s", _g(13, FAR, natural_noise_m=1e-5, duration_s=3.0)),
    Case("far60-sigma+4", _g(14, FAR, natural_noise_m=1e-5, sigma_per_m=(4.0, 3.0, 2.0))),
    Case("far60-sigma-5", _g(15, FAR, natural_noise_m=1e-5, sigma_per_m=(-5.0, -4.0, -3.0),
                            amplitude_m=(3e-4, 1e-4, 4e-5))),
    Case("far60-dispersive", _g(16, FAR, natural_noise_m=1e-5, **{k: v for k, v in _harm(beta=-0.25).items()
                                                                    if k != "f0_hz"})),
    Case("far60-low-light", _g(17, FAR, natural_noise_m=1e-5, i0_v=(0.5, 0.4))),
    Case("far60-1.5Hz", _g(18, FAR, natural_noise_m=1e-5, **_harm(1.5))),
    Case("far60-6Hz", _g(19, FAR, natural_noise_m=1e-5, **_harm(6.0, sigma=(2.0, 1.0)))),
    Case("close-under-half", _g(20, C_UNDER, natural_noise_m=1e-5)),
    Case("close-over-half", _g(21, C_OVER, natural_noise_m=1e-5)),
    Case("close-under-half-no-noise", _g(22, C_UNDER, natural_noise_m=0.0)),
    Case("close-over-half-no-noise", _g(23, C_OVER, natural_noise_m=0.0)),
    Case("closest-1.44-wavelengths", _g(24, C_144, natural_noise_m=1e-5)),
    Case("closest-1.44-wavelengths-no-noise", _g(25, C_144, natural_noise_m=0.0)),
    Case("uneven3", _g(26, (0.05, 0.12, 0.31), natural_noise_m=1e-5)),
    Case("uneven4", _g(27, (0.05, 0.09, 0.22, 0.47), natural_noise_m=5e-6)),
    Case("uneven5", _g(28, (0.05, 0.08, 0.17, 0.35, 0.62), natural_noise_m=1e-5)),
    Case("uneven5-no-noise", _g(29, (0.05, 0.08, 0.17, 0.35, 0.62), natural_noise_m=0.0)),
    Case("clipped-with-range", _g(30, FAR, natural_noise_m=1e-5, unit="counts", clip_fraction={1: 0.02})),
    Case("clipped-no-range", _g(31, FAR, natural_noise_m=1e-5, clip_v=3.75, clip_fraction={0: 0.02}),
         give_adc_range=False),
    Case("guess-29%-low", _g(32, FAR, natural_noise_m=0.0), speed_guess_m_s=0.71 * V1),
    Case("guess-33%-high", _g(33, FAR, natural_noise_m=0.0), speed_guess_m_s=1.33 * V1),
    Case("guess-29%-low-with-noise", _g(34, FAR, natural_noise_m=1e-5), speed_guess_m_s=0.71 * V1),
    Case("guess-10%-12Hz", _g(35, FAR, natural_noise_m=0.0, **_harm(12.0, v1=0.317, sigma=(1.0,), amp=(5e-5,))),
         speed_guess_m_s=1.1 * 0.317, speed_guess_rel_err=0.1),
    Case("guess-3%-1Hz", _g(36, FAR, natural_noise_m=0.0, duration_s=8.0, **_harm(1.0, sigma=(0.8, 1.2))),
         speed_guess_m_s=1.03 * V1, speed_guess_rel_err=0.1),
)
"""The corpus: 36 recordings."""


def build(case: Case) -> dict[str, Any]:
    """The generator's recording of ``case``."""
    return lab_recording(**case.gen)
