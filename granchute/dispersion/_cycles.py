"""Integer cycle counts of every probe's phase relative to the most upstream probe (docs/cycles.md).

:func:`resolve_cycles` walks the harmonics and the probes downstream and asks the strategies of
:mod:`granchute.dispersion._strategies` in their documented order; when none is safe the phase
stays unresolved (NaN), and the phase velocity is None with a warning, never a silent guess.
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
from granchute.dispersion._strategies import (
    CYCLE_STRATEGIES,
    Candidate,
    CycleContext,
    first_candidate,
    speed_guess_prediction,
)
from granchute.errors import OptionError, RecordingError
from granchute.signal import CrossPhase, DeltaH, Harmonics, cross_spectral_phase

__all__ = ["MAINS_HZ", "CycleResolution", "resolve_cycles"]

MAINS_HZ = (50.0, 60.0)
"""Mains frequencies whose multiples (lamp flicker) are bridged in broadband cross-spectra."""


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
        Disagreements between the data's cycle count and the speed guess.
    """

    reference: int
    phase_rad: NDArray[np.float64]
    method: NDArray[np.object_]
    margin: NDArray[np.float64]
    warnings: tuple[str, ...] = ()


class _BroadbandPhases:
    """Cross-spectral phase between the reference and each probe, computed once, on first use."""

    def __init__(self, dh: DeltaH | ArrayLike | None, fs_hz: float | None, reference: int,
                 frequency_hz: NDArray[np.float64], exclude_hz: Sequence[float]) -> None:
        self._dh, self._fs_hz, self._ref = dh, fs_hz, reference
        self._freqs, self._exclude = frequency_hz, exclude_hz
        self._cache: dict[int, CrossPhase | None] = {}

    def __call__(self, p: int) -> CrossPhase | None:
        if self._dh is None:
            return None
        if p not in self._cache:
            self._cache[p] = self._compute(p)
        return self._cache[p]

    def _compute(self, p: int) -> CrossPhase:
        dh, ref, freqs = self._dh, self._ref, self._freqs
        fs: float | None
        if isinstance(dh, DeltaH):
            y, fs, m = dh.dh, dh.fs_hz, dh.mask
        else:
            y, fs, m = np.atleast_2d(np.asarray(dh)), self._fs_hz, None
        if fs is None:
            raise RecordingError("fs_hz is needed with an array dh for the broadband method")
        fmax = float(freqs[-1])
        lines = [*freqs.tolist(), *self._exclude]
        for mains in MAINS_HZ:
            lines += [mains * j for j in range(1, int(fmax / mains) + 2)]
        mm = None if m is None else (m[ref] | m[p])
        return cross_spectral_phase(y[ref], y[p], fs, exclude_hz=lines, f_max_hz=fmax, mask=mm,
                                    f_low_hz=0.25 * float(freqs[0]))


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


def _speed_guess_disagreement(ctx: CycleContext, chosen: Candidate) -> str | None:
    """A warning when the data fixed a cycle count other than the speed guess's, else None."""
    pred = speed_guess_prediction(ctx)
    if pred is None or chosen.method == "speed-guess":
        return None
    n_guess = round((pred - ctx.wrapped_rad) / (2 * np.pi))
    n_data = round((chosen.unwrapped_rad - ctx.wrapped_rad) / (2 * np.pi))
    if n_data == n_guess:
        return None
    k, f = ctx.harmonic_index, ctx.frequency_hz
    return (f"harmonic {k + 1} ({f:g} Hz), probe {ctx.probe}: the {chosen.method} cycle count disagrees with "
            f"--speed-guess-m-s {ctx.speed_guess_m_s:g} by {n_data - n_guess:+d} cycles; "
            f"kept the data's ({chosen.method})")


def resolve_cycles(
    harmonics: Harmonics,
    x_m: ArrayLike,
    *,
    dh: DeltaH | ArrayLike | None = None,
    fs_hz: float | None = None,
    speed_guess_m_s: float | None = None,
    margin_min: float = 0.25,
    close_pair_premise: bool | Literal["auto"] = "auto",
    dispersion_tolerance: float = 0.05,
    exclude_hz: Sequence[float] = (),
) -> CycleResolution:
    """Fix the integer cycle count of every probe's phase relative to the most upstream probe.

    Harmonic by harmonic, probe by probe downstream, the first strategy of
    :data:`granchute.dispersion.CYCLE_STRATEGIES` that is safe fixes the count (docs/cycles.md).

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
        When ``close_pair_premise`` is a string other than ``"auto"``.
    """
    x = np.asarray(x_m, dtype=np.float64)
    P, K = harmonics.complex_amplitude.shape
    if x.shape != (P,):
        raise RecordingError(f"x_m has {x.size} positions for {P} probes; give one per probe")
    order = tuple(int(q) for q in np.argsort(x, kind="stable"))
    ref = order[0]
    premise = _close_pair_allowed(close_pair_premise, x, order)
    phase = np.full((P, K), np.nan)
    meth = np.full((P, K), None, dtype=object)
    marg = np.full((P, K), np.nan)
    phase[ref] = 0.0
    marg[ref] = np.inf
    resolved = phase.view()
    resolved.flags.writeable = False  # the strategies see the phases fixed so far, read-only
    broadband = _BroadbandPhases(dh, fs_hz, ref, harmonics.frequency_hz, exclude_hz)
    phi, perr = harmonics.phase_rad, harmonics.phase_err_rad
    warns: list[str] = []
    for k in range(K):
        for p in order[1:]:
            if not (math.isfinite(phi[p, k]) and math.isfinite(phi[ref, k])):
                continue  # a harmonic a masked fit could not determine
            ctx = CycleContext(
                harmonic_index=k, probe=p, frequency_hz=float(harmonics.frequency_hz[k]), x_m=x, order=order,
                wrapped_rad=wrap_phase(float(phi[p, k] - phi[ref, k])), phase_err_rad=perr[:, k],
                resolved_rad=resolved, margin_min=margin_min, dispersion_tolerance=dispersion_tolerance,
                speed_guess_m_s=speed_guess_m_s, close_pair_premise=premise,
                cross_phase=partial(broadband, p))
            chosen = first_candidate(ctx, CYCLE_STRATEGIES)
            if chosen is None:
                continue
            note = _speed_guess_disagreement(ctx, chosen)
            if note is not None:
                warns.append(note)
            phase[p, k], meth[p, k], marg[p, k] = chosen.unwrapped_rad, chosen.method, chosen.margin
    return CycleResolution(reference=ref, phase_rad=phase, method=meth, margin=marg, warnings=tuple(warns))
