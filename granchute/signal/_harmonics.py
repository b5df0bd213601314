"""Harmonics f0 … K·f0 of δh: amplitude, phase, cycle-by-cycle values and calibrated 1σ errors.

Least squares at the known frequency (``"lsq"``, the default) or the paper's FFT over an integer
number of cycles (``"fft"``, Forterre & Pouliquen 2003, §3.3); docs/signal.md, "Harmonic
extraction" and "Errors of the harmonics".
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute._numerics import wrap_phase
from granchute._runtime import single_thread_blas
from granchute.errors import OptionError, RecordingError
from granchute.signal._clipping import clip_band_mask
from granchute.signal._common import HarmonicFit, SignalInput, as_input
from granchute.signal._counts import DeltaH, block_response
from granchute.signal._fft_method import fft_bins

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = ["DEFAULT_METHOD", "Harmonics", "Method", "extract_harmonics"]

Method = Literal["lsq", "fft"]
DEFAULT_METHOD: Method = "lsq"
"""Default extraction: least squares, closer to the Cramér–Rao bound than the FFT at a fraction of its
cost (``benchmarks/signal_chain.py``; docs/signal.md, "Harmonic extraction")."""


@dataclass(frozen=True, eq=False)
class Harmonics:
    """Amplitudes and phases of the harmonics f0 … K·f0 at every probe.

    Convention: δh_k(t) = a cos(2π f_k (t − t0_s) − φ) = Re(c e^{2πi f_k (t − t0_s)}), c = a e^{−iφ}
    (Forterre & Pouliquen 2003, §3.3). Amplitudes are in ``unit``: metres, or units of L_a when
    L_a is unknown (relative quantities σ and v_φ do not need it).

    Attributes
    ----------
    f0_hz : float
        Forcing frequency [Hz].
    harmonic : ndarray of int, shape (K,)
        1 … K.
    frequency_hz : ndarray, shape (K,)
        k f0 [Hz].
    complex_amplitude : ndarray of complex, shape (n_probes, K)
        c = a e^{−iφ} [unit].
    amplitude : ndarray, shape (n_probes, K)
        a = |c| [unit].
    phase_rad : ndarray, shape (n_probes, K)
        φ = −arg c, wrapped to (−π, π] [rad].
    amplitude_err, phase_err_rad : ndarray, shape (n_probes, K)
        1σ errors [unit], [rad].
    cov : ndarray, shape (n_probes, K, 2, 2)
        Covariance of (Re c, Im c) [unit²].
    per_cycle : ndarray of complex, shape (n_probes, n_blocks, K)
        Complex amplitude fitted on each block of ``cycles_per_block`` cycles, referred to t0_s
        (NaN for blocks with masked samples).
    block_s : float
        Duration of one block [s].
    noise_psd : ndarray, shape (n_probes, K)
        One-sided noise power spectral density around each harmonic [unit²/Hz].
    scatter_ratio : ndarray, shape (n_probes, K)
        Cycle-to-cycle variance of the mean over the noise-based variance (≈ 1 for stationary noise).
    error_source : ndarray of str, shape (n_probes, K)
        ``"noise"``, or ``"scatter"`` where the cycle-to-cycle scatter was significantly larger
        (99 %) and the errors were inflated to it.
    method : str
        ``"lsq"`` or ``"fft"``.
    t0_s : float
        Reference time of the phases [s].
    unit : str
        ``"m"`` or ``"L_a"``.
    n_samples : int
        Samples used per probe.
    fs_hz : float
        Rate of the samples used [Hz].
    """

    f0_hz: float
    harmonic: NDArray[np.int64]
    frequency_hz: NDArray[np.float64]
    complex_amplitude: NDArray[np.complex128]
    amplitude: NDArray[np.float64]
    phase_rad: NDArray[np.float64]
    amplitude_err: NDArray[np.float64]
    phase_err_rad: NDArray[np.float64]
    cov: NDArray[np.float64]
    per_cycle: NDArray[np.complex128]
    block_s: float
    noise_psd: NDArray[np.float64]
    scatter_ratio: NDArray[np.float64]
    error_source: NDArray[np.str_]
    method: str
    t0_s: float
    unit: str
    n_samples: int
    fs_hz: float
    warnings: tuple[str, ...] = field(default=())

    @property
    def n_probes(self) -> int:
        """Number of probes (rows)."""
        return int(self.complex_amplitude.shape[0])

    @property
    def amplitude_m(self) -> NDArray[np.float64]:
        """Amplitudes in metres; raises when L_a was unknown."""
        if self.unit != "m":
            raise RecordingError("amplitudes are in units of L_a: give la_m (--la-mm) to get metres")
        return self.amplitude

    def to_frame(self) -> pd.DataFrame:
        """One row per (probe, harmonic)."""
        import pandas as pd

        p, k = np.meshgrid(np.arange(self.n_probes), np.arange(self.harmonic.size), indexing="ij")
        u = "m" if self.unit == "m" else "la"
        return pd.DataFrame({
            "probe": p.ravel(), "harmonic": self.harmonic[k.ravel()],
            "frequency_hz": self.frequency_hz[k.ravel()],
            f"amplitude_{u}": self.amplitude.ravel(), f"amplitude_err_{u}": self.amplitude_err.ravel(),
            "phase_rad": self.phase_rad.ravel(), "phase_err_rad": self.phase_err_rad.ravel(),
            "error_source": self.error_source.ravel(),
        })

    def to_dict(self) -> dict[str, Any]:
        """Plain lists, for JSON."""
        return {"f0_hz": self.f0_hz, "method": self.method, "unit": self.unit, "t0_s": self.t0_s,
                "frequency_hz": self.frequency_hz.tolist(), "amplitude": self.amplitude.tolist(),
                "amplitude_err": self.amplitude_err.tolist(), "phase_rad": self.phase_rad.tolist(),
                "phase_err_rad": self.phase_err_rad.tolist()}


def _chi2_ratio_99(dof: int) -> float:
    """99 % quantile of χ²(dof)/dof (Wilson–Hilferty), for the scatter test."""
    z = 2.3263478740408408
    a = 2.0 / (9.0 * dof)
    return float((1 - a + z * math.sqrt(a)) ** 3)



def extract_harmonics(
    dh: DeltaH | ArrayLike,
    fs_hz: float | None = None,
    f0_hz: float | None = None,
    *,
    harmonics: int = 10,
    method: Method = DEFAULT_METHOD,
    t0_s: float | None = None,
    drift_degree: int = 3,
    cycles_per_block: int = 1,
    mask: ArrayLike | None = None,
) -> Harmonics:
    """Amplitude and phase of the harmonics f0 … K·f0 of δh at every probe.

    ``"lsq"`` fits DC, a polynomial drift of degree ``drift_degree`` over the record and the K
    harmonics jointly by least squares at the known frequency (the IEEE 1057 sine fit): unbiased for
    any number of cycles and of samples per period, and at the Cramér–Rao bound var(Â) = 2s²/N,
    var(φ̂) = 2s²/(N A²) for white noise of variance s² (docs/signal.md, "Harmonic extraction").
    It runs as one block GEMM over blocks of ``cycles_per_block`` cycles, whose per-block fits are the cycle-by-cycle
    amplitudes. ``"fft"`` is the paper's way (§3.3): an FFT over the largest integer number of
    cycles, the record trimmed (integer samples per period) or resampled by a cubic spline onto
    an integer number of samples per period, so that each harmonic falls on a bin; drift is
    removed first by a polynomial fitted to the cycle means (which hold no harmonic).

    Errors (1σ) come from the noise around each harmonic — the residual power at (k ± ½) f0 in
    every block, which also holds for coloured noise (var ≈ G(f)/T) — and are inflated to the
    cycle-to-cycle scatter when that is significantly larger (99 %, χ² test).

    Parameters
    ----------
    dh : DeltaH or array_like, shape (n_probes, n)
        δh from :func:`counts_to_dh` (rate, delay, mask and block gain are taken from it), or an
        array [any unit].
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz].
    f0_hz : float
        Forcing frequency [Hz] (see :func:`estimate_forcing_hz`).
    harmonics : int, keyword-only
        K, the number of harmonics.
    method : {"lsq", "fft"}, keyword-only
        Extraction method; ``"lsq"`` by default (docs/signal.md, "Harmonic extraction").
    t0_s : float, keyword-only
        Reference time of the phases [s]; by default the recording's t0 (or 0 for an array).
    drift_degree : int, keyword-only
        Degree of the slow-drift polynomial fitted with the harmonics (0 = DC only).
    cycles_per_block : int, keyword-only
        Cycles per block for the cycle-by-cycle values.
    mask : array_like of bool, optional
        True where samples are unusable (excluded from the fit). By default the mask of a
        :class:`DeltaH`, widened on its clipped probes to the model's clip band (fit, band, refit;
        docs/signal.md, "Clipping"); a mask given here is used as it is.

    Returns
    -------
    Harmonics
    """
    f0_hz, K = _check_extraction(f0_hz, harmonics, method)
    inp = as_input(dh, fs_hz, t0_s, mask)
    _check_record(inp.y.shape[1], inp.fs_hz, f0_hz, K)
    D, cpb = int(drift_degree), int(cycles_per_block)
    if isinstance(dh, DeltaH) and mask is None:
        inp = _widen_clip_masks(inp, dh, f0_hz, K=K, D=D, cpb=cpb)
    y, fs = inp.y, inp.fs_hz
    if method == "lsq":
        with single_thread_blas():
            fit = _lsq(y, fs, f0_hz, K=K, D=D, cpb=cpb, mask=inp.mask)
    else:
        fit = fft_bins(y, fs, f0_hz, K=K, D=D, mask=inp.mask)
    k = np.arange(1, K + 1)
    freqs = k * f0_hz
    # refer to t_ref: c_ref = c e^{-iω (t_first - t_ref)}; correct the block-mean gain
    rot = np.exp(-2j * np.pi * freqs * (inp.t_first_s - inp.t_ref_s))
    gain = block_response(freqs, inp.block, inp.source_fs_hz)
    c = fit.c * rot / gain
    per = fit.per_cycle * (rot / gain)[np.newaxis, np.newaxis, :]
    cov = _rotate_cov(fit.cov, rot) / (gain**2)[np.newaxis, :, np.newaxis, np.newaxis]
    ratio, src = _inflate_to_scatter(per, fit.per_cycle_var / gain[np.newaxis, :] ** 2, cov)
    var_a, var_p = _amplitude_phase_variances(c, cov)
    return Harmonics(
        f0_hz=float(f0_hz), harmonic=k.astype(np.int64), frequency_hz=freqs.astype(np.float64),
        complex_amplitude=c.astype(np.complex128), amplitude=np.abs(c), phase_rad=wrap_phase(-np.angle(c)),
        amplitude_err=np.sqrt(var_a), phase_err_rad=np.sqrt(var_p), cov=cov, per_cycle=per,
        block_s=fit.block_s, noise_psd=2 * fit.noise_var / fs / gain[np.newaxis, :] ** 2, scatter_ratio=ratio,
        error_source=src, method=method, t0_s=inp.t_ref_s, unit=inp.unit, n_samples=int(y.shape[1]), fs_hz=fs,
        warnings=tuple(fit.warnings),
    )


def _check_extraction(f0_hz: float | None, harmonics: int, method: str) -> tuple[float, int]:
    """(f0, K), after checking f0, the number of harmonics and the method."""
    if f0_hz is None or not (f0_hz > 0 and math.isfinite(f0_hz)):
        raise RecordingError(f"f0_hz={f0_hz!r}: give the forcing frequency (or estimate it with "
                             f"estimate_forcing_hz / --forcing-hz)")
    if method not in ("lsq", "fft"):
        raise OptionError(f"method={method!r}: choose 'lsq' or 'fft'")
    K = int(harmonics)
    if K < 1:
        raise RecordingError(f"harmonics={harmonics!r} must be at least 1")
    return f0_hz, K


def _check_record(n: int, fs: float, f0_hz: float, K: int) -> None:
    """Raise :class:`RecordingError` when harmonic K is above Nyquist or the record is under one cycle."""
    if K * f0_hz >= fs / 2:
        raise RecordingError(
            f"harmonic {K} at {K * f0_hz:g} Hz is above the Nyquist frequency {fs / 2:g} Hz of dh; "
            f"lower --harmonics or the block length"
        )
    if n * f0_hz / fs < 1.0:
        raise RecordingError(f"the record ({n / fs:g} s) holds less than one cycle of f0={f0_hz:g} Hz; "
                             f"record longer")


def _inflate_to_scatter(per: NDArray[np.complex128], per_var: NDArray[np.float64],
                        cov: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.str_]]:
    """Cycle-to-cycle scatter over the noise-based variance; ``cov`` inflated in place where larger.

    Returns the ratio and the error source (``"noise"`` or ``"scatter"``, 99 % χ² test), per
    (probe, harmonic).
    """
    nb_good = np.sum(np.isfinite(per.real), axis=1)  # (P, K)
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # every block masked: no scatter to measure
        dev = per - np.nanmean(per, axis=1, keepdims=True)
        scat = np.nansum(dev.real**2 + dev.imag**2, axis=1) / (2 * np.maximum(nb_good - 1, 1))
        ratio = scat / per_var
    src = np.full(ratio.shape, "noise", dtype="<U7")
    for (p, j), nbg in np.ndenumerate(nb_good):
        if nbg >= 4 and np.isfinite(ratio[p, j]) and ratio[p, j] > _chi2_ratio_99(2 * (int(nbg) - 1)):
            cov[p, j] *= ratio[p, j]
            src[p, j] = "scatter"
    return ratio, src


def _amplitude_phase_variances(c: NDArray[np.complex128],
                               cov: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Variances of a = |c| and φ = −arg c from the covariance of (Re c, Im c) (first order)."""
    a = np.abs(c)
    A, B = c.real, c.imag
    with np.errstate(invalid="ignore", divide="ignore"):
        var_a = (A**2 * cov[..., 0, 0] + B**2 * cov[..., 1, 1] + 2 * A * B * cov[..., 0, 1]) / a**2
        var_p = (B**2 * cov[..., 0, 0] + A**2 * cov[..., 1, 1] - 2 * A * B * cov[..., 0, 1]) / a**4
    return var_a, var_p


