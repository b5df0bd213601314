"""Inlet perturbations of the virtual chute: the air jet, pure sines, user waveforms and natural noise.

The forcing is described by the thickness perturbation it imposes at the nozzle, x = 0
(Forterre & Pouliquen 2003, §3.1). A periodic forcing of frequency f0 is a sum of harmonics

    dh(0, t) = sum_n Re[c_n exp(-i n w0 t)] = sum_n |c_n| cos(n w0 t - arg c_n),   w0 = 2 pi f0,

with the phase convention of ``docs/signal.md`` (dh_f = a_f cos(2 pi f t - phi_f)) and the perturbation
convention exp i(k x - w t) of :mod:`granchute.theory`. ``amplitude_m`` is always |c_1|, the amplitude
of the fundamental of dh at the nozzle (the scene's ``amplitude_mm``). The mean (n = 0) is removed: the
base state keeps the requested thickness.

Waveforms are registered by name in :data:`WAVEFORMS`:

``"air-jet"``
    The blow-only, asymmetric response of the free surface (paper §3.1, figure 5): the loudspeakers
    are driven by a sine, the jet blows only over the part of the cycle where the drive exceeds a
    threshold (sucking does nothing), and the surface answers that train of blows through a band-pass
    response peaked at ``response_hz`` (a blow digs a dent and pushes the grains aside, conserving
    mass, so the response has no DC gain). Harmonics near ``response_hz`` then exceed the fundamental,
    the more so the lower f0 is, as the paper reports. This is a phenomenological model; its two
    parameters (``threshold``, ``response_hz``) are not fitted to the paper's figure 5.
``"sine"``
    A pure sine.
``"user"``
    Any periodic waveform, given as samples of one period (or a callable of the phase in [0, 1)).

Broadband "natural noise" (:func:`natural_noise`) is a seeded random signal of given spectrum shape and
RMS level, periodic over its own length so that it propagates exactly by FFT.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.errors import PhysicsDomainError

__all__ = [
    "NOISE_SPECTRA",
    "WAVEFORMS",
    "HarmonicSignal",
    "InletSignal",
    "NoiseSignal",
    "NoiseSpectrum",
    "air_jet",
    "make_forcing",
    "natural_noise",
    "periodic_gaussian_noise",
    "sine",
    "user_waveform",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

NoiseSpectrum = Literal["white", "pink", "red"]
NOISE_SPECTRA: tuple[NoiseSpectrum, ...] = ("white", "pink", "red")
"""Registered noise spectrum shapes: PSD proportional to f^0, f^-1, f^-2 inside the band."""


# =============================================================================== signals
@dataclass(frozen=True, eq=False)
class HarmonicSignal:
    """A periodic thickness perturbation at the nozzle, as complex harmonic amplitudes.

    Attributes
    ----------
    frequency_hz : float
        Fundamental frequency f0 [Hz].
    coefficients_m : ndarray of complex, shape (n_harmonics,)
        c_n [m] for n = 1 .. n_harmonics: dh(0, t) = sum_n Re[c_n exp(-i 2 pi n f0 t)].
    waveform : str
        Name of the waveform that made it.
    """

    frequency_hz: float
    coefficients_m: ComplexArray
    waveform: str = "user"

    @property
    def harmonics(self) -> NDArray[np.int64]:
        """Harmonic numbers n = 1 .. n_harmonics."""
        return np.arange(1, self.coefficients_m.size + 1)

    @property
    def frequencies_hz(self) -> FloatArray:
        """Harmonic frequencies n f0 [Hz]."""
        return np.asarray(self.harmonics * self.frequency_hz, dtype=np.float64)

    @property
    def amplitude_m(self) -> float:
        """Amplitude |c_1| of the fundamental [m]."""
        return float(abs(self.coefficients_m[0]))

    @property
    def peak_m(self) -> float:
        """Upper bound sum_n |c_n| of |dh(0, t)| [m]."""
        return float(np.abs(self.coefficients_m).sum())

    def evaluate(self, t_s: ArrayLike) -> FloatArray:
        """dh(0, t) [m] at times ``t_s`` [s]."""
        t = np.asarray(t_s, dtype=np.float64)
        ph = np.exp(-2j * math.pi * self.frequency_hz * np.multiply.outer(t, self.harmonics))
        return np.asarray(np.real(ph @ self.coefficients_m), dtype=np.float64)

    def scaled(self, amplitude_m: float) -> HarmonicSignal:
        """The same waveform with fundamental amplitude ``amplitude_m`` [m]."""
        return HarmonicSignal(self.frequency_hz, self.coefficients_m * (amplitude_m / self.amplitude_m),
                              self.waveform)


@dataclass(frozen=True, eq=False)
class NoiseSignal:
    """Broadband natural noise at the nozzle: samples of one period of a periodic signal.

    Attributes
    ----------
    samples_m : ndarray, shape (n,)
        dh(0, t_j) [m] at t_j = j / fs_hz, j = 0 .. n-1; the signal repeats with period n / fs_hz.
    fs_hz : float
        Sampling rate [Hz].
    rms_m : float
        Requested RMS level [m].
    """

    samples_m: FloatArray
    fs_hz: float
    rms_m: float

    @property
    def period_s(self) -> float:
        """Length of one period n / fs [s]."""
        return self.samples_m.size / self.fs_hz

    def spectrum(self) -> tuple[FloatArray, ComplexArray]:
        """Frequencies [Hz] and complex amplitudes c(f) [m] with dh = sum Re[c exp(-i 2 pi f t)]."""
        n = self.samples_m.size
        # exp(-i w t) convention: c_m = 2/n * conj(rfft)_m (one-sided), c_0 = mean.
        spec = np.asarray(np.conj(np.fft.rfft(self.samples_m)) * (2.0 / n), dtype=np.complex128)
        spec[0] *= 0.5
        if n % 2 == 0:
            spec[-1] *= 0.5
        return np.asarray(np.fft.rfftfreq(n, 1.0 / self.fs_hz), dtype=np.float64), spec

    def evaluate(self, t_s: ArrayLike) -> FloatArray:
        """dh(0, t) [m] by linear interpolation of the periodic samples."""
        t = np.asarray(t_s, dtype=np.float64)
        n = self.samples_m.size
        pos = np.mod(t * self.fs_hz, n)
        i0 = np.floor(pos).astype(np.int64) % n
        w = pos - np.floor(pos)
        return self.samples_m[i0] * (1.0 - w) + self.samples_m[(i0 + 1) % n] * w


@dataclass(frozen=True, eq=False)
class InletSignal:
    """Everything imposed at the nozzle: an optional periodic forcing and optional natural noise."""

    periodic: HarmonicSignal | None = None
    noise: NoiseSignal | None = None
    metadata: dict[str, object] = field(default_factory=dict)

    @property
    def peak_m(self) -> float:
        """A bound on |dh(0, t)| [m]: sum of harmonic amplitudes plus 4 noise RMS."""
        p = self.periodic.peak_m if self.periodic is not None else 0.0
        return p + (4.0 * self.noise.rms_m if self.noise is not None else 0.0)

    def evaluate(self, t_s: ArrayLike) -> FloatArray:
        """dh(0, t) [m]."""
        t = np.asarray(t_s, dtype=np.float64)
        out = np.zeros(t.shape)
        if self.periodic is not None:
            out += self.periodic.evaluate(t)
        if self.noise is not None:
            out += self.noise.evaluate(t)
        return out


# =============================================================================== waveforms
def _check_frequency(frequency_hz: float) -> float:
    f = float(frequency_hz)
    if not (math.isfinite(f) and f > 0):
        raise PhysicsDomainError(
            f"frequency_hz={frequency_hz!r} must be a positive frequency (the air jet runs at 1-20 Hz)"
        )
    return f


def _check_amplitude(amplitude_m: float) -> float:
    a = float(amplitude_m)
    if not (math.isfinite(a) and a >= 0):
        raise PhysicsDomainError(f"amplitude={amplitude_m!r} m must be >= 0 (the paper forces about 0.25 mm)")
    return a


def _period_coefficients(samples: FloatArray, n_harmonics: int) -> ComplexArray:
    """c_n, n = 1..n_harmonics, of one period sampled uniformly (exp(-i w t) convention)."""
    n = samples.size
    if n < 2 * n_harmonics + 1:
        raise PhysicsDomainError(
            f"a period given by {n} samples holds at most {(n - 1) // 2} harmonics, "
            f"not n_harmonics={n_harmonics}; give more samples or fewer harmonics"
        )
    spec = np.conj(np.fft.rfft(samples)) * (2.0 / n)
    return spec[1:n_harmonics + 1].astype(np.complex128)


def _normalise(coef: ComplexArray, f0: float, amplitude_m: float, name: str) -> HarmonicSignal:
    a1 = abs(coef[0])
    if not a1 > 1e-12 * max(float(np.abs(coef).max()), 1e-300):
        raise PhysicsDomainError(
            f"the {name} waveform has no fundamental (|c_1| = 0), so amplitude_mm (the amplitude of the "
            f"fundamental) cannot set its level; use a waveform with a fundamental"
        )
    return HarmonicSignal(f0, coef * (amplitude_m / a1), name)


def sine(frequency_hz: float, amplitude_m: float, *, phase_rad: float = 0.0) -> HarmonicSignal:
    """A pure sine dh(0, t) = A cos(2 pi f t - phase) [m]."""
    f = _check_frequency(frequency_hz)
    A = _check_amplitude(amplitude_m)
    return HarmonicSignal(f, np.array([A * np.exp(1j * phase_rad)]), "sine")


def air_jet(frequency_hz: float, amplitude_m: float, *, threshold: float = 0.5,
            response_hz: float = 6.0, n_harmonics: int | None = None,
            max_frequency_hz: float = 200.0) -> HarmonicSignal:
    """The air jet's blow-only, asymmetric surface response (Forterre & Pouliquen 2003, §3.1, fig. 5).

    Parameters
    ----------
    frequency_hz : float
        Forcing frequency f0 [Hz] (the experiment uses 1-20 Hz).
    amplitude_m : float
        Amplitude of the fundamental of dh at the nozzle [m].
    threshold : float, keyword-only
        Fraction of the drive amplitude the loudspeaker must exceed before the jet blows, in [0, 1):
        the jet strength is j(t) = max(sin(2 pi f0 t) - threshold, 0) (blow only; sucking does nothing).
    response_hz : float, keyword-only
        Peak frequency f_r [Hz] of the surface's band-pass response R(f) = (i f/f_r) / (1 + i f/f_r)^2
        to the jet (no DC response: a blow moves grains aside, it does not add them).
    n_harmonics : int, optional
        Number of harmonics kept; by default all below ``max_frequency_hz``.
    max_frequency_hz : float, keyword-only
        Band limit [Hz] of the default harmonic count.

    Returns
    -------
    HarmonicSignal
        c_n = A J_n R(n f0) / |J_1 R(f0)|, J_n the Fourier coefficients of j(t); dh < 0 where the jet
        blows (the surface is pushed down). Harmonics near f_r exceed the fundamental when f0 << f_r.
    """
    f = _check_frequency(frequency_hz)
    A = _check_amplitude(amplitude_m)
    if not 0.0 <= threshold < 1.0:
        raise PhysicsDomainError(f"threshold={threshold!r} must lie in [0, 1) (0: half-wave blow)")
    if not (math.isfinite(response_hz) and response_hz > 0):
        raise PhysicsDomainError(f"response_hz={response_hz!r} must be a positive frequency [Hz]")
    nh = n_harmonics if n_harmonics is not None else max(1, int(max_frequency_hz // f))
    if nh < 1:
        raise PhysicsDomainError(f"n_harmonics={n_harmonics!r} must be >= 1")
    m = max(4096, 16 * nh)
    phase = np.arange(m) / m
    jet = np.maximum(np.sin(2.0 * math.pi * phase) - threshold, 0.0)
    J = _period_coefficients(-jet, nh)
    r = 1j * np.arange(1, nh + 1) * f / response_hz
    coef = J * r / (1.0 + r) ** 2
    return _normalise(coef, f, A, "air-jet")


def user_waveform(frequency_hz: float, amplitude_m: float,
                  waveform: ArrayLike | Callable[[FloatArray], ArrayLike], *,
                  n_harmonics: int = 20) -> HarmonicSignal:
    """Any periodic waveform, scaled so that its fundamental has amplitude ``amplitude_m`` [m].

    Parameters
    ----------
    frequency_hz : float
        Fundamental frequency [Hz].
    amplitude_m : float
        Amplitude of the fundamental of dh at the nozzle [m].
    waveform : array_like or callable
        Samples of one period at uniform phases j/n (any units: only the shape counts), or a callable
        of the phase in [0, 1) returning the shape.
    n_harmonics : int, keyword-only
        Harmonics kept (band limit).
    """
    f = _check_frequency(frequency_hz)
    A = _check_amplitude(amplitude_m)
    if callable(waveform):
        m = max(4096, 16 * n_harmonics)
        samples = np.asarray(waveform(np.arange(m) / m), dtype=np.float64)
    else:
        samples = np.asarray(waveform, dtype=np.float64)
    if samples.ndim != 1 or not np.all(np.isfinite(samples)):
        raise PhysicsDomainError("waveform must be a finite 1-D array of samples of one period")
    nh = min(n_harmonics, (samples.size - 1) // 2)
    return _normalise(_period_coefficients(samples, nh), f, A, "user")


WAVEFORMS: dict[str, Callable[..., HarmonicSignal]] = {"air-jet": air_jet, "sine": sine, "user": user_waveform}
"""Registered forcing waveforms: name -> ``fn(frequency_hz, amplitude_m, **options)``."""


def make_forcing(waveform: str, frequency_hz: float, amplitude_m: float, **options: object) -> HarmonicSignal:
    """Build a registered waveform by name (see :data:`WAVEFORMS`)."""
    if waveform not in WAVEFORMS:
        raise PhysicsDomainError(f"waveform={waveform!r} is unknown: use one of {sorted(WAVEFORMS)}")
    return WAVEFORMS[waveform](frequency_hz, amplitude_m, **options)


# =============================================================================== noise
def natural_noise(rms_m: float, *, duration_s: float, fs_hz: float, seed: int | None,
                  spectrum: NoiseSpectrum = "pink", band_hz: tuple[float, float] = (0.1, 30.0),
                  psd: Callable[[FloatArray], ArrayLike] | None = None) -> NoiseSignal:
    """Broadband natural noise of given RMS level and spectrum, seeded and periodic over its length.

    Parameters
    ----------
    rms_m : float
        RMS of dh at the nozzle [m].
    duration_s : float, keyword-only
        Period of the signal [s] (make it at least the record length).
    fs_hz : float, keyword-only
        Sampling rate [Hz] of the returned samples.
    seed : int or None, keyword-only
        Seed of ``numpy.random.default_rng``; the same seed gives the same noise.
    spectrum : {"white", "pink", "red"}, keyword-only
        PSD shape f^0, f^-1 or f^-2 inside ``band_hz``; ignored when ``psd`` is given.
    band_hz : (float, float), keyword-only
        Band [Hz] outside which the PSD is zero.
    psd : callable, optional
        A user PSD shape S(f) (any units: only the shape counts), evaluated at the FFT frequencies.

    Notes
    -----
    Random phases and Rayleigh amplitudes are drawn in the frequency domain (a Gaussian process),
    scaled to the requested RMS exactly.
    """
    rms = _check_amplitude(rms_m)
    if spectrum not in NOISE_SPECTRA and psd is None:
        raise PhysicsDomainError(f"spectrum={spectrum!r} is unknown: use one of {NOISE_SPECTRA} or give psd=")
    lo, hi = float(band_hz[0]), float(band_hz[1])
    if not 0 <= lo < hi:
        raise PhysicsDomainError(f"band_hz={band_hz!r} must be (low, high) with 0 <= low < high")
    n = round(duration_s * fs_hz)
    if n < 4:
        raise PhysicsDomainError(f"duration_s={duration_s!r} at fs_hz={fs_hz!r} gives {n} samples; need >= 4")
    freqs = np.asarray(np.fft.rfftfreq(n, 1.0 / fs_hz), dtype=np.float64)
    inband = (freqs >= lo) & (freqs <= hi) & (freqs > 0)
    if not np.any(inband):
        raise PhysicsDomainError(f"band_hz={band_hz!r} holds no frequency of a {n / fs_hz:g} s record at {fs_hz:g} Hz")
    S = np.zeros(freqs.shape)
    if psd is not None:
        S[inband] = np.asarray(psd(freqs[inband]), dtype=np.float64)
        if not np.all(np.isfinite(S) & (S >= 0)):
            raise PhysicsDomainError("psd must return finite values >= 0")
    else:
        power = {"white": 0.0, "pink": 1.0, "red": 2.0}[spectrum]
        S[inband] = freqs[inband] ** (-power)
    _, x = periodic_gaussian_noise(np.random.default_rng(seed), np.sqrt(S), n, rms=rms)
    return NoiseSignal(samples_m=x, fs_hz=float(fs_hz), rms_m=rms)


def periodic_gaussian_noise(rng: np.random.Generator, weight: ArrayLike, n: int, *, rms: float,
                            draw: Literal["every-bin", "weighted-bins"] = "every-bin",
                            level: Literal["rms", "std"] = "rms") -> tuple[ComplexArray, FloatArray]:
    """One period of Gaussian noise synthesised on the FFT bins: random phases and Rayleigh amplitudes.

    The coefficients z_m = w_m (a_m + i b_m), a, b ~ N(0, 1), on the n // 2 + 1 bins of
    ``numpy.fft.rfftfreq(n, ...)`` give the series x = irfft(z, n), periodic over its n samples; both
    are scaled so that x has the requested level. The one noise synthesis of granchute and data_synth.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the normal deviates.
    weight : array_like, shape (n // 2 + 1,)
        Spectral amplitude w_m per bin (sqrt of the PSD shape; 0 outside the band).
    n : int
        Samples of the period.
    rms : float, keyword-only
        Level of the returned series (its units: usually m).
    draw : {"every-bin", "weighted-bins"}, keyword-only
        Draw a and b for every bin (a, then b, n // 2 + 1 each), or only for the bins where w != 0; the
        choice fixes which deviates a seed gives.
    level : {"rms", "std"}, keyword-only
        Scale to root-mean-square ``rms`` (sqrt(mean(x^2))) or to standard deviation ``rms``
        (the mean removed; the same up to round-off when w_0 = 0).

    Returns
    -------
    z : ndarray of complex, shape (n // 2 + 1,)
        The scaled coefficients (numpy's rfft convention).
    x : ndarray, shape (n,)
        The scaled series irfft(z, n).
    """
    w = np.asarray(weight, dtype=np.float64)
    z: ComplexArray
    if draw == "every-bin":
        z = np.asarray((rng.standard_normal(w.size) + 1j * rng.standard_normal(w.size)) * w, dtype=np.complex128)
    else:
        z = np.zeros(w.size, dtype=np.complex128)
        on = w != 0
        k = int(on.sum())
        z[on] = (rng.standard_normal(k) + 1j * rng.standard_normal(k)) * w[on]
    x: FloatArray = np.fft.irfft(z, n)
    cur = float(np.sqrt(np.mean(x * x))) if level == "rms" else float(np.std(x))
    if cur > 0:
        scale = rms / cur
        return z * scale, x * scale
    return z, x
