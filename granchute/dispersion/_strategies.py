"""The cycle-count strategies: an ordered registry of small pure functions (docs/cycles.md).

Measured phases are known modulo 2π: Δφ = Δφ_wrapped + 2π n, and the harmonics of one forcing
carry no information about the integer n (docs/cycles.md). For every harmonic and probe, relative
to the most upstream probe, :func:`first_candidate` asks the strategies of
:data:`CYCLE_STRATEGIES` in turn and keeps the first that can fix n safely:

1. :func:`spatial_progressive` (``"progressive"``): a prediction from the wavenumber of the probes
   already resolved at this harmonic, closer to the reference; accepted when its 3σ statistical
   error is below half a cycle and the measured phase lies within ``margin_min`` cycles of it.
2. :func:`broadband_cross_phase` (``"broadband"``): the cross-spectral phase of broadband content
   (natural noise, transients) integrated up from f = 0 (:func:`granchute.signal.cross_spectral_phase`)
   — the phase delay, not the group delay that a cross-correlation gives (the two differ by 2–8 %
   at 1–3 Hz, a wrong cycle at 40 cycles). Used only when that content propagates
   (:attr:`granchute.signal.CrossPhase.propagating`): common-mode lamp drift and detector noise
   carry no delay and would give a zero cycle count.
3. :func:`harmonic_chain` (``"progressive"``): for the probe next to the reference, the lower
   harmonic's phase scaled by k/(k − 1), when the assumed dispersion (``dispersion_tolerance``)
   cannot move it by half a cycle.
4. :func:`speed_guess` (``"speed-guess"``): the user's phase-velocity guess (``--speed-guess-m-s``),
   or the one a campaign passes from the previous frequency on the same flow. An explicit prior
   comes before the close-pair premise, which fails silently once the closest pair spans more than
   a wavelength.
5. :func:`close_pair` (``"close-pair"``): for the fundamental at the probe next to the reference,
   the premise that the pair is less than one wavelength apart, 0 < Δφ < 2π (used by default only
   with ≥ 3 probes whose closest pair is at most a third of the array).

Every strategy must give a positive phase delay (Δφ > 0 for a downstream probe): forced waves
travel downstream. The margin is 0.5 − |residual| in cycles, how far the measured phase is from
the ambiguity with the next cycle count.

Each strategy is a pure function ``(CycleContext) -> Candidate | None``: None means it declines
(it has no information, or its answer is not safe).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    from granchute.signal import CrossPhase

__all__ = [
    "CYCLE_STRATEGIES",
    "Candidate",
    "CycleContext",
    "CycleStrategy",
    "broadband_cross_phase",
    "close_pair",
    "cycle_count",
    "first_candidate",
    "harmonic_chain",
    "spatial_progressive",
    "speed_guess",
    "speed_guess_prediction",
]

TWO_PI = 2 * np.pi


class Candidate(NamedTuple):
    """A cycle count a strategy can fix, as the unwrapped phase it gives.

    Attributes
    ----------
    method : str
        Name reported in ``cycle_resolution`` (``"progressive"``, ``"broadband"``, ``"speed-guess"``,
        ``"close-pair"``).
    unwrapped_rad : float
        Δφ_wrapped + 2π n [rad], > 0.
    margin : float
        Distance to the next cycle-count ambiguity [cycles], ≤ 0.5.
    """

    method: str
    unwrapped_rad: float
    margin: float


def _no_cross_phase() -> CrossPhase | None:
    return None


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
    close_pair_premise : bool
        Whether the close-pair premise 0 < Δφ < 2π may be used.
    cross_phase : callable
        Returns the broadband cross-spectral phase between the reference and ``probe``
        (:class:`granchute.signal.CrossPhase`), or None without broadband data; computed on demand.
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
    close_pair_premise: bool = False
    cross_phase: Callable[[], CrossPhase | None] = _no_cross_phase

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


def _nearest(ctx: CycleContext, method: str, predicted_rad: float) -> Candidate | None:
    """The cycle count nearest a prediction, when its margin is enough and the delay positive."""
    n, margin = cycle_count(predicted_rad - ctx.wrapped_rad)
    if margin >= ctx.margin_min and ctx.wrapped_rad + 2 * np.pi * n > 0:
        return Candidate(method, ctx.wrapped_rad + 2 * np.pi * n, margin)
    return None


def spatial_progressive(ctx: CycleContext) -> Candidate | None:
    """Predict from the wavenumber κ fitted through the origin to the probes resolved upstream of ``probe``.

    κ = Σ w x φ / Σ w x² over those probes (x, φ relative to the reference, w = 1/σ_φ²); declines
    when none is resolved or when 3σ of the prediction κ Δx reaches half a cycle.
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
    u = 3 * math.hypot(kap_err * dx, ctx.stat_err_rad) / (2 * np.pi)
    if u >= 0.5:
        return None
    return _nearest(ctx, "progressive", kap * dx)


