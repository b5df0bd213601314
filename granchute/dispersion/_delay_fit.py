"""Phase delay of broadband content from a fit of its per-bin cross-spectral phase (docs/cycles.md).

Broadband natural noise travels with the flow: the cross-spectrum S(f) = X_b X_a* of two probes
turns as arg S = −2π f τ(f), τ(f) = Δx / v_φ(f) the phase delay, with θ(0) = 0 fixed by the
origin. Summing window-averaged bin-to-bin increments up from the first coherent window and
carrying that window's increment down to 0 Hz (:func:`granchute.signal.cross_spectral_phase`)
extrapolates the group delay of the content above the forcing frequency to 0 Hz: at a 60 cm
spacing that is 0.2–0.4 cycles off at the forcing frequency. Here the per-bin phases themselves
are fitted, through the origin, with a smooth delay τ(f) = a + b (f − f_c) (with a curvature term,
or as a linear spline through the harmonics, where the data resolve its bend), after aligning the
downstream record on the upstream one by the bulk delay (so that the overlapping content stays
coherent); the phase delay at f is 2π f τ(f) and its error comes from the fit's covariance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from granchute import fft as _fft
from granchute._numerics import cached_while_small
from granchute.fft import fast_length_below
from granchute.signal import _tukey

__all__ = ["DelayFit", "fit_phase_delay", "fit_phase_delay_parts"]

MIN_FIT_BINS = 8
"""Fewest usable bins a delay fit runs on."""

MIN_FIT_QUALITY = 0.7
"""Mean cos of the phase-delay fit's residuals below which the fit is not used (a wrong peak, or
content that does not propagate coherently: lamp drift, detector noise); nor is its
:attr:`DelayFit.count_lr` computed."""

CURVED_MISFIT_SIGMA = 4.0
"""Misfit of the straight delay [its windows' 1σ] beyond which a delay with a curvature term is
reported instead, when that one's is within it or half as large (a long record resolves the bend
of τ(f)); and of that one beyond which a linear spline with knots at the harmonics is tried the
same way."""


MAX_DELAY_BEND = 0.3
"""Largest |f τ'(f)| / τ(f) the count check's spline takes without a penalty, at the top of each of its
segments: the group velocity v_g = v_φ/(1 + f τ'/τ) within 0.77–1.43 v_φ (the two differ by 20 % at
most in a granular flow, Forterre & Pouliquen 2003, fig. 8); beyond it ln P loses
½ (excess / (:data:`MAX_DELAY_BEND_SOFTNESS` τ₀))², τ₀ the bulk delay."""

MAX_DELAY_BEND_SOFTNESS = 0.05
"""Excess bend [f τ'/τ] that costs the count check's spline one unit of 2 ln P."""


class _Model(NamedTuple):
    """One delay model fitted by :func:`_gauss_newton`."""

    phase_rad: float
    """Phase delay beyond the alignment at the target [rad]."""
    err_rad: float
    quality: float
    misfit_rad: float
    misfit_sigma: float
    params: NDArray[np.float64]
    weights: NDArray[np.float64]
    """The bins' weights of the last step (inverse circular variances)."""
    chi2_red: float


class DelayFit(NamedTuple):
    """Phase delay 2π f τ(f) [rad] at ``frequency_hz`` and its 1σ [rad]; the fit's quality (mean cos of
    its residuals, 0 … 1) and misfit (largest |phase| of the residuals averaged over neighbouring bins,
    where they are coherent [rad]: a smooth residual is a delay the model does not follow), and that
    misfit in units of its window's own 1σ."""

    frequency_hz: float
    phase_rad: float
    err_rad: float
    quality: float
    misfit_rad: float
    misfit_sigma: float
    count_lr: float = math.inf
    """2 Δ ln P of the count the forced line allows nearest the fit against one or two cycles more or
    less, in a linear spline through the harmonics (∞ when not computed): small when the data allow
    another count once τ(f) may bend between the harmonics."""
    coherent: bool = False
    """Whether the fit is the magnitude-weighted one of the whole record
    (:func:`granchute.dispersion._coherent_fit.fit_coherent_delay`)."""
    significance: float = math.inf
    """Of a magnitude-weighted fit: its matched sum over the sum's standard deviation for probes
    whose noises are independent (∞ for the fit of the aligned overlap)."""


def _residual_spectrum(a: NDArray[np.float64], b: NDArray[np.float64], fs_hz: float, lag: int, n: int, *,
                       lines_hz: NDArray[np.float64], f_hi: float) -> NDArray[np.complex128]:
    """X_b X_a* of the records less a quadratic trend and the forced lines, b aligned on a, over the
    first ``n`` samples of the overlap (bins of ``numpy.fft.rfftfreq(n, 1 / fs_hz)``)."""
    X = residual_transforms(a, b, fs_hz, lag, n, lines_hz=lines_hz, f_hi=f_hi)
    return (X[1] * np.conj(X[0])).astype(np.complex128)


def residual_transforms(a: NDArray[np.float64], b: NDArray[np.float64], fs_hz: float, lag: int, n: int, *,
                        lines_hz: NDArray[np.float64], f_hi: float) -> NDArray[np.complex128]:
    """Tapered transforms (X_a, X_b), shape (2, n // 2 + 1), of the records less a quadratic trend and
    the forced lines up to ``f_hi`` + 2 Hz, b aligned on a by ``lag`` samples, over the first ``n``
    samples of the overlap."""
    fitted = lines_hz[lines_hz <= f_hi + 2.0]
    At, G, taper = _design(n, float(fs_hz), tuple(fitted.tolist()))
    ab = np.stack([a[:n], b[lag:lag + n]])
    # normal equations: a few well-conditioned columns (trend on [-1, 1], lines at least a bin apart)
    r = ab - np.linalg.lstsq(G, At @ ab.T, rcond=None)[0].T @ At
    return np.asarray(_fft.rfft(r * taper, recurring=False), dtype=np.complex128)


@cached_while_small(lambda n, fs_hz, lines_hz: (4 + 2 * len(lines_hz)) * n)
def _design(n: int, fs_hz: float, lines_hz: tuple[float, ...]) -> tuple[NDArray[np.float64], ...]:
    """The design of :func:`residual_transforms` over ``n`` samples (its columns as rows: a quadratic
    trend on [-1, 1] and each line's cos and sin), its Gram matrix, and the taper; read-only (the two
    halves of a record, and the pairs of one recording, share them)."""
    w = (2 * np.pi / fs_hz) * np.arange(n, dtype=np.float64)
    At = np.empty((3 + 2 * len(lines_hz), n))  # contiguous rows to fill and to multiply
    At[0] = 1.0
    At[1] = np.linspace(-1.0, 1.0, n)
    np.multiply(At[1], At[1], out=At[2])
    _fill_line_rows(At[3:], w, np.asarray(lines_hz, dtype=np.float64))
    out = (At, At @ At.T, _tukey(n, 0.1))
    for x in out:
        x.flags.writeable = False
    return out


def _fill_line_rows(rows: NDArray[np.float64], w: NDArray[np.float64], lines_hz: NDArray[np.float64]) -> None:
    """cos(2π f t), sin(2π f t) of each line into consecutive ``rows`` (``w`` = 2π t [rad/Hz]).

    A line at twice or more the first is the first's harmonic k f₁ by the angle-addition recurrence
    from the line at (k − 1) f₁ when that is the previous one, at a third of the cost of its own cos
    and sin (they differ by 2e-13 at k = 10 over 6 s: the rounding of the argument 2π f t itself);
    any other line gets its own."""
    for j, fl in enumerate(lines_hz):
        c, s = rows[2 * j], rows[2 * j + 1]
        k = fl / lines_hz[0] if j > 0 and lines_hz[0] > 0 else 0.0
        if k >= 2 and abs(k - round(k)) < 1e-12 and abs(lines_hz[j - 1] - (round(k) - 1) * lines_hz[0]) < 1e-12 * fl:
            c1, s1, cp, sp = rows[0], rows[1], rows[2 * j - 2], rows[2 * j - 1]
            np.multiply(cp, c1, out=c)
            c -= sp * s1
            np.multiply(sp, c1, out=s)
            s += cp * s1
        else:
            np.cos(fl * w, out=c)
            np.sin(fl * w, out=s)


def fit_phase_delay(a: NDArray[np.float64], b: NDArray[np.float64], fs_hz: float, *, delay_s: float,
                    f0_hz: float, targets_hz: NDArray[np.float64], lines_hz: NDArray[np.float64],
                    max_dispersion: float = 0.3, knots_hz: NDArray[np.float64] | None = None,
                    count_lr: bool = True, line_phase_rad: NDArray[np.float64] | None = None) -> list[DelayFit | None]:
    """Phase delay of b on a at each target frequency from a through-the-origin fit of arg(X_b X_a*).

    b is aligned on a by the bulk delay and the first fast (5-smooth) length of their overlap is
    transformed. Per target f_k the bins from max(2 bins, 0.1 f0) to f_k + 0.75 f0 are used, less the
    bins within max(2.5 bins, 0.13 f0) of every line of ``lines_hz``. After the alignment
    the residual phase −2π f (τ(f) − lag) is fitted with τ(f) = a + b (f − f_c): a grid search
    (|b| (f_max − f_min) ≤ ``max_dispersion`` a: the phase and group velocities of a granular wave
    differ by 20 % at most, Forterre & Pouliquen 2003, fig. 8), then Gauss–Newton with the bins
    weighted by the inverse circular variance of their neighbours' residuals; the covariance is
    scaled by the Birge ratio when χ²/dof > 1. The same with a curvature term, and where both
    misfit (:data:`CURVED_MISFIT_SIGMA`) a linear spline with knots at the harmonics in the band;
    a model's change of the phase delay from the one it replaces is added to the error.

    Parameters
    ----------
    a, b : ndarray, shape (n,)
        δh of the upstream and downstream probe [m] (masked samples bridged).
    fs_hz : float
        Rate [Hz].
    delay_s : float, keyword-only
        Bulk delay of b on a [s] (the correlation peak).
    f0_hz : float, keyword-only
        Forcing frequency [Hz].
    targets_hz : ndarray, keyword-only
        Frequencies of the harmonics [Hz].
    lines_hz : ndarray, keyword-only
        Forced and mains lines to leave out [Hz].
    max_dispersion : float, keyword-only
        Largest relative change of τ over the fitted band.
    knots_hz : ndarray, keyword-only, optional
        Knots of the spline delay [Hz] (default ``targets_hz``; give every harmonic when fitting a
        part of the record at some of them, so that the part is fitted with the same model).
    count_lr : bool, keyword-only
        Whether to compute :attr:`DelayFit.count_lr` (for fits of :data:`MIN_FIT_QUALITY` or more).
    line_phase_rad : ndarray, keyword-only, optional
        Wrapped phase difference b − a of the forced line at each target [rad] (NaN where unknown):
        the counts :attr:`DelayFit.count_lr` compares are those the line allows.

    Returns
    -------
    list of DelayFit or None
        One per target; None where too few bins are usable.
    """
    return fit_phase_delay_parts([(a, b)], fs_hz, delay_s=delay_s, f0_hz=f0_hz, targets_hz=targets_hz,
                                 lines_hz=lines_hz, max_dispersion=max_dispersion, knots_hz=knots_hz,
                                 count_lr=count_lr, line_phase_rad=line_phase_rad)[0]


def fit_phase_delay_parts(parts: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]], fs_hz: float, *,
                          delay_s: float, f0_hz: float, targets_hz: NDArray[np.float64],
                          lines_hz: NDArray[np.float64], max_dispersion: float = 0.3,
                          knots_hz: NDArray[np.float64] | None = None, count_lr: bool = True,
                          line_phase_rad: NDArray[np.float64] | None = None) -> list[list[DelayFit | None]]:
    """:func:`fit_phase_delay` of each record pair (a, b) of ``parts`` (the halves of a record), the
    pairs of one length and bins fitted as one problem; one list per part."""
    def one_by_one() -> list[list[DelayFit | None]]:
        return [fit_phase_delay_parts([p], fs_hz, delay_s=delay_s, f0_hz=f0_hz, targets_hz=targets_hz,
                                      lines_hz=lines_hz, max_dispersion=max_dispersion, knots_hz=knots_hz,
                                      count_lr=count_lr, line_phase_rad=line_phase_rad)[0] for p in parts]

    if len({a.size for a, _ in parts}) > 1:
        return one_by_one()
    none: list[DelayFit | None] = [None] * len(targets_hz)
    size = parts[0][0].size
    lag = max(0, round(delay_s * fs_hz))
    if not lag < size // 2:
        return [list(none) for _ in parts]
    targets = np.asarray(targets_hz, dtype=np.float64)
    fhi = targets + 0.75 * f0_hz
    n = fast_length_below(size - lag)  # the overlap cut to a fast length (1.6 % shorter on average)
    f = np.fft.rfftfreq(n, 1.0 / fs_hz).astype(np.float64)
    lines = np.asarray(lines_hz, dtype=np.float64)
    keep = fit_bins(f, f0_hz=f0_hz, lines_hz=lines) & (f <= float(np.max(fhi)))
    if np.count_nonzero(keep) < MIN_FIT_BINS:
        return [list(none) for _ in parts]  # the overlap is too short to resolve the band between the lines
    S = [_residual_spectrum(a, b, fs_hz, lag, n, lines_hz=lines, f_hi=float(np.max(fhi))) for a, b in parts]
    # every target's bins are those of the widest band up to its own top
    idx = [np.flatnonzero(keep & (np.abs(s) > 0)) for s in S]
    if any(i.size != idx[0].size or np.any(i != idx[0]) for i in idx[1:]):  # a part with empty bins of its own
        return one_by_one()
    ff = f[idx[0]]
    ph = np.angle(np.stack([s[idx[0]] for s in S]))  # residual phase −2π f (τ − lag) after the alignment
    n_bins = np.searchsorted(ff, fhi, side="right")
    fitted = np.flatnonzero(n_bins >= MIN_FIT_BINS)
    out = [list(none) for _ in parts]
    if fitted.size:
        knots = np.unique(np.asarray(targets if knots_hz is None else knots_hz, dtype=np.float64))
        lines_rad = (np.full(targets.size, np.nan) if line_phase_rad is None
                     else np.asarray(line_phase_rad, dtype=np.float64))
        fits = _fit_targets(ff, ph, n_bins[fitted], targets[fitted], fhi[fitted], df=float(f[1] - f[0]),
                            tau0=lag / fs_hz, max_dispersion=max_dispersion, knots_hz=knots, count_lr=count_lr,
                            line_rad=lines_rad[fitted])
        for p, part in enumerate(fits):
            for i, d in zip(fitted, part, strict=True):
                out[p][i] = d
    return out


