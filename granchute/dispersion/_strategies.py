"""The cycle-count strategies: an ordered registry of small pure functions (docs/cycles.md).

Measured phases are known modulo 2π: Δφ = Δφ_wrapped + 2π n, and the harmonics of one forcing
carry no information about the integer n (docs/cycles.md). For every harmonic and probe, relative
to the most upstream probe, every strategy of :data:`CYCLE_STRATEGIES` gives its estimate of the
phase delay with an uncertainty, and :func:`granchute.dispersion.resolve_cycles` keeps a count only
when no other estimate contradicts it:

1. :func:`spatial_progressive` (``"progressive"``, data): a prediction from the wavenumber of the
   probes already resolved at this harmonic, closer to the reference, uncertain by 3σ of κ Δx.
2. :func:`broadband_cross_phase` (``"broadband"``, data): the phase delay of broadband content
   (natural noise, transients) from a through-the-origin fit of its per-bin cross-spectral phase
   with a smooth delay τ(f) (:func:`granchute.dispersion._delay_fit.fit_phase_delay`) when that fit
   follows the data, else the cross-spectral phase integrated up from f = 0
   (:func:`granchute.signal.cross_spectral_phase`) — the phase delay, not the group delay that a
   cross-correlation gives (the two differ by 2–8 % at 1–3 Hz, a wrong cycle at 40 cycles). Judged by
   the coherence of its phase increments, not by the height of a correlation peak: each window's
   increment is uncertain by its circular spread, each bridged gap by its width times the
   increments at its edges, and the margin carries the sum (:func:`broadband_uncertainty_cycles`).
3. :func:`harmonic_chain` (``"progressive"``, data): for the probe next to the reference, the lower
   harmonic's phase scaled by (k + 1)/k, uncertain by the assumed dispersion
   (``dispersion_tolerance``) plus 3σ.
4. :func:`speed_guess` (``"speed-guess"``, prior): the user's phase-velocity guess
   (``--speed-guess-m-s``) or the one a campaign passes from the previous frequency, uncertain by
   its own relative uncertainty times the predicted number of cycles.
5. :func:`close_pair` (``"close-pair-premise"``, premise): for the fundamental at the probe next to
   the reference, the premise that the pair is less than one wavelength apart, 0 < Δφ < 2π (used by
   default only with ≥ 3 probes whose closest pair is at most a third of the array).

Every strategy must give a positive phase delay (Δφ > 0 for a downstream probe): forced waves
travel downstream. A count is safe when the measured phase lies at least ``margin_min`` from the
ambiguity with the next count (0.5 − |residual| ≥ 0.25 cycles) and the estimate's own range u
stays inside that count; the margin reported is 0.5 − |residual| − u.

Each strategy is a pure function ``(CycleContext) -> Candidate | None``: None means it declines
(it has no information, or its answer is not safe); :func:`estimate_of` gives the estimate behind
it, safe or not, which the resolution uses to check the strategies against each other.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

from granchute.dispersion._coherent_fit import MAX_COHERENT_FIT_ERR_RAD, MIN_COHERENT_SIGNIFICANCE
from granchute.dispersion._delay_fit import MIN_FIT_QUALITY

if TYPE_CHECKING:  # pragma: no cover
    from granchute.dispersion._delay_fit import DelayFit
    from granchute.signal import CrossPhase

__all__ = [
    "CYCLE_STRATEGIES",
    "DEFAULT_SPEED_GUESS_REL_ERR",
    "Candidate",
    "CycleContext",
    "CycleStrategy",
    "Estimate",
    "broadband_cross_phase",
    "broadband_uncertainty_cycles",
    "close_pair",
    "cycle_count",
    "estimate_of",
    "first_candidate",
    "harmonic_chain",
    "spatial_progressive",
    "speed_guess",
    "speed_guess_prediction",
]

TWO_PI = 2 * np.pi

DEFAULT_SPEED_GUESS_REL_ERR = 0.2
"""Relative uncertainty (a bound) of a speed guess given without one: 20 %, what a theory or a
stopwatch estimate of a new flow is good to (docs/cycles.md). Give the guess's own when it is better."""

