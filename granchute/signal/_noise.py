"""Noise next to the harmonics: residual spectra of each probe relative to the fitted harmonic.

What the harmonic fit leaves, in the bins within ± half_width f0 of each harmonic, over the
harmonic's own amplitude: the input of the correlated-noise error calibration of σ and v_φ in
:mod:`granchute.dispersion` (docs/signal.md, "Noise spectra").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute import fft as _fft
from granchute._numerics import DESIGN_CACHE_ELEMENTS, weighted_least_squares
from granchute._runtime import single_thread_blas
from granchute.errors import OptionError, RecordingError
from granchute.signal._common import as_input, fast_len, legendre_design, legendre_fit
from granchute.signal._counts import DeltaH, block_response
from granchute.signal._harmonics import Harmonics

__all__ = ["NoiseSpectra", "noise_spectra"]


@dataclass(frozen=True, eq=False)
class NoiseSpectra:
    """Spectra of what the harmonic fit leaves, in the bins next to each harmonic, relative to it.

    For probe p and harmonic k, ``ratio[p, k, m]`` = X_p(f_k + ν_m) / (c_p n/2), where X_p is the
    DFT of the record minus its fitted harmonics and drift, and c_p the harmonic's complex
    amplitude: E|ratio|² is the relative variance var(ε_p)/|c_p|² of the harmonic estimate when
    the noise spectrum is flat across the bins. Between two probes, noise that propagates from one
    to the other obeys ratio_j ≈ g e^{−2πiν τ} ratio_i (τ the group delay, g ≈ 1), which is what
    :mod:`granchute.dispersion` uses to calibrate errors of σ and v_φ when the noise is correlated
    between probes.

    Attributes
    ----------
    offset_hz : ndarray, shape (K, M)
        ν_m, bin frequency minus f_k [Hz], on a grid of spacing ``bin_hz``.
    ratio : ndarray of complex, shape (n_probes, K, M)
        X_p(f_k + ν_m) / (c_p n/2) [-].
    usable : ndarray of bool, shape (K, M)
        Bins used: not the harmonic's own bin and its neighbours, not mains lines, inside the band.
    bin_hz : float
        1 / record length [Hz].
    fs_hz : float
        Rate of the residuals [Hz].
    residual : ndarray, shape (n_probes, n)
        δh minus the fitted harmonics and drift (0 at masked samples) [unit].
    reference : ndarray of complex, shape (n_probes, K)
        The harmonics' complex amplitudes in the residual's time frame (first sample at t = 0).
    """

    offset_hz: NDArray[np.float64]
    ratio: NDArray[np.complex128]
    usable: NDArray[np.bool_]
    bin_hz: float
    fs_hz: float = 0.0
    residual: NDArray[np.float64] | None = None
    reference: NDArray[np.complex128] | None = None
    frequency_hz: NDArray[np.float64] | None = None
    exclude_hz: tuple[float, ...] = ()
    _spectra: dict[tuple[int, int, int], NDArray[np.complex128]] = field(default_factory=dict, repr=False)

    def aligned(self, i: int, j: int, lag: int, k: int) -> tuple[NDArray[np.complex128], NDArray[np.complex128],
                                                                   NDArray[np.float64], float]:
        """Ratios of probe i over samples [0, n − lag) and of probe j over [lag, n), both referred to the
        first sample, next to harmonic k: (q_i, q_j, offset_hz, duration fraction n'/n).

        For noise that reaches j ``lag`` samples after i, the two windows hold the same noise, so
        q_j − g e^{−2πiντ} q_i holds only what is not common to the probes (no record-edge terms).
        """
        if self.residual is None or self.reference is None or self.frequency_hz is None:
            raise RecordingError("these NoiseSpectra hold no residuals; make them with signal.noise_spectra")
        n = self.residual.shape[1]
        nf = fast_len(max(16, n - lag))
        # a new length per delay: no FFTW plan per length (planning would dominate). Each window's
        # spectrum is kept per (probe, start, length): probe i's [0, nf) for every j, probe j's
        # [lag, lag + nf) for every harmonic whose fit gives the same delay
        X = np.stack([self._spectrum(i, 0, nf), self._spectrum(j, lag, nf)])
        q, off, _ = _bins_near(X, self.frequency_hz[k:k + 1], self.reference[[i, j], k:k + 1], self.fs_hz, nf,
                                 half_hz=float(np.max(np.abs(self.offset_hz[k]))), exclude_hz=self.exclude_hz,
                                 shift=lag)
        return q[0, 0], q[1, 0], off[0], nf / n

    def _spectrum(self, p: int, start: int, nf: int) -> NDArray[np.complex128]:
        """rfft of probe p's residual over samples [start, start + nf), computed once. The windows
        from sample 0 are all kept (one per probe and length); the delayed ones while their bins
        total at most :data:`granchute._numerics.DESIGN_CACHE_ELEMENTS`, the oldest dropped first."""
        assert self.residual is not None
        key = (p, start, nf)
        X = self._spectra.get(key)
        if X is None:
            X = np.asarray(_fft.rfft(self.residual[p, start:start + nf], recurring=False), dtype=np.complex128)
            self._spectra[key] = X
            delayed = [k for k in self._spectra if k[1] > 0]
            while delayed and sum(self._spectra[k].size for k in delayed) > DESIGN_CACHE_ELEMENTS:
                del self._spectra[delayed.pop(0)]  # dicts keep insertion order: the oldest first
        return X


def _bins_near(X: NDArray[np.complex128], freqs: NDArray[np.float64], cc: NDArray[np.complex128], fs: float,
               nf: int, *, half_hz: float, exclude_hz: Sequence[float] | NDArray[np.float64],
               shift: int = 0) -> tuple[NDArray[np.complex128], NDArray[np.float64], NDArray[np.bool_]]:
    """Bins of the rfft ``X`` (length ``nf``) next to each frequency, over the harmonic's c n/2.

    ``shift``: row 1 of X started ``shift`` samples later; its bins are referred back to sample 0.
    """
    df = fs / nf
    J = max(2, int(half_hz / df))
    js = np.arange(-J, J + 1)
    b0 = np.rint(freqs / df).astype(np.int64)
    bins = b0[:, None] + js[None, :]
    inside = (bins >= 1) & (bins < X.shape[-1])
    bins_c = np.clip(bins, 0, X.shape[-1] - 1)
    off = bins * df - freqs[:, None]
    usable = inside & (np.abs(off) >= 1.5 * df)
    for fe in np.atleast_1d(np.asarray(exclude_hz, dtype=np.float64)):
        usable &= np.abs(bins * df - fe) > max(3 * df, 0.3)
    Xb = X[:, bins_c]
    if shift:
        Xb[1:] = Xb[1:] * np.exp(-2j * np.pi * bins_c * df * shift / fs)[np.newaxis]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = Xb / (cc[:, :, None] * (nf / 2.0))
    ratio = np.where(usable[None] & np.isfinite(ratio), ratio, 0.0)
    return ratio.astype(np.complex128), off.astype(np.float64), usable


def _harmonic_model(cc: NDArray[np.complex128], w: NDArray[np.float64], n: int,
                    block: int = 2048) -> NDArray[np.float64]:
    """Σ_k Re(c_pk e^{i w_k s}) for s = 0 … n − 1, every probe, as one complex matrix product.

    Samples are taken in blocks of ``block``: e^{i w (s0 + t)} = e^{i w s0} e^{i w t}, so that only
    K (block + n/block) cosines and sines are evaluated instead of 2 K n (the same values to
    float64 rounding, ~1e-15 of the amplitudes).

    Parameters
    ----------
    cc : ndarray of complex, shape (n_probes, K)
        Complex amplitudes c (first sample at s = 0).
    w : ndarray, shape (K,)
        Angular frequencies [rad/sample].
    n : int
        Number of samples.
    block : int
        Samples per block.

    Returns
    -------
    ndarray, shape (n_probes, n)
        The model [unit of c].
    """
    P = cc.shape[0]
    nb = -(-n // block)
    t = np.arange(block, dtype=np.float64)
    starts = np.arange(nb, dtype=np.float64) * block
    inner = np.exp(1j * np.outer(w, t))  # (K, block)
    outer = np.exp(1j * np.outer(starts, w))  # (nb, K)
    A = cc[:, np.newaxis, :] * outer[np.newaxis]  # (P, nb, K)
    with single_thread_blas():
        model = (A.reshape(P * nb, -1) @ inner).real  # (P nb, block)
    return np.ascontiguousarray(model.reshape(P, nb * block)[:, :n])


def noise_spectra(
    dh: DeltaH | ArrayLike,
    harmonics: Harmonics,
    fs_hz: float | None = None,
    *,
    half_width: float = 0.4,
    exclude_hz: ArrayLike = (50.0, 60.0, 100.0, 120.0, 150.0, 180.0, 200.0),
) -> NoiseSpectra:
    """Residual spectra of every probe within ± ``half_width`` f0 of each harmonic (see :class:`NoiseSpectra`).

    The fitted harmonics (``harmonics``, block gain and time reference undone) and a cubic drift
    are subtracted from δh, and one FFT per probe of the largest fast length gives the bins.

    Parameters
    ----------
    dh : DeltaH or array_like, shape (n_probes, n)
        The δh the harmonics were extracted from.
    harmonics : Harmonics
        From :func:`extract_harmonics` on ``dh``.
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz].
    half_width : float, keyword-only
        Half-width of the band around each harmonic, in units of f0 (< 0.5).
    exclude_hz : array_like, keyword-only
        Lines to leave out (mains flicker) [Hz]; bins within 3 bins or 0.3 Hz are dropped.

    Returns
    -------
    NoiseSpectra
    """

    if not 0 < half_width < 0.5:
        raise OptionError(f"half_width={half_width!r} must lie in (0, 0.5) (units of f0)")
    y, fs, t_first, t_ref, m, block, src_fs, _ = as_input(dh, fs_hz, harmonics.t0_s, None)
    P, n = y.shape
    if harmonics.n_probes != P:
        raise RecordingError(f"harmonics hold {harmonics.n_probes} probes and dh {P}; pass the dh they came from")
    freqs = harmonics.frequency_hz
    gain = block_response(freqs, block, src_fs)
    cc = harmonics.complex_amplitude * (gain * np.exp(2j * np.pi * freqs * (t_first - t_ref)))[np.newaxis, :]
    nf = fast_len(n)
    res = y[:, :nf].astype(np.float64)
    res -= _harmonic_model(cc, 2 * np.pi * freqs / fs, nf)
    V = legendre_design(nf)
    good = None if m is None else ~m[:, :nf]
    whole = [p for p in range(P) if good is None or good[p].all()]
    if whole:  # every unmasked probe at once
        res[whole] -= (V @ legendre_fit(V, res[whole].T)).T
    for p in range(P):
        if p in whole:
            continue
        assert good is not None
        g = good[p]
        res[p] -= V @ weighted_least_squares(V[g], res[p, g]).coefficients
        res[p, ~g] = 0.0
    X = np.asarray(_fft.rfft(res), dtype=np.complex128)
    ex = tuple(float(v) for v in np.atleast_1d(np.asarray(exclude_hz, dtype=np.float64)))
    ratio, off, usable = _bins_near(X, freqs, cc, fs, nf, half_hz=half_width * harmonics.f0_hz, exclude_hz=ex)
    return NoiseSpectra(offset_hz=off, ratio=ratio, usable=usable, bin_hz=float(fs / nf), fs_hz=float(fs),
                        residual=res, reference=cc.astype(np.complex128), frequency_hz=freqs.astype(np.float64),
                        exclude_hz=ex)


