"""Several recordings of one flow: cycle counts chained across frequency, and the linearity check.

Forterre & Pouliquen (2003), §5.2: the probes are 60 cm apart, several wavelengths, so one
recording's phases fix no cycle count. Recordings of one flow forced at several frequencies fix
them together (docs/cycles.md, "Several recordings of one flow"): the phase delay
τ(f) = Δφ(f) / (2π f) = Δx / v_φ(f) varies slowly with f, so the delay resolved at lower frequencies
predicts the cycle count at the next one up. Entries fixed this way have ``cycle_resolution``
``"frequency-chain"``; a chained count that the recording's own strategies contradict is dropped
(null with a warning). Recordings at one frequency and several amplitudes give the linearity check
(the paper's sand method averages σ over forcing amplitudes, §6.2).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from granchute._numerics import wrap_phase
from granchute.dispersion._cycles import CycleResolution, _close_pair_allowed
from granchute.dispersion._fit import with_cycles
from granchute.dispersion._strategies import CYCLE_STRATEGIES, CycleContext, cycle_count
from granchute.dispersion._table import DispersionTable
from granchute.errors import OptionError, RecordingError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from granchute.recording import Recording

__all__ = ["EntryLinearity", "SameFlowResult", "analyze_same_flow", "check_same_flow", "fundamental_speed_m_s"]

TWO_PI = 2 * np.pi
SAME_FREQUENCY_RTOL = 1e-3
"""Forcing frequencies closer than this (relative) are one frequency for the linearity check."""


def fundamental_speed_m_s(rows: Iterable[Mapping[str, Any]]) -> float | None:
    """The fundamental's phase velocity of a finished analysis (multi-probe fit first, then the first pair) [m/s].

    The speed guess one run hands the next frequency up on the same flow (campaigns chain their
    runs this way, docs/cycles.md); None when the fundamental's v_φ is unresolved.
    """
    fund = [r for r in rows if r.get("harmonic") == 1]
    for method in ("fit", "pair"):
        for r in fund:
            v = r.get("phase_velocity_m_s")
            if r.get("method") == method and isinstance(v, (int, float)) and math.isfinite(v):
                return float(v)
    return None


def check_same_flow(recordings: Sequence[Recording], *, positions: bool = True) -> None:
    """Refuse recordings whose files say they are of different flows.

    Compares ``material``, ``theta_deg``, ``h_m`` (relative 1e-3) and, with ``positions``,
    ``probe_x_m`` (1e-6 m), wherever two recordings both state them.

    Raises
    ------
    RecordingError
        Naming the first mismatching value and the two recordings.
    """
    first: dict[str, tuple[str, Any]] = {}
    for rec in recordings:
        name = rec.source or "recording"
        vals: dict[str, Any] = {"material": rec.material, "theta_deg": rec.theta_deg, "h_m": rec.h_m}
        if positions:
            vals["probe_x_m"] = np.asarray(rec.probe_x_m, dtype=float)
        for key, v in vals.items():
            if v is None:
                continue
            if key not in first:
                first[key] = (name, v)
                continue
            other, w = first[key]
            if not _same_value(key, v, w):
                shown = v.tolist() if isinstance(v, np.ndarray) else v
                wshown = w.tolist() if isinstance(w, np.ndarray) else w
                raise RecordingError(f"{name}: {key}={shown!r} but {other} has {key}={wshown!r}: these are not "
                                     f"recordings of one flow; analyse them without --same-flow")


def _same_value(key: str, a: Any, b: Any) -> bool:
    if key == "material":
        return bool(str(a).lower() == str(b).lower())
    if key == "probe_x_m":
        return bool(a.shape == b.shape and np.allclose(a, b, rtol=0, atol=1e-6))
    return math.isclose(float(a), float(b), rel_tol=1e-3)


class EntryLinearity(NamedTuple):
    """The linearity verdict of one entry (docs/cycles.md, "Linearity").

    Attributes
    ----------
    linearity : str or None
        ``"linear"``, ``"nonlinear"``, or None (one amplitude at this frequency, or σ unknown).
    sigma_amplitude_shift_per_m : float or None
        σ of this entry minus σ of the same entry in the weakest-forced recording at this
        frequency [1/m] (0 for the weakest itself).
    sigma_amplitude_shift_err_per_m : float or None
        Its 1σ error, the two σ errors combined [1/m].
    """

    linearity: str | None
    sigma_amplitude_shift_per_m: float | None
    sigma_amplitude_shift_err_per_m: float | None


_NO_LINEARITY = EntryLinearity(None, None, None)


@dataclass(frozen=True, eq=False)
class SameFlowResult:
    """Recordings of one flow analysed together.

    Attributes
    ----------
    tables : tuple of DispersionTable
        One per recording, in the order given, with the chained cycle counts.
    linearity : tuple of tuple of EntryLinearity
        Per table, one per entry.
    warnings : tuple of str
        The chain's and the linearity check's notes (the tables hold their own).
    """

    tables: tuple[DispersionTable, ...]
    linearity: tuple[tuple[EntryLinearity, ...], ...]
    warnings: tuple[str, ...] = ()

    def to_dict(self) -> list[dict[str, Any]]:
        """Every table's rows, each with ``linearity``, ``sigma_amplitude_shift_per_m`` and its error."""
        rows = []
        for table, lin in zip(self.tables, self.linearity, strict=True):
            for row, e in zip(table.to_dict(), lin, strict=True):
                rows.append({**row, **e._asdict()})
        return rows

    def to_frame(self) -> pd.DataFrame:
        """One row per entry (pandas)."""
        from granchute.dispersion._table import entries_frame

        return entries_frame(self.to_dict())