SMOOTH_BINS = 16
"""Half-width of the increment window of :func:`granchute.signal.cross_spectral_phase` (its default)."""


class Candidate(NamedTuple):
    """A cycle count a strategy can fix, as the unwrapped phase it gives.

    Attributes
    ----------
    method : str
        Name reported in ``cycle_resolution`` (``"progressive"``, ``"broadband"``, ``"speed-guess"``,
        ``"close-pair-premise"``, ...).
    unwrapped_rad : float
        Δφ_wrapped + 2π n [rad], > 0.
    margin : float
        Distance to the next cycle-count ambiguity less the estimate's uncertainty [cycles], ≤ 0.5.
    """

    method: str
    unwrapped_rad: float
    margin: float


class Estimate(NamedTuple):
    """What a strategy predicts for the phase delay, safe or not.

    Attributes
    ----------
    method : str
        Name reported in ``cycle_resolution``.
    kind : {"data", "prior", "premise"}
        Data estimates come from the recording; a prior from the user or an earlier run; a premise
        from an assumption nothing measured (the close pair).
    predicted_rad : float
        Predicted Δφ [rad].
    uncertainty_cycles : float
        Half-width u of the prediction [cycles] (about 3σ).
    margin_override : float or None
        A margin fixed by the strategy itself (the close-pair premise), else None.
    """

    method: str
    kind: str
    predicted_rad: float
    uncertainty_cycles: float
    margin_override: float | None = None


def _no_cross_phase() -> CrossPhase | None:
    return None


def _no_halves() -> tuple[CrossPhase, CrossPhase] | None:
    return None


def _no_fits() -> tuple[list[DelayFit | None], ...] | None:
    return None


MIN_COUNT_LR = 4.0
"""A fit is not used when another count (one or two cycles away) fits the data nearly as well once
τ(f) may bend between the harmonics (:attr:`granchute.dispersion._delay_fit.DelayFit.count_lr` at
or below this: 2σ)."""

MAX_FIT_MISFIT_RAD = 0.5
"""Largest phase [rad] of the fit's residuals averaged over neighbouring bins: beyond it the smooth
delay model does not follow the data (strong dispersion at low frequency) and may slip a cycle."""

MAX_FIT_MISFIT_SIGMA = 4.0
"""A misfit beyond :data:`MAX_FIT_MISFIT_RAD` is still accepted when it lies within this many of its
window's own 1σ (the circular spread of the window's mean): over a wide band of noisy bins the
largest window residual exceeds 0.5 rad by chance (2-3σ at the third harmonic of a 60 cm pair),
while a delay the model does not follow is coherent, many σ."""

MIN_SIGNIFICANCE = 5.0
"""Correlation peak [RMS] below which broadband content is taken as not propagating: the largest
of many noise values is about 5 (a smeared but real peak of dispersing noise stays above)."""


