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
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from granchute import fft as _fft
from granchute.fft import fast_length_below
from granchute.signal import _tukey

__all__ = ["DelayFit", "fit_phase_delay"]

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
    w = (2 * np.pi / fs_hz) * np.arange(n, dtype=np.float64)
    fitted = lines_hz[lines_hz <= f_hi + 2.0]
    At = np.empty((3 + 2 * fitted.size, n))  # the design's columns as rows: contiguous to fill and to multiply
    At[0] = 1.0
    At[1] = np.linspace(-1.0, 1.0, n)
    np.multiply(At[1], At[1], out=At[2])
    _fill_line_rows(At[3:], w, fitted)
    ab = np.stack([a[:n], b[lag:lag + n]])
    # normal equations: a few well-conditioned columns (trend on [-1, 1], lines at least a bin apart)
    r = ab - np.linalg.lstsq(At @ At.T, At @ ab.T, rcond=None)[0].T @ At
    return np.asarray(_fft.rfft(r * _tukey(n, 0.1), recurring=False), dtype=np.complex128)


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
    lag = max(0, round(delay_s * fs_hz))
    if not lag < a.size // 2:
        return [None] * len(targets_hz)
    f_hi_all = float(np.max(targets_hz)) + 0.75 * f0_hz
    n = fast_length_below(a.size - lag)  # the overlap cut to a fast length (1.6 % shorter on average)
    f = np.fft.rfftfreq(n, 1.0 / fs_hz).astype(np.float64)
    keep = fit_bins(f, f0_hz=f0_hz, lines_hz=lines_hz)
    if np.count_nonzero(keep & (f <= f_hi_all)) < MIN_FIT_BINS:
        return [None] * len(targets_hz)  # the overlap is too short to resolve the band between the lines
    S = _residual_spectrum(a, b, fs_hz, lag, n, lines_hz=np.asarray(lines_hz, dtype=np.float64), f_hi=f_hi_all)
    tau0 = lag / fs_hz
    knots = np.unique(np.asarray(targets_hz if knots_hz is None else knots_hz, dtype=np.float64))
    lines_rad = np.full(len(targets_hz), np.nan) if line_phase_rad is None else np.asarray(line_phase_rad, dtype=float)
    return [_fit_one(f, S, keep, fk=float(fk), f_hi=float(fk) + 0.75 * f0_hz, tau0=tau0, max_dispersion=max_dispersion,
                     knots_hz=knots, count_lr=count_lr, line_rad=float(lr))
            for fk, lr in zip(targets_hz, lines_rad, strict=True)]


def fit_bins(f: NDArray[np.float64], *, f0_hz: float, lines_hz: NDArray[np.float64]) -> NDArray[np.bool_]:
    """The bins of ``f`` [Hz] a delay fit uses: from max(2 bins, 0.1 f0) up, less those within
    max(2.5 bins, 0.13 f0) of every line of ``lines_hz``."""
    df = float(f[1] - f[0])
    keep = f >= max(2 * df, 0.1 * f0_hz)
    for fl in lines_hz:
        keep &= np.abs(f - fl) > max(2.5 * df, 0.13 * f0_hz)
    return np.asarray(keep, dtype=np.bool_)