class _Point(NamedTuple):
    """One (recording, harmonic) at one probe: what the chain reads and writes."""

    table: int
    k: int
    frequency_hz: float
    wrapped_rad: float
    err_rad: float


class _Anchor(NamedTuple):
    frequency_hz: float
    tau_s: float
    tau_err_s: float


def _prediction(anchors: list[_Anchor], f: float, tol_per_octave: float) -> tuple[float, float] | None:
    """(predicted Δφ [rad], its uncertainty [cycles]) at f from the delays resolved at lower frequencies.

    Two kinds of prediction, from the last few anchors (the highest frequencies resolved so far),
    and the one with the smaller uncertainty is used: τ held from one anchor, uncertain by
    ``tol_per_octave`` of τ per octave plus 3σ; or τ extrapolated linearly from two anchors at least
    20 % apart in frequency, uncertain by the size of the correction plus 3σ.
    """
    if not anchors:
        return None
    best: tuple[float, float] | None = None
    recent = anchors[-3:]
    for a in recent:
        octaves = abs(math.log2(f / a.frequency_hz))
        options = [(a.tau_s, f * (tol_per_octave * octaves * abs(a.tau_s) + 3 * a.tau_err_s))]
        for b in [b for b in anchors if b.frequency_hz <= a.frequency_hz / 1.2][-3:]:
            r = (f - a.frequency_hz) / (a.frequency_hz - b.frequency_hz)
            tau = a.tau_s + (a.tau_s - b.tau_s) * r
            stat = math.hypot((1 + r) * a.tau_err_s, r * b.tau_err_s)
            options.append((tau, f * (abs(tau - a.tau_s) + 3 * stat)))
        for tau, u in options:
            if best is None or u < best[1]:
                best = (TWO_PI * f * tau, u)
    return best