def _rotate_cov(cov: NDArray[np.float64], rot: NDArray[np.complex128]) -> NDArray[np.float64]:
    """Covariance of (Re, Im) of c·rot, from that of c (rot of unit modulus), per harmonic."""
    cr, sr = rot.real, rot.imag
    R = np.zeros((rot.size, 2, 2))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = cr, -sr, sr, cr
    return np.einsum("kij,pkjl,kml->pkim", R, cov, R)



class _LsqDesign(NamedTuple):
    """Block layout and local basis of the block-GEMM least squares (see :func:`_lsq`)."""

    L: int
    """Samples per block."""
    nb: int
    """Whole blocks."""
    r: int
    """Samples left after the whole blocks."""
    w: NDArray[np.float64]
    """Harmonic angular frequencies [rad/sample], shape (K,)."""
    S: int
    """Number of sideband frequencies (k + ½) f0 below Nyquist."""
    delta: float
    """Step of the drift polynomial's variable u ∈ [−1, 1] per sample."""
    npoly: int
    """Drift coefficients, D + 1."""
    P: int
    """Model coefficients, npoly + 2 K."""
    W64: NDArray[np.float64]
    """Local basis (L, P + 2 S): drift, cos/sin of the harmonics, cos/sin of the sidebands."""
    starts: NDArray[np.int64]
    """First sample of each block (the partial one included)."""


