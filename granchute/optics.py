"""The virtual photodetector: light through the simulated layer, lamp, noise and ADC.

The chute is lit from above by a parallel beam; photodetectors below the (transparent) plate see
the light transmitted through the layer (Forterre & Pouliquen 2003, §3.2 and figure 4):

    I = I0 exp(-h / L_a)                                                    (§3.2, figure 4)

with L_a = 7.40 d for glass beads and 1.82 d for sand (:attr:`granchute.materials.Material.la_m`).

This module holds the photodetector, :class:`Detector` and :func:`detect`, which turns thickness
series h(x_p, t) on the flow's time grid into a :class:`~granchute.recording.Recording` of int16
ADC counts at 100 kHz, with gain, dark offset, shot and electronic noise, 100 Hz lamp flicker, slow
lamp drift, quantisation, saturation and dark clipping; and :func:`attenuation_length_m`, L_a of a
material.

The law itself and the calibration of figure 4 (:func:`transmitted_intensity`,
:func:`thickness_from_intensity`, :func:`fit_calibration`, :class:`Calibration`) live on the
analysis side, in :mod:`granchute.calibration`, so that a lab calibrates without the simulator;
they are re-exported here.

It belongs to the simulator side and imports :mod:`granchute.recording`, :mod:`granchute.calibration`
and :mod:`granchute.errors` (and numpy/scipy); the analysis side never imports it.
"""

from __future__ import annotations

import functools
import json
import math
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from fractions import Fraction
from typing import Any, Literal, NamedTuple

import numpy as np
from numpy.lib.stride_tricks import as_strided
from numpy.typing import ArrayLike, NDArray

from granchute.calibration import (
    Calibration,
    CalibrationMethod,
    _positive,
    fit_calibration,
    thickness_from_intensity,
    transmitted_intensity,
)
from granchute.errors import DataQualityWarning, OptionError, PhysicsDomainError, RecordingError
from granchute.recording import Recording

__all__ = [
    "Calibration",
    "CalibrationMethod",
    "Detector",
    "NoiseDistribution",
    "attenuation_length_m",
    "detect",
    "fit_calibration",
    "thickness_from_intensity",
    "transmitted_intensity",
]

FloatArray = NDArray[np.float64]

NoiseDistribution = Literal["quantile-table", "gaussian"]
"""How the detector draws its white noise: ``"quantile-table"`` (Gaussian quantiles looked up by 16-bit
uniforms, fast) or ``"gaussian"`` (numpy's ziggurat normals, about 4x slower)."""


# =============================================================================== attenuation length
def attenuation_length_m(material: Any = None, *, la_m: float | None = None) -> float:
    """The light attenuation length L_a [m], given or taken from a material.

    Parameters
    ----------
    material : Material or str, optional
        A :class:`granchute.materials.Material` (or its name, e.g. ``"glass-beads"``), whose
        ``la_m`` = ``la_over_d * d_m`` is used (7.40 d for beads, 1.82 d for sand; figure 4).
    la_m : float, keyword-only, optional
        L_a [m]; takes precedence over the material.

    Returns
    -------
    float
        L_a [m].

    Raises
    ------
    PhysicsDomainError
        When neither is given, or L_a is not positive.
    """
    if la_m is not None:
        return _positive("la_m", la_m)
    if material is None:
        raise PhysicsDomainError("no attenuation length: give la_m=... [m] or a material (e.g. 'glass-beads')")
    if isinstance(material, str):
        from granchute.materials import get_material  # materials is a leaf module; allowed everywhere

        material = get_material(material)
    return _positive("la_m", material.la_m)