def _own_counts(table: DispersionTable, k: int, p: int, margin_min: float) -> dict[int, str]:
    """Cycle counts the recording's own data give for probe p at harmonic k: {n: strategy}.

    The table's own resolution, and every strategy of :data:`CYCLE_STRATEGIES` that does not
    decline on this recording alone (no speed guess; the broadband phase only through the table's
    own resolution).
    """
    cyc, h, x = table.cycles, table.harmonics, table.x_m
    ref = cyc.reference
    wrapped = wrap_phase(float(h.phase_rad[p, k] - h.phase_rad[ref, k]))
    out: dict[int, str] = {}
    if math.isfinite(cyc.phase_rad[p, k]):
        out[round((cyc.phase_rad[p, k] - wrapped) / TWO_PI)] = str(cyc.method[p, k])
    order = tuple(int(q) for q in np.argsort(x, kind="stable"))
    resolved = cyc.phase_rad.copy()
    resolved[p, k] = np.nan
    resolved.flags.writeable = False
    ctx = CycleContext(harmonic_index=k, probe=p, frequency_hz=float(h.frequency_hz[k]), x_m=x, order=order,
                       wrapped_rad=wrapped, phase_err_rad=h.phase_err_rad[:, k], resolved_rad=resolved,
                       margin_min=margin_min, close_pair_premise=_close_pair_allowed("auto", x, order))
    for strategy in CYCLE_STRATEGIES:
        cand = strategy(ctx)
        if cand is not None:
            out.setdefault(round((cand.unwrapped_rad - wrapped) / TWO_PI), cand.method)
    return out


class _Chain:
    """The frequency chain of one downstream probe over every (recording, harmonic), low to high."""

    def __init__(self, tables: Sequence[DispersionTable], p: int, *, dx_m: float, margin_min: float,
                 tol_per_octave: float, speed_guess_m_s: float | None) -> None:
        self.tables, self.p, self.dx = tables, p, dx_m
        self.margin_min, self.tol, self.guess = margin_min, tol_per_octave, speed_guess_m_s
        self.warnings: list[str] = []

    def points(self) -> list[_Point]:
        pts = []
        for i, t in enumerate(self.tables):
            h, ref = t.harmonics, t.cycles.reference
            for k in range(h.frequency_hz.size):
                if math.isfinite(h.phase_rad[self.p, k]) and math.isfinite(h.phase_rad[ref, k]):
                    pts.append(_Point(i, k, float(h.frequency_hz[k]),
                                      wrap_phase(float(h.phase_rad[self.p, k] - h.phase_rad[ref, k])),
                                      math.hypot(h.phase_err_rad[self.p, k], h.phase_err_rad[ref, k])))
        return sorted(pts, key=lambda q: (q.frequency_hz, q.table))

    def _name(self, q: _Point) -> str:
        return (f"{self.tables[q.table].recording or f'recording {q.table}'}: harmonic {q.k + 1} "
                f"({q.frequency_hz:g} Hz), probe {self.p}")

    def _chained(self, q: _Point, anchors: list[_Anchor]) -> tuple[int, float, str] | None:
        """(n, margin, method) from the chain (or, before any anchor, the speed guess), or None."""
        pred = _prediction(anchors, q.frequency_hz, self.tol)
        method = "frequency-chain"
        if pred is None:
            if self.guess is None or not self.guess > 0:
                return None
            pred, method = (TWO_PI * q.frequency_hz * self.dx / self.guess, 0.0), "speed-guess"
        phase, u = pred
        n, margin = cycle_count(phase - q.wrapped_rad)
        if margin < self.margin_min or margin - u <= 0 or q.wrapped_rad + TWO_PI * n <= 0:
            return None
        return n, margin - u, method

    def run(self, phase: list[NDArray[np.float64]], method: list[NDArray[np.object_]],
            margin: list[NDArray[np.float64]]) -> None:
        """Walk the points from low to high frequency, writing the chained counts into the arrays."""
        anchors: list[_Anchor] = []
        seeded_by_guess = False
        for q in self.points():
            t = self.tables[q.table]
            own = _own_counts(t, q.k, self.p, self.margin_min)
            chained = self._chained(q, anchors)
            n: int | None = None
            if chained is not None:
                n_c, mg, how = chained
                clash = [m for c, m in own.items() if c != n_c]
                if clash:
                    self.warnings.append(f"{self._name(q)}: the {how} cycle count disagrees with the recording's "
                                         f"own ({', '.join(sorted(set(clash)))}); the phase velocity is null")
                    phase[q.table][self.p, q.k] = np.nan
                    method[q.table][self.p, q.k] = None
                    margin[q.table][self.p, q.k] = np.nan
                    continue
                n = n_c
                if not math.isfinite(t.cycles.phase_rad[self.p, q.k]):
                    phase[q.table][self.p, q.k] = q.wrapped_rad + TWO_PI * n_c
                    method[q.table][self.p, q.k] = how
                    margin[q.table][self.p, q.k] = mg
                    seeded_by_guess |= how == "speed-guess"
            elif math.isfinite(t.cycles.phase_rad[self.p, q.k]) and len(own) == 1:
                n = next(iter(own))
            if n is not None:
                unwrapped = q.wrapped_rad + TWO_PI * n
                anchors.append(_Anchor(q.frequency_hz, unwrapped / (TWO_PI * q.frequency_hz),
                                       q.err_rad / (TWO_PI * q.frequency_hz)))
                anchors.sort(key=lambda a: a.frequency_hz)
        if seeded_by_guess:
            self.warnings.append(f"probe {self.p}: the frequency chain starts from --speed-guess-m-s {self.guess:g} "
                                 f"at its lowest frequency; the counts above rest on that guess")


