"""Phase delay from a magnitude-weighted fit of the whole record's cross-spectrum (docs/cycles.md).

The fit of :func:`granchute.dispersion._delay_fit.fit_phase_delay` weighs each bin by how well its
neighbours' phases follow the model: it needs most bins of its band coherent. Where content that
does not travel with the flow (a common lamp drift, detector noise) holds a good part of the bins,
their phases still carry information in proportion to their magnitude: for jointly Gaussian
records the phase of one bin's cross-spectrum S = X_b X_a*, given its magnitude, is von Mises about
arg γ with concentration κ |S|, κ = 2 |γ| / (P_a P_b − |γ|²) (γ the cross-spectral density, P_a, P_b
the auto-spectra). :func:`fit_coherent_delay` maximises that likelihood, Σ κ_j |S_j| cos(arg S_j − ψ_j),

- over the whole record, not the overlap aligned on the bulk delay τ₀ (every sample counts; the
  coherent fraction of a record delayed by τ₀ is at most 1 − τ₀/T), its spectrum turned by τ₀;
- over the whole band, from 0.1 f0 to 1.5 times the top harmonic: the higher bins hold the delay
  at the lower harmonics once the lower bins are noisy;
- after taking out the expected cross-power of the content common to the probes at zero delay
  (the lamp), measured above the flow's band;
- with τ(f) a linear spline with knots at 0 Hz, the harmonics and the band's top, κ estimated along
  the model (the coherent cross-power smoothed over ±0.75 Hz), under a soft prior on each
  segment's bend and the count check's bound on it.

A count is given only when the data single it out: the forced line's counts at a harmonic are
compared with the spline held at each (at the best solution's weights) and with every other
solution found with another count (each at its own weights: weights estimated along one model
favour it), the even and the odd bins alone must give the same count, and no harmonic's forced
line may lie more than 2.5σ off the fitted delay. The error comes from the expected information
Σ κ|S| A(κ|S|) (A = I₁/I₀), widened by the residuals' dispersion where that exceeds the von Mises
expectation.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from granchute.dispersion._delay_fit import (
    HELD_COUNTS,
    MAX_DELAY_BEND,
    MAX_DELAY_BEND_SOFTNESS,
    MIN_FIT_BINS,
    DelayFit,
    _fixed_weight_fits,
    _objective,
    _scan_knots,
    _solve,
    bend_rows,
    fit_bins,
    residual_transforms,
    window_misfit,
)
from granchute.fft import fast_length_below

__all__ = ["MAX_COHERENT_FIT_ERR_RAD", "MIN_COHERENT_SIGNIFICANCE", "fit_coherent_delay"]

SMOOTHING_HZ = 0.75
"""Half-width [Hz] (at least 4 bins) over which the auto-spectra and the coherent cross-power that
set each bin's concentration κ are averaged."""

LAMP_BAND_HZ = (35.0, 1500.0)
"""Band [Hz] (above three times the fitted band's top) where the common zero-delay cross-power is
measured: granular flows carry no content there (their waves are damped far below it)."""

BAND_TOP = 1.5
"""Top of the fitted band, in units of the top target (plus 0.75 f0): the broadband noise above the
top harmonic holds the spline's last segment."""

LINE_MISS = 2.5
"""Largest distance [its 1σ] of the fit's phase delay at a harmonic from the nearest phase its forced
line allows; beyond it at any harmonic, none of the fit's counts is used."""

SOFT_BEND = 1.5
"""Soft prior on each segment's bend, in units of the count check's bound
(:data:`granchute.dispersion._delay_fit.MAX_DELAY_BEND`): ½ (f τ'/(SOFT_BEND MAX_DELAY_BEND τ₀))²."""

MIN_COHERENT_SIGNIFICANCE = 6.5
"""Matched sum [its standard deviation for independent probe noises] below which the fit gives no
count: the same fit of records whose downstream probe is reversed in time (no content travels
between them) exceeds 6.5 in 3 % of 408 of them, 7.2 at most."""