def _fit_one(f: NDArray[np.float64], S: NDArray[np.complex128], keep: NDArray[np.bool_], *, fk: float, f_hi: float,
             tau0: float, max_dispersion: float, knots_hz: NDArray[np.float64], count_lr: bool,
             line_rad: float) -> DelayFit | None:
    """:func:`fit_phase_delay` at one target: grid search, Gauss–Newton, the phase delay and its 1σ."""
    idx = np.flatnonzero(keep & (f <= f_hi) & (np.abs(S) > 0))
    if idx.size < MIN_FIT_BINS:
        return None
    ff = f[idx]
    ph = np.angle(S[idx])     # residual phase −2π f (τ − lag) after the alignment
    fc = 0.5 * float(ff[0] + ff[-1])
    span = float(ff[-1] - ff[0])
    # residual delay d: ph ≈ −2π f (d + s (f − f_c)); for each slope s the score over a grid of d
    # an eighth of a cycle apart at f_hi is one inverse FFT over the bins (f = m Δf)
    df = float(f[1] - f[0])
    m = np.rint(ff / df).astype(np.int64)
    L = 1 << math.ceil(math.log2(max(8.0 * f_hi / df, float(m[-1] + 1), 16.0)))
    d_grid = np.fft.fftfreq(L, df)
    inside = np.abs(d_grid) < 0.5
    smax = max_dispersion * max(tau0, 0.1 / f_hi) / max(span, 1e-9)
    slopes = np.linspace(-smax, smax, 25)
    U = np.zeros((slopes.size, L), dtype=np.complex128)
    U[:, m] = np.exp(1j * (ph[None, :] + 2 * np.pi * ff[None, :] * slopes[:, None] * (ff - fc)[None, :]))
    score = np.where(inside[None, :], np.fft.ifft(U, axis=1).real * (L / ff.size), -2.0)
    i_s, i_d = np.unravel_index(int(np.argmax(score)), score.shape)
    lin = _gauss_newton(ff, ph, np.column_stack([np.ones_like(ff), ff - fc]),
                        np.array([float(d_grid[i_d]), float(slopes[i_s])]), fk=fk,
                        basis_at_target=np.array([1.0, fk - fc]))
    quad = _gauss_newton(ff, ph, np.column_stack([np.ones_like(ff), ff - fc, (ff - fc) ** 2]),
                         np.append(lin.params, 0.0), fk=fk, basis_at_target=np.array([1.0, fk - fc, (fk - fc) ** 2]))
    # the curvature term's change of the phase delay is the linear model's error (strong dispersion);
    # when the linear model's misfit is many σ and the quadratic's is not, the quadratic one is taken
    # (the same for the spline after it)
    use = quad if lin.misfit_sigma > CURVED_MISFIT_SIGMA and _better(quad, lin) else lin
    err = math.hypot(max(lin.err_rad, quad.err_rad), lin.phase_rad - quad.phase_rad)
    if use.misfit_sigma > CURVED_MISFIT_SIGMA:
        # a long record resolves more of τ(f) than a parabola follows: a linear spline with a knot at
        # each harmonic inside the band; its change of the phase delay joins the error as the
        # curvature term's did
        kn, B = _spline_basis(ff, knots_hz, df)
        if kn.size > 3 and kn[0] < fk < kn[-1]:
            spline = _gauss_newton(ff, ph, B, lin.params[0] + lin.params[1] * (kn - fc), fk=fk,
                                   basis_at_target=np.array([np.interp(fk, kn, e) for e in np.eye(kn.size)]))
            if _better(spline, use):
                err = math.hypot(max(err, spline.err_rad), use.phase_rad - spline.phase_rad)
                use = spline
    phase = 2 * np.pi * fk * tau0 + use.phase_rad
    lr = (_count_lr(ff, ph, fc, lin, fk=fk, tau0=tau0, phase_rad=phase, smax=smax, line_rad=line_rad,
                    knots_hz=knots_hz, df=df)
          if count_lr and use.quality >= MIN_FIT_QUALITY else math.inf)
    return DelayFit(float(fk), float(phase), float(err), use.quality, use.misfit_rad, use.misfit_sigma, lr)


