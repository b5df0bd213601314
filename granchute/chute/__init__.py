"""The virtual chute: inlet forcing, exact linear propagation, and the nonlinear finite-volume solver.

* :mod:`granchute.chute.forcing`: the air jet, sines, user waveforms and natural noise at the nozzle;
* :mod:`granchute.chute.linear`: exact linear propagation of the inlet signal to the probes;
* :mod:`granchute.chute.friction`: the basal friction with its static branch;
* :mod:`granchute.chute.solver`: the nonlinear depth-averaged solver (probes only, mass balance);
* :mod:`granchute.chute.boundaries`: its inflows (:class:`ModeInflow`, ``DischargeInflow``) and ghost cells.

Behind :func:`solve`: one time loop (``_timeloop``) and two steppers with the same interface, numpy
(``_numpy_step``) and numba (``_numba``), both reading the scheme's parameters from one typed
structure (``_scheme.SchemeParameters``); the numerics are in ``docs/solver.md``.

The chute uses :mod:`granchute.theory` and :mod:`granchute.materials`; the analysis side never imports it.
Importing this package has no side effects (numba, if installed, is imported only when a run uses it).
"""

from granchute.chute.forcing import WAVEFORMS, HarmonicSignal, InletSignal, NoiseSignal, make_forcing, natural_noise
from granchute.chute.linear import propagate, transfer
from granchute.chute.solver import SOLVERS, ModeInflow, Problem, Solution, SolverConfig, solve

__all__ = [
    "SOLVERS",
    "WAVEFORMS",
    "HarmonicSignal",
    "InletSignal",
    "ModeInflow",
    "NoiseSignal",
    "Problem",
    "Solution",
    "SolverConfig",
    "make_forcing",
    "natural_noise",
    "propagate",
    "solve",
    "transfer",
]