# =============================================================================== detector
@dataclass(frozen=True)
class Detector:
    """A photodetector behind the chute plate, its amplifier and its ADC board.

    The defaults describe a silicon photodiode with a transimpedance amplifier read by a 16-bit,
    ±10 V acquisition board at 100 kHz (the paper digitises at 100 kHz, §3.2), under a halogen lamp
    on 50 Hz mains. The model, in volts at the ADC input, is

        V(t) = V_dark + V0 g(t) exp(-h(t)/L_a) + n(t),
        g(t) = exp(drift(t)) (1 + a1 cos(2π f_fl t + φ1) + a2 cos(4π f_fl t + φ2)),
        var n = σ_e² + (r_shot² V0) · V0 g exp(-h/L_a),

    then counts = clip(round((V - V_mid)/LSB)) with LSB = (V_max - V_min)/2**bits. The lamp terms
    (drift and flicker) are common to all probes (one lamp, one parallel beam); the noise n is
    independent per probe and white up to fs/2 (an anti-aliased acquisition).

    Parameters
    ----------
    i0_v : float
        Output above dark for unattenuated light (h = 0), V0 = lamp power × responsivity ×
        transimpedance gain [V]. Default 5.0 V: half the ADC's positive range on a bare plate, so
        a 3 mm bead layer (L_a = 3.7 mm) gives about 2.2 V. Thick sand layers pass ~2% of the
        light: raise the gain with :meth:`for_layer`.
    dark_v : float
        Output with the light off: photodiode dark current × gain plus amplifier offset [V].
        Default 0.02 V.
    shot_noise_rel : float
        Relative rms shot noise per sample at the unattenuated level V0, r_shot; the shot-noise
        variance scales with the signal. Default 2e-4: a 1 µA photocurrent over a 50 kHz bandwidth
        has sqrt(2 q I B)/I = 1.3e-4.
    electronic_noise_v : float
        Rms of the signal-independent white noise (amplifier, Johnson, ADC input) per sample [V].
        Default 1.0e-3 V, about 3 LSB of a ±10 V 16-bit board.
    flicker_hz : float
        Lamp flicker frequency: twice the mains frequency [Hz]. Default 100 Hz (50 Hz mains).
    flicker_rel : float
        Relative amplitude a1 of the flicker. Default 2e-3 (a halogen filament's thermal inertia
        smooths the mains ripple to ~0.1–0.5%).
    flicker_harmonic_rel : float
        Relative amplitude a2 of its second harmonic (200 Hz). Default 5e-4.
    drift_rel : float
        Rms of the slow relative drift of the lamp (warm-up, temperature), an Ornstein–Uhlenbeck
        process in ln g. Default 2e-3.
    drift_time_s : float
        Correlation time of that drift [s]. Default 20 s.
    adc_min_v, adc_max_v : float
        ADC input range [V]. Default ±10 V. Voltages outside are clipped: the recording then
        flags saturated (top) and dark-clipped (bottom) samples.
    adc_bits : int
        ADC resolution, 2..16 bits; counts are int16 around the middle of the range. Default 16.
    noise : {"quantile-table", "gaussian"}
        How the white noise is drawn. ``"quantile-table"`` (default): each 16-bit uniform (four per
        64-bit random word) picks one of 65536 equiprobable standard-normal quantiles: the
        Gaussian law discretised at probability 2**-16, unit variance, tails cut at 4.3σ. It costs
        a quarter of numpy's ziggurat normals, ``"gaussian"``, which are exact.
    interpolation_taps : int
        Length, in flow samples, of the Kaiser-windowed sinc (β = 8) that interpolates h from the
        flow's time grid to fs. Default 16 (see :func:`detect` for the band limit).
    """

    i0_v: float = 5.0
    dark_v: float = 0.02
    shot_noise_rel: float = 2.0e-4
    electronic_noise_v: float = 1.0e-3
    flicker_hz: float = 100.0
    flicker_rel: float = 2.0e-3
    flicker_harmonic_rel: float = 5.0e-4
    drift_rel: float = 2.0e-3
    drift_time_s: float = 20.0
    adc_min_v: float = -10.0
    adc_max_v: float = 10.0
    adc_bits: int = 16
    noise: NoiseDistribution = "quantile-table"
    interpolation_taps: int = 16

    def __post_init__(self) -> None:
        for name in ("i0_v", "flicker_hz", "drift_time_s"):
            _positive(name, getattr(self, name))
        for name in ("shot_noise_rel", "electronic_noise_v", "flicker_rel", "flicker_harmonic_rel", "drift_rel"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise PhysicsDomainError(f"Detector {name}={v!r} must be >= 0 (0 switches it off)")
        if self.flicker_rel + self.flicker_harmonic_rel >= 1:
            raise PhysicsDomainError("Detector flicker_rel + flicker_harmonic_rel must be < 1 "
                                     "(the lamp never goes dark)")
        if not (math.isfinite(self.dark_v) and self.adc_min_v < self.adc_max_v):
            raise PhysicsDomainError(f"Detector needs adc_min_v < adc_max_v, got ({self.adc_min_v}, {self.adc_max_v})")
        if not (isinstance(self.adc_bits, int | np.integer) and 2 <= self.adc_bits <= 16):
            raise PhysicsDomainError(f"Detector adc_bits={self.adc_bits!r} must be an integer in 2..16 (int16 counts)")
        if self.noise not in ("quantile-table", "gaussian"):
            raise OptionError(f"Detector noise={self.noise!r} is not one of ('quantile-table', 'gaussian')")
        if not (isinstance(self.interpolation_taps, int | np.integer) and 4 <= self.interpolation_taps <= 64
                and self.interpolation_taps % 2 == 0):
            raise PhysicsDomainError(f"Detector interpolation_taps={self.interpolation_taps!r} must be even, in 4..64")

    # ---------------------------------------------------------------- ADC
    @property
    def volts_per_count(self) -> float:
        """ADC step, LSB = (adc_max_v - adc_min_v) / 2**adc_bits [V/count]."""
        return (self.adc_max_v - self.adc_min_v) / 2.0**self.adc_bits

    @property
    def adc_min_counts(self) -> int:
        """Lowest ADC code (dark clipping below it)."""
        return -(2 ** (self.adc_bits - 1))

    @property
    def adc_max_counts(self) -> int:
        """Highest ADC code (saturation above it)."""
        return 2 ** (self.adc_bits - 1) - 1

    def volts_to_counts(self, v: ArrayLike) -> FloatArray:
        """Unrounded, unclipped ADC code of a voltage: (V - V_mid) / LSB."""
        mid = 0.5 * (self.adc_min_v + self.adc_max_v)
        return (np.asarray(v, dtype=np.float64) - mid) / self.volts_per_count

    @property
    def dark_counts(self) -> float:
        """The dark offset as an (unrounded) ADC code [counts]."""
        return float(self.volts_to_counts(self.dark_v))

    def for_layer(self, h_m: float, *, la_m: float, level: float = 0.5) -> Detector:
        """A copy whose gain puts a layer of thickness ``h_m`` at ``level`` of the range above dark.

        What an experimenter does when setting the amplifier gain: V0 exp(-h/L_a) =
        level × (adc_max_v - dark_v).

        Parameters
        ----------
        h_m : float
            Mean layer thickness [m].
        la_m : float, keyword-only
            Attenuation length L_a [m].
        level : float, keyword-only
            Target fraction of the range above dark, in (0, 1). Default 0.5, leaving headroom for
            the troughs of the waves.
        """
        if not 0 < level < 1:
            raise PhysicsDomainError(f"level={level!r} must lie in (0, 1)")
        depth = _positive("h_m", h_m) / _positive("la_m", la_m)
        if depth > LAYER_MAX_DEPTH:
            raise PhysicsDomainError(
                f"h_m={h_m:.4g} m is {depth:.3g} attenuation lengths (L_a = {la_m * 1e3:.3g} mm): the layer lets "
                f"through exp(-{depth:.3g}) of the light, below the exp(-{LAYER_MAX_DEPTH:g}) = "
                f"{math.exp(-LAYER_MAX_DEPTH):.0e} a photodetector can read at any gain; simulate a thinner "
                f"flow (a lower froude, or theta_deg further above delta1)")
        t = math.exp(-depth)
        return replace(self, i0_v=level * (self.adc_max_v - self.dark_v) / t)

    def to_dict(self) -> dict[str, Any]:
        """The settings as a plain dict (stored as ``detector_json`` in recordings)."""
        return {k: (int(v) if isinstance(v, np.integer) else v) for k, v in asdict(self).items()}


LAYER_MAX_DEPTH = 20.0
"""Thickest layer :meth:`Detector.for_layer` sets a gain for, in attenuation lengths h/L_a: its
transmission exp(-20) = 2e-9 is nine decades below the light through a bare plate, about the range a
photodiode and a switched-gain amplifier span (the paper's layers are below 2 L_a, Forterre &
Pouliquen 2003, fig. 4)."""

_KAISER_BETA = 8.0


def _kaiser_sinc(tau: FloatArray, half: float, cutoff: float) -> FloatArray:
    """cutoff * sinc(cutoff * tau) * Kaiser window of half-width ``half`` (tau in input samples)."""
    from scipy.special import i0 as bessel_i0

    x = np.clip(tau / half, -1.0, 1.0)
    w = bessel_i0(_KAISER_BETA * np.sqrt(1.0 - x * x)) / bessel_i0(_KAISER_BETA)
    return np.where(np.abs(tau) < half, cutoff * np.sinc(cutoff * tau) * w, 0.0)


def _rational_ratio(fs_hz: float, flow_fs_hz: float) -> tuple[int, int]:
    ratio = fs_hz / flow_fs_hz
    fr = Fraction(ratio).limit_denominator(64)
    if abs(fr.numerator / fr.denominator - ratio) > 1e-9 * ratio:
        raise PhysicsDomainError(
            f"fs_hz/flow_fs_hz = {fs_hz:g}/{flow_fs_hz:g} = {ratio:.12g} is not a ratio p/q of integers with "
            f"q <= 64; sample the flow at a rate that divides fs_hz evenly (e.g. flow_fs_hz={fs_hz / 50:g})")
    return fr.numerator, fr.denominator


def _interpolation_plan(p: int, q: int, taps: int) -> tuple[int, NDArray[np.float32]]:
    """Polyphase band-limited interpolation by p/q as one small matrix.

    Output sample m = r p + i sits at input position u = m q / p = r q + i q / p. It is
    sum_o x[r q + o] G[o - o_min, i], where G holds the windowed-sinc weights; a frame of p
    outputs is then one row of a strided view of x times G (a GEMM).
    Returns (o_min, G) with G of shape (n_offsets, p), columns normalised to unit DC gain.
    """
    cutoff = min(1.0, p / q)  # anti-alias when decimating
    half = taps / (2.0 * cutoff)
    i = np.arange(p)
    u = i * q / p
    b = np.floor(u).astype(np.int64)
    reach = math.ceil(half)
    o_min, o_max = -reach + 1, int(b[-1]) + reach
    o = np.arange(o_min, o_max + 1)
    G = _kaiser_sinc(u[None, :] - o[:, None], half, cutoff)
    G /= G.sum(axis=0, keepdims=True)
    return o_min, G.astype(np.float32)


def _frames_view(row: FloatArray, q: int, pad_l: int, pad_r: int, *, n_frames: int,
                 width: int) -> NDArray[np.float32]:
    """The padded input (float32) as a strided (n_frames, width) view whose row r starts at r q.

    Odd reflection about the end points pads the ends, keeping value and slope continuous.
    """
    n_in = row.size
    xp = np.empty(n_in + pad_l + pad_r, dtype=np.float32)
    xp[pad_l:pad_l + n_in] = row
    if pad_l:
        idx = np.minimum(np.arange(pad_l, 0, -1), n_in - 1)
        xp[:pad_l] = 2.0 * row[0] - row[idx]
    if pad_r:
        idx = np.maximum(n_in - 1 - np.arange(1, pad_r + 1), 0)
        xp[pad_l + n_in:] = 2.0 * row[-1] - row[idx]
    return as_strided(xp, shape=(n_frames, width), strides=(q * xp.strides[0], xp.strides[0]), writeable=False)


def _check_thickness_series(h_m: ArrayLike, probe_x_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
    h = np.asarray(h_m, dtype=np.float64)
    if h.ndim == 1:
        h = h[np.newaxis, :]
    x = np.atleast_1d(np.asarray(probe_x_m, dtype=np.float64))
    if h.ndim != 2:
        raise PhysicsDomainError(f"h_m has shape {h.shape}; expected (n_probes, n_flow_samples)")
    if x.shape != (h.shape[0],):
        raise PhysicsDomainError(f"probe_x_m has {x.size} positions for {h.shape[0]} thickness series; "
                                 f"give one position per probe")
    if h.shape[1] < 2:
        raise PhysicsDomainError(f"h_m has {h.shape[1]} samples per probe; need at least 2")
    if not np.all(np.isfinite(h)):
        raise PhysicsDomainError("h_m holds NaN or infinite thicknesses; the flow solution has blown up")
    if np.any(h < 0):
        p = int(np.argwhere(h < 0)[0, 0])
        raise PhysicsDomainError(f"h_m at probe {p} (x = {x[p]:g} m) goes negative (min {h[p].min():g} m): "
                                 f"a layer thickness cannot be negative; reduce the perturbation amplitude")
    return h, x


def _lamp_log_drift(n: int, dt: float, detector: Detector, rng: np.random.Generator) -> FloatArray:
    """Ornstein–Uhlenbeck ln g(t) on a regular grid of step ``dt``, started in its stationary law.

    y[0] ~ N(0, s^2), y[k] = a y[k-1] + s sqrt(1 - a^2) e[k], a = exp(-dt / tau), s = ``drift_rel``.
    """
    if detector.drift_rel == 0:
        return np.zeros(n)
    from scipy.signal import lfilter

    a = math.exp(-dt / detector.drift_time_s)
    e = rng.standard_normal(n) * detector.drift_rel
    y = np.empty(n)
    y[0] = e[0]
    if n > 1:
        y[1:], _ = lfilter([math.sqrt(1.0 - a * a)], [1.0, -a], e[1:], zi=np.array([a * e[0]]))
    return y


_BLOCK = 1 << 15
"""Output samples processed at once per probe (cache-sized float32 blocks)."""


class _Resampling(NamedTuple):
    """The polyphase interpolation by p/q from the flow grid to fs, framed for :func:`_frames_view`."""

    p: int
    q: int
    o_min: int
    weights: NDArray[np.float32]  # G, shape (n_offsets, p)
    n_out: int
    n_frames: int
    pad_l: int
    pad_r: int
    frames_per_block: int

    @property
    def block(self) -> int:
        """Output samples per block: whole frames of p samples, about :data:`_BLOCK`."""
        return self.frames_per_block * self.p

    def frames(self, row: FloatArray) -> NDArray[np.float32]:
        """The strided (n_frames, n_offsets) view of ``row`` that multiplies :attr:`weights`."""
        return _frames_view(row, self.q, self.pad_l, self.pad_r, n_frames=self.n_frames,
                            width=self.weights.shape[0])


def _resampling(n_in: int, p: int, q: int, taps: int) -> _Resampling:
    """Plan the resampling of ``n_in`` flow samples by p/q with a ``taps``-long windowed sinc."""
    o_min, G = _interpolation_plan(p, q, taps)
    n_out = (n_in * p) // q
    n_frames = -(-n_out // p)
    pad_r = max(0, (n_frames - 1) * q + G.shape[0] + o_min - n_in + 1)
    return _Resampling(p, q, o_min, G, n_out, n_frames, pad_l=-o_min, pad_r=pad_r,
                       frames_per_block=max(1, _BLOCK // p))


def _interpolate(row: ArrayLike, p: int, q: int, *, taps: int = 16) -> NDArray[np.float32]:
    """Band-limited resampling of one series by p/q, exactly as :func:`detect` does it (for tests)."""
    r = np.asarray(row, dtype=np.float64)
    rs = _resampling(r.size, p, q, taps)
    return (rs.frames(r) @ rs.weights).reshape(-1)[:rs.n_out]


@functools.cache
def _quantile_table() -> NDArray[np.float32]:
    """Standard-normal quantiles at the 65536 mid-probabilities (k + 1/2) / 65536, unit variance."""
    from scipy.special import ndtri

    t = ndtri((np.arange(65536) + 0.5) / 65536.0)
    return (t / t.std()).astype(np.float32)


class _Flicker(NamedTuple):
    """The lamp's flicker gain 1 + a1 cos(2π f_fl t + φ1) + a2 cos(4π f_fl t + φ2), common to all probes."""

    detector: Detector
    fs_hz: float
    phases: FloatArray  # (φ1, φ2) [rad]
    table: NDArray[np.float32] | None  # one period and a block of the gain, when fs / f_fl is an integer
    period: int  # samples per period of the table

    @property
    def on(self) -> bool:
        """Whether the lamp flickers at all."""
        return self.detector.flicker_rel > 0 or self.detector.flicker_harmonic_rel > 0

    def gain(self, phase: FloatArray) -> FloatArray:
        """The gain at flicker phases 2π f_fl t [rad]."""
        d, ph = self.detector, self.phases
        return 1.0 + d.flicker_rel * np.cos(phase + ph[0]) + d.flicker_harmonic_rel * np.cos(2.0 * phase + ph[1])

    def apply(self, light: NDArray[np.float32], m0: int, scale: float, table: NDArray[np.float32] | None) -> None:
        """Multiply ``light`` (output samples m0, m0 + 1, ...) by ``scale`` times the gain, in place.

        ``table`` is :attr:`table` times ``scale`` (or None): one float32 product per sample.
        """
        nb = light.size
        if table is not None:
            k0 = m0 % self.period
            light *= table[k0:k0 + nb]
        elif self.on:
            phase = 2.0 * math.pi * self.detector.flicker_hz * (np.arange(m0, m0 + nb) / self.fs_hz)
            light *= (scale * self.gain(phase)).astype(np.float32)
        else:
            light *= np.float32(scale)


def _flicker(detector: Detector, fs_hz: float, block: int, rng: np.random.Generator) -> _Flicker:
    """Draw the flicker phases and tabulate one period when fs / f_fl is an integer (up to 2**20 samples)."""
    phases = rng.uniform(0.0, 2.0 * math.pi, size=2)
    flicker = _Flicker(detector, fs_hz, phases, None, 0)
    period = fs_hz / detector.flicker_hz
    P = round(period)
    if flicker.on and abs(period - P) < 1e-9 * period and P <= 1 << 20:
        k = np.arange(P + block) % P
        return flicker._replace(table=flicker.gain(2.0 * math.pi * k / P).astype(np.float32), period=P)
    return flicker._replace(period=P)


class _Noise(NamedTuple):
    """White noise of variance e² + k_shot · s (counts², s the light in counts), drawn block by block."""

    electronic_var: float  # e² [counts²]
    shot_gain: float  # k_shot = r_shot² I0 [counts]
    quantiles: NDArray[np.float32] | None  # the quantile table, or None for numpy's ziggurat normals

    @property
    def on(self) -> bool:
        """Whether any noise is added."""
        return self.electronic_var > 0 or self.shot_gain > 0

    def add(self, light: NDArray[np.float32], draws: NDArray[np.float32], rng: np.random.Generator) -> None:
        """Add the noise to ``light`` in place (``draws``: scratch of the same size).

        The shot-noise variance follows the signal block by block (a block lasts ~0.3 ms at 100 kHz;
        a 10 Hz wave of 10% light modulation changes the light by 0.2% in one); the block's
        mid-range stands for its mean (max and min are SIMD reductions, mean is not).
        """
        nb = light.size
        level = 0.5 * (float(light.max()) + float(light.min()))
        sd = math.sqrt(self.electronic_var + self.shot_gain * level)
        if self.quantiles is not None:  # Gaussian quantiles of 16-bit uniforms: four draws per random word
            u16 = rng.bit_generator.random_raw((nb + 3) // 4).view(np.uint16)[:nb]
            np.take(self.quantiles, u16, out=draws, mode="wrap")  # indices < 65536: no bounds check needed
        else:
            rng.standard_normal(nb, dtype=np.float32, out=draws)
        draws *= np.float32(sd)
        light += draws


def _noise(detector: Detector) -> _Noise:
    """The detector's noise in ADC counts."""
    lsb = detector.volts_per_count
    return _Noise(electronic_var=(detector.electronic_noise_v / lsb) ** 2,
                  shot_gain=detector.shot_noise_rel**2 * (detector.i0_v / lsb),
                  quantiles=_quantile_table() if detector.noise == "quantile-table" else None)


def _digitise_probe(log_light: FloatArray, out: NDArray[np.int16], *, rs: _Resampling, flicker: _Flicker,
                    noise: _Noise, detector: Detector, rng: np.random.Generator) -> tuple[int, int]:
    """One probe's counts, written into ``out``: interpolate ln I, exponentiate, lamp, noise, dark, ADC.

    ``log_light`` is ln I [ln counts] on the flow grid. Returns the numbers of saturated and
    dark-clipped samples.
    """
    # interpolate ln I about its mean (float32 then keeps ~1e-7 of the light), scale back after exp
    c0 = float(np.mean(log_light))
    scale = math.exp(c0)
    frames = rs.frames(log_light - c0)
    table = None if flicker.table is None else flicker.table * np.float32(scale)
    cmin, cmax = float(detector.adc_min_counts), float(detector.adc_max_counts)
    dark = np.float32(detector.dark_counts)
    light_buf = np.empty(rs.block, dtype=np.float32)
    draws_buf = np.empty(rs.block, dtype=np.float32)
    frame_buf = np.empty((rs.frames_per_block, rs.p), dtype=np.float32)
    n_sat = n_clip = 0
    for f0 in range(0, rs.n_frames, rs.frames_per_block):
        f1 = min(rs.n_frames, f0 + rs.frames_per_block)
        m0, m1 = f0 * rs.p, min(rs.n_out, f1 * rs.p)
        nb = m1 - m0
        fr = frame_buf[: f1 - f0]
        np.matmul(frames[f0:f1], rs.weights, out=fr)
        light = light_buf[:nb]
        np.exp(fr.reshape(-1)[:nb], out=light)
        flicker.apply(light, m0, scale, table)
        if noise.on:
            noise.add(light, draws_buf[:nb], rng)
        light += dark
        np.rint(light, out=light)
        if light.max() >= cmax or light.min() <= cmin:  # rare: count, then clip (skipped otherwise)
            n_sat += int(np.count_nonzero(light >= cmax))
            n_clip += int(np.count_nonzero(light <= cmin))
            np.clip(light, cmin, cmax, out=light)
        out[m0:m1] = light
    return n_sat, n_clip


def _warn_if_clipped(sat: FloatArray, clipped: FloatArray, x: FloatArray) -> None:
    """DataQualityWarning naming each probe with saturated or dark-clipped samples."""
    if np.any(sat > 0) or np.any(clipped > 0):
        bad = [f"probe {k} (x = {x[k]:g} m): {100 * sat[k]:.3g}% saturated, {100 * clipped[k]:.3g}% dark-clipped"
               for k in range(sat.size) if sat[k] > 0 or clipped[k] > 0]
        warnings.warn("detector clipped samples: " + "; ".join(bad)
                      + "; lower Detector.i0_v (or use Detector.for_layer) to keep the signal inside the ADC range",
                      DataQualityWarning, stacklevel=3)


def _split_metadata(metadata: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(Recording fields, ``extra`` entries) of :func:`detect`'s ``**metadata`` (with its ``extra=`` dict)."""
    known = {f.name for f in fields(Recording)} - {"intensity", "fs_hz", "probe_x_m", "source", "extra"}
    kwargs: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    user_extra = metadata.pop("extra", None)
    if user_extra is not None:
        if not isinstance(user_extra, Mapping):
            raise RecordingError(f"extra={user_extra!r} must be a dict of metadata")
        extra.update(user_extra)
    for key, v in metadata.items():
        (kwargs if key in known else extra)[key] = v
    return kwargs, extra


def detect(h_m: ArrayLike, /, flow_fs_hz: float, probe_x_m: ArrayLike, *, la_m: float,
           fs_hz: float = 100_000.0, detector: Detector = Detector(),
           seed: int | np.random.Generator | None = None, t0_s: float = 0.0, truth_json: str | None = None,
           **metadata: Any) -> Recording:
    """Photodetector recording of thickness series: light, noise, ADC (Forterre & Pouliquen 2003, §3.2).

    The light through each probe's layer follows Beer–Lambert, I = I0 exp(-h/L_a) (figure 4); the
    detector adds its gain, dark offset, shot and electronic noise, the lamp's 100 Hz flicker and
    slow drift, and digitises to int16 counts at ``fs_hz`` (:class:`Detector`).

    Parameters
    ----------
    h_m : array_like, shape (n_probes, n_flow_samples), positional-only
        Layer thickness at each probe [m], sampled at ``flow_fs_hz`` from ``t0_s`` on. It is
        positional-only so that ``h_m=`` (the mean thickness) can go to the metadata.
    flow_fs_hz : float
        Sampling rate of ``h_m`` [Hz] (e.g. 1–5 kHz from the flow solver or the linear propagator).
        ``fs_hz / flow_fs_hz`` must be a ratio p/q of integers with q <= 64.
    probe_x_m : array_like, shape (n_probes,)
        Probe positions downstream of the nozzle [m].
    la_m : float, keyword-only
        Attenuation length L_a [m] (e.g. ``GLASS_BEADS.la_m`` = 3.7 mm); stored in the recording.
    fs_hz : float, keyword-only
        Acquisition rate [Hz]. Default 100 kHz, as in the paper.
    detector : Detector, keyword-only
        Detector, lamp and ADC settings.
    seed : int or numpy.random.Generator, keyword-only, optional
        Seed of the noise, the drift and the flicker phases; a Generator is used (and advanced) as is.
    t0_s : float, keyword-only
        Time of the first sample [s].
    truth_json : str, optional
        JSON string of the known answer (a virtual recording's planted σ and v_φ), carried as is.
    **metadata
        Recording fields (``theta_deg``, ``h_m`` (mean thickness), ``material``, ``forcing_hz``, ...)
        forwarded to the :class:`~granchute.recording.Recording`; other names go to its ``extra``
        (scalars, strings or per-probe arrays). ``extra=`` may also be given as a dict.

    Returns
    -------
    Recording
        int16 ``intensity`` of shape (n_probes, n_samples) with n_samples = n_flow_samples·p//q,
        ``fs_hz``, ``probe_x_m``, ``la_m``, ``dark_counts`` (the dark offset as a code),
        ``volts_per_count``, ``adc_min_counts``, ``adc_max_counts``, ``t0_s``, ``truth_json``, and in
        ``extra``: ``saturated_fraction`` and ``dark_clipped_fraction`` (per probe, the fraction of
        samples at the top and bottom ADC codes) and ``detector_json`` (the settings).

    Warns
    -----
    DataQualityWarning
        When samples are clipped at either end of the ADC range.

    Notes
    -----
    **Band limit.** ln I is interpolated from the flow grid to ``fs_hz`` by a polyphase
    Kaiser-windowed sinc (β = 8, ``detector.interpolation_taps`` flow samples long, unit DC gain,
    odd-reflection padding at the ends). With the default 16 taps, content below 0.6 × flow_fs_hz/2
    passes with a gain error below 1e-4 and residual images below -80 dB (measured in
    ``tests/test_optics.py``); content nearer flow_fs_hz/2 is attenuated. The first and last
    8 flow samples are approximate (end effects of the padding). Sample the flow at least 4× above
    its highest frequency of interest. ln I is interpolated, then exponentiated: since ln I is
    linear in h, this is the band-limited interpolation of h seen through Beer–Lambert.

    **Noise level.** The shot-noise variance is evaluated on the mid-range signal of blocks of
    32 k samples (0.33 ms at 100 kHz), over which the light changes by well under 1% for flow
    content below 100 Hz; its effect on the noise sd is then below 1e-3 of itself.

    **Cost.** One GEMM for the interpolation, then about a dozen float32 operations per sample on
    cache-sized blocks, and a quarter of a 64-bit random word per sample (:class:`Detector` ``noise``).
    """
    h, x = _check_thickness_series(h_m, probe_x_m)
    la = _positive("la_m", la_m)
    fs = _positive("fs_hz", fs_hz)
    ffs = _positive("flow_fs_hz", flow_fs_hz)
    if not isinstance(detector, Detector):
        raise OptionError(f"detector={detector!r} is not a granchute.optics.Detector")
    d = detector
    rng = np.random.default_rng(seed)
    p, q = _rational_ratio(fs, ffs)
    n_probes, n_in = h.shape
    rs = _resampling(n_in, p, q, d.interpolation_taps)
    # ln I on the flow grid, in counts: ln(V0/LSB) + drift(t) - h / L_a (the lamp drift is common)
    drift = _lamp_log_drift(n_in, 1.0 / ffs, d, rng)
    log_light = (math.log(d.i0_v / d.volts_per_count) + drift)[None, :] - h / la
    flicker = _flicker(d, fs, rs.block, rng)
    noise = _noise(d)
    out = np.empty((n_probes, rs.n_out), dtype=np.int16)
    n_sat = np.zeros(n_probes, dtype=np.int64)
    n_clip = np.zeros(n_probes, dtype=np.int64)
    for j in range(n_probes):
        n_sat[j], n_clip[j] = _digitise_probe(log_light[j], out[j], rs=rs, flicker=flicker, noise=noise,
                                              detector=d, rng=rng)
    sat, clipped = n_sat / rs.n_out, n_clip / rs.n_out
    _warn_if_clipped(sat, clipped, x)
    kwargs, extra = _split_metadata(metadata)
    extra.update({"saturated_fraction": sat, "dark_clipped_fraction": clipped,
                  "detector_json": json.dumps(d.to_dict(), sort_keys=True)})
    kwargs.update(la_m=la, dark_counts=d.dark_counts, volts_per_count=d.volts_per_count,
                  adc_min_counts=float(d.adc_min_counts), adc_max_counts=float(d.adc_max_counts),
                  t0_s=float(t0_s), truth_json=truth_json)
    return Recording(intensity=out, fs_hz=fs, probe_x_m=x, extra=extra, **kwargs)
