"""Helpers shared by the stages of the signal chain: the input record, the raw harmonic fit, fast lengths,
Legendre detrend."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute._numerics import cached_while_small
from granchute._runtime import single_thread_blas
from granchute.errors import RecordingError
from granchute.signal._counts import DeltaH


class SignalInput(NamedTuple):
    """δh as every stage reads it, from a :class:`DeltaH` or a plain array (see :func:`as_input`).

    Attributes
    ----------
    y : ndarray, shape (n_probes, n)
        δh samples (0 at masked samples) [unit].
    fs_hz : float
        Rate of ``y`` [Hz].
    t_first_s : float
        Time of ``y[:, 0]`` [s] (the block mean's delay included).
    t_ref_s : float
        Reference time of the phases [s].
    mask : ndarray of bool, shape (n_probes, n), or None
        True at unusable samples.
    block : int
        Counts averaged per sample of ``y``.
    source_fs_hz : float
        Rate of the counts [Hz].
    unit : str
        ``"m"`` or ``"L_a"``.
    """

    y: NDArray[Any]
    fs_hz: float
    t_first_s: float
    t_ref_s: float
    mask: NDArray[np.bool_] | None
    block: int
    source_fs_hz: float
    unit: str


class HarmonicFit(NamedTuple):
    """Raw result of one extraction method, in the time frame of the first sample of δh.

    Attributes
    ----------
    c : ndarray of complex, shape (n_probes, K)
        Complex amplitudes c = a e^{−iφ} [unit].
    cov : ndarray, shape (n_probes, K, 2, 2)
        Covariance of (Re c, Im c) [unit²].
    per_cycle : ndarray of complex, shape (n_probes, n_blocks, K)
        Complex amplitude of each block (NaN where masked) [unit].
    noise_var : ndarray, shape (n_probes, K)
        Noise variance per sample around each harmonic [unit²].
    per_cycle_var : ndarray, shape (n_probes, K)
        Noise-based variance of one component of a block's amplitude [unit²].
    block_s : float
        Duration of one block [s].
    warnings : list of str
        Data-quality messages.
    coef : ndarray, shape (n_probes, npoly + 2 K), or None
        Global least-squares coefficients (drift polynomial, then the cos and sin of each harmonic;
        zero for dropped harmonics), for the model of δh; None for the FFT.
    """

    c: NDArray[np.complex128]
    cov: NDArray[np.float64]
    per_cycle: NDArray[np.complex128]
    noise_var: NDArray[np.float64]
    per_cycle_var: NDArray[np.float64]
    block_s: float
    warnings: list[str]
    coef: NDArray[np.float64] | None = None


def as_input(dh: DeltaH | ArrayLike, fs_hz: float | None, t0_s: float | None,
             mask: ArrayLike | None) -> SignalInput:
    """Read δh from a :class:`DeltaH` (rate, delay, mask and block taken from it) or an array.

    Raises
    ------
    RecordingError
        An array of the wrong shape, no positive ``fs_hz`` for an array, or NaN/inf samples not masked.
    """
    if isinstance(dh, DeltaH):
        ref = dh.t0_s if t0_s is None else float(t0_s)
        m = dh.mask if mask is None else np.asarray(mask, dtype=bool)
        return SignalInput(dh.dh, dh.fs_hz, dh.t0_s + dh.delay_s, ref, m, dh.block, dh.source_fs_hz, dh.unit)
    y = np.asarray(dh)
    if y.ndim == 1:
        y = y[np.newaxis, :]
    if y.ndim != 2:
        raise RecordingError(f"dh has shape {y.shape}; expected (n_probes, n_samples)")
    if y.dtype not in (np.float32, np.float64):
        y = y.astype(np.float64)
    if fs_hz is None or not (fs_hz > 0):
        raise RecordingError(f"fs_hz={fs_hz!r}: give the sampling rate of dh (a positive number)")
    m = None if mask is None else np.broadcast_to(np.asarray(mask, dtype=bool), y.shape)
    if m is not None and not m.any():
        m = None
    if not np.all(np.isfinite(y if m is None else np.where(m, 0, y))):
        raise RecordingError("dh holds NaN or infinite samples; mask them (mask=~np.isfinite(dh))")
    if m is not None:
        y = np.where(m, 0, y)
    t = 0.0 if t0_s is None else float(t0_s)
    return SignalInput(y, float(fs_hz), t, t, m, 1, float(fs_hz), "m")


def fast_len(n: int) -> int:
    """The largest 5-smooth FFT length not above ``n`` (see :func:`granchute.fft.fast_length_below`)."""
    from granchute.fft import fast_length_below

    return fast_length_below(n)


@cached_while_small(lambda n, degree=3: (degree + 1) * n)
def legendre_design(n: int, degree: int = 3) -> NDArray[np.float64]:
    """The Legendre–Vandermonde matrix of ``degree`` on [−1, 1] over ``n`` samples, shape (n, degree + 1),
    read-only: the records of one length share it (the noise spectra, the cross-spectra)."""
    V = np.asarray(np.polynomial.legendre.legvander(np.linspace(-1.0, 1.0, n), degree), dtype=np.float64)
    V.flags.writeable = False
    return V


def legendre_fit(V: NDArray[Any], Y: NDArray[Any]) -> NDArray[np.float64]:
    """Least-squares coefficients of the columns of ``Y`` on a Legendre basis ``V`` (legvander on [−1, 1]).

    By the normal equations: on a uniform grid the Legendre columns are nearly orthogonal (the
    Gram matrix of degree ≤ 3 has a condition number below 10), so this equals an SVD-based
    ``lstsq`` to float64 rounding at a fifth of its cost on long records, for all columns at once
    (a fast path beside :func:`granchute._numerics.weighted_least_squares`, which fits one column).

    Parameters
    ----------
    V : ndarray, shape (n, D + 1)
        Legendre–Vandermonde matrix.
    Y : ndarray, shape (n, m)
        Data columns.

    Returns
    -------
    ndarray, shape (D + 1, m)
        Coefficients.
    """
    with single_thread_blas():
        G = V.T @ V
        h = V.T @ Y
    return np.asarray(np.linalg.solve(G, h), dtype=np.float64)