def _lsq_design(n: int, fs: float, f0: float, *, K: int, D: int, cpb: int) -> _LsqDesign:
    if D < 0:
        raise OptionError(f"drift_degree={D} must be ≥ 0")
    if cpb < 1:
        raise OptionError(f"cycles_per_block={cpb} must be ≥ 1")
    L = round(cpb * fs / f0)
    L = max(L, 4 * (2 * K + 2))
    L = min(L, n)
    nb = n // L
    r = n - nb * L
    w: NDArray[np.float64] = 2 * np.pi * f0 * np.arange(1, K + 1, dtype=np.float64) / fs  # rad / sample
    ws = 2 * np.pi * f0 * (np.arange(0, K + 1) + 0.5) / fs
    ws = ws[ws < np.pi]
    j = np.arange(L, dtype=np.float64)
    delta = 2.0 / max(n - 1, 1)
    npoly = D + 1
    cols = [(delta * j) ** i for i in range(npoly)]
    cols += [np.cos(wk * j) for wk in w] + [np.sin(wk * j) for wk in w]
    cols += [np.cos(wk * j) for wk in ws] + [np.sin(wk * j) for wk in ws]
    starts = np.arange(nb + (1 if r else 0)) * L
    return _LsqDesign(L=L, nb=nb, r=r, w=w, S=ws.size, delta=delta, npoly=npoly, P=npoly + 2 * K,
                      W64=np.stack(cols, axis=1), starts=starts)