def broadband_cross_phase(ctx: CycleContext) -> Candidate | None:
    """Predict from the broadband cross-spectral phase at this frequency, when that content propagates.

    Declines without broadband data, when the content does not propagate, or when more than half
    of the band around the frequency is bridged (mains and harmonic lines).
    """
    cp = ctx.cross_phase()
    if cp is None or not cp.propagating:
        return None
    f = ctx.frequency_hz
    th = cp.phase_at(f)
    if th is None or cp.gap_fraction(f) > 0.5:
        return None
    return _nearest(ctx, "broadband", th)


def harmonic_chain(ctx: CycleContext) -> Candidate | None:
    """For the probe next to the reference, scale the resolved phase of harmonic k − 1 by (k + 1)/k.

    Declines at the fundamental, for other probes, when harmonic k − 1 is unresolved, or when the
    allowed dispersion plus 3σ of the scaled phase reaches half a cycle.
    """
    k, p = ctx.harmonic_index, ctx.probe
    if not (ctx.next_to_reference and k > 0 and np.isfinite(ctx.resolved_rad[p, k - 1])):
        return None
    pred = ctx.resolved_rad[p, k - 1] * (k + 1) / k
    u = ctx.dispersion_tolerance * abs(pred) / (2 * np.pi) + 3 * ctx.stat_err_rad * (k + 1) / k / (2 * np.pi)
    if u >= 0.5:
        return None
    return _nearest(ctx, "progressive", pred)


def speed_guess_prediction(ctx: CycleContext) -> float | None:
    """Phase delay 2π f Δx / v_guess [rad] the speed guess predicts, or None without a usable guess."""
    v = ctx.speed_guess_m_s
    dx = ctx.x_m[ctx.probe] - ctx.x_m[ctx.reference]
    if v is None or not v > 0 or not dx > 0:
        return None
    return float(2 * np.pi * ctx.frequency_hz * dx / v)


def speed_guess(ctx: CycleContext) -> Candidate | None:
    """Predict from the phase-velocity guess; declines without one or when its margin is too small."""
    pred = speed_guess_prediction(ctx)
    return None if pred is None else _nearest(ctx, "speed-guess", pred)


def close_pair(ctx: CycleContext) -> Candidate | None:
    """At the fundamental and the probe next to the reference, take 0 < Δφ < 2π when allowed.

    The margin is min(0.5, 1 − Δφ/2π): a delay close to a whole cycle is not safe.
    """
    if not (ctx.close_pair_premise and ctx.harmonic_index == 0 and ctx.next_to_reference):
        return None
    dw = ctx.wrapped_rad
    un = dw if dw > 0 else dw + 2 * np.pi
    mg = min(0.5, 1.0 - un / (2 * np.pi))
    return Candidate("close-pair", float(un), float(mg)) if mg >= ctx.margin_min else None


CYCLE_STRATEGIES: tuple[CycleStrategy, ...] = (
    spatial_progressive,
    broadband_cross_phase,
    harmonic_chain,
    speed_guess,
    close_pair,
)
"""The strategies in the order they are asked (the numbered list of this module's docstring)."""


def first_candidate(ctx: CycleContext, strategies: Sequence[CycleStrategy] = CYCLE_STRATEGIES) -> Candidate | None:
    """The answer of the first strategy that does not decline, or None when all decline."""
    for strategy in strategies:
        candidate = strategy(ctx)
        if candidate is not None:
            return candidate
    return None