@dataclass(frozen=True)
class CycleContext:
    """What a strategy may look at to fix the cycle count of one probe at one harmonic.

    Attributes
    ----------
    harmonic_index : int
        k, 0 for the fundamental.
    probe : int
        The probe p whose phase is unwrapped.
    frequency_hz : float
        Frequency of harmonic k [Hz].
    x_m : ndarray, shape (n_probes,)
        Probe positions [m].
    order : tuple of int
        Probes from upstream to downstream; ``order[0]`` is the reference.
    wrapped_rad : float
        Measured φ_p − φ_ref wrapped to (−π, π] [rad].
    phase_err_rad : ndarray, shape (n_probes,)
        1σ phase errors of every probe at harmonic k [rad].
    resolved_rad : ndarray, shape (n_probes, K)
        Unwrapped φ − φ_ref fixed so far [rad]; NaN where not (yet) resolved.
    margin_min : float
        Smallest accepted margin [cycles].
    dispersion_tolerance : float
        Fractional change of v_φ allowed between successive harmonics [-].
    speed_guess_m_s : float or None
        Phase-velocity guess [m/s].
    speed_guess_rel_err : float
        Relative uncertainty of the guess [-]; the margin of a guess-based count carries it.
    close_pair_premise : bool
        Whether the close-pair premise 0 < Δφ < 2π may be used.
    cross_phase : callable
        Returns the broadband cross-spectral phase between the reference and ``probe``
        (:class:`granchute.signal.CrossPhase`), or None without broadband data; computed on demand.
    cross_phase_halves : callable
        The same on each half of the record, or None; the broadband count must hold on both.
    phase_delay_fits : callable
        The fitted phase delays (:func:`granchute.dispersion._delay_fit.fit_phase_delay`) at every
        harmonic on the whole record and on each half, or None.
    """

    harmonic_index: int
    probe: int
    frequency_hz: float
    x_m: NDArray[np.float64]
    order: tuple[int, ...]
    wrapped_rad: float
    phase_err_rad: NDArray[np.float64]
    resolved_rad: NDArray[np.float64]
    margin_min: float = 0.25
    dispersion_tolerance: float = 0.05
    speed_guess_m_s: float | None = None
    speed_guess_rel_err: float = 0.0
    close_pair_premise: bool = False
    cross_phase: Callable[[], CrossPhase | None] = _no_cross_phase
    cross_phase_halves: Callable[[], tuple[CrossPhase, CrossPhase] | None] = _no_halves
    phase_delay_fits: Callable[[], tuple[list[DelayFit | None], ...] | None] = _no_fits

    @property
    def reference(self) -> int:
        """The most upstream probe."""
        return self.order[0]

    @property
    def dx_m(self) -> float:
        """Distance of ``probe`` downstream of the reference [m]."""
        return float(self.x_m[self.probe] - self.x_m[self.reference])

    @property
    def stat_err_rad(self) -> float:
        """1σ statistical error of the measured φ_p − φ_ref [rad]."""
        return math.hypot(self.phase_err_rad[self.probe], self.phase_err_rad[self.reference])

    @property
    def next_to_reference(self) -> bool:
        """Whether ``probe`` is the closest one downstream of the reference."""
        return self.probe == self.order[1]


CycleStrategy = Callable[[CycleContext], Candidate | None]


def cycle_count(residual_rad: float) -> tuple[int, float]:
    """(n, margin) for a predicted phase minus the measured wrapped phase [rad].

    n is the nearest whole number of cycles; the margin 0.5 − |c − n| [cycles] (c the residual in cycles).
    """
    c = residual_rad / (2 * np.pi)
    n = round(c)
    return int(n), float(0.5 - abs(c - n))


def judge(ctx: CycleContext, est: Estimate) -> tuple[int, float, float]:
    """(n, raw margin, margin) of an estimate: the nearest count, 0.5 − |residual|, and that less u [cycles]."""
    n, raw = cycle_count(est.predicted_rad - ctx.wrapped_rad)
    if est.margin_override is not None:
        return n, est.margin_override, est.margin_override
    return n, raw, raw - est.uncertainty_cycles


def accepts(ctx: CycleContext, raw_margin: float, margin: float, unwrapped_rad: float) -> bool:
    """Whether a count is safe: the measured phase at least ``margin_min`` from the ambiguity, the
    estimate's whole range u inside the count (margin > 0), and a positive delay."""
    return raw_margin >= ctx.margin_min and margin > 0 and unwrapped_rad > 0


def _accept(ctx: CycleContext, est: Estimate | None) -> Candidate | None:
    """The estimate's count when :func:`accepts` says it is safe, with the margin less u."""
    if est is None:
        return None
    n, raw, margin = judge(ctx, est)
    unwrapped = ctx.wrapped_rad + TWO_PI * n
    if accepts(ctx, raw, margin, unwrapped):
        return Candidate(est.method, float(unwrapped), float(margin))
    return None