def fit_bins(f: NDArray[np.float64], *, f0_hz: float, lines_hz: NDArray[np.float64]) -> NDArray[np.bool_]:
    """The bins of ``f`` [Hz] a delay fit uses: from max(2 bins, 0.1 f0) up, less those within
    max(2.5 bins, 0.13 f0) of every line of ``lines_hz``."""
    df = float(f[1] - f[0])
    keep = f >= max(2 * df, 0.1 * f0_hz)
    for fl in lines_hz:
        keep &= np.abs(f - fl) > max(2.5 * df, 0.13 * f0_hz)
    return np.asarray(keep, dtype=np.bool_)


def _fit_targets(ff: NDArray[np.float64], ph: NDArray[np.float64], n_bins: NDArray[np.intp],
                 targets_hz: NDArray[np.float64], f_hi: NDArray[np.float64], *, df: float, tau0: float,
                 max_dispersion: float, knots_hz: NDArray[np.float64], count_lr: bool,
                 line_rad: NDArray[np.float64]) -> list[list[DelayFit]]:
    """:func:`fit_phase_delay` at each target of each part (residual phases ``ph``, a row per part), a
    target's band the first ``n_bins`` bins of ``ff``: grid search, Gauss–Newton (the straight and the
    curved delays of every target and part as one problem each), the phase delay and its 1σ."""
    parts, T = ph.shape[0], n_bins.size
    grid = [_grid_starts(ff[:n], ph[:, :n], df=df, f_hi=float(fh), tau0=tau0, max_dispersion=max_dispersion)
            for n, fh in zip(n_bins, f_hi, strict=True)]
    # the fits' rows: part p, target t at row p T + t
    rows_n, rows_fk = np.tile(n_bins, parts), np.tile(targets_hz, parts)
    rows_ph = np.repeat(ph, T, axis=0)
    fc = np.array([0.5 * float(ff[0] + ff[n - 1]) for n in rows_n])
    smax = np.tile([g[1] for g in grid], parts)
    x, xk = ff[None, :] - fc[:, None], rows_fk - fc  # f − f_c at the bins and at the targets
    ones = np.ones_like(x)
    lins = _gauss_newton(ff, rows_ph, rows_n, np.stack([ones, x], axis=2),
                         np.array([grid[t][0][p] for p in range(parts) for t in range(T)]),
                         fk=rows_fk, basis_at_target=np.column_stack([np.ones_like(xk), xk]))
    quads = _gauss_newton(ff, rows_ph, rows_n, np.stack([ones, x, x * x], axis=2),
                          np.column_stack([np.array([m.params for m in lins]), np.zeros(rows_n.size)]),
                          fk=rows_fk, basis_at_target=np.column_stack([np.ones_like(xk), xk, xk * xk]))
    models: list[_Model] = []
    errs: list[float] = []
    for i, (n, lin, quad) in enumerate(zip(rows_n, lins, quads, strict=True)):
        fk = float(rows_fk[i])
        # the curvature term's change of the phase delay is the linear model's error (strong dispersion);
        # when the linear model's misfit is many σ and the quadratic's is not, the quadratic one is taken
        # (the same for the spline after it)
        use = quad if lin.misfit_sigma > CURVED_MISFIT_SIGMA and _better(quad, lin) else lin
        err = math.hypot(max(lin.err_rad, quad.err_rad), lin.phase_rad - quad.phase_rad)
        if use.misfit_sigma > CURVED_MISFIT_SIGMA:
            # a long record resolves more of τ(f) than a parabola follows: a linear spline with a knot at
            # each harmonic inside the band; its change of the phase delay joins the error as the
            # curvature term's did
            kn, B = _spline_basis(ff[:n], knots_hz, df)
            if kn.size > 3 and kn[0] < fk < kn[-1]:
                (spline,) = _gauss_newton(ff[:n], rows_ph[i:i + 1, :n], np.array([n]), B[None],
                                          (lin.params[0] + lin.params[1] * (kn - fc[i]))[None], fk=np.array([fk]),
                                          basis_at_target=np.array([[np.interp(fk, kn, e) for e in np.eye(kn.size)]]))
                if _better(spline, use):
                    err = math.hypot(max(err, spline.err_rad), use.phase_rad - spline.phase_rad)
                    use = spline
        models.append(use)
        errs.append(err)
    phases = 2 * np.pi * rows_fk * tau0 + np.array([m.phase_rad for m in models])
    lr = np.full(rows_n.size, math.inf)
    check = np.flatnonzero([count_lr and m.quality >= MIN_FIT_QUALITY for m in models])
    if check.size:
        lr[check] = _count_lrs(ff, rows_ph[check], rows_n[check], fc[check], [lins[i] for i in check],
                               fk=rows_fk[check], tau0=tau0, phase_rad=phases[check], smax=smax[check],
                               line_rad=np.tile(line_rad, parts)[check], knots_hz=knots_hz, df=df)
    fits = [DelayFit(float(fk), float(phase), err, m.quality, m.misfit_rad, m.misfit_sigma, float(c))
            for fk, phase, err, m, c in zip(rows_fk, phases, errs, models, lr, strict=True)]
    return [fits[p * T:(p + 1) * T] for p in range(parts)]


