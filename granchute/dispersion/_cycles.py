"""Integer cycle counts of every probe's phase relative to the most upstream probe (docs/cycles.md).

:func:`resolve_cycles` walks the harmonics and the probes downstream, asks every strategy of
:mod:`granchute.dispersion._strategies` for its estimate, and keeps a count only when no other
estimate contradicts it: data (progressive, broadband, harmonic chain, several baselines) first,
then a prior (the speed guess), then the close-pair premise, each used only when nothing in the
data speaks against it. When none is safe the phase stays unresolved (NaN), and the phase velocity
is None with a warning, never a silent guess.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute._numerics import wrap_phase
from granchute.dispersion._coherent_fit import fit_coherent_delay
from granchute.dispersion._delay_fit import MIN_FIT_QUALITY, DelayFit, fit_phase_delay, fit_phase_delay_parts
from granchute.dispersion._strategies import (
    CYCLE_STRATEGIES,
    DEFAULT_SPEED_GUESS_REL_ERR,
    MIN_COUNT_LR,
    CycleContext,
    CycleStrategy,
    Estimate,
    accepts,
    close_pair,
    estimate_of,
    fit_usable,
    harmonic_chain,
    judge,
    spatial_progressive,
    speed_guess,
)
from granchute.errors import OptionError, RecordingError
from granchute.signal import CrossPhase, DeltaH, Harmonics, cross_spectral_phase

__all__ = ["MAINS_HZ", "CycleResolution", "resolve_cycles"]

MAINS_HZ = (50.0, 60.0)
"""Mains frequencies whose multiples (lamp flicker) are bridged in broadband cross-spectra."""

MAX_WAVE_SPEED_M_S = 10.0
"""Fastest surface wave [m/s] the broadband delay search looks for: the probe spacing over it is the
shortest delay searched (laboratory chute flows run at well under 5 m/s)."""


@dataclass(frozen=True, eq=False)
class CycleResolution:
    """Unwrapped phases of every probe and harmonic, relative to the most upstream probe.

    Attributes
    ----------
    reference : int
        Index of the reference (most upstream) probe.
    phase_rad : ndarray, shape (n_probes, K)
        Unwrapped φ_p − φ_ref [rad]; NaN where unresolved (0 for the reference).
    method : ndarray of object, shape (n_probes, K)
        Resolution method per entry (None where unresolved or for the reference).
    margin : ndarray, shape (n_probes, K)
        Margin [cycles] (NaN where unresolved; +inf for the reference).
    warnings : tuple of str
        Contradictions between estimates, refused speed guesses, premises used, one line per kind.
    guess_rel_err : ndarray, shape (n_probes, K), optional
        Relative uncertainty of the speed guess an entry's count rests on (0 where the data fix it,
        or where the data confirm the guess); v_φ's error is widened by it.
    unresolved : tuple of str
        Why the counts left unresolved are (the estimates available and what they gave), one line per kind.
    """

    reference: int
    phase_rad: NDArray[np.float64]
    method: NDArray[np.object_]
    margin: NDArray[np.float64]
    warnings: tuple[str, ...] = ()
    guess_rel_err: NDArray[np.float64] | None = None
    unresolved: tuple[str, ...] = ()


class _BroadbandPhases:
    """Cross-spectral phase between the reference and each probe, computed once, on first use."""

    def __init__(self, dh: DeltaH | ArrayLike | None, fs_hz: float | None, reference: int, *,
                 frequency_hz: NDArray[np.float64], exclude_hz: Sequence[float], x_m: NDArray[np.float64],
                 line_phase_rad: NDArray[np.float64]) -> None:
        self._dh, self._fs_hz, self._ref, self._x = dh, fs_hz, reference, x_m
        self._line_phase = line_phase_rad  # wrapped φ_p − φ_ref of the forced lines, (n_probes, K)
        self._freqs, self._exclude = frequency_hz, exclude_hz
        self._cache: dict[int, CrossPhase | None] = {}
        self._halves: dict[int, tuple[CrossPhase, CrossPhase]] = {}
        self._fits: dict[int, tuple[list[DelayFit | None], ...] | None] = {}
        self._pairs: dict[int, tuple[NDArray[np.float64], NDArray[np.float64], float]] = {}

    def __call__(self, p: int) -> CrossPhase | None:
        if self._dh is None:
            return None
        if p not in self._cache:
            self._cache[p] = self._compute(p)
        return self._cache[p]

    def halves(self, p: int) -> tuple[CrossPhase, CrossPhase] | None:
        """The cross-spectral phase on each half of the record (computed once, on first use)."""
        if self._dh is None:
            return None
        if p not in self._halves:
            self._halves[p] = (self._compute(p, 0), self._compute(p, 1))
        return self._halves[p]

    def fits(self, p: int) -> tuple[list[DelayFit | None], ...] | None:
        """Fitted phase delays at every harmonic on the whole record and on each half (:func:`fit_phase_delay`)."""
        cp = self(p)
        if cp is None or not cp.delay_s > 0:
            return None
        if p not in self._fits:
            a, b, fs = self._pair(p)
            n = a.size // 2
            kw = {"delay_s": cp.delay_s, "f0_hz": float(self._freqs[0]), "targets_hz": self._freqs,
                  "lines_hz": np.asarray(self._lines(), dtype=np.float64), "knots_hz": self._freqs}
            whole = fit_phase_delay(a, b, fs, line_phase_rad=self._line_phase[p], **kw)  # type: ignore[arg-type]
            # where the fit of the aligned overlap is refused for its quality (content that does not
            # travel with the flow holds many of its bins), the magnitude-weighted fit of the whole
            # record takes its place when it is usable itself
            refused = [k for k, d in enumerate(whole) if d is None or d.quality < MIN_FIT_QUALITY]
            if refused:
                coherent = fit_coherent_delay(a, b, fs, line_phase_rad=self._line_phase[p], min_count_lr=MIN_COUNT_LR,
                                              **kw)  # type: ignore[arg-type]
                for k in refused:
                    fit = coherent[k]
                    if fit is not None and fit_usable(fit):
                        whole[k] = fit
            # each half is fitted only at the harmonics whose whole-record fit is used
            usable = [k for k, d in enumerate(whole) if d is not None and fit_usable(d)]
            halves: list[list[DelayFit | None]] = [[None] * len(whole), [None] * len(whole)]
            if usable:
                kw["targets_hz"], kw["count_lr"] = self._freqs[usable], False  # the halves only must not contradict
                parts = [(a[c], b[c]) for c in (slice(0, n), slice(n, 2 * n))]
                for h, part in enumerate(fit_phase_delay_parts(parts, fs, **kw)):  # type: ignore[arg-type]
                    for k, d in zip(usable, part, strict=True):
                        halves[h][k] = d
            self._fits[p] = (whole, *halves)
        return self._fits[p]

    def _pair(self, p: int) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """δh of the reference and of probe p [m] with each record's masked samples bridged linearly
        (zeros at the same times in both would be common content, coherent at zero delay), and the rate."""
        if p not in self._pairs:
            y, fs, m = self._series()
            a, b = np.asarray(y[self._ref], dtype=np.float64), np.asarray(y[p], dtype=np.float64)
            if m is not None:
                a, b = _bridged(a, m[self._ref]), _bridged(b, m[p])
            self._pairs[p] = (a, b, fs)
        return self._pairs[p]

    def _series(self) -> tuple[NDArray[np.float64], float, NDArray[np.bool_] | None]:
        dh = self._dh
        if isinstance(dh, DeltaH):
            return np.asarray(dh.dh, dtype=np.float64), dh.fs_hz, dh.mask
        if self._fs_hz is None:
            raise RecordingError("fs_hz is needed with an array dh for the broadband method")
        return np.atleast_2d(np.asarray(dh, dtype=np.float64)), self._fs_hz, None

    def _lines(self) -> list[float]:
        fmax = float(self._freqs[-1])
        lines = [*self._freqs.tolist(), *self._exclude]
        for mains in MAINS_HZ:
            lines += [mains * j for j in range(1, int(fmax / mains) + 2)]
        return lines

    def _compute(self, p: int, half: int | None = None) -> CrossPhase:
        a, b, fs = self._pair(p)
        if half is not None:
            n = a.size // 2
            cut = slice(half * n, (half + 1) * n)
            a, b = a[cut], b[cut]
        return cross_spectral_phase(a, b, fs, exclude_hz=self._lines(), f_max_hz=float(self._freqs[-1]),
                                    f_low_hz=0.25 * float(self._freqs[0]),
                                    min_delay_s=abs(float(self._x[p] - self._x[self._ref])) / MAX_WAVE_SPEED_M_S)


def _bridged(y: NDArray[np.float64], bad: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``y`` with its ``bad`` samples replaced by the straight line between their good neighbours."""
    if not bad.any() or bad.all():
        return y
    i = np.arange(y.size)
    good = ~bad
    return np.where(bad, np.interp(i, i[good], y[good]), y)