def progressive_estimate(ctx: CycleContext) -> Estimate | None:
    """κ Δx from the wavenumber κ fitted through the origin to the probes resolved upstream of ``probe``.

    κ = Σ w x φ / Σ w x² over those probes (x, φ relative to the reference, w = 1/σ_φ²); None when
    none is resolved. u is 3σ of κ Δx and of the measured phase.
    """
    k, p, x, ref = ctx.harmonic_index, ctx.probe, ctx.x_m, ctx.reference
    perr = ctx.phase_err_rad
    dx = x[p] - x[ref]
    rs = [q for q in ctx.order[1:] if q != p and x[q] < x[p] and np.isfinite(ctx.resolved_rad[q, k])]
    if not rs or not dx > 0:
        return None
    xq = np.array([x[q] - x[ref] for q in rs])
    ph = np.array([ctx.resolved_rad[q, k] for q in rs])
    wq = 1.0 / np.array([max(perr[q] ** 2 + perr[ref] ** 2, 1e-30) for q in rs])
    kap = float(np.sum(wq * xq * ph) / np.sum(wq * xq**2))
    kap_err = float(1.0 / math.sqrt(np.sum(wq * xq**2)))
    u = 3 * math.hypot(kap_err * dx, ctx.stat_err_rad) / TWO_PI
    return Estimate("progressive", "data", kap * dx, u)


def spatial_progressive(ctx: CycleContext) -> Candidate | None:
    """Accept :func:`progressive_estimate` when its margin (uncertainty included) is enough.

    Declines when none is resolved upstream or when 3σ of the prediction reaches half a cycle.
    """
    est = progressive_estimate(ctx)
    if est is None or est.uncertainty_cycles >= 0.5:
        return None
    return _accept(ctx, est._replace(uncertainty_cycles=0.0))


def _low_band(cp: CrossPhase, smooth_bins: int) -> tuple[int, float, float] | None:
    """(i0, correction [rad], its 1σ [rad]) of θ below the first coherent window.

    :func:`granchute.signal.cross_spectral_phase` carries the first coherent window's increment down
    to f = 0 over the i0 bins below it. Its mean over the first coherent stretch (up to three
    windows) is less noisy: the correction i0 (⟨inc⟩ − inc_first) moves θ at every frequency; its
    error is i0 times the error of that mean plus half the difference (a changing group delay).
    """
    rel = np.asarray(cp.reliable, dtype=bool)
    idx = np.flatnonzero(rel)
    if idx.size == 0 or idx[0] == 0:
        return None
    i0 = int(idx[0])
    theta = np.asarray(cp.phase_rad, dtype=np.float64)
    run = i0
    while run + 1 < rel.size and rel[run + 1] and run - i0 < 3 * (2 * smooth_bins + 1):
        run += 1
    first = float(theta[i0]) / i0
    if run == i0:
        return i0, 0.0, 0.0
    mean = float(theta[run] - theta[i0]) / (run - i0)
    cons = float(np.clip(np.mean(np.asarray(cp.consistency)[i0:run + 1]), 1e-6, 1.0))
    err = math.sqrt(-2.0 * math.log(cons)) / math.sqrt(run - i0 + 2 * smooth_bins + 1)
    return i0, i0 * (mean - first), i0 * (err + 0.5 * abs(mean - first))