def _grid_starts(ff: NDArray[np.float64], ph: NDArray[np.float64], *, df: float, f_hi: float, tau0: float,
                 max_dispersion: float) -> tuple[NDArray[np.float64], float]:
    """The straight delay's start (d, s) for one band of each part (a row of ``ph`` each),
    ph ≈ −2π f (d + s (f − f_c)) with d the residual delay [s] and s its slope [s/Hz], and the largest
    slope searched: for each of 25 slopes the score over the delays |d| < 0.5 s of an L-point grid an
    eighth of a cycle apart at f_hi (:func:`_grid_sums`, f = m Δf). Returns the starts (parts, 2) and
    that slope."""
    fc = 0.5 * float(ff[0] + ff[-1])
    span = float(ff[-1] - ff[0])
    m = np.rint(ff / df).astype(np.int64)
    L = 1 << math.ceil(math.log2(max(8.0 * f_hi / df, float(m[-1] + 1), 16.0)))
    ints = np.concatenate([np.arange(0, (L - 1) // 2 + 1), np.arange(-(L // 2), 0)])  # numpy.fft.fftfreq's order
    n_d = ints[np.abs(ints * (1.0 / (L * df))) < 0.5]
    smax = max_dispersion * max(tau0, 0.1 / f_hi) / max(span, 1e-9)
    slopes = np.linspace(-smax, smax, 25)
    parts = ph.shape[0]
    turn = 2 * np.pi * ff[None, :] * slopes[:, None] * (ff - fc)[None, :]
    U = np.exp(1j * (ph[:, None, :] + turn[None, :, :])).reshape(parts * slopes.size, ff.size)
    score = _grid_sums(U, m, L, n_d).real.reshape(parts, slopes.size * n_d.size)
    starts = np.empty((parts, 2))
    for p in range(parts):
        i_s, i_d = np.unravel_index(int(np.argmax(score[p])), (slopes.size, n_d.size))
        starts[p] = float(n_d[i_d] * (1.0 / (L * df))), float(slopes[i_s])
    return starts, smax


def _grid_sums(U: NDArray[np.complex128], m: NDArray[np.int64], L: int,
               n: NDArray[np.int64]) -> NDArray[np.complex128]:
    """Σ_b U_b e^{2πi m_b n / L} of each row of ``U`` at the grid points ``n`` (shape (rows, n.size)):
    the inverse L-point FFT where the points span most of the grid, else Bluestein's chirp z-transform
    over them alone, an FFT of the bins' and the points' span (a 60 s record's band: 1024 points for
    16384). The two agree to 1e-12 of the sum's scale."""
    lo, hi, M = int(n.min()), int(n.max()), int(m.max()) + 1
    K = hi - lo + 1
    Lc = 1 << math.ceil(math.log2(M + K - 1))
    if 4 * Lc >= L:
        full = np.zeros((U.shape[0], L), dtype=np.complex128)
        full[:, m] = U
        return np.asarray(np.fft.ifft(full, axis=1)[:, n % L] * L, dtype=np.complex128)

    def chirp(j: NDArray[np.int64]) -> NDArray[np.complex128]:  # e^{iπ j² / L}, the exponent reduced exactly
        return np.exp((1j * np.pi / L) * ((j * j) % (2 * L)))

    # m n = (m² + n² − (n − m)²) / 2: a convolution of U e^{iπ m²/L} with e^{−iπ j²/L}, j = n − m
    a = np.zeros((U.shape[0], Lc), dtype=np.complex128)
    a[:, m] = U * chirp(m)
    b = np.zeros(Lc, dtype=np.complex128)
    j = np.arange(lo - M + 1, hi + 1)
    b[: j.size] = np.conj(chirp(j))
    conv = np.fft.ifft(np.fft.fft(a, axis=1) * np.fft.fft(b), axis=1)
    k = n - lo + M - 1  # where each point's sum lies in the convolution
    return np.asarray(conv[:, k] * chirp(n), dtype=np.complex128)


def _count_lrs(ff: NDArray[np.float64], ph: NDArray[np.float64], n_bins: NDArray[np.intp], fc: NDArray[np.float64],
               lins: list[_Model], *, fk: NDArray[np.float64], tau0: float, phase_rad: NDArray[np.float64],
               smax: NDArray[np.float64], line_rad: NDArray[np.float64], knots_hz: NDArray[np.float64],
               df: float) -> NDArray[np.float64]:
    """:attr:`DelayFit.count_lr` of each target (its band the first ``n_bins`` bins of ``ff``, its residual
    phases a row of ``ph``, its straight fit ``lins``, its phase delay ``phase_rad`` and forced line
    ``line_rad``): a linear spline with knots at the band's ends, the harmonics inside it and the target,
    its value at the target held at each count the forced line allows (``line_rad`` plus whole cycles; about
    the reported ``phase_rad`` where the line is unknown): the one nearest ``phase_rad`` and one and two
    cycles above and below. The other knots are refitted for each, the bins at the straight fit's weights
    (divided by its χ²/dof when above 1), from the better of two starts (the straight fit moved by the same
    delay, and the straight delay through the held value whose slope fits best), each knot then moved to its
    best value within one of its cycles and half the bulk delay (:func:`_scan_knots`: the objective has a
    maximum near each of a knot's counts), then refined (:func:`_fixed_weight_fits`). ln P = Σ w
    cos(residual) less the bend penalty of :data:`MAX_DELAY_BEND`; returns each nearest count's 2 Δ ln P
    over the best of the others (−∞ where the band has no bins on one side of the target: nothing tells its
    counts apart).

    A straight delay cannot bend where a strongly dispersive τ(f) does; it then follows the wrapped
    phases with slips of whole cycles in the gaps around the lines, and its own error (0.04 cycles)
    hides that a bending delay fits a count two cycles away better. Holding the line's counts keeps
    a fit that is off the line by a fraction of a cycle from favouring its own value; the second
    start finds a count whose τ(f) bends away from the straight fit's; the bend penalty keeps the spline
    physical (a few bins between the lines would let a delay that bends by a whole cycle between two
    harmonics fit about as well as the true one).

    All targets' counts are refined as one problem, each padded to the widest band and the most knots
    with bins of no weight and knots that nothing moves (:func:`_fixed_weight_fits`)."""
    out = np.full(n_bins.size, -math.inf)
    probs = [(i, _count_problem(ff[:n], ph[i, :n], float(fc[i]), lins[i], fk=float(fk[i]), tau0=tau0,
                                phase_rad=float(phase_rad[i]), smax=float(smax[i]), line_rad=float(line_rad[i]),
                                knots_hz=knots_hz, df=df))
             for i, n in enumerate(n_bins) if ff[0] < fk[i] < ff[n - 1]]
    if not probs:
        return out
    c = len(HELD_COUNTS)
    F, nb = c * len(probs), max(int(n_bins[i]) for i, _ in probs)
    M, P = max(pr.J.shape[1] for _, pr in probs), max(pr.A.shape[0] for _, pr in probs)
    ph_h, w, J, A = np.zeros((F, nb)), np.zeros((F, nb)), np.zeros((F, nb, M)), np.zeros((F, P, M))
    a = np.full((F, P), -1.0)  # padded bounds that always hold
    starts, half_range = np.zeros((2, F, M)), np.zeros((F, M))
    for t, (_, pr) in enumerate(probs):
        rows = slice(c * t, c * (t + 1))
        n, m, pn = pr.ph_held.shape[1], pr.J.shape[1], pr.A.shape[0]
        ph_h[rows, :n], w[rows, :n], J[rows, :n, :m], A[rows, :pn, :m] = pr.ph_held, pr.w, pr.J, pr.A
        a[rows, :pn], starts[:, rows, :m], half_range[rows, :m] = pr.a_held, pr.starts, pr.half_range_s
    take = _objective(ph_h, J, starts[1], w, A=A, a=a) > _objective(ph_h, J, starts[0], w, A=A, a=a)
    q0 = _scan_knots(ph_h, J, np.where(take[:, None], starts[1], starts[0]), w, A=A, a=a, half_range_s=half_range,
                     group=c)
    _, lnp = _fixed_weight_fits(ph_h, J, q0, w, A=A, a=a)
    lnp = lnp.reshape(len(probs), c)
    out[[i for i, _ in probs]] = np.min(2.0 * (lnp[:, :1] - lnp[:, 1:]), axis=1)
    return out


HELD_COUNTS = np.array([0.0, 1.0, -1.0, 2.0, -2.0])
"""Counts the count check holds, in cycles from the nearest one (:func:`_count_lrs`)."""


class _CountProblem(NamedTuple):
    """One target's problem in :func:`_count_lrs`: the other knots' fit with the target's knot held
    at each count of :data:`HELD_COUNTS`."""

    ph_held: NDArray[np.float64]
    """Residual phases less the held knot's part, one row per count [rad]."""
    J: NDArray[np.float64]
    """−2π f times the other knots' hat functions at the bins."""
    A: NDArray[np.float64]
    """Bend bounds on the other knots (:func:`bend_rows`), in units of the bend's softness."""
    a_held: NDArray[np.float64]
    """The bounds' offsets with the held knot, one row per count."""
    starts: NDArray[np.float64]
    """The straight fit moved by the held delay, and the best straight delay through it (2, counts, knots)."""
    half_range_s: NDArray[np.float64]
    """Each other knot's scan range: ±1 cycle of its own frequency, at most ±half the bulk delay [s]."""
    w: NDArray[np.float64]
    """The bins' weights: the straight fit's, divided by its χ²/dof when above 1."""


def _count_problem(ff: NDArray[np.float64], ph: NDArray[np.float64], fc: float, lin: _Model, *, fk: float,
                   tau0: float, phase_rad: float, smax: float, line_rad: float, knots_hz: NDArray[np.float64],
                   df: float) -> _CountProblem:
    """The count check's problem at one target (:func:`_count_lrs`)."""
    kn, B = _spline_basis(ff, knots_hz, df, also_hz=fk)
    j = int(np.searchsorted(kn, fk))
    w = lin.weights / max(lin.chi2_red, 1.0)
    J = -2 * np.pi * ff[:, None] * B
    scale = MAX_DELAY_BEND_SOFTNESS * max(tau0, 0.1 / fk)
    A, a = bend_rows(kn, tau0, scale_s=1.0)
    p0 = lin.params[0] + lin.params[1] * (kn - fc)  # the straight fit at the knots
    d_lin = float(p0[j])  # its delay at the target, beyond the alignment
    if math.isfinite(line_rad):
        # the counts the line allows: its wrapped phase plus whole cycles, the one nearest the
        # reported phase delay first
        phase_rad = line_rad + 2 * np.pi * round((phase_rad - line_rad) / (2 * np.pi))
    held = phase_rad / (2 * np.pi * fk) - tau0 + HELD_COUNTS / fk
    others = np.arange(kn.size) != j
    # two starts per count, the better one refined: the straight fit moved by the same delay everywhere,
    # and the straight delay through the held value whose slope (within twice the grid search's)
    # fits best, for a count whose τ(f) bends away from the straight fit's: Σ w cos(ph + 2π f (d + s (f − f_k)))
    # for every held d and slope s as one product of the bins' phasors
    slopes = np.linspace(-2 * smax, 2 * smax, 49)
    lhs = w * np.exp(1j * (ph[None, :] + 2 * np.pi * ff[None, :] * held[:, None]))
    s_best = slopes[np.argmax((lhs @ np.exp((2j * np.pi) * (ff * (ff - fk))[:, None] * slopes[None, :])).real, axis=1)]
    moved = p0[others][None, :] + (held - d_lin)[:, None]
    straight = held[:, None] + s_best[:, None] * (kn[others] - fk)[None, :]
    return _CountProblem(ph[None, :] - held[:, None] * J[None, :, j], J[:, others], A[:, others] / scale,
                         (a[None, :] + held[:, None] * A[None, :, j]) / scale, np.stack([moved, straight]),
                         np.minimum(0.5 * max(tau0, 0.1 / fk), 1.0 / kn[others]), w)


def bend_rows(kn: NDArray[np.float64], tau0: float, *, scale_s: float) -> tuple[NDArray[np.float64],
                                                                           NDArray[np.float64]]:
    """Rows (A, a) of the bend bound |f τ'| ≤ :data:`MAX_DELAY_BEND` τ at the top of each segment of a
    linear spline with knots ``kn`` [Hz] (where f τ' is largest): A q + a ≤ 0 on the knots' delays q
    beyond the bulk delay ``tau0`` [s], one row per sign, in units of ``scale_s`` [s] (beyond 0 the
    penalty is ½ (A q + a)²)."""
    seg = np.arange(kn.size - 1)
    g = kn[1:] / (kn[1:] - kn[:-1])
    A = np.zeros((2 * seg.size, kn.size))
    for sign, rows in ((1.0, seg), (-1.0, seg + seg.size)):
        A[rows, seg], A[rows, seg + 1] = -sign * g, sign * g - MAX_DELAY_BEND
    a = np.full(2 * seg.size, -MAX_DELAY_BEND * tau0)
    return A / scale_s, a / scale_s


def _spline_basis(ff: NDArray[np.float64], knots_hz: NDArray[np.float64], df: float, *,
                  also_hz: float | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Knots [Hz] (the band's ends, the harmonics more than 2 bins inside it, and ``also_hz``) and the
    hat functions of a linear spline through them at the bins ``ff`` (shape (bins, knots))."""
    inner = knots_hz[(knots_hz > ff[0] + 2 * df) & (knots_hz < ff[-1] - 2 * df)]
    kn = np.unique(np.concatenate([[ff[0]], inner, [] if also_hz is None else [also_hz], [ff[-1]]]))
    i = np.clip(np.searchsorted(kn, ff, side="right") - 1, 0, kn.size - 2)  # the interval of each bin
    t = (ff - kn[i]) / (kn[i + 1] - kn[i])
    B = np.zeros((ff.size, kn.size))
    rows = np.arange(ff.size)
    B[rows, i] = 1.0 - t
    B[rows, i + 1] = t
    return kn, B


def _fixed_weight_fits(ph: NDArray[np.float64], J: NDArray[np.float64], q0: NDArray[np.float64],
                       w: NDArray[np.float64], *, A: NDArray[np.float64],
                       a: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """max over q of Σ w cos(ph_i − J q) − ½ Σ max(A q + a_i, 0)² for each row ph_i of ``ph`` (shape
    (fits, bins)) and a_i of ``a`` (shape (fits, penalties)), the weights fixed, from the rows of
    ``q0``: Newton steps with the gradient Σ w sin(residual) J, the curvature of the bins whose
    residual is within ±π/2 (the others', negative, left out: the step stays an ascent direction),
    halved while they do not increase the objective; a fit stops moving once converged. ``w`` is one
    weight per bin, or a row of them per fit; J (bins, params) and A (penalties, params) are shared,
    or one per fit (a leading axis of fits; a parameter that neither moves, padding, stays put).
    Returns the maximising q and the maxima (shapes (fits, params), (fits,))."""
    q = q0.astype(np.float64).copy()
    # the residuals, their cos and the penalties of each fit's current q, carried from its accepted trial
    best, res, cos, c = _evaluate(ph, J, q, w, A=A, a=a)
    moving = np.ones(q.shape[0], dtype=bool)
    m = q.shape[1]
    # N = Jᵀ diag(curv) J + Aᵀ diag(active) A as products with the rows' outer products J_b J_bᵀ
    JJ, AA = _outer_rows(J), _outer_rows(A)
    # parameters of a per-fit J and A that move nothing: unit curvature keeps N invertible, their step 0
    idle = (~(np.any(J != 0, axis=1) | np.any(A != 0, axis=1)))[:, :, None] * np.eye(m) if J.ndim == 3 else None
    for _ in range(12):
        i = np.flatnonzero(moving)
        wi, phi, ai, qi, ri, ci = (w if w.ndim == 1 else w[i]), ph[i], a[i], q[i], res[i], c[i]
        Ji, Ai, JJi, AAi = (J, A, JJ, AA) if J.ndim == 2 else (J[i], A[i], JJ[i], AA[i])
        curv = wi * np.maximum(cos[i], 0.05)  # a floor keeps N positive definite
        N = (_t_times(JJi, curv) + _t_times(AAi, (ci > 0).astype(np.float64))).reshape(i.size, m, m)
        if idle is not None:
            N += idle[i]
        step = _solve_each(N, _t_times(Ji, wi * np.sin(ri)) - _t_times(Ai, ci))
        for _halving in range(4):
            trial = qi + step
            value, r_t, cos_t, c_t = _evaluate(phi, Ji, trial, wi, A=Ai, a=ai)
            up = value >= best[i]
            if up.all():
                break
            step[~up] *= 0.5
        acc = i[up]
        q[acc], best[acc], res[acc], cos[acc], c[acc] = trial[up], value[up], r_t[up], cos_t[up], c_t[up]
        # converged when no bin moves by 0.01 rad (|J step|): ln P is then within about 1e-4 w per bin of
        # its maximum
        moving[i[~up | (np.max(np.abs(ri - r_t), axis=1) < 1e-2)]] = False
        if not moving.any():
            break
    return q, best


def _outer_rows(M: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each row's outer product M_r M_rᵀ, flattened: shape (rows, params²), or (fits, rows, params²)."""
    return (M[..., :, None] * M[..., None, :]).reshape(*M.shape[:-1], M.shape[-1] ** 2)


def _times(M: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """M q_i for each row q_i of ``q`` (fits, params): M shared (rows, params) or one per fit."""
    return q @ M.T if M.ndim == 2 else (M @ q[:, :, None])[:, :, 0]


def _t_times(M: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Mᵀ v_i for each row v_i of ``v`` (fits, rows): M shared (rows, params) or one per fit."""
    return v @ M if M.ndim == 2 else (v[:, None, :] @ M)[:, 0, :]


def _scan_knots(ph: NDArray[np.float64], J: NDArray[np.float64], q0: NDArray[np.float64], w: NDArray[np.float64], *,
                A: NDArray[np.float64], a: NDArray[np.float64], half_range_s: NDArray[np.float64],
                points: int = 13, sweeps: int = 2, group: int = 1) -> NDArray[np.float64]:
    """Starts for :func:`_fixed_weight_fits`: each knot of each fit in turn moved to the best of
    ``points`` values within ±``half_range_s`` [s] of its own (one per knot, or a row per fit; 0: not
    scanned), ``sweeps`` times over the knots. A knot at f_i scanned over ±1/f_i reaches the maxima of
    the objective at its neighbouring counts, which Newton steps from one start do not: on synthetic
    bands with 0.3–0.9 rad of phase noise per bin, the refined result matched a derivative-free
    optimum in 72 of 72 cases with the scan, in 40 without it. With one J per fit, consecutive
    blocks of ``group`` fits share J, A and the ranges (the held counts of one harmonic)."""
    q = q0.astype(np.float64).copy()
    fits, m = q.shape
    grid = np.linspace(-1.0, 1.0, points)
    half = np.broadcast_to(half_range_s, (fits, m))
    if J.ndim == 3:  # one J per fit: all points of all fits as one problem, on the bins knot k moves in any
        G = fits // group
        Jg, hg = J[::group], half[::group]
        moved = np.any(Jg != 0, axis=0)
        for k in np.tile(np.flatnonzero(np.any(half > 0, axis=0)), sweeps):
            nz = np.flatnonzero(moved[:, k])
            band = slice(int(nz[0]), int(nz[-1]) + 1) if nz.size else slice(0, 0)
            # Σ w cos(r − δ_p), r the residual at q and δ_p knot k's move times its column:
            # Σ (w cos r) cos δ_p + (w sin r) sin δ_p, the moves' cos and sin shared by a block
            r = ph[:, band] - _times(J[:, band], q)
            delta = grid[None, :, None] * hg[:, k, None, None] * Jg[:, None, band, k]  # (blocks, points, bins)
            wc, ws = (w[:, band] * np.cos(r)).reshape(G, group, -1), (w[:, band] * np.sin(r)).reshape(G, group, -1)
            fit = (wc @ np.swapaxes(np.cos(delta), 1, 2) + ws @ np.swapaxes(np.sin(delta), 1, 2)).reshape(fits, points)
            Q = np.repeat(q[:, None, :], points, axis=1)
            Q[:, :, k] += grid[None, :] * half[:, k, None]
            c = np.maximum(Q @ np.swapaxes(A, 1, 2) + a[:, None, :], 0.0)
            q[:, k] = Q[np.arange(fits), np.argmax(fit - 0.5 * np.sum(c * c, axis=2), axis=1), k]
        return q
    rows = np.repeat(np.arange(fits), points)
    for k in np.tile(np.flatnonzero(np.any(half > 0, axis=0)), sweeps):
        Q = np.repeat(q, points, axis=0)
        Q[:, k] += (grid[None, :] * half[:, k, None]).ravel()
        near = np.flatnonzero(J[:, k])  # the bins knot k moves; the others add the same to every value
        value = _objective(ph[rows][:, near], J[near], Q, w[near], A=A, a=a[rows]).reshape(fits, points)
        q[:, k] = Q.reshape(fits, points, m)[np.arange(fits), np.argmax(value, axis=1), k]
    return q


def _objective(ph: NDArray[np.float64], J: NDArray[np.float64], q: NDArray[np.float64], w: NDArray[np.float64], *,
               A: NDArray[np.float64], a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Σ w cos(ph_i − J q_i) − ½ Σ max(A q_i + a_i, 0)² of each row i (the objective of :func:`_fixed_weight_fits`)."""
    return _evaluate(ph, J, q, w, A=A, a=a)[0]


def _evaluate(ph: NDArray[np.float64], J: NDArray[np.float64], q: NDArray[np.float64], w: NDArray[np.float64], *,
              A: NDArray[np.float64], a: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """:func:`_objective` of each row, with the residuals ph_i − J q_i, their cos and the penalties
    max(A q_i + a_i, 0)."""
    c = np.maximum(_times(A, q) + a, 0.0)
    res = ph - _times(J, q)
    cos = np.cos(res)
    fit = cos @ w if w.ndim == 1 else np.einsum("fb,fb->f", cos, w)
    return np.asarray(fit - 0.5 * np.einsum("fs,fs->f", c, c), dtype=np.float64), res, cos, c


def _solve_each(N: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """N_i x_i = rhs_i for a stack of small symmetric N (shapes (fits, k, k), (fits, k))."""
    try:
        return np.asarray(np.linalg.solve(N, rhs[..., None])[..., 0], dtype=np.float64)
    except np.linalg.LinAlgError:
        return np.stack([_solve(n, r) for n, r in zip(N, rhs, strict=True)])


def _better(curved: _Model, straight: _Model) -> bool:
    """Whether ``curved`` follows the data where ``straight`` misfits: within
    :data:`CURVED_MISFIT_SIGMA`, or with half its misfit."""
    return curved.misfit_sigma <= CURVED_MISFIT_SIGMA or curved.misfit_sigma < straight.misfit_sigma / 2


def _gauss_newton(ff: NDArray[np.float64], ph: NDArray[np.float64], n_bins: NDArray[np.intp],
                  basis: NDArray[np.float64], p0: NDArray[np.float64], *, fk: NDArray[np.float64],
                  basis_at_target: NDArray[np.float64]) -> list[_Model]:
    """Fits i = 0 … K − 1 of the residual phase ph_i ≈ −2π f Σ_j p_j B_ij(f) (a row of ``ph`` each) on the
    first ``n_bins[i]`` bins (``basis`` B, shape (K, bins, params), and at the targets ``fk``), the
    bins weighted by the inverse circular variance of their neighbours' residuals, the covariance
    scaled by the Birge ratio when χ²/dof > 1; solved together, each fit stopping once converged."""
    K, nb, P = basis.shape
    inband = np.arange(nb)[None, :] < n_bins[:, None]
    J = (-2 * np.pi * ff)[None, :, None] * basis * inband[:, :, None]  # no rows beyond a fit's band
    halves = [max(1, min(8, (int(n) - 1) // 4)) for n in n_bins]
    kerns = [np.full(2 * h + 1, 1.0 / (2 * h + 1)) for h in halves]
    p = p0.astype(np.float64).copy()
    w, N = np.zeros((K, nb)), np.zeros((K, P, P))
    act = np.arange(K)
    for _ in range(5):
        Ja = J[act]
        e = np.exp(1j * (ph[act] - (Ja @ p[act][:, :, None])[:, :, 0]))
        R = np.ones((act.size, nb))
        for r, fit in enumerate(act.tolist()):
            R[r, : n_bins[fit]] = np.abs(np.convolve(e[r, : n_bins[fit]], kerns[fit], mode="same"))
        R = np.minimum(np.maximum(R, 1e-3), 0.999)
        wa = inband[act] / np.minimum(np.maximum(-2.0 * np.log(R), 1e-4), 10.0)
        Jw = Ja * wa[:, :, None]
        Na = np.swapaxes(Ja, 1, 2) @ Jw
        step = _solve_each(Na, (np.angle(e)[:, None, :] @ Jw)[:, 0, :])  # the weighted normal equations
        p[act] += step
        w[act], N[act] = wa, Na
        # converged: no bin's phase moves by 1e-3 rad (1.6e-4 cycle)
        act = act[np.abs(Ja @ step[:, :, None])[:, :, 0].max(axis=1) >= 1e-3]
        if not act.size:
            break
    e = np.exp(1j * (ph - (J @ p[:, :, None])[:, :, 0]))
    res = np.angle(e) * inband
    chi2 = np.sum(w * res**2, axis=1) / np.maximum(n_bins - P, 1)
    g = 2 * np.pi * fk[:, None] * basis_at_target
    # gᵀ (Jᵀ W J)⁻¹ g: the weights as absolute inverse variances
    var = np.einsum("ip,ip->i", g, _solve_each(N, g)) * np.maximum(chi2, 1.0)
    quality = np.sum(np.cos(res) * inband, axis=1) / n_bins
    out = []
    for i, n in enumerate(n_bins.tolist()):
        misfit, misfit_sigma = window_misfit(e[i, :n], halves[i])
        out.append(_Model(float(g[i] @ p[i]), math.sqrt(max(float(var[i]), 0.0)), float(quality[i]), misfit,
                          misfit_sigma, p[i], w[i, :n], float(chi2[i])))
    return out


def window_misfit(e: NDArray[np.complex128], half: int) -> tuple[float, float]:
    """Largest |phase| [rad] of the residuals e = exp(i res) averaged over ±``half`` neighbouring bins
    where that mean's length is 0.5 or more (coherent), and the same in units of each window's own 1σ
    (the circular spread of its mean, √(−2 ln R)/√n); π and ∞ when no window is coherent."""
    kern = np.full(2 * half + 1, 1.0 / (2 * half + 1))
    z = np.convolve(e, kern, mode="same")
    az = np.abs(z)
    coherent = az >= 0.5
    if not coherent.any():
        return math.pi, math.inf
    off = np.abs(np.angle(z[coherent]))
    spread = np.sqrt(-2.0 * np.log(np.minimum(az[coherent], 0.999999))) / math.sqrt(kern.size)
    return float(off.max()), float((off / spread).max())


def _solve(N: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """N x = rhs for a small symmetric N; least squares when N is singular (too few bins for a curvature)."""
    try:
        return np.asarray(np.linalg.solve(N, rhs), dtype=np.float64)
    except np.linalg.LinAlgError:
        return np.asarray(np.linalg.lstsq(N, rhs, rcond=None)[0], dtype=np.float64)