START_MARGIN = 2.5
"""The fit is not run when no straight start's matched sum reaches :data:`MIN_COHERENT_SIGNIFICANCE`
less this: of 1386 fits (8 reseeded corpus sets, each record and its downstream probe reversed in
time), the 186 whose best start stood below 4.0 ended at 6.41 at most (the continuation added up to
3.45 there); a fit not run leaves its counts unresolved, never wrong."""

MAX_COHERENT_FIT_ERR_RAD = math.pi / 4
"""Largest 1σ [rad] of the fit at a harmonic that gives a count (an eighth of a cycle)."""

MAX_COHERENCE = 0.999
"""Cap of the estimated coherence |γ| / √(P_a P_b) (keeps κ finite)."""


class _Band(NamedTuple):
    """The bins of one fit: frequency [Hz], phase of the turned cross-spectrum [rad], its magnitude,
    the smoothed auto-spectra, the smoothing half-width [bins] and the coherence cap."""

    f: NDArray[np.float64]
    ph: NDArray[np.float64]
    mag: NDArray[np.float64]
    pa: NDArray[np.float64]
    pb: NDArray[np.float64]
    half: int
    cap: float

    def every_other(self, parity: int) -> _Band:
        """Every other bin from ``parity`` (a nearly independent half of the data), smoothed over the
        same width in Hz."""
        c = slice(parity, None, 2)
        return _Band(self.f[c], self.ph[c], self.mag[c], self.pa[c], self.pb[c], max(2, self.half // 2), self.cap)


class _Solution(NamedTuple):
    """The best τ(f) found: knot delays beyond the bulk delay [s], the bins' weights along it, and its
    log-likelihood (less the priors)."""

    q: NDArray[np.float64]
    w: NDArray[np.float64]
    value: float


def fit_coherent_delay(a: NDArray[np.float64], b: NDArray[np.float64], fs_hz: float, *, delay_s: float,
                       f0_hz: float, targets_hz: NDArray[np.float64], lines_hz: NDArray[np.float64],
                       max_dispersion: float = 0.3, knots_hz: NDArray[np.float64] | None = None,
                       line_phase_rad: NDArray[np.float64] | None = None,
                       min_count_lr: float = 4.0) -> list[DelayFit | None]:
    """Phase delay of b on a at each target frequency from a magnitude-weighted fit of the whole record.

    The band runs from max(2 bins, 0.1 f0) to :data:`BAND_TOP` times the top target + 0.75 f0, less
    the bins within max(2.5 bins, 0.13 f0) of every line. τ(f) is a linear spline with knots at
    0 Hz, at the targets and at the band's top, started from the best straight delays of grid
    searches on the lowest segment and on the whole band and fitted by a continuation (the band
    widened knot by knot), under a soft prior on each segment's bend (:data:`SOFT_BEND`) and the
    count check's bound on it. The same fit on the even and on the odd bins must give the count the
    whole band gives at a target, or its :attr:`DelayFit.count_lr` is −∞.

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
        Largest relative change of τ over the band in the starting grid searches.
    knots_hz : ndarray, keyword-only, optional
        Knots of the spline delay [Hz] (default ``targets_hz``).
    line_phase_rad : ndarray, keyword-only, optional
        Wrapped phase difference b − a of the forced line at each target [rad] (NaN where unknown).
    min_count_lr : float, keyword-only
        The 2 Δ ln P a count needs; the costlier checks run only where it still stands.

    Returns
    -------
    list of DelayFit or None
        One per target (one fit of the whole band, read at each), ``coherent`` True; all None where
        too few bins are usable or the bulk delay is half the record or more. ``quality`` is the
        weighted mean cos of the residuals, Σ w cos r / Σ w.
    """
    targets = np.asarray(targets_hz, dtype=np.float64)
    none: list[DelayFit | None] = [None] * targets.size
    n = fast_length_below(a.size)
    T = n / fs_hz
    tau0 = float(delay_s)
    if not 0 < tau0 < 0.5 * T:
        return none
    f = np.fft.rfftfreq(n, 1.0 / fs_hz).astype(np.float64)
    df = float(f[1] - f[0])
    f_hi = BAND_TOP * float(np.max(targets)) + 0.75 * f0_hz
    keep = fit_bins(f, f0_hz=f0_hz, lines_hz=lines_hz) & (f <= f_hi)
    if np.count_nonzero(keep) < 2 * MIN_FIT_BINS:
        return none
    X = residual_transforms(a, b, fs_hz, 0, n, lines_hz=np.asarray(lines_hz, dtype=np.float64), f_hi=f_hi)
    S_all = X[1] * np.conj(X[0])
    idx = np.flatnonzero(keep)
    ff = f[idx]
    # the common zero-delay content (lamp drift) taken out at its expected cross-power; then the
    # residual phase −2π f (τ − τ₀): the spectrum turned by the bulk delay
    lamp = common_power_law(f, S_all, f0_hz=f0_hz, lines_hz=lines_hz, f_lo=max(LAMP_BAND_HZ[0], 3.0 * f_hi),
                            f_hi=min(LAMP_BAND_HZ[1], 0.4 * fs_hz))
    S = (S_all[idx] - lamp(ff)) * np.exp(2j * np.pi * ff * tau0)
    mag = np.abs(S)
    if not np.all(mag > 0):
        return none
    half = max(4, round(SMOOTHING_HZ / df))
    band = _Band(ff, np.angle(S), mag, _smooth(np.abs(X[0, idx]) ** 2, half), _smooth(np.abs(X[1, idx]) ** 2, half),
                 half, min(1.0 - tau0 / T, MAX_COHERENCE))
    knots = np.asarray(targets if knots_hz is None else knots_hz, dtype=np.float64)
    inner = np.unique(knots[(knots > ff[0] + 2 * df) & (knots < ff[-1] - 2 * df)])
    kn = np.concatenate([[0.0], inner, [float(ff[-1])]])
    fitter = _Fitter(band, kn, tau0, max_dispersion)
    # a fit whose straight starts stand far below the gate does not reach it (START_MARGIN): not run
    found = fitter.solutions(min_start_significance=MIN_COHERENT_SIGNIFICANCE - START_MARGIN)
    if not found:
        return none
    sol = found[0]
    J, A, a_pen = fitter.J, fitter.A, fitter.a
    res = np.angle(np.exp(1j * (band.ph - J @ sol.q)))
    w = sol.w
    # the von Mises information w A(w) and the priors' curvature; the residuals' dispersion against
    # the von Mises expectation widens the error where it is larger
    ratio = _bessel_ratio(w)
    info = w * ratio
    expected = float(np.sum(w * (1.0 - ratio)))
    dispersion = max(float(np.sum(w * (1.0 - np.cos(res)))) / max(expected, 1e-300), 1.0)
    over = (A @ sol.q + a_pen > 0).astype(np.float64)
    N = J.T @ (J * info[:, None]) + (A * over[:, None]).T @ A
    quality = float(np.sum(w * np.cos(res)) / np.sum(w))
    significance = float(fitter.significance(sol.q[None, :])[0])
    misfit, misfit_sigma = window_misfit(np.exp(1j * res), max(1, min(8, (ff.size - 1) // 4)))
    lines_rad = np.full(targets.size, np.nan) if line_phase_rad is None else np.asarray(line_phase_rad, dtype=float)
    out: list[DelayFit | None] = []
    for target in targets:
        fk = float(target)
        if not ff[0] < fk < ff[-1]:
            out.append(None)
            continue
        g = 2 * np.pi * fk * np.array([np.interp(fk, kn, e) for e in np.eye(kn.size)])
        err = math.sqrt(max(float(g @ _solve(N, g)) * dispersion, 0.0))
        out.append(DelayFit(fk, 2 * np.pi * fk * tau0 + float(g @ sol.q), err, quality, misfit, misfit_sigma,
                            -math.inf, coherent=True, significance=significance))
    # one τ(f) for the whole band: where it passes a forced line's phase more than LINE_MISS errors
    # away at one harmonic, its start or its model is wrong there, and no count of it is used; nor
    # where its content is not significant
    missed = [d is not None and math.isfinite(line)
              and abs(math.remainder(d.phase_rad - line, 2 * np.pi)) > LINE_MISS * d.err_rad
              for d, line in zip(out, lines_rad, strict=True)]
    if significance < MIN_COHERENT_SIGNIFICANCE or any(missed):
        return out
    checked = [k for k, d in enumerate(out) if d is not None and d.err_rad < MAX_COHERENT_FIT_ERR_RAD]
    if not checked:
        return out
    # each check in turn, the costlier ones only where the count still stands: the spline held at
    # the line's counts (the solution's weights); every other solution found with another count (its
    # own weights: weights estimated along one model favour it), the other starts' and the best one
    # moved by a cycle either way at each harmonic, freed; the even and the odd bins alone
    counts: dict[int, tuple[int, float, float]] = {}
    for k in checked:
        d = out[k]
        assert d is not None
        j = int(np.argmin(np.abs(kn - d.frequency_hz)))
        if abs(kn[j] - d.frequency_hz) > 1e-9:
            continue  # not a knot: the profile holds knots only
        line_rad = float(lines_rad[k])
        ref = line_rad if math.isfinite(line_rad) else d.phase_rad
        lr = _profile_lr(fitter, sol, j=j, phase_rad=d.phase_rad, line_rad=line_rad)
        out[k] = d._replace(count_lr=lr)
        if lr > min_count_lr:
            counts[k] = (j, ref, d.frequency_hz)

    def count_of(q: NDArray[np.float64], j: int, ref: float, fk: float) -> int:
        return round((2 * np.pi * fk * (tau0 + float(q[j])) - ref) / (2 * np.pi))

    if counts:
        moved = np.array([sol.q + shift / fk for fk in inner for shift in (-1.0, 1.0)]).reshape(-1, kn.size)
        rivals = found[1:] + (fitter.solve(moved, staged=False) if moved.size else [])
        for k, (j, ref, fk) in list(counts.items()):
            d = out[k]
            assert d is not None
            other = [r.value for r in rivals if count_of(r.q, j, ref, fk) != count_of(sol.q, j, ref, fk)]
            if other:
                d = out[k] = d._replace(count_lr=min(d.count_lr, 2.0 * (sol.value - max(other))))
            if not d.count_lr > min_count_lr:
                del counts[k]
    if counts:
        subs = [_Fitter(band.every_other(parity), kn, tau0, max_dispersion).best() for parity in (0, 1)]
        for k, (j, ref, fk) in counts.items():
            d = out[k]
            assert d is not None
            if any(sub is None or count_of(sub.q, j, ref, fk) != count_of(sol.q, j, ref, fk) for sub in subs):
                out[k] = d._replace(count_lr=-math.inf)  # the even or the odd bins give another count
    return out


def _profile_lr(fitter: _Fitter, sol: _Solution, *, j: int, phase_rad: float, line_rad: float) -> float:
    """2 Δ ln P of the count the forced line allows nearest ``phase_rad`` at knot ``j`` against one and
    two cycles more or less: knot j held at each, the other knots refitted with the solution's weights
    and the priors, from the solution moved by the same delay (each knot then scanned within one of
    its cycles and half the bulk delay, :func:`granchute.dispersion._delay_fit._scan_knots`)."""
    kn, tau0, J, A = fitter.kn, fitter.tau0, fitter.J, fitter.A
    fk = float(kn[j])
    if math.isfinite(line_rad):
        phase_rad = line_rad + 2 * np.pi * round((phase_rad - line_rad) / (2 * np.pi))
    held = phase_rad / (2 * np.pi * fk) - tau0 + HELD_COUNTS / fk
    others = np.arange(kn.size) != j
    ph_held = fitter.band.ph[None, :] - held[:, None] * J[None, :, j]
    a_held = fitter.a[None, :] + held[:, None] * A[None, :, j]
    Jo, Ao = J[:, others], A[:, others]
    moved = sol.q[others][None, :] + (held - sol.q[j])[:, None]
    with np.errstate(divide="ignore"):
        half_range = np.minimum(0.5 * tau0, 1.0 / kn[others])
    q0 = _scan_knots(ph_held, Jo, moved, sol.w, A=Ao, a=a_held, half_range_s=half_range)
    _, lnp = _fixed_weight_fits(ph_held, Jo, q0, sol.w, A=Ao, a=a_held)
    return float(np.min(2.0 * (lnp[0] - lnp[1:])))


def _design(ff: NDArray[np.float64], kn: NDArray[np.float64]) -> NDArray[np.float64]:
    """J of the residual phase ph ≈ J q: −2π f times the hat functions of the knots ``kn`` at ``ff``."""
    B = np.stack([np.interp(ff, kn, e) for e in np.eye(kn.size)], axis=1)
    return np.asarray(-2 * np.pi * ff[:, None] * B, dtype=np.float64)


def _penalty_rows(kn: NDArray[np.float64], tau0: float, f_top: float) -> tuple[NDArray[np.float64],
                                                                            NDArray[np.float64]]:
    """Rows (A, a) of the priors on the knot delays q, ½ Σ max(A q + a, 0)²: the count check's bound on
    each segment's bend (:func:`granchute.dispersion._delay_fit.bend_rows`), and the soft prior
    ½ (f τ' / (:data:`SOFT_BEND` MAX_DELAY_BEND τ₀))² at the top of each segment."""
    A_bound, a_bound = bend_rows(kn, tau0, scale_s=MAX_DELAY_BEND_SOFTNESS * max(tau0, 0.1 / f_top))
    seg = np.arange(kn.size - 1)
    D = np.zeros((seg.size, kn.size))
    g = kn[1:] / (kn[1:] - kn[:-1])
    D[seg, seg], D[seg, seg + 1] = -g, g
    D /= SOFT_BEND * MAX_DELAY_BEND * tau0
    return np.vstack([A_bound, D, -D]), np.concatenate([a_bound, np.zeros(2 * seg.size)])


class _Fitter:
    """Continuations of τ(f) on one band: the design, the priors and the concentrations along a model."""

    def __init__(self, band: _Band, kn: NDArray[np.float64], tau0: float, max_dispersion: float) -> None:
        self.band, self.kn, self.tau0, self.max_dispersion = band, kn, tau0, max_dispersion
        self.J = _design(band.f, kn)
        self.A, self.a = _penalty_rows(kn, tau0, float(band.f[-1]))
        self.root = np.sqrt(band.pa * band.pb)
        df = float(np.min(np.diff(band.f)))
        # the continuation's stages: up to midway between each knot and the next, then the whole band
        self.tops = [0.5 * (kn[s] + kn[s + 1]) for s in range(1, kn.size - 1)] + [float(band.f[-1]) + df]

    def weights(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """κ|S| of each bin (a row per row of ``q``) with the coherent cross-power along the model
        (clipped to [10⁻³, cap] √(P_a P_b))."""
        b = self.band
        c = np.clip(_smooth(b.mag * np.cos(b.ph - q @ self.J.T), b.half), 1e-3 * self.root,
                    b.cap * self.root)
        return np.asarray(2.0 * c / (b.pa * b.pb - c**2) * b.mag, dtype=np.float64)

    def starts(self) -> NDArray[np.float64]:
        """Straight delays from grid searches on the lowest segment and on the whole band (the bins
        weighted by magnitude over √(P_a P_b)), as knot delays (a row each, duplicates dropped)."""
        b = self.band
        w0 = b.mag / self.root
        grids = [*_straight_starts(b.f, b.ph, w0, sel=b.f <= self.tops[0], tau0=self.tau0,
                                   max_dispersion=self.max_dispersion),
                 *_straight_starts(b.f, b.ph, w0, sel=np.ones(b.f.size, dtype=bool), tau0=self.tau0,
                                   max_dispersion=self.max_dispersion)]
        return np.unique(np.array([d0 + s0 * self.kn for d0, s0 in grids]).reshape(-1, self.kn.size), axis=0)

    def solve(self, Q: NDArray[np.float64], *, staged: bool = True) -> list[_Solution]:
        """Continuations from the rows of ``Q`` (``staged`` False: the whole band at once): the band
        widened knot by knot, the knots beyond the active ones tied to the last, the concentrations
        re-estimated along each model between fits at fixed weights; each one's log-likelihood less
        the priors with its own weights."""
        ff, ph, kn = self.band.f, self.band.ph, self.kn
        Q = np.atleast_2d(np.asarray(Q, dtype=np.float64))
        fits = Q.shape[0]
        tops = self.tops if staged else self.tops[-1:]
        for stage, top in enumerate(tops):
            sel = ff <= top
            active = min(stage + 2, kn.size) if staged else kn.size
            tie = np.zeros((kn.size, active))
            tie[np.arange(kn.size), np.minimum(np.arange(kn.size), active - 1)] = 1.0
            R = np.asarray(np.linalg.lstsq(tie, Q.T, rcond=None)[0].T, dtype=np.float64)
            Js = self.J[sel] @ tie
            for _ in range(3):
                W = self.weights(R @ tie.T)[:, sel]
                R_new, _val = _fixed_weight_fits(np.broadcast_to(ph[sel], (fits, int(sel.sum()))), Js, R, W,
                                                 A=self.A @ tie, a=np.broadcast_to(self.a, (fits, self.a.size)))
                moved = float(np.max(np.abs((R_new - R) @ Js.T)))
                R = R_new
                if moved < 1e-2:
                    break
            Q = R @ tie.T
        W = self.weights(Q)
        values = _objective(np.broadcast_to(ph, (fits, ff.size)), self.J, Q, W, A=self.A,
                            a=np.broadcast_to(self.a, (fits, self.a.size)))
        return [_Solution(q, w, float(v)) for q, w, v in zip(Q, W, values, strict=True)]

    def significance(self, Q: NDArray[np.float64]) -> NDArray[np.float64]:
        """The matched sum Σ κ Re(S e^{−iψ}) of each row of ``Q`` (its own weights) over its standard
        deviation for independent probes, √(Σ κ² P_a P_b / 2)."""
        b = self.band
        W = self.weights(Q)
        kappa = W / b.mag
        return np.asarray(np.sum(W * np.cos(b.ph - Q @ self.J.T), axis=-1)
                          / np.sqrt(np.sum(kappa**2 * b.pa * b.pb, axis=-1) / 2.0), dtype=np.float64)

    def solutions(self, *, min_start_significance: float = -math.inf) -> list[_Solution]:
        """The continuations from :meth:`starts`, the best first; none on too few bins, or when no
        start's matched sum reaches ``min_start_significance``."""
        if self.band.f.size < MIN_FIT_BINS:
            return []
        starts = self.starts()
        if not starts.size or not np.max(self.significance(starts)) >= min_start_significance:
            return []
        return sorted(self.solve(starts), key=lambda s: -s.value)

    def best(self) -> _Solution | None:
        """The best of :meth:`solutions`."""
        sols = self.solutions()
        return sols[0] if sols else None


def _straight_starts(ff: NDArray[np.float64], ph: NDArray[np.float64], w0: NDArray[np.float64], *,
                     sel: NDArray[np.bool_], tau0: float, max_dispersion: float,
                     best: int = 3) -> list[tuple[float, float]]:
    """The ``best`` local maxima over the residual delay d (within ±½ τ₀, an eighth of a cycle apart
    at the top bin) of the maximum over the slope s (within ±``max_dispersion`` τ₀ over the band) of
    Σ w0 cos(ph + 2π f (d + s f)) over the bins ``sel``: (d, s) of each."""
    f, p, w = ff[sel], ph[sel], w0[sel]
    if f.size < 3:
        return []
    top = float(f[-1])
    d_grid = np.arange(-0.5 * tau0, 0.5 * tau0, 1.0 / (8.0 * top))
    slopes = np.linspace(-1.0, 1.0, 13) * max_dispersion * tau0 / top
    # Re Σ w e^{i(ph + 2π s f²)} e^{2πi f d}: one product for every delay and slope
    score = (np.exp(2j * np.pi * d_grid[:, None] * f[None, :])
             @ (w[:, None] * np.exp(1j * (p[:, None] + 2 * np.pi * f[:, None] ** 2 * slopes[None, :])))).real
    env, which = score.max(axis=1), slopes[score.argmax(axis=1)]
    peaks = [i for i in range(env.size)
             if (i == 0 or env[i] >= env[i - 1]) and (i == env.size - 1 or env[i] >= env[i + 1])]
    peaks.sort(key=lambda i: -env[i])
    return [(float(d_grid[i]), float(which[i])) for i in peaks[:best]]


def common_power_law(f: NDArray[np.float64], S: NDArray[np.complex128], *, f0_hz: float, lines_hz: NDArray[np.float64],
                     f_lo: float, f_hi: float) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """The common zero-delay cross-power A f^−α [m²/Hz-bin] fitted to Re S over ``f_lo`` … ``f_hi`` [Hz],
    above the flow's content, where only content common to the probes (the lamp) is coherent: the
    band in 12 log-spaced parts, each part's mean of Re S kept where it stands 3 standard errors
    above 0, a line fitted to their logarithms (α within 0–2, weighted by their significance). Bins
    within 3 bins of a multiple of the forcing or of a line are left out. Zero when fewer than 3
    parts stand out."""
    df = float(f[1] - f[0])
    band = slice(int(np.searchsorted(f, f_lo)), int(np.searchsorted(f, f_hi, side="right")))
    f, S = f[band], S[band]
    use = np.abs(f - f0_hz * np.round(f / f0_hz)) > 3 * df
    for fl in lines_hz:
        use &= np.abs(f - fl) > 3 * df

    def nothing(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.zeros_like(x)

    if np.count_nonzero(use) < 50 or not f_hi > f_lo:
        return nothing
    fu, re = f[use], S.real[use]
    edges = np.geomspace(fu[0], fu[-1] * 1.0001, 13)
    part = np.searchsorted(edges, fu, side="right") - 1
    lf, lm, wt = [], [], []
    for j in range(12):
        r = re[part == j]
        if r.size < 10:
            continue
        m, se = float(r.mean()), float(r.std() / math.sqrt(r.size))
        if m > 3 * se:
            lf.append(math.log(float(fu[part == j].mean())))
            lm.append(math.log(m))
            wt.append(m / se)
    if len(lf) < 3:
        return nothing
    alpha = float(np.clip(-np.polyfit(lf, lm, 1, w=wt)[0], 0.0, 2.0))
    amp = float(np.exp(np.average(np.array(lm) + alpha * np.array(lf), weights=np.square(wt))))

    def law(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(amp * np.maximum(x, df) ** -alpha, dtype=np.float64)

    return law


def _smooth(values: NDArray[np.float64], half: int) -> NDArray[np.float64]:
    """Running mean along the last axis over ±``half`` of the band's bins (fewer at its ends)."""
    m = values.shape[-1]
    c = np.concatenate([np.zeros((*values.shape[:-1], 1)), np.cumsum(values, axis=-1)], axis=-1)
    hi = np.minimum(np.arange(m) + half + 1, m)
    lo = np.maximum(np.arange(m) - half, 0)
    return np.asarray((c[..., hi] - c[..., lo]) / (hi - lo), dtype=np.float64)


def _bessel_ratio(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """A(w) = I₁(w)/I₀(w), the mean cos of a von Mises residual of concentration w ≥ 0, to 5e-8.

    Up to w = 50 from I_ν(w) e^{−w} = (1/π) ∫₀^π e^{w (cos θ − 1)} cos νθ dθ by the trapezoid rule
    (exact to rounding for this periodic integrand with 129 nodes); beyond, the ratio of the two
    asymptotic series, 1 − 3/(8w) − 15/(128w²) − 105/(1024w³) over 1 + 1/(8w) + 9/(128w²) +
    75/(1024w³). (``scipy.special`` would do it, but importing it costs the analysis chain 0.2 s.)"""
    w = np.asarray(w, dtype=np.float64)
    out = np.empty_like(w)
    big = w > 50.0
    x = w[big]
    out[big] = (1 - 3 / (8 * x) - 15 / (128 * x**2) - 105 / (1024 * x**3)) / (
        1 + 1 / (8 * x) + 9 / (128 * x**2) + 75 / (1024 * x**3))
    theta = np.linspace(0.0, np.pi, 129)
    e = np.exp(w[~big, None] * (np.cos(theta) - 1.0))
    e[:, [0, -1]] *= 0.5  # the trapezoid's end weights
    out[~big] = (e @ np.cos(theta)) / e.sum(axis=1)
    return out