def broadband_uncertainty_cycles(cp: CrossPhase, f_hz: float, smooth_bins: int = SMOOTH_BINS) -> float | None:
    """Uncertainty u [cycles] of the integrated cross-spectral phase θ(f), about 3σ; None without data.

    Each coherent window's mean increment is uncertain by s/√(2·``smooth_bins`` + 1), with s =
    √(−2 ln R) the circular spread of its mean resultant length R; θ(f) sums one increment per bin.
    A bridged gap of G bins (mains, harmonic lines, incoherent windows) interpolates the increments
    at its edges linearly: it is uncertain by G times their error (plus half their difference where
    the gap reaches past the last coherent window); the band below the first coherent window as
    :func:`_low_band` says. u = 3σ/2π.
    None when no bin up to ``f_hz`` is coherent.
    """
    f = np.asarray(cp.frequency_hz)
    rel = np.asarray(cp.reliable, dtype=bool)
    cons = np.clip(np.asarray(cp.consistency, dtype=np.float64), 1e-6, 1.0)
    sel = f <= f_hz
    idx = np.flatnonzero(rel & sel)
    if idx.size == 0:
        return None
    inc_err = np.sqrt(-2.0 * np.log(cons)) / math.sqrt(2 * smooth_bins + 1)
    theta = np.asarray(cp.phase_rad, dtype=np.float64)
    inc = np.diff(theta, prepend=theta[0])
    var = float(np.sum(inc_err[idx] ** 2))
    low = _low_band(cp, smooth_bins)
    if low is not None:
        var += low[2] ** 2
    m = int(np.count_nonzero(sel))
    gaps = np.flatnonzero(~rel[:m])
    gaps = gaps[gaps > idx[0]]
    if gaps.size:
        breaks = np.flatnonzero(np.diff(gaps) > 1)
        for a, b in zip(np.concatenate([[gaps[0]], gaps[breaks + 1]]), np.concatenate([gaps[breaks], [gaps[-1]]]),
                        strict=True):
            right = b + 1 if b + 1 < rel.size and rel[b + 1] else None
            edges = [a - 1] + ([right] if right is not None else [])
            spread = 0.5 * abs(float(inc[edges[0]] - inc[edges[-1]])) if right is None else 0.0
            var += ((b - a + 1) * (max(float(inc_err[e]) for e in edges) + spread)) ** 2
    return float(3.0 * math.sqrt(var) / TWO_PI)


def broadband_estimate(ctx: CycleContext) -> Estimate | None:
    """θ(f) of the broadband content and its uncertainty, when the content moves downstream.

    The fitted phase delay (:func:`_fitted`) when its fit is good, else θ(f) of the integrated
    cross-spectral phase. None without broadband data, when the content has no delay beyond its
    own uncertainty (θ/2π ≤ u; common-mode lamp noise is coherent between the probes but does not
    travel, and would give a zero cycle count), when the phase delay θ/2πf and the correlation
    delay differ by more than 2x (the group and phase velocities of a granular wave differ by
    20 % at most, Forterre & Pouliquen 2003, fig. 8), or when either half of the record gives
    another count beyond its own uncertainty (a slip of the integration, a wrong fit). The
    integrated phase is also refused when the correlation peak is below :data:`MIN_SIGNIFICANCE`.
    """
    cp = ctx.cross_phase()
    if cp is None or not getattr(cp, "delay_s", 0.0) > 0:
        return None
    fitted = _fitted(ctx)
    est: tuple[float, float] | None
    if fitted is not None:
        est, halves_est = fitted
    elif _fit_ran(ctx) or getattr(cp, "significance", np.inf) < MIN_SIGNIFICANCE:
        return None  # content too incoherent for the fit is too incoherent for the integrated phase
    else:
        est = _theta(cp, ctx.frequency_hz)
        halves = ctx.cross_phase_halves()
        halves_est = [] if halves is None else [_theta(h, ctx.frequency_hz) for h in halves]
    if est is None or not est[0] / TWO_PI > max(est[1], 0.05):
        return None  # no delay beyond 3σ: content common to the probes (lamp), not a wave
    th, u = est
    ratio = th / (TWO_PI * ctx.frequency_hz * cp.delay_s)
    if not 0.5 <= ratio <= 2.0:
        return None  # phase delay and correlation delay of one wave differ by far less than 2x
    n = round((th - ctx.wrapped_rad) / TWO_PI)
    for eh in halves_est:
        if eh is None:
            continue
        nh, raw = cycle_count(eh[0] - ctx.wrapped_rad)
        if nh != n and raw - eh[1] > 0:
            return None  # a half of the record excludes the whole record's count: a slip
    return Estimate("broadband", "data", th, u + 3 * ctx.stat_err_rad / TWO_PI)