def _lsq(y: NDArray[Any], fs: float, f0: float, *, K: int, D: int, cpb: int,
         mask: NDArray[np.bool_] | None) -> HarmonicFit:
    """Joint least squares of polynomial drift + K harmonics by block GEMM; see :func:`extract_harmonics`.

    A special fast path, not :func:`granchute._numerics.weighted_least_squares`: the normal
    equations are assembled from per-block projections (one GEMM over all blocks), which also
    give the cycle-by-cycle fits and the sideband noise without a second pass over the data.
    """
    P_rows, n = y.shape
    ds = _lsq_design(n, fs, f0, K=K, D=D, cpb=cpb)
    L, nb, P, W64 = ds.L, ds.nb, ds.P, ds.W64
    # per-block projections: one GEMM
    Yb = y[:, : nb * L].reshape(P_rows, nb, L)
    Q = (Yb @ W64.astype(y.dtype)).astype(np.float64)  # (P_rows, nb, P+2S)
    M = W64[:, :P].T @ W64[:, :P]
    # block -> global maps R_b (local coefs = R_b @ global coefs)
    R = _block_maps(ds.starts, ds.delta, D, ds.w)  # (nb', P, P)
    Rb = R[:nb]
    G = (np.matmul(Rb.transpose(0, 2, 1), M) @ Rb).sum(axis=0)
    h = np.tensordot(Q[:, :, :P], Rb, axes=([1, 2], [0, 1]))
    if ds.r:
        Wr = W64[:ds.r, :P]
        Qr = y[:, nb * L:].astype(np.float64) @ Wr
        G = G + R[nb].T @ (Wr.T @ Wr) @ R[nb]
        h = h + Qr @ R[nb]
    yy = np.einsum("ij,ij->i", y, y, dtype=np.float64) if y.dtype == np.float64 else np.sum(
        y.astype(np.float64) ** 2, axis=1)
    inv = _normal_inverses(G, ds, mask, P_rows, n, K=K, D=D, h=h, yy=yy)
    Ginv, n_good = inv.Ginv, inv.n_good
    beta = np.einsum("rij,rj->ri", Ginv, h)
    white = (yy - np.einsum("rp,rp->r", beta, h)) / np.maximum(n_good - P + 2 * inv.dropped.sum(axis=1), 1)
    blk_bad: NDArray[np.bool_] = np.zeros((P_rows, nb), dtype=bool)
    if mask is not None:
        blk_bad = np.asarray(mask[:, : nb * L].reshape(P_rows, nb, L).any(axis=2), dtype=bool)
    noise_var = _sideband_noise(Q, R[:nb], beta, white=white, blk_bad=blk_bad, ds=ds, K=K)
    for p in np.flatnonzero(blk_bad.any(axis=1)):
        assert mask is not None
        noise_var[p] = _masked_sideband_noise(y[p], mask[p], R[:nb], beta[p], ds=ds, K=K, white=float(white[p]))
    c, cov = _harmonic_covariance(beta, Ginv, noise_var, ds.npoly, K)
    c[inv.dropped] = np.nan
    cov[inv.dropped] = np.nan
    per, per_var = _per_block_fits(Q, M, noise_var, blk_bad=blk_bad, ds=ds, K=K)
    per[np.broadcast_to(inv.dropped[:, None, :], per.shape)] = np.nan
    return HarmonicFit(c, cov, per, noise_var, per_var, L / fs, _dropped_messages(inv, mask), coef=beta)


