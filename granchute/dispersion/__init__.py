"""Dispersion relation from probes: spatial growth rate σ(f) and phase velocity v_φ(f).

Forterre & Pouliquen (2003), §3.3, eqs. (3.1)–(3.2): with δh_f = a_0 e^{σx} cos(2π f (t − x/v_φ)),

    σ(f) = ln(a_f(x2)/a_f(x1)) / (x2 − x1),        v_φ(f) = 2π (x2 − x1) f / (φ_f(x2) − φ_f(x1)),

for every probe pair, and (their fig. 7) from exponential fits over all probes: ln a = ln a0 + σ x
and φ = φ0 + (2π f / v_φ) x, weighted by the 1σ errors of each harmonic (docs/signal.md).

Measured phases are known modulo 2π; the integer cycle count is fixed per harmonic and probe by
the first safe strategy of the ordered registry :data:`CYCLE_STRATEGIES` (docs/cycles.md). When no
strategy is safe the phase velocity is ``None`` with a warning — never a silent guess. σ never
needs the cycle count.

Modules
-------
``_table``
    The result types :class:`DispersionEntry` and :class:`DispersionTable`.
``_strategies``
    The cycle-count strategies, one small pure function each, and their order.
``_cycles``
    :func:`resolve_cycles`: the strategies applied to every harmonic and probe.
``_noise``
    :func:`pair_error_factor`: errors of σ and v_φ under noise correlated between probes.
``_fit``
    :func:`dispersion_from_probes`: pair formulas and multi-probe fits with their errors.
``_analyze``
    :func:`analyze_recording` and :func:`analyze_file`: the whole chain on a recording.
``_same_flow``
    :func:`analyze_same_flow`: recordings of one flow, cycle counts chained across frequency, and
    the amplitude linearity check.
``_scan``
    :func:`analyze_scan`: a fixed reference probe and a moved one (Forterre & Pouliquen 2003, fig. 10).
"""

from __future__ import annotations

from granchute.dispersion._analyze import analyze_file, analyze_recording
from granchute.dispersion._cycles import MAINS_HZ, CycleResolution, resolve_cycles
from granchute.dispersion._fit import dispersion_from_probes, with_cycles
from granchute.dispersion._noise import pair_error_factor, pair_error_factors
from granchute.dispersion._same_flow import (
    EntryLinearity,
    SameFlowResult,
    analyze_same_flow,
    check_same_flow,
    fundamental_speed_m_s,
)
from granchute.dispersion._scan import ScanResult, analyze_scan
from granchute.dispersion._strategies import (
    CYCLE_STRATEGIES,
    Candidate,
    CycleContext,
    CycleStrategy,
    first_candidate,
)
from granchute.dispersion._table import DispersionEntry, DispersionTable

__all__ = [
    "CYCLE_STRATEGIES",
    "MAINS_HZ",
    "Candidate",
    "CycleContext",
    "CycleResolution",
    "CycleStrategy",
    "DispersionEntry",
    "DispersionTable",
    "EntryLinearity",
    "SameFlowResult",
    "ScanResult",
    "analyze_file",
    "analyze_recording",
    "analyze_same_flow",
    "analyze_scan",
    "check_same_flow",
    "dispersion_from_probes",
    "first_candidate",
    "fundamental_speed_m_s",
    "pair_error_factor",
    "pair_error_factors",
    "resolve_cycles",
    "with_cycles",
]