def _close_pair_allowed(close_pair_premise: bool | Literal["auto"], x: NDArray[np.float64],
                        order: tuple[int, ...]) -> bool:
    """The close-pair premise: as given, or ("auto") with ≥ 3 probes whose closest pair spans ≤ 1/3 of the array."""
    if isinstance(close_pair_premise, str):
        if close_pair_premise != "auto":
            raise OptionError(f"close_pair_premise={close_pair_premise!r}: choose True, False or 'auto'")
        ref = order[0]
        span = x[order[-1]] - x[ref]
        return len(order) >= 3 and bool((x[order[1]] - x[ref]) <= span / 3.0)
    return bool(close_pair_premise)


PREMISE = "close-pair-premise"
"""``cycle_resolution`` of a count that rests on the close-pair premise alone."""

_BASIS_OF = {close_pair: PREMISE, speed_guess: "speed-guess"}
"""Strategies whose count is not data: entries derived from them carry their name."""


class _Claim:
    """One estimate judged at one entry: its nearest count n, margin, and whether it is safe."""

    def __init__(self, strategy: CycleStrategy | None, est: Estimate, ctx: CycleContext) -> None:
        self.strategy, self.est = strategy, est
        self.n, raw, self.margin = judge(ctx, est)
        self.unwrapped = ctx.wrapped_rad + 2 * np.pi * self.n
        self.safe = accepts(ctx, raw, self.margin, self.unwrapped)

    @property
    def excludes_others(self) -> bool:
        """Whether the estimate, its uncertainty included, lies inside one cycle count (margin > 0)."""
        return self.margin > 0

    def describe(self) -> str:
        return f"{self.est.method} {self.n} cycles (margin {self.margin:.2f})"

    def confirmed(self) -> _Claim:
        """The premise's claim renamed ``"close-pair"``: the data agree with it."""
        self.est = self.est._replace(method="close-pair")
        return self