def _widen_clip_masks(inp: SignalInput, dh: DeltaH, f0: float, *, K: int, D: int, cpb: int) -> SignalInput:
    """The input with the mask of every clipped probe widened to the model's clip band.

    A mask made of the clipped samples depends on the noise: near a clip level, the blocks whose
    noise crossed it are masked and the survivors lean the other way, which flattens the fitted
    crest (the amplitude comes out low by about 2 of its errors at 0.3 % noise per sample). The
    remedy (docs/signal.md, "Clipping"): fit once with that mask, then mask every block of a probe
    with clipped samples where the fitted model (drift and harmonics) comes within
    :data:`~granchute.signal._clipping.CLIP_MARGIN_SIGMAS` per-sample noise rms of a clip level,
    a band that does not depend on the noise draw (see :func:`clip_band_mask`). Probes without
    clipped samples, and arrays, are left as they are.
    """
    if dh.clip_dh is None or inp.mask is None:
        return inp
    clipped = [p for p in range(inp.y.shape[0]) if dh.n_saturated[p] > 0 and inp.mask[p].any()
               and not np.all(np.isinf(dh.clip_dh[p]))]
    if not clipped:
        return inp
    with single_thread_blas():
        first = _lsq(inp.y, inp.fs_hz, f0, K=K, D=D, cpb=cpb, mask=inp.mask)
    assert first.coef is not None
    n = inp.y.shape[1]
    ds = _lsq_design(n, inp.fs_hz, f0, K=K, D=D, cpb=cpb)
    mask = inp.mask.copy()
    for p in clipped:
        model = np.empty(n)
        for i0 in range(0, n, 1 << 16):
            idx = np.arange(i0, min(n, i0 + (1 << 16)))
            model[idx] = _global_basis(idx, ds.delta, D, ds.w) @ first.coef[p]
        good = ~mask[p]
        resid = np.asarray(inp.y[p][good], dtype=np.float64) - model[good]
        rms = math.sqrt(inp.block * float(np.mean(resid**2))) if resid.size else 0.0  # per count
        mask[p] |= clip_band_mask(model, dh.clip_dh[p], rms)
    y = np.where(mask, 0, inp.y).astype(inp.y.dtype)
    return inp._replace(y=y, mask=mask)