def _fitted(ctx: CycleContext) -> tuple[tuple[float, float], list[tuple[float, float] | None]] | None:
    """((θ, u), [(θ, u) of each half]) of the fitted phase delay at this harmonic, u = 3σ [cycles];
    None when the whole record's fit is missing, below :data:`MIN_FIT_QUALITY` or beyond
    :data:`MAX_FIT_MISFIT_RAD` and :data:`MAX_FIT_MISFIT_SIGMA` (such halves: None)."""
    fits = ctx.phase_delay_fits()
    if fits is None:
        return None
    k = ctx.harmonic_index

    def one(fl: list[DelayFit | None]) -> tuple[float, float] | None:
        d = fl[k] if k < len(fl) else None
        return (d.phase_rad, 3.0 * d.err_rad / TWO_PI) if d is not None and fit_usable(d) else None

    whole = one(fits[0])
    return None if whole is None else (whole, [one(f) for f in fits[1:]])


def fit_usable(d: DelayFit) -> bool:
    """Whether a phase-delay fit is used: quality of :data:`MIN_FIT_QUALITY` or more (a
    magnitude-weighted fit of the whole record instead: a 1σ under
    :data:`~granchute.dispersion._coherent_fit.MAX_COHERENT_FIT_ERR_RAD` and a matched sum of
    :data:`~granchute.dispersion._coherent_fit.MIN_COHERENT_SIGNIFICANCE` or more), a misfit within
    :data:`MAX_FIT_MISFIT_RAD` or :data:`MAX_FIT_MISFIT_SIGMA`, and no other count nearly as good
    (:data:`MIN_COUNT_LR`; not computed, ∞, for a half of the record)."""
    return ((d.err_rad < MAX_COHERENT_FIT_ERR_RAD and d.significance >= MIN_COHERENT_SIGNIFICANCE if d.coherent
             else d.quality >= MIN_FIT_QUALITY)
            and d.count_lr > MIN_COUNT_LR
            and (d.misfit_rad <= MAX_FIT_MISFIT_RAD or d.misfit_sigma <= MAX_FIT_MISFIT_SIGMA))


def _fit_ran(ctx: CycleContext) -> bool:
    """Whether the whole record's phase-delay fit at this harmonic ran (enough bins); where
    :func:`_fitted` gave None, it was refused."""
    fits = ctx.phase_delay_fits()
    k = ctx.harmonic_index
    return fits is not None and k < len(fits[0]) and fits[0][k] is not None


def _theta(cp: CrossPhase, f_hz: float) -> tuple[float, float] | None:
    """(θ(f) [rad] with the low band's correction, u [cycles]) of one cross-spectral phase, or None."""
    th = cp.phase_at(f_hz)
    u = broadband_uncertainty_cycles(cp, f_hz)
    if th is None or u is None:
        return None
    low = _low_band(cp, SMOOTH_BINS)
    return (th + (low[1] if low is not None else 0.0)), u


def broadband_cross_phase(ctx: CycleContext) -> Candidate | None:
    """Accept :func:`broadband_estimate` when its margin, its uncertainty included, is enough."""
    return _accept(ctx, broadband_estimate(ctx))