def _baselines(k: int, p: int, order: tuple[int, ...], x: NDArray[np.float64], *, wrapped: NDArray[np.float64],
               perr: NDArray[np.float64], n_max: int = 30) -> set[int] | None:
    """Counts n of the closest pair that every other probe's phase accepts (several baselines), or None.

    With κ = (Δφ_1 + 2π n)/Δx_1 every probe q must lie within 3σ + 0.02 cycles of κ Δx_q (one
    harmonic has one wavenumber); a spacing ratio that is not an integer rejects wrong counts
    (multi-baseline unwrapping). Only for the fundamental's probe next to the reference, with ≥ 3 probes.
    """
    if k != 0 or len(order) < 3 or p != order[1]:
        return None
    ref = order[0]
    dx1 = x[p] - x[ref]
    ok: set[int] = set()
    for n in range(n_max + 1):
        un = wrapped[p] + 2 * np.pi * n
        if un <= 0:
            continue
        fits = True
        for q in order[2:]:
            r = x[q] - x[ref]
            pred = un * r / dx1
            res = abs(wrap_phase(pred - wrapped[q])) / (2 * np.pi)
            u = 3 * math.hypot(math.hypot(perr[p], perr[ref]) * r / dx1, math.hypot(perr[q], perr[ref])) / (2 * np.pi)
            if res > u + 0.02:
                fits = False
                break
        if fits:
            ok.add(n)
    return ok