MAX_VARIANCE_INFLATION = 10.0
"""Variance inflation of a harmonic by the gaps of a masked record above which it may be dropped.

The inflation is the harmonic's variance in the masked design over its variance in the full
design, divided by n/n_good (the share due to fewer samples alone): 1 for scattered gaps, large
when the gaps sit at the same phase of every cycle (clipped crests) and the harmonics can no
longer be told apart."""
DEGENERATE_INFLATION = 1e4
"""Inflation beyond which a masked design is degenerate and its highest harmonic is dropped whatever its
amplitude: the errors would be 100 times those of the unclipped record, and the rounding of the
(float32) projections, amplified as much, would dominate them."""


class _Inverses(NamedTuple):
    """Inverse normal matrices of the masked designs (:func:`_normal_inverses`)."""

    Ginv: NDArray[np.float64]
    """(n_probes, P, P); rows and columns of dropped harmonics are zero."""
    n_good: NDArray[np.int64]
    """Usable samples per probe."""
    dropped: NDArray[np.bool_]
    """(n_probes, K): harmonics the masked design cannot determine."""
    inflation: NDArray[np.float64]
    """(n_probes, K): variance inflation by the gaps (see :data:`MAX_VARIANCE_INFLATION`)."""


def _normal_inverses(G: NDArray[np.float64], ds: _LsqDesign, mask: NDArray[np.bool_] | None, P_rows: int,
                     n: int, *, K: int, D: int, h: NDArray[np.float64], yy: NDArray[np.float64]) -> _Inverses:
    """Inverse normal matrix per probe (masked samples' rows taken out) and usable samples per probe.

    On a masked probe, the highest harmonic is dropped from the fit, and the fit repeated, while
    the gaps inflate the variance of some harmonic beyond :data:`MAX_VARIANCE_INFLATION` and the
    highest one's amplitude is below 3 of its (white-noise) errors: it cannot be determined, it
    spoils the others' conditioning, and omitting it barely moves them. A significant harmonic
    stays in the fit (leaving it out would bias the others through the gaps), with its honest,
    inflated error. A numerically degenerate design
    (:data:`DEGENERATE_INFLATION`) loses its highest harmonics whatever their amplitude.
    """

    def inverse(Gp: NDArray[np.float64], p: int) -> NDArray[np.float64]:
        try:
            return np.asarray(np.linalg.inv(Gp), dtype=np.float64)
        except np.linalg.LinAlgError as exc:
            raise RecordingError(f"probe {p}: the least-squares fit is singular (too few usable samples "
                                 f"for {K} harmonics and drift degree {D})") from exc

    G0inv = inverse(G, 0)
    Ginv = np.broadcast_to(G0inv, (P_rows, ds.P, ds.P)).copy()
    n_good = np.full(P_rows, n)
    dropped = np.zeros((P_rows, K), dtype=bool)
    inflation = np.ones((P_rows, K))
    ia, ib = ds.npoly + np.arange(K), ds.npoly + K + np.arange(K)
    ref = G0inv[ia, ia] + G0inv[ib, ib]
    for p in range(P_rows if mask is not None else 0):
        assert mask is not None
        if not mask[p].any():
            continue
        idx = np.flatnonzero(mask[p])
        X = _global_basis(idx, ds.delta, D, ds.w)
        Gp = G - X.T @ X
        n_good[p] = n - idx.size
        keep = np.ones(ds.P, dtype=bool)
        kk = K  # harmonics kept
        while True:
            Gi = np.zeros((ds.P, ds.P))
            try:
                Gi[np.ix_(keep, keep)] = np.linalg.inv(Gp[np.ix_(keep, keep)])
                vif = (Gi[ia, ia] + Gi[ib, ib]) / ref * (n_good[p] / n)
            except np.linalg.LinAlgError:
                vif = np.full(K, np.inf)
            inflation[p, :kk] = vif[:kk]
            if kk == 0:
                inverse(Gp[np.ix_(keep, keep)], p)
                Ginv[p] = Gi
                break
            top = kk - 1
            degenerate = not (np.all(np.isfinite(vif[:kk])) and np.all(vif[:kk] > 0)
                              and np.max(vif[:kk]) <= DEGENERATE_INFLATION)
            if not degenerate and np.max(vif[:kk]) <= MAX_VARIANCE_INFLATION:
                Ginv[p] = Gi
                break
            if not degenerate:
                beta = Gi @ h[p]
                white = max(float(yy[p] - beta @ h[p]), 0.0) / max(int(n_good[p]) - int(keep.sum()), 1)
                amp = math.hypot(beta[ia[top]], beta[ib[top]])
                err = math.sqrt(white * 0.5 * (Gi[ia[top], ia[top]] + Gi[ib[top], ib[top]]))
                if amp >= 3 * err:
                    Ginv[p] = Gi
                    break
            keep[ia[top]] = keep[ib[top]] = False
            dropped[p, top] = True
            kk -= 1
    return _Inverses(Ginv, n_good, dropped, inflation)