def harmonic_chain_estimate(ctx: CycleContext) -> Estimate | None:
    """The resolved phase of harmonic k − 1 at the probe next to the reference, scaled by (k + 1)/k."""
    k, p = ctx.harmonic_index, ctx.probe
    if not (ctx.next_to_reference and k > 0 and np.isfinite(ctx.resolved_rad[p, k - 1])):
        return None
    pred = ctx.resolved_rad[p, k - 1] * (k + 1) / k
    u = ctx.dispersion_tolerance * abs(pred) / TWO_PI + 3 * ctx.stat_err_rad * (k + 1) / k / TWO_PI
    return Estimate("progressive", "data", float(pred), float(u))


def harmonic_chain(ctx: CycleContext) -> Candidate | None:
    """Accept :func:`harmonic_chain_estimate` when the dispersion allowed plus 3σ stay below half a cycle."""
    est = harmonic_chain_estimate(ctx)
    if est is None or est.uncertainty_cycles >= 0.5:
        return None
    return _accept(ctx, est._replace(uncertainty_cycles=0.0))


def speed_guess_prediction(ctx: CycleContext) -> float | None:
    """Phase delay 2π f Δx / v_guess [rad] the speed guess predicts, or None without a usable guess."""
    v = ctx.speed_guess_m_s
    dx = ctx.x_m[ctx.probe] - ctx.x_m[ctx.reference]
    if v is None or not v > 0 or not dx > 0:
        return None
    return float(2 * np.pi * ctx.frequency_hz * dx / v)


def speed_guess_estimate(ctx: CycleContext) -> Estimate | None:
    """The guess's phase delay, uncertain by its relative error times the cycles it predicts."""
    pred = speed_guess_prediction(ctx)
    if pred is None:
        return None
    return Estimate("speed-guess", "prior", pred, ctx.speed_guess_rel_err * pred / TWO_PI)


def speed_guess(ctx: CycleContext) -> Candidate | None:
    """Accept :func:`speed_guess_estimate` when its margin, the guess's uncertainty included, is enough."""
    return _accept(ctx, speed_guess_estimate(ctx))


def close_pair_estimate(ctx: CycleContext) -> Estimate | None:
    """The premise 0 < Δφ < 2π at the fundamental and the probe next to the reference, when allowed.

    Its margin is min(0.5, 1 − Δφ/2π): a delay close to a whole cycle is not safe.
    """
    if not (ctx.close_pair_premise and ctx.harmonic_index == 0 and ctx.next_to_reference):
        return None
    dw = ctx.wrapped_rad
    un = dw if dw > 0 else dw + TWO_PI
    mg = min(0.5, 1.0 - un / TWO_PI)
    return Estimate("close-pair-premise", "premise", float(un), 0.0, float(mg))


def close_pair(ctx: CycleContext) -> Candidate | None:
    """Accept :func:`close_pair_estimate` when its margin is enough."""
    return _accept(ctx, close_pair_estimate(ctx))


CYCLE_STRATEGIES: tuple[CycleStrategy, ...] = (
    spatial_progressive,
    broadband_cross_phase,
    harmonic_chain,
    speed_guess,
    close_pair,
)
"""The strategies in the order they are asked (the numbered list of this module's docstring)."""

_ESTIMATES: dict[CycleStrategy, Callable[[CycleContext], Estimate | None]] = {
    spatial_progressive: progressive_estimate,
    broadband_cross_phase: broadband_estimate,
    harmonic_chain: harmonic_chain_estimate,
    speed_guess: speed_guess_estimate,
    close_pair: close_pair_estimate,
}


def estimate_of(strategy: CycleStrategy, ctx: CycleContext) -> Estimate | None:
    """The estimate behind a registered strategy (None when it has no information at all)."""
    fn = _ESTIMATES.get(strategy)
    return None if fn is None else fn(ctx)


def first_candidate(ctx: CycleContext, strategies: Sequence[CycleStrategy] = CYCLE_STRATEGIES) -> Candidate | None:
    """The answer of the first strategy that does not decline, or None when all decline."""
    for strategy in strategies:
        candidate = strategy(ctx)
        if candidate is not None:
            return candidate
    return None