class _Resolver:
    """The decision at one entry: data first, then the speed guess, then the premise (docs/cycles.md)."""

    def __init__(self, guess_rel_err: float) -> None:
        self.guess_rel_err = guess_rel_err
        self.notes: dict[str, list[str]] = {}

    def note(self, kind: str, where: str) -> None:
        self.notes.setdefault(kind, []).append(where)

    def decide(self, ctx: CycleContext, baselines: set[int] | None
               ) -> tuple[_Claim | None, frozenset[str], float]:
        """(claim kept or None, basis names, relative guess error carried)."""
        claims = [_Claim(s, e, ctx) for s in CYCLE_STRATEGIES if (e := estimate_of(s, ctx)) is not None]
        data = [c for c in claims if c.est.kind == "data"]
        prior = next((c for c in claims if c.est.kind == "prior"), None)
        premise = next((c for c in claims if c.est.kind == "premise"), None)
        where = f"harmonic {ctx.harmonic_index + 1} ({ctx.frequency_hz:g} Hz), probe {ctx.probe}"
        if baselines is not None and len(baselines) == 1:
            n0 = next(iter(baselines))
            est = Estimate("multi-baseline", "data", ctx.wrapped_rad + 2 * np.pi * n0, 0.0, 0.5)
            data.insert(0, _Claim(None, est, ctx))
        firm = [c for c in data if c.excludes_others]
        counts = {c.n for c in firm}
        if len(counts) > 1 or (baselines is not None and counts and not counts <= baselines):
            told = ", ".join(c.describe() for c in firm)
            if baselines is not None and not counts <= baselines:
                told += f", several baselines {sorted(baselines)[:4]}"
            self.note("the data's estimates disagree, so the count is left unresolved; another spacing or "
                      "a longer record would settle it", f"{where}: {told}")
            return None, frozenset(), 0.0
        safe = [c for c in data if c.safe]
        if safe:
            chosen = safe[0]
            if prior is not None and prior.excludes_others and prior.n != chosen.n:
                self._refuse(ctx, prior, chosen, where)
            return chosen, frozenset(), 0.0
        if prior is not None and prior.safe:
            if (counts and prior.n not in counts) or (baselines is not None and prior.n not in baselines):
                self._refuse(ctx, prior, firm[0] if firm else None, where)
                return None, frozenset(), 0.0
            confirmed = prior.n in counts
            return prior, frozenset() if confirmed else frozenset({"speed-guess"}), (
                0.0 if confirmed else self.guess_rel_err)
        if premise is not None and premise.safe:
            against = [c for c in (*firm, prior) if c is not None and c.excludes_others and c.n != premise.n]
            if against or (baselines is not None and premise.n not in baselines):
                told = (", ".join(c.describe() for c in against)
                        or f"several baselines accept {sorted(baselines or ())[:4]}")
                self.note("the close-pair premise (less than a wavelength between the closest probes) is "
                          "contradicted, so the count is left unresolved", f"{where}: premise {premise.n} cycles "
                          f"against {told}")
                return None, frozenset(), 0.0
            if premise.n in counts or baselines == {premise.n}:
                return premise.confirmed(), frozenset(), 0.0
            self.note("the count rests on the close-pair premise alone (nothing in the data checks it): "
                      "a probe at a spacing that is not a multiple of the closest one, or broadband noise, would",
                      where)
            return premise, frozenset({PREMISE}), 0.0
        return None, frozenset(), 0.0

    def _refuse(self, ctx: CycleContext, prior: _Claim, data: _Claim | None, where: str) -> None:
        v = ctx.speed_guess_m_s
        pref = ""
        if data is not None and data.unwrapped > 0:
            v_data = 2 * np.pi * ctx.frequency_hz * ctx.dx_m / data.unwrapped
            pref = f"; the data ({data.est.method}) prefer {data.n} cycles, v_phi = {v_data:.4g} m/s"
        self.note(f"the data contradict --speed-guess-m-s {v:g} (±{100 * ctx.speed_guess_rel_err:.3g} %), "
                  f"which was refused", f"{where}: the guess predicts {prior.n} cycles{pref}")