def _dropped_messages(inv: _Inverses, mask: NDArray[np.bool_] | None) -> list[str]:
    """One message per probe whose masked fit dropped harmonics: which, why, and the way out."""
    out: list[str] = []
    for p in np.flatnonzero(inv.dropped.any(axis=1)):
        ks = np.flatnonzero(inv.dropped[p]) + 1
        kept = int(ks[0] - 1)
        frac = 0.0 if mask is None else 100 * float(mask[p].mean())
        worst = float(np.nanmax(np.where(inv.dropped[p], inv.inflation[p], np.nan)))
        names = ", ".join(str(int(k)) for k in ks)
        fix = f"lower --harmonics to {kept}" if kept else "drop this probe"
        out.append(f"probe {p}: harmonics {names} cannot be determined from the {100 - frac:.3g}% of samples "
                   f"left after masking (the gaps inflate their variance up to {worst:.3g}-fold and they lie "
                   f"below 3σ); reported as null; {fix}, or record without clipping (lower the detector gain)")
    return out


def _sideband_noise(Q: NDArray[np.float64], Rb: NDArray[np.float64], beta: NDArray[np.float64], *,
                    white: NDArray[np.float64], blk_bad: NDArray[np.bool_], ds: _LsqDesign,
                    K: int) -> NDArray[np.float64]:
    """Noise variance per sample around each harmonic, from the residual at the sidebands (k ± ½) f0.

    The local model coefficients of the global fit in each block are projected out of the
    blocks' sideband projections; the power left there, averaged over the good blocks and the
    two sidebands of each harmonic, is the noise (white-noise estimate when there is no block).
    """
    P, S, W64 = ds.P, ds.S, ds.W64
    Lc = np.einsum("bij,rj->rbi", Rb, beta, optimize=True)  # (P_rows, nb, P)
    C_sm = W64[:, P:].T @ W64[:, :P]
    res_side = Q[:, :, P:] - Lc @ C_sm.T
    norms = np.sum(W64[:, P:] ** 2, axis=0)
    pw = res_side**2 / norms  # (P_rows, nb, 2S)
    pw = 0.5 * (pw[..., :S] + pw[..., S:])
    good_blocks = ~blk_bad
    P_rows = Q.shape[0]
    if ds.nb >= 1 and S > 0:
        cnt = np.maximum(good_blocks.sum(axis=1), 1)
        side_var = np.einsum("rbs,rb->rs", pw, good_blocks) / cnt[:, None]  # (P_rows, S)
        noise_var = np.empty((P_rows, K))
        for kk in range(K):
            sides = [s for s in (kk, kk + 1) if s < S]
            noise_var[:, kk] = side_var[:, sides].mean(axis=1)
        return noise_var
    return np.repeat(white[:, None], K, axis=1)