def _count_lr(ff: NDArray[np.float64], ph: NDArray[np.float64], fc: float, lin: _Model, *, fk: float, tau0: float,
              phase_rad: float, smax: float, line_rad: float, knots_hz: NDArray[np.float64], df: float) -> float:
    """:attr:`DelayFit.count_lr`: a linear spline with knots at the band's ends, the harmonics inside it
    and the target, its value at the target held at each count the forced line allows (``line_rad``
    plus whole cycles; about the reported ``phase_rad`` where the line is unknown): the one nearest
    ``phase_rad`` and one and two cycles above and below. The other knots are refitted for each,
    the bins at the straight fit's weights (divided by its χ²/dof when above 1), from the better of
    two starts (the straight fit moved by the same delay, and the straight delay through the held
    value whose slope fits best), each knot then moved to its best value within one of its cycles
    and half the bulk delay (:func:`_scan_knots`: the objective has a maximum near each of a knot's
    counts), then refined (:func:`_fixed_weight_fits`). ln P = Σ w cos(residual) less the bend
    penalty of :data:`MAX_DELAY_BEND`; returns the nearest count's 2 Δ ln P over the best of the
    others.

    A straight delay cannot bend where a strongly dispersive τ(f) does; it then follows the wrapped
    phases with slips of whole cycles in the gaps around the lines, and its own error (0.04 cycles)
    hides that a bending delay fits a count two cycles away better. Holding the line's counts keeps
    a fit that is off the line by a fraction of a cycle from favouring its own value; the second
    start finds a count whose τ(f) bends away from the straight fit's; the bend penalty keeps the spline
    physical (a few bins between the lines would let a delay that bends by a whole cycle between two
    harmonics fit about as well as the true one)."""
    if not ff[0] < fk < ff[-1]:
        return -math.inf  # no bins on one side of the target: nothing tells its counts apart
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
    held = phase_rad / (2 * np.pi * fk) - tau0 + np.array([0.0, 1.0, -1.0, 2.0, -2.0]) / fk
    others = np.arange(kn.size) != j
    Ao, a_held = A[:, others] / scale, (a[None, :] + held[:, None] * A[None, :, j]) / scale
    ph_held = ph[None, :] - held[:, None] * J[None, :, j]
    # two starts per count, the better one refined: the straight fit moved by the same delay everywhere,
    # and the straight delay through the held value whose slope (within twice the grid search's)
    # fits best, for a count whose τ(f) bends away from the straight fit's
    slopes = np.linspace(-2 * smax, 2 * smax, 49)
    arg = ph + 2 * np.pi * ff * (held[:, None, None] + slopes[None, :, None] * (ff - fk))
    s_best = slopes[np.argmax(np.sum(w * np.cos(arg), axis=2), axis=1)]
    moved = p0[others][None, :] + (held - d_lin)[:, None]
    straight = held[:, None] + s_best[:, None] * (kn[others] - fk)[None, :]
    Jo = J[:, others]
    take = _objective(ph_held, Jo, straight, w, A=Ao, a=a_held) > _objective(ph_held, Jo, moved, w, A=Ao, a=a_held)
    # every knot scanned over ±1 cycle of its own frequency, at most ±half the bulk delay
    q0 = _scan_knots(ph_held, Jo, np.where(take[:, None], straight, moved), w, A=Ao, a=a_held,
                     half_range_s=np.minimum(0.5 * max(tau0, 0.1 / fk), 1.0 / kn[others]))
    _, lnp = _fixed_weight_fits(ph_held, Jo, q0, w, A=Ao, a=a_held)
    best, alt = lnp[0], lnp[1:]
    return float(np.min(2.0 * (best - alt)))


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
    weight per bin, or a row of them per fit. Returns the maximising q and the maxima (shapes
    (fits, params), (fits,))."""
    q = q0.astype(np.float64).copy()
    best = _objective(ph, J, q, w, A=A, a=a)
    moving = np.ones(q.shape[0], dtype=bool)
    for _ in range(12):
        i = np.flatnonzero(moving)
        wi, phi, ai, qi = (w if w.ndim == 1 else w[i]), ph[i], a[i], q[i]
        res = phi - qi @ J.T
        c = np.maximum(qi @ A.T + ai, 0.0)  # the penalties beyond their bound
        curv = wi * np.maximum(np.cos(res), 0.05)  # a floor keeps N positive definite
        N = (J.T[None] * curv[:, None, :]) @ J + (A.T[None] * (c > 0)[:, None, :]) @ A
        step = _solve_each(N, (wi * np.sin(res)) @ J - c @ A)
        for _halving in range(4):
            trial = qi + step
            value = _objective(phi, J, trial, wi, A=A, a=ai)
            up = value >= best[i]
            if up.all():
                break
            step[~up] *= 0.5
        q[i[up]], best[i[up]] = trial[up], value[up]
        # converged when no bin moves by 0.01 rad: ln P is then within about 1e-4 w per bin of its maximum
        moving[i[~up | (np.max(np.abs(step @ J.T), axis=1) < 1e-2)]] = False
        if not moving.any():
            break
    return q, best


def _scan_knots(ph: NDArray[np.float64], J: NDArray[np.float64], q0: NDArray[np.float64], w: NDArray[np.float64], *,
                A: NDArray[np.float64], a: NDArray[np.float64], half_range_s: NDArray[np.float64],
                points: int = 13, sweeps: int = 2) -> NDArray[np.float64]:
    """Starts for :func:`_fixed_weight_fits`: each knot of each fit in turn moved to the best of
    ``points`` values within ±``half_range_s`` [s] of its own, ``sweeps`` times over the knots. A knot
    at f_i scanned over ±1/f_i reaches the maxima of the objective at its neighbouring counts, which
    Newton steps from one start do not: on synthetic bands with 0.3–0.9 rad of phase noise per bin,
    the refined result matched a derivative-free optimum in 72 of 72 cases with the scan, in 40
    without it."""
    q = q0.astype(np.float64).copy()
    fits, m = q.shape
    grid = np.linspace(-1.0, 1.0, points)
    rows = np.repeat(np.arange(fits), points)
    for k in np.tile(np.flatnonzero(half_range_s > 0), sweeps):
        Q = np.repeat(q, points, axis=0)
        Q[:, k] += np.tile(grid * half_range_s[k], fits)
        near = np.flatnonzero(J[:, k])  # the bins knot k moves; the others add the same to every value
        value = _objective(ph[rows][:, near], J[near], Q, w[near], A=A, a=a[rows]).reshape(fits, points)
        q[:, k] = Q.reshape(fits, points, m)[np.arange(fits), np.argmax(value, axis=1), k]
    return q


def _objective(ph: NDArray[np.float64], J: NDArray[np.float64], q: NDArray[np.float64], w: NDArray[np.float64], *,
               A: NDArray[np.float64], a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Σ w cos(ph_i − J q_i) − ½ Σ max(A q_i + a_i, 0)² of each row i (the objective of :func:`_fixed_weight_fits`)."""
    c = np.maximum(q @ A.T + a, 0.0)
    cos = np.cos(ph - q @ J.T)
    fit = cos @ w if w.ndim == 1 else np.einsum("fb,fb->f", cos, w)
    return np.asarray(fit - 0.5 * np.einsum("fs,fs->f", c, c), dtype=np.float64)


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