def analyze_same_flow(
    tables: Sequence[DispersionTable],
    *,
    recordings: Sequence[Recording] | None = None,
    speed_guess_m_s: float | None = None,
    margin_min: float = 0.25,
    dispersion_tolerance: float = 0.05,
) -> SameFlowResult:
    """Chain the cycle counts of recordings of one flow across frequency, and check linearity.

    Every (recording, harmonic) is a point of the chain; per downstream probe the points are taken
    from low to high frequency, and the phase delay τ = Δφ/(2π f) of the points resolved so far
    predicts the count of the next (docs/cycles.md). The margin reported is 0.5 − |residual| − u,
    u the prediction's uncertainty in cycles. A count the recording's own strategies already fix
    is kept (and anchors the chain) unless the chain contradicts it: then neither is reported.
    Before any point is resolved, ``speed_guess_m_s`` seeds the chain at its lowest frequency.

    Parameters
    ----------
    tables : sequence of DispersionTable
        From :func:`analyze_recording` (without a speed guess), probes at equal positions.
    recordings : sequence of Recording, optional
        Their metadata, checked by :func:`check_same_flow`.
    speed_guess_m_s : float, keyword-only
        Phase-velocity guess seeding the chain [m/s].
    margin_min : float, keyword-only
        Smallest accepted distance to the ambiguity before the uncertainty is subtracted [cycles].
    dispersion_tolerance : float, keyword-only
        Relative change of v_φ allowed per octave when only one lower frequency is resolved.

    Returns
    -------
    SameFlowResult

    Raises
    ------
    OptionError
        For fewer than two tables.
    RecordingError
        For recordings of different flows or probe positions.
    """
    if len(tables) < 2:
        raise OptionError(f"{len(tables)} recording: --same-flow needs at least two recordings of one flow")
    if recordings is not None:
        check_same_flow(recordings)
    x = tables[0].x_m
    for t in tables[1:]:
        if not _same_value("probe_x_m", t.x_m, x):
            raise RecordingError(f"{t.recording}: probe_x_m={t.x_m.tolist()} but {tables[0].recording} has "
                                 f"{x.tolist()}: recordings of one flow need the same probe positions")
    phase = [t.cycles.phase_rad.copy() for t in tables]
    method = [t.cycles.method.copy() for t in tables]
    margin = [t.cycles.margin.copy() for t in tables]
    ref = tables[0].cycles.reference
    warns: list[str] = []
    for p in (int(q) for q in np.argsort(x, kind="stable")[1:]):
        chain = _Chain(tables, p, dx_m=float(x[p] - x[ref]), margin_min=margin_min,
                       tol_per_octave=dispersion_tolerance, speed_guess_m_s=speed_guess_m_s)
        chain.run(phase, method, margin)
        warns += chain.warnings
    out = tuple(with_cycles(t, CycleResolution(reference=t.cycles.reference, phase_rad=phase[i], method=method[i],
                                               margin=margin[i], warnings=t.cycles.warnings))
                for i, t in enumerate(tables))
    lin, lin_warns = _linearity(out)
    return SameFlowResult(tables=out, linearity=lin, warnings=tuple(warns + lin_warns))