def _masked_sideband_noise(y: NDArray[Any], mask: NDArray[np.bool_], Rb: NDArray[np.float64],
                           beta: NDArray[np.float64], *, ds: _LsqDesign, K: int, white: float) -> NDArray[np.float64]:
    """:func:`_sideband_noise` for one probe with masked samples, from the residual at its usable samples.

    The residual of the global fit is formed in every block (0 at masked samples) and projected on
    the sidebands (k ± ½) f0; the noise variance is Σ_b (rᵀw)² / Σ_b Σ_usable w², pooled over the
    blocks (a block loses weight with its masked samples, none is dropped), which for white noise
    of variance s² has expectation s². Without whole blocks, the white-noise estimate ``white``.
    """
    P, S, L, nb = ds.P, ds.S, ds.L, ds.nb
    if nb < 1 or S == 0:
        return np.full(K, white)
    Wm, Ws = ds.W64[:, :P], ds.W64[:, P:]
    Lc = np.einsum("bij,j->bi", Rb, beta)  # local model coefficients, (nb, P)
    good = ~mask[: nb * L].reshape(nb, L)
    res = np.where(good, np.asarray(y[: nb * L], dtype=np.float64).reshape(nb, L) - Lc @ Wm.T, 0.0)
    num = np.sum((res @ Ws) ** 2, axis=0)
    den = np.sum(good.astype(np.float64) @ Ws**2, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        side = np.where(den > 0, num / den, np.nan)
    side = 0.5 * (side[:S] + side[S:])
    out = np.empty(K)
    for kk in range(K):
        vals = [side[s] for s in (kk, kk + 1) if s < S and np.isfinite(side[s])]
        out[kk] = float(np.mean(vals)) if vals else white
    return out


def _harmonic_covariance(beta: NDArray[np.float64], Ginv: NDArray[np.float64], noise_var: NDArray[np.float64],
                         npoly: int, K: int) -> tuple[NDArray[np.complex128], NDArray[np.float64]]:
    """Complex amplitudes c = A − iB and the covariance of (Re c, Im c) from the global fit."""
    # (A_k, B_k) at columns npoly+k, npoly+K+k
    ia = npoly + np.arange(K)
    ib = npoly + K + np.arange(K)
    P_rows = beta.shape[0]
    cov = np.empty((P_rows, K, 2, 2))
    cov[..., 0, 0] = Ginv[:, ia, ia] * noise_var
    cov[..., 1, 1] = Ginv[:, ib, ib] * noise_var
    cov[..., 0, 1] = -Ginv[:, ia, ib] * noise_var  # Im c = -B
    cov[..., 1, 0] = cov[..., 0, 1]
    c = beta[:, ia] - 1j * beta[:, ib]
    return c, cov


def _per_block_fits(Q: NDArray[np.float64], M: NDArray[np.float64], noise_var: NDArray[np.float64], *,
                    blk_bad: NDArray[np.bool_], ds: _LsqDesign,
                    K: int) -> tuple[NDArray[np.complex128], NDArray[np.float64]]:
    """Cycle-by-cycle fits (DC + slope + harmonics on each block), referred to the first sample.

    Returns the per-block complex amplitudes (NaN for blocks with masked samples) and the
    noise-based variance of one component of each.
    """
    P_rows, nb = Q.shape[0], ds.nb
    sel: list[int] = [0, 1] if ds.npoly >= 2 else [0]
    sel = sel + list(range(ds.npoly, ds.P))
    Msel = M[np.ix_(sel, sel)]
    loc = np.linalg.solve(Msel, Q[:, :, sel].reshape(-1, len(sel)).T).T.reshape(P_rows, nb, len(sel))
    off = len(sel) - 2 * K
    cl = loc[..., off:off + K] - 1j * loc[..., off + K:]
    per = cl * np.exp(-1j * np.outer(ds.starts[:nb], ds.w))[np.newaxis]
    per[blk_bad] = np.nan
    Minv = np.linalg.inv(Msel)
    per_var = noise_var * 0.5 * (np.diag(Minv)[off:off + K] + np.diag(Minv)[off + K:])[np.newaxis, :]
    return per, per_var


def _block_maps(starts: NDArray[np.int64], delta: float, D: int, w: NDArray[np.float64]) -> NDArray[np.float64]:
    """R_b with local coefficients = R_b @ global ones, for blocks starting at sample ``starts``."""
    from math import comb

    nbk = starts.size
    K = w.size
    npoly = D + 1
    P = npoly + 2 * K
    R = np.zeros((nbk, P, P))
    ub = -1.0 + delta * starts
    for d in range(npoly):
        for i in range(d + 1):
            R[:, i, d] = comb(d, i) * ub ** (d - i)
    th = np.outer(starts, w)
    c, s = np.cos(th), np.sin(th)
    for k in range(K):
        ia, ib = npoly + k, npoly + K + k
        R[:, ia, ia] = c[:, k]
        R[:, ia, ib] = s[:, k]
        R[:, ib, ia] = -s[:, k]
        R[:, ib, ib] = c[:, k]
    return R


def _global_basis(idx: NDArray[np.int64], delta: float, D: int, w: NDArray[np.float64]) -> NDArray[np.float64]:
    u = -1.0 + delta * idx
    cols = [u**d for d in range(D + 1)]
    th = np.outer(idx, w)
    return np.column_stack([*cols, np.cos(th), np.sin(th)])