def _grouped(notes: dict[str, list[str]], limit: int = 4) -> tuple[str, ...]:
    """One line per kind of note, with up to ``limit`` places named and a count of the rest."""
    out = []
    for kind, places in notes.items():
        shown = "; ".join(places[:limit]) + (f"; and {len(places) - limit} more" if len(places) > limit else "")
        out.append(f"{kind} ({len(places)} entries): {shown}")
    return tuple(out)


def resolve_cycles(
    harmonics: Harmonics,
    x_m: ArrayLike,
    *,
    dh: DeltaH | ArrayLike | None = None,
    fs_hz: float | None = None,
    speed_guess_m_s: float | None = None,
    speed_guess_rel_err: float | None = None,
    margin_min: float = 0.25,
    close_pair_premise: bool | Literal["auto"] = "auto",
    dispersion_tolerance: float = 0.05,
    exclude_hz: Sequence[float] = (),
) -> CycleResolution:
    """Fix the integer cycle count of every probe's phase relative to the most upstream probe.

    Harmonic by harmonic, probe by probe downstream, every strategy of
    :data:`granchute.dispersion.CYCLE_STRATEGIES` gives its estimate; a count is kept only when no
    other estimate contradicts it (docs/cycles.md, "Checks between strategies").

    Parameters
    ----------
    harmonics : Harmonics
        Harmonics of every probe.
    x_m : array_like, shape (n_probes,)
        Probe positions downstream of the nozzle [m].
    dh : DeltaH or array_like, optional
        δh of the same probes, for the broadband cross-spectral method.
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz].
    speed_guess_m_s : float, optional
        A phase-velocity guess [m/s].
    speed_guess_rel_err : float, optional
        Its relative uncertainty [-] (default :data:`DEFAULT_SPEED_GUESS_REL_ERR`, 5 %).
    margin_min : float, keyword-only
        Smallest accepted margin [cycles].
    close_pair_premise : bool or "auto", keyword-only
        Allow the close-pair premise 0 < Δφ < 2π at the fundamental. ``"auto"``: with ≥ 3 probes
        whose closest pair spans at most a third of the array.
    dispersion_tolerance : float, keyword-only
        Fractional change of v_φ allowed between successive harmonics in the harmonic chain.
    exclude_hz : sequence of float, keyword-only
        Further lines to bridge in the cross-spectra [Hz].

    Returns
    -------
    CycleResolution

    Raises
    ------
    RecordingError
        When ``x_m`` does not hold one position per probe.
    OptionError
        When ``close_pair_premise`` is a string other than ``"auto"``, or the guess's uncertainty
        is negative.
    """
    x = np.asarray(x_m, dtype=np.float64)
    P, K = harmonics.complex_amplitude.shape
    if x.shape != (P,):
        raise RecordingError(f"x_m has {x.size} positions for {P} probes; give one per probe")
    rel = DEFAULT_SPEED_GUESS_REL_ERR if speed_guess_rel_err is None else float(speed_guess_rel_err)
    if not rel >= 0:
        raise OptionError(f"speed_guess_rel_err={speed_guess_rel_err!r}: give a relative uncertainty >= 0")
    order = tuple(int(q) for q in np.argsort(x, kind="stable"))
    ref = order[0]
    premise = _close_pair_allowed(close_pair_premise, x, order)
    phase = np.full((P, K), np.nan)
    meth = np.full((P, K), None, dtype=object)
    marg = np.full((P, K), np.nan)
    grel = np.zeros((P, K))
    basis = np.full((P, K), frozenset(), dtype=object)
    phase[ref] = 0.0
    marg[ref] = np.inf
    resolved = phase.view()
    resolved.flags.writeable = False  # the strategies see the phases fixed so far, read-only
    phi, perr = harmonics.phase_rad, harmonics.phase_err_rad
    lines = np.array([[wrap_phase(float(phi[q, k] - phi[ref, k])) for k in range(K)] for q in range(P)])
    broadband = _BroadbandPhases(dh, fs_hz, ref, frequency_hz=harmonics.frequency_hz, exclude_hz=exclude_hz, x_m=x,
                                 line_phase_rad=lines)
    judge_ = _Resolver(rel)
    unresolved: dict[str, list[str]] = {}
    for k in range(K):
        wrapped = lines[:, k]
        for p in order[1:]:
            if not (math.isfinite(phi[p, k]) and math.isfinite(phi[ref, k])):
                continue  # a harmonic a masked fit could not determine
            ctx = CycleContext(
                harmonic_index=k, probe=p, frequency_hz=float(harmonics.frequency_hz[k]), x_m=x, order=order,
                wrapped_rad=float(wrapped[p]), phase_err_rad=perr[:, k], resolved_rad=resolved,
                margin_min=margin_min, dispersion_tolerance=dispersion_tolerance,
                speed_guess_m_s=speed_guess_m_s, speed_guess_rel_err=rel, close_pair_premise=premise,
                cross_phase=partial(broadband, p), cross_phase_halves=partial(broadband.halves, p),
                phase_delay_fits=partial(broadband.fits, p))
            finite = bool(np.all(np.isfinite(wrapped)))
            ok_n = _baselines(k, p, order, x, wrapped=wrapped, perr=perr[:, k]) if finite else None
            chosen, base, g = judge_.decide(ctx, ok_n)
            if chosen is None:
                unresolved.setdefault(f"probe {p}", []).append(f"{k + 1}")
                continue
            base, g = _inherited(chosen.strategy, base, g, basis=basis, grel=grel, k=k, p=p, order=order,
                                  x=x, resolved=resolved)
            name = "+".join(dict.fromkeys([chosen.est.method, *sorted(base - {chosen.est.method})]))
            phase[p, k], meth[p, k], marg[p, k] = chosen.unwrapped, name, min(chosen.margin, 0.5)
            basis[p, k], grel[p, k] = base, g
    why = tuple(f"{where}: harmonics {', '.join(ks)} have no cycle count that the data, a speed guess or "
                f"a checked premise fix; their phase velocity is null (give --speed-guess-m-s with its "
                f"uncertainty, a probe closer to the reference, or a longer record with natural noise)"
                for where, ks in unresolved.items())
    return CycleResolution(reference=ref, phase_rad=phase, method=meth, margin=marg,
                           warnings=_grouped(judge_.notes), guess_rel_err=grel, unresolved=why)


def _inherited(strategy: CycleStrategy | None, base: frozenset[str], g: float, *, basis: NDArray[np.object_],
               grel: NDArray[np.float64], k: int, p: int, order: tuple[int, ...], x: NDArray[np.float64],
               resolved: NDArray[np.float64]) -> tuple[frozenset[str], float]:
    """The premise or guess a progressive or harmonic-chain count inherits from the entries it came from."""
    if strategy is harmonic_chain:
        return base | basis[p, k - 1], max(g, float(grel[p, k - 1]))
    if strategy is spatial_progressive:
        src = [q for q in order[1:] if q != p and x[q] < x[p] and np.isfinite(resolved[q, k])]
        for q in src:
            base, g = base | basis[q, k], max(g, float(grel[q, k]))
    return base, g