def _linearity(tables: Sequence[DispersionTable]) -> tuple[tuple[tuple[EntryLinearity, ...], ...], list[str]]:
    """Per table and entry: σ against the weakest-forced recording at the same forcing frequency.

    "nonlinear" when |Δσ| > 3 × the combined 1σ error; the weakest itself is "linear" when the next
    weakest agrees with it, else None (the data cannot say which is linear).
    """
    result: list[list[EntryLinearity]] = [[_NO_LINEARITY] * len(t.entries) for t in tables]
    warns: list[str] = []
    groups: list[list[int]] = []
    for i, t in enumerate(tables):
        f = t.forcing_hz if t.forcing_hz is not None else float(t.harmonics.frequency_hz[0])
        for g in groups:
            g0 = tables[g[0]]
            f0 = g0.forcing_hz if g0.forcing_hz is not None else float(g0.harmonics.frequency_hz[0])
            if math.isclose(f, f0, rel_tol=SAME_FREQUENCY_RTOL):
                g.append(i)
                break
        else:
            groups.append([i])
    for g in groups:
        if len(g) < 2:
            continue
        amp = [float(tables[i].harmonics.amplitude[tables[i].cycles.reference, 0]) for i in g]
        by_amp = [g[j] for j in np.argsort(amp, kind="stable")]
        weakest = by_amp[0]
        keyed = {(e.harmonic, e.probe_indices, e.method): j for j, e in enumerate(tables[weakest].entries)}
        for i in by_amp[1:]:
            for j, e in enumerate(tables[i].entries):
                w = keyed.get((e.harmonic, e.probe_indices, e.method))
                result[i][j] = _compare(e, tables[weakest].entries[w]) if w is not None else _NO_LINEARITY
        nxt = by_amp[1]
        for key, w in keyed.items():
            j2 = next((j for j, e in enumerate(tables[nxt].entries)
                       if (e.harmonic, e.probe_indices, e.method) == key), None)
            verdict = result[nxt][j2].linearity if j2 is not None else None
            e = tables[weakest].entries[w]
            if e.sigma_per_m is not None and e.sigma_err_per_m is not None:
                result[weakest][w] = EntryLinearity("linear" if verdict == "linear" else None, 0.0, 0.0)
        strong = sorted({tables[i].recording or str(i) for i in by_amp[1:]
                         for r in result[i] if r.linearity == "nonlinear"})
        if strong:
            warns.append(f"σ shifts with the forcing amplitude at {tables[weakest].forcing_hz or 0:g} Hz "
                         f"(more than 3× its error) in {', '.join(strong)}: the forcing is too strong for a "
                         f"linear measurement; use the weaker recordings (Forterre & Pouliquen 2003, §6.2)")
    return tuple(tuple(r) for r in result), warns


def _compare(e: Any, ref: Any) -> EntryLinearity:
    """One entry against the weakest-forced recording's same entry."""
    if None in (e.sigma_per_m, e.sigma_err_per_m, ref.sigma_per_m, ref.sigma_err_per_m):
        return _NO_LINEARITY
    shift = float(e.sigma_per_m - ref.sigma_per_m)
    err = float(math.hypot(e.sigma_err_per_m, ref.sigma_err_per_m))
    return EntryLinearity("nonlinear" if abs(shift) > 3 * err else "linear", shift, err)
