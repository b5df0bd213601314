"""The cycle-count strategies of granchute.dispersion, each alone: a case it resolves with a closed-form
answer and a case it must decline; the registry's order is the documented one (docs/cycles.md)."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from granchute.dispersion import CYCLE_STRATEGIES, Candidate, CycleContext, first_candidate
from granchute.dispersion import _strategies as strategies
from granchute.errors import OptionError

TWO_PI = 2 * math.pi
X = np.array([0.0, 0.1, 0.5])  # probe 0 is the reference, probe 1 next to it


def _ctx(probe: int = 2, k: int = 0, wrapped_cycles: float = 0.0, **kw) -> CycleContext:
    """A context at f = 1 Hz with small, equal phase errors and nothing resolved but the reference."""
    resolved = np.full((3, 2), np.nan)
    resolved[0] = 0.0
    base = dict(harmonic_index=k, probe=probe, frequency_hz=1.0 * (k + 1), x_m=X, order=(0, 1, 2),
                wrapped_rad=TWO_PI * wrapped_cycles, phase_err_rad=np.full(3, 1e-3), resolved_rad=resolved)
    return CycleContext(**{**base, **kw})


def _with_resolved(ctx: CycleContext, probe: int, k: int, cycles: float) -> CycleContext:
    r = ctx.resolved_rad.copy()
    r[probe, k] = TWO_PI * cycles
    return replace(ctx, resolved_rad=r)


class _CrossPhase:
    """Stands in for granchute.signal.CrossPhase: a phase delay linear in f (a constant delay), every
    bin coherent; ``propagating=False`` is common-mode content, with no delay."""

    def __init__(self, phase_rad: float, *, propagating: bool = True):
        self.frequency_hz = np.linspace(0.0, 2.0, 201)
        self.delay_s = phase_rad / TWO_PI if propagating else 0.0
        self.phase_rad = TWO_PI * self.delay_s * self.frequency_hz
        self.reliable = np.ones(self.frequency_hz.size, dtype=bool)
        self.consistency = np.ones(self.frequency_hz.size)

    def phase_at(self, f_hz: float) -> float:
        return float(np.interp(f_hz, self.frequency_hz, self.phase_rad))


# For every strategy: (context it resolves, expected (method, unwrapped cycles, margin)), context it declines.
# Wavenumber 3.3 cycles/m: probe 1 (0.1 m) at 0.33 cycles, probe 2 (0.5 m) at 1.65, wrapped to -0.35;
# a residual of c cycles from the nearest whole number gives the margin 0.5 - |c|.
CASES = {
    strategies.spatial_progressive: (
        _with_resolved(_ctx(wrapped_cycles=-0.35 + 0.1), 1, 0, 0.33),  # measured 0.1 cycle off the prediction
        ("progressive", 1.75, 0.4),
        _ctx(wrapped_cycles=-0.35),  # no probe resolved between the reference and probe 2
    ),
    strategies.broadband_cross_phase: (
        _ctx(wrapped_cycles=0.2, cross_phase=lambda: _CrossPhase(TWO_PI * 1.3)),
        ("broadband", 1.2, 0.4 - 3 * math.hypot(1e-3, 1e-3) / TWO_PI),  # the margin carries 3σ of the phases
        _ctx(wrapped_cycles=0.2, cross_phase=lambda: _CrossPhase(TWO_PI * 1.3, propagating=False)),
    ),
    strategies.harmonic_chain: (
        _with_resolved(_ctx(probe=1, k=1, wrapped_cycles=-0.25), 1, 0, 0.4),  # 0.8 predicted, 0.75 measured
        ("progressive", 0.75, 0.45),
        _with_resolved(_ctx(probe=2, k=1, wrapped_cycles=-0.25), 2, 0, 0.4),  # not next to the reference
    ),
    strategies.speed_guess: (
        _ctx(wrapped_cycles=0.25, speed_guess_m_s=0.5 / 1.35),  # 1.35 cycles predicted over 0.5 m
        ("speed-guess", 1.25, 0.4),
        _ctx(wrapped_cycles=0.25, speed_guess_m_s=0.5 / 1.75),  # half a cycle off: margin 0 < 0.25
    ),
    strategies.close_pair: (
        _ctx(probe=1, wrapped_cycles=-0.4, close_pair_premise=True),  # 0 < Δφ < 2π: 0.6 cycles
        ("close-pair-premise", 0.6, 0.4),
        _ctx(probe=1, wrapped_cycles=-0.4, close_pair_premise=False),
    ),
}


def test_every_strategy_has_cases():
    assert set(CASES) == set(CYCLE_STRATEGIES)


@pytest.mark.parametrize("strategy", CYCLE_STRATEGIES, ids=lambda s: s.__name__)
def test_strategy_resolves_its_closed_form_case(strategy):
    ctx, (method, cycles, margin), _ = CASES[strategy]
    got = strategy(ctx)
    assert isinstance(got, Candidate)
    assert got.method == method
    assert got.unwrapped_rad == pytest.approx(TWO_PI * cycles, rel=1e-12)
    assert got.margin == pytest.approx(margin, abs=1e-12)


@pytest.mark.parametrize("strategy", CYCLE_STRATEGIES, ids=lambda s: s.__name__)
def test_strategy_declines_what_it_cannot_fix(strategy):
    _, _, ctx = CASES[strategy]
    assert strategy(ctx) is None


def test_a_negative_delay_is_declined():
    # 0.05 cycles predicted, -0.25 measured: n = 0 lies within the margin but gives Δφ < 0 (an upstream wave)
    ctx = _ctx(wrapped_cycles=-0.25, speed_guess_m_s=0.5 / 0.05, margin_min=0.1)
    assert strategies.cycle_count(TWO_PI * 0.3) == (0, pytest.approx(0.2))
    assert strategies.speed_guess(ctx) is None
    assert strategies.speed_guess(replace(ctx, wrapped_rad=TWO_PI * 0.25, speed_guess_m_s=0.5 / 0.55)) is not None


def test_registry_order_is_the_documented_order():
    documented = re.findall(r"^\d+\. :func:`(\w+)`", strategies.__doc__, flags=re.MULTILINE)
    assert documented == [s.__name__ for s in CYCLE_STRATEGIES]
    assert documented == ["spatial_progressive", "broadband_cross_phase", "harmonic_chain", "speed_guess",
                          "close_pair"]


def test_first_candidate_keeps_the_first_that_does_not_decline():
    # the speed guess (1.35 cycles -> 1.25) comes before the close-pair premise (0.25 cycles)
    ctx = _ctx(probe=1, wrapped_cycles=0.25, speed_guess_m_s=0.1 / 1.35, close_pair_premise=True)
    assert strategies.close_pair(ctx) is not None
    got = first_candidate(ctx)
    assert got is not None and got.method == "speed-guess"
    assert got.unwrapped_rad == pytest.approx(TWO_PI * 1.25)
    assert first_candidate(ctx, (strategies.close_pair, strategies.speed_guess)).method == "close-pair-premise"
    assert first_candidate(_ctx(wrapped_cycles=0.25)) is None


def test_cycle_count_is_the_nearest_whole_number_and_its_margin():
    assert strategies.cycle_count(TWO_PI * 2.3) == (2, pytest.approx(0.2))
    assert strategies.cycle_count(-TWO_PI * 0.45) == (0, pytest.approx(0.05))


def test_close_pair_premise_must_be_bool_or_auto():
    from granchute.dispersion import resolve_cycles

    class _H:
        complex_amplitude = np.ones((2, 1), dtype=complex)

    with pytest.raises(OptionError, match="close_pair_premise"):
        resolve_cycles(_H(), [0.0, 0.1], close_pair_premise="yes")  # type: ignore[arg-type]


def test_bad_extraction_method_is_an_option_error():
    from granchute.dispersion import analyze_recording
    from granchute.recording import Recording

    rec = Recording(intensity=np.full((2, 100), 1000, dtype=np.int16), fs_hz=100.0, probe_x_m=(0.0, 0.1))
    with pytest.raises(OptionError, match="method='bogus'"):
        analyze_recording(rec, method="bogus")  # type: ignore[arg-type]