def _gauss_newton(ff: NDArray[np.float64], ph: NDArray[np.float64], basis: NDArray[np.float64],
                  p0: NDArray[np.float64], *, fk: float, basis_at_target: NDArray[np.float64]) -> _Model:
    """The fit of the residual phase ph ≈ −2π f Σ_j p_j B_j(f) (``basis`` B at the bins, and at target fk),
    bins weighted by the inverse circular variance of their neighbours' residuals, the covariance
    scaled by the Birge ratio when χ²/dof > 1."""
    p = p0.astype(np.float64).copy()
    J = -2 * np.pi * ff[:, None] * basis
    half = max(1, min(8, (ff.size - 1) // 4))
    kern = np.full(2 * half + 1, 1.0 / (2 * half + 1))
    for _ in range(5):
        e = np.exp(1j * (ph - J @ p))
        R = np.minimum(np.maximum(np.abs(np.convolve(e, kern, mode="same")), 1e-3), 0.999)
        w = 1.0 / np.minimum(np.maximum(-2.0 * np.log(R), 1e-4), 10.0)
        Jw = J * w[:, None]
        step = _solve(J.T @ Jw, np.angle(e) @ Jw)  # the weighted normal equations
        p += step
        if np.abs(J @ step).max() < 1e-3:  # converged: no bin's phase moves by 1e-3 rad (1.6e-4 cycle)
            break
    e = np.exp(1j * (ph - J @ p))
    res = np.angle(e)
    chi2 = float(np.sum(w * res**2)) / max(ff.size - p.size, 1)
    g = 2 * np.pi * fk * basis_at_target
    # gᵀ (Jᵀ W J)⁻¹ g: the weights as absolute inverse variances
    var = float(g @ _solve(J.T @ (J * w[:, None]), g)) * max(chi2, 1.0)
    misfit, misfit_sigma = window_misfit(e, half)
    return _Model(float(g @ p), math.sqrt(max(var, 0.0)), float(np.mean(np.cos(res))), misfit, misfit_sigma, p, w,
                  chi2)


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
