"""Nonlinear finite-volume solver of the depth-averaged granular flow equations.

Equations (Forterre & Pouliquen 2003, eq. 4.1-4.2, with K = 1, plus the viscous term of Gray & Edwards
2014; ``docs/physics.md``), for h(x, t) and q = h u::

    dh/dt + dq/dx = 0,
    dq/dt + d/dx(alpha q^2/h + g cos(theta) h^2 / 2) = g cos(theta) h (tan theta - mu(h, u) sgn u)
                                                     + d/dx(nu h^{3/2} du/dx).

Scheme (``docs/solver.md``):

* MUSCL reconstruction of h and q: by default the third-order kappa = 1/3 upwind-biased reconstruction
  limited by Koren's limiter (``"koren"``), or the second-order slope limiters ``"mc"``, ``"minmod"``,
  ``"vanleer"``, or ``"none"`` (the unlimited central slope); HLL fluxes with the wave speeds of the alpha
  system, alpha u +/- sqrt(alpha (alpha - 1) u^2 + g cos(theta) h); second-order central viscous face
  fluxes; all advanced by the three-stage third-order SSP Runge-Kutta method of Shu & Osher (1988)
  (``"ssp-rk3"``, default) or Heun's two-stage method (``"ssp-rk2"``);
* friction and gravity as a pointwise source, Strang-split around the transport step: half steps
  solved implicitly per cell, by the trapezoidal rule (second order; a quadratic in closed form,
  :meth:`granchute.chute.friction.FrictionLaw.trapezoidal_speed`) on the flowing branch, and by
  backward Euler with the Coulomb static test where a cell is at rest, stops or is in the static
  interpolation region (:mod:`granchute.chute.friction`). A cell stays at rest while
  |u* + s g cos(theta) tan(theta)| <= s g cos(theta) mu_s(h) over a sub-step s (Bouchut / Mangeney);
* well-balanced: a uniform steady flow has identical face fluxes (their differences vanish exactly)
  and is a fixed point of the friction step, so it stays uniform to round-off;
* boundaries: periodic, or open with an inflow (:class:`ModeInflow`: the discharge of the forced
  downstream mode, or :class:`DischargeInflow`: any prescribed q(t)), the characteristic count chosen
  from the base state (subcritical: q imposed and h extrapolated; supercritical: h and q imposed), and a
  zero-gradient outflow behind a sponge layer that relaxes to the base state (non-reflecting);
* adaptive time step dt = min(cfl dx / max|lambda|, viscous_safety dx^2 / (2 max nu sqrt(h)));
* probes record h(x_p, t) only, linearly interpolated in space between cell centres (constant within
  the first and last half cells) and in time
  between steps, at the requested output rate; fields are kept only when asked (``store_final``);
* a mass-balance check: M(t) - M(0) - (inflow - outflow) - sponge source, relative to M(0).

Solvers are registered by name in :data:`SOLVERS`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.chute._numpy_step import NumpyStepper
from granchute.chute._numpy_step import friction_step as _friction_step  # noqa: F401 - imported from here by tests
from granchute.chute._scheme import (
    LIMITER_CODES,
    NG,
    SchemeParameters,
    Stepper,
    friction_parameters,
    max_wave_speed,
)
from granchute.chute._timeloop import ProbeRecorder, TimeStepping, run_time_loop
from granchute.chute.boundaries import DischargeInflow, Inflow, ModeInflow
from granchute.chute.friction import FrictionLaw
from granchute.errors import NumericalError, OptionError, PhysicsDomainError
from granchute.materials import GRAVITY_M_S2, Material
from granchute.theory import FlowState

__all__ = [
    "INTEGRATORS",
    "LIMITERS",
    "NG",
    "SOLVERS",
    "DischargeInflow",
    "Inflow",
    "Limiter",
    "ModeInflow",
    "Problem",
    "Solution",
    "SolverConfig",
    "numba_available",
    "solve",
]

log = logging.getLogger("granchute.chute")

FloatArray = NDArray[np.float64]
Limiter = Literal["koren", "mc", "minmod", "vanleer", "none"]
LIMITERS: tuple[Limiter, ...] = ("koren", "mc", "minmod", "vanleer", "none")
Integrator = Literal["ssp-rk3", "ssp-rk2"]
INTEGRATORS: tuple[Integrator, ...] = ("ssp-rk3", "ssp-rk2")
_FRICTION_SCHEMES = ("trapezoidal", "backward-euler")
_BACKENDS = ("auto", "numpy", "numba")


# =============================================================================== problem
@dataclass(frozen=True, eq=False)
class Problem:
    """A chute problem for :func:`solve`.

    Attributes
    ----------
    material : Material
        The granular material (friction law and static branch parameters).
    theta_deg : float
        Inclination [deg].
    base_h_m, base_u_m_s : float
        Base state [m], [m/s]: the initial uniform state, the sponge's target and the inflow's mean.
    alpha : float
        Shape factor <u^2>/<u>^2.
    nu_m32_s : float
        Viscosity nu [m^{3/2}/s] of the term d/dx(nu h^{3/2} du/dx); 0 switches it off (inviscid).
    static_branch : bool
        Use the static branch of the friction (material can stop).
    boundary : {"periodic", "open"}
        Periodic box, or inflow at x = 0 and outflow at x = L.
    inflow : Inflow or None
        Inlet condition for ``boundary="open"`` (default: the constant base discharge).
    sponge_length_m : float
        Length of the sponge layer at the outlet [m] (open boundaries only).
    sponge_rate_per_s : float
        Largest relaxation rate in the sponge [1/s]; it grows as ((x - x_s)/L_s)^2.
    """

    material: Material
    theta_deg: float
    base_h_m: float
    base_u_m_s: float
    alpha: float = 1.0
    nu_m32_s: float = 0.0
    static_branch: bool = True
    boundary: Literal["periodic", "open"] = "periodic"
    inflow: Inflow | None = None
    sponge_length_m: float = 0.0
    sponge_rate_per_s: float = 30.0

    @classmethod
    def from_state(cls, material: Material, state: FlowState, **options: object) -> Problem:
        """A problem on the base state of :func:`granchute.theory.flow_state` (nu from its model)."""
        return cls(material=material, theta_deg=state.theta_deg, base_h_m=state.h_m, base_u_m_s=state.u_m_s,
                   alpha=state.alpha, nu_m32_s=state.nu_m32_s, **options)  # type: ignore[arg-type]


@dataclass(frozen=True)
class SolverConfig:
    """Numerical settings of :func:`solve`.

    Attributes
    ----------
    cfl : float
        Courant number of the transport step (<= 0.5 for the limited MUSCL / SSP-RK schemes).
    limiter : {"koren", "mc", "minmod", "vanleer", "none"}
        Reconstruction. ``"koren"`` (default): the third-order kappa = 1/3 upwind-biased reconstruction,
        limited by Koren's phi(r) = max(0, min(2r, (1 + 2r)/3, 2)); the others are second-order slope
        limiters; ``"none"`` is the unlimited central slope (smooth problems only).
    integrator : {"ssp-rk3", "ssp-rk2"}
        Shu-Osher three-stage third-order (default) or Heun two-stage second-order SSP Runge-Kutta.
    viscous_safety : float
        Fraction of the explicit viscous limit dx^2 / (2 nu sqrt(h)) used.
    friction_scheme : {"trapezoidal", "backward-euler"}
        Implicit rule of the friction half steps on the flowing branch (static cells always use
        backward Euler with the Coulomb test).
    max_steps : int
        Refuse runs that would need more steps (NumericalError names the limiting constraint).
    check_every : int
        Steps between NaN checks (h >= 0 is checked every step).
    h_dry_m : float
        Below this thickness a cell is treated as empty (u = 0).
    backend : {"auto", "numpy", "numba"}
        ``"numba"``: the fused compiled step of :mod:`granchute.chute._numba` (about 8x faster at 2000
        cells; needs ``pip install 'granchute[fast]'``); ``"numpy"``: the vectorised reference path;
        ``"auto"``: numba when installed, numpy otherwise. Both give the same results to round-off.
    """

    cfl: float = 0.45
    limiter: Limiter = "koren"
    integrator: Integrator = "ssp-rk3"
    viscous_safety: float = 0.5
    friction_scheme: Literal["trapezoidal", "backward-euler"] = "trapezoidal"
    max_steps: int = 5_000_000
    check_every: int = 25
    h_dry_m: float = 1e-9
    backend: Literal["auto", "numpy", "numba"] = "auto"

    def __post_init__(self) -> None:
        if not 0 < self.cfl <= 0.5:
            raise PhysicsDomainError(f"cfl={self.cfl!r} must lie in (0, 0.5] for the limited MUSCL / SSP-RK schemes")
        if self.limiter not in LIMITERS:
            raise OptionError(f"limiter={self.limiter!r} is not one of {LIMITERS}")
        if self.integrator not in INTEGRATORS:
            raise OptionError(f"integrator={self.integrator!r} is not one of {INTEGRATORS}")
        if not 0 < self.viscous_safety <= 1:
            raise PhysicsDomainError(f"viscous_safety={self.viscous_safety!r} must lie in (0, 1]")
        if self.friction_scheme not in _FRICTION_SCHEMES:
            raise OptionError(f"friction_scheme={self.friction_scheme!r} is not one of {_FRICTION_SCHEMES}")
        if self.backend not in _BACKENDS:
            raise OptionError(f"backend={self.backend!r} is not one of {_BACKENDS}")


@dataclass(frozen=True, eq=False)
class Solution:
    """Probe traces and run statistics of :func:`solve`.

    Attributes
    ----------
    t_s : ndarray, shape (n_t,)
        Output times [s].
    probe_x_m : ndarray, shape (n_probes,)
        Probe positions [m].
    h_m : ndarray, shape (n_probes, n_t)
        Thickness at the probes [m].
    n_cells : int
        Cells of the grid.
    dx_m : float
        Cell size [m].
    n_steps : int
        Time steps taken.
    dt_min_s, dt_max_s : float
        Smallest and largest step [s].
    steps_limited_by : dict
        Steps whose dt was set by ``"cfl"``, ``"viscous"`` or ``"output"`` (the end time).
    mass_initial_m2, mass_final_m2, mass_inflow_m2, mass_outflow_m2, mass_sponge_m2 : float
        Mass budget per unit width [m^2].
    mass_balance_error : float
        |M(T) - M(0) - inflow + outflow - sponge| / M(0).
    min_h_m : float
        Smallest thickness met [m].
    wall_time_s : float
        Wall-clock time of the time loop [s].
    x_m, final_h_m, final_q_m2_s : ndarray or None
        Cell centres and final fields, only with ``store_final=True``.
    """

    t_s: FloatArray
    probe_x_m: FloatArray
    h_m: FloatArray
    n_cells: int
    dx_m: float
    n_steps: int
    dt_min_s: float
    dt_max_s: float
    steps_limited_by: dict[str, int]
    mass_initial_m2: float
    mass_final_m2: float
    mass_inflow_m2: float
    mass_outflow_m2: float
    mass_sponge_m2: float
    mass_balance_error: float
    min_h_m: float
    wall_time_s: float
    x_m: FloatArray | None = None
    final_h_m: FloatArray | None = None
    final_q_m2_s: FloatArray | None = None

    @property
    def cell_updates(self) -> int:
        """n_cells x n_steps."""
        return self.n_cells * self.n_steps

    @property
    def cell_updates_per_s(self) -> float:
        """Throughput [cell-updates/s]."""
        return self.cell_updates / max(self.wall_time_s, 1e-12)

    def to_dict(self) -> dict[str, object]:
        """Run statistics (no traces): grid, steps, dt limits, mass budget, throughput."""
        return {"n_cells": self.n_cells, "dx_m": self.dx_m, "n_steps": self.n_steps, "dt_min_s": self.dt_min_s,
                "dt_max_s": self.dt_max_s, "steps_limited_by": dict(self.steps_limited_by),
                "mass_balance_error": self.mass_balance_error, "min_h_m": self.min_h_m,
                "wall_time_s": self.wall_time_s, "cell_updates_per_s": self.cell_updates_per_s}


# =============================================================================== set-up
def numba_available() -> bool:
    """Whether the optional compiled kernel can be used (numba importable)."""
    import importlib.util

    return importlib.util.find_spec("numba") is not None


def _use_numba(backend: str) -> bool:
    """Resolve ``SolverConfig.backend`` (validated there) to the numba stepper or not."""
    if backend == "numba" and not numba_available():
        from granchute.errors import MissingDependencyError

        raise MissingDependencyError(
            "backend='numba' needs the optional package 'numba': install it with "
            "`pip install 'granchute[fast]'`, or use backend='numpy'"
        )
    return backend == "numba" or (backend == "auto" and numba_available())


def _check_problem(problem: Problem) -> None:
    """Refuse a slope, shape factor, viscosity or boundary outside the solver's domain."""
    th = float(problem.theta_deg)
    if not (0.0 < th < 90.0):
        raise PhysicsDomainError(f"theta_deg={th!r} must lie in (0, 90)")
    if problem.alpha < 1:
        raise PhysicsDomainError(f"alpha={problem.alpha!r} must be >= 1")
    if problem.nu_m32_s < 0:
        raise PhysicsDomainError(
            f"nu_m32_s={problem.nu_m32_s!r} < 0: the viscous equations are ill-posed (theta outside "
            f"(delta1, delta2)); use an angle inside the flowing range"
        )
    if problem.boundary not in ("periodic", "open"):
        raise OptionError(f"boundary={problem.boundary!r} is not 'periodic' or 'open'")


def _check_run(n_cells: int, length_m: float, t_end_s: float, output_fs_hz: float) -> None:
    """Refuse a grid, duration or output rate that cannot be run."""
    if n_cells < 4:
        raise PhysicsDomainError(f"n_cells={n_cells!r} must be >= 4")
    if not (math.isfinite(length_m) and length_m > 0):
        raise PhysicsDomainError(f"length_m={length_m!r} must be a positive length")
    if not (math.isfinite(t_end_s) and t_end_s > 0):
        raise PhysicsDomainError(f"t_end_s={t_end_s!r} must be a positive duration")
    if not (math.isfinite(output_fs_hz) and output_fs_hz > 0):
        raise PhysicsDomainError(f"output_fs_hz={output_fs_hz!r} must be a positive rate")


class _Grid(NamedTuple):
    """n cells of size dx on [0, L], centres x_i = (i + 1/2) dx [m]."""

    n: int
    dx: float
    length: float
    x: FloatArray


def _grid(n_cells: int, length_m: float) -> _Grid:
    n = int(n_cells)
    dx = length_m / n
    return _Grid(n, dx, length_m, np.asarray((np.arange(n) + 0.5) * dx, dtype=np.float64))


def _probe_recorder(probe_x_m: ArrayLike, grid: _Grid, t_output_start_s: float, t_end_s: float,
                    output_fs_hz: float) -> tuple[FloatArray, ProbeRecorder]:
    """Probe positions and their recorder: linear interpolation between interior cell centres, constant
    within the first and last half cells; outputs at t_output_start + j / output_fs <= t_end."""
    px = np.atleast_1d(np.asarray(probe_x_m, dtype=np.float64))
    if np.any(px < 0) or np.any(px > grid.length):
        raise PhysicsDomainError(f"probe_x_m={px.tolist()} must lie in the domain [0, {grid.length:g}] m")
    pos = np.clip(px / grid.dx - 0.5, 0.0, grid.n - 1.0)
    cell = np.minimum(np.floor(pos).astype(np.int64), grid.n - 2)
    n_out = max(0, math.floor((t_end_s - t_output_start_s) * output_fs_hz + 1e-9) + 1)
    t_out = t_output_start_s + np.arange(n_out) / output_fs_hz
    return px, ProbeRecorder(cell, pos - cell, t_out)


def _initial_fields(problem: Problem, initial: tuple[ArrayLike, ArrayLike] | None,
                    n: int) -> tuple[FloatArray, FloatArray]:
    """The initial cell averages (h, q): the uniform base state, or the given fields, checked."""
    if initial is None:
        return np.full(n, problem.base_h_m), np.full(n, problem.base_h_m * problem.base_u_m_s)
    h = np.array(initial[0], dtype=np.float64)
    q = np.array(initial[1], dtype=np.float64)
    if h.shape != (n,) or q.shape != (n,):
        raise PhysicsDomainError(f"initial fields must have shape ({n},), got {h.shape} and {q.shape}")
    if np.any(~np.isfinite(h)) or np.any(h < 0) or np.any(~np.isfinite(q)):
        raise PhysicsDomainError("initial h must be finite and >= 0, and q finite")
    return h, q


def _inflow(problem: Problem) -> Inflow | None:
    """The inlet condition (None: periodic); an open problem without one keeps the base discharge."""
    if problem.boundary == "periodic":
        return None
    if problem.inflow is not None:
        return problem.inflow
    qb = problem.base_h_m * problem.base_u_m_s
    return DischargeInflow(lambda t: qb)


def _sponge(problem: Problem, grid: _Grid, px: FloatArray) -> tuple[NDArray[np.int64], FloatArray]:
    """Cells of the outlet sponge and their relaxation rates, ((x - x_s) / L_s)^2 times the largest [1/s]."""
    if problem.boundary == "periodic" or problem.sponge_length_m <= 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    xs = grid.length - problem.sponge_length_m
    idx = np.flatnonzero(grid.x > xs).astype(np.int64)
    rate = problem.sponge_rate_per_s * ((grid.x[idx] - xs) / problem.sponge_length_m) ** 2
    if px.size and np.any(px > xs):
        raise PhysicsDomainError(
            f"probe_x_m={px.tolist()} reaches into the sponge layer (x > {xs:g} m); lengthen the domain"
        )
    return idx, rate


def _scheme_parameters(problem: Problem, config: SolverConfig, law: FrictionLaw, grid: _Grid,
                       sponge: tuple[NDArray[np.int64], FloatArray]) -> SchemeParameters:
    th = math.radians(float(problem.theta_deg))
    return SchemeParameters(
        dx=grid.dx, gp=GRAVITY_M_S2 * math.cos(th), tan_t=math.tan(th), alpha=float(problem.alpha),
        nu=float(problem.nu_m32_s), h_dry=float(config.h_dry_m), base_h=float(problem.base_h_m),
        base_q=problem.base_h_m * problem.base_u_m_s, limiter=LIMITER_CODES[config.limiter],
        rk3=config.integrator == "ssp-rk3", trapezoidal=config.friction_scheme == "trapezoidal",
        periodic=problem.boundary == "periodic", friction=friction_parameters(law),
        sponge_idx=sponge[0], sponge_rate=np.ascontiguousarray(sponge[1], dtype=np.float64),
    )


def _stepper(config: SolverConfig, params: SchemeParameters, law: FrictionLaw, inflow: Inflow | None,
             n: int) -> Stepper:
    """The numba stepper when the backend asks for it and numba is there, else the numpy one."""
    if not _use_numba(config.backend):
        return NumpyStepper(params, law, inflow, n)
    from granchute.chute import _numba

    return _numba.NumbaStepper(params, inflow, n)


def mass_balance_error(mass_initial: float, mass_final: float, inflow: float, outflow: float,
                       sponge: float) -> float:
    """|M(T) - M(0) - (inflow - outflow) - sponge| / M(0): the scheme's conservation error."""
    return abs(mass_final - mass_initial - (inflow - outflow) - sponge) / mass_initial


# =============================================================================== driver
def solve(problem: Problem, *, n_cells: int, length_m: float, t_end_s: float, probe_x_m: ArrayLike,
          output_fs_hz: float, t_output_start_s: float = 0.0,
          initial: tuple[ArrayLike, ArrayLike] | None = None, config: SolverConfig = SolverConfig(),
          store_final: bool = False) -> Solution:
    """Integrate the depth-averaged equations on [0, L] and record h at the probes.

    Parameters
    ----------
    problem : Problem
        Material, slope, base state, viscosity, boundaries.
    n_cells : int, keyword-only
        Number of cells; dx = L / n_cells.
    length_m : float, keyword-only
        Domain length L [m] (the box period for ``boundary="periodic"``).
    t_end_s : float, keyword-only
        Final time [s] (the run starts at t = 0).
    probe_x_m : array_like, keyword-only
        Probe positions in [0, L] [m].
    output_fs_hz : float, keyword-only
        Output rate of the probe traces [Hz].
    t_output_start_s : float, keyword-only
        First output time [s]; outputs at t_output_start + j / output_fs <= t_end.
    initial : (h, q), keyword-only, optional
        Initial cell averages [m], [m^2/s] of shape (n_cells,); default: the uniform base state.
    config : SolverConfig, keyword-only
        Numerical settings.
    store_final : bool, keyword-only
        Also return the final fields (otherwise only the probe traces are kept).

    Returns
    -------
    Solution
        Probe traces, mass budget and step statistics.

    Raises
    ------
    NumericalError
        If the time step needed (CFL or viscous limit) would take more than ``config.max_steps`` steps
        (the message names the limit and the way out), if h < 0 or NaN appear, or if dt collapses.
    PhysicsDomainError
        If the problem or the run lies outside the solver's domain (the message names the value).
    OptionError
        If ``problem.boundary`` is not a known boundary.
    """
    _check_problem(problem)
    _check_run(n_cells, length_m, t_end_s, output_fs_hz)
    law = FrictionLaw.from_material(problem.material, static=problem.static_branch)
    law.check_base_flow(problem.base_h_m, problem.base_u_m_s, problem.theta_deg, material_name=problem.material.name)
    grid = _grid(n_cells, length_m)
    px, probes = _probe_recorder(probe_x_m, grid, t_output_start_s, t_end_s, output_fs_hz)
    h, q = _initial_fields(problem, initial, grid.n)
    inflow = _inflow(problem)
    params = _scheme_parameters(problem, config, law, grid, _sponge(problem, grid, px))
    stepper = _stepper(config, params, law, inflow, grid.n)
    mass0 = float(h.sum() * grid.dx)
    probes.start(h, 0.0)
    ts = TimeStepping(t_end_s=t_end_s, dx_m=grid.dx, cfl=config.cfl, viscous_safety=config.viscous_safety,
                      nu_m32_s=problem.nu_m32_s, max_steps=config.max_steps, check_every=config.check_every,
                      periodic=params.periodic)
    run = run_time_loop(stepper, h, q, ts=ts, s_max=max_wave_speed(h, q, params), probes=probes, x_m=grid.x)
    h, q = run.h, run.q
    if not math.isfinite(float(h.sum() + q.sum())):
        raise NumericalError("NaN or infinity in the final state; lower cfl or refine the grid")
    mass1 = float(h.sum() * grid.dx)
    err = mass_balance_error(mass0, mass1, run.mass_inflow_m2, run.mass_outflow_m2, run.mass_sponge_m2)
    log.debug("solver: %d cells, %d steps, %.3g s wall, %.3g cell-updates/s, dt limits %s, mass error %.2e",
              grid.n, run.n_steps, run.wall_time_s, grid.n * run.n_steps / max(run.wall_time_s, 1e-12),
              run.steps_limited_by, err)
    k = probes.count
    return Solution(
        t_s=probes.t_out[:k], probe_x_m=px, h_m=probes.traces[:, :k], n_cells=grid.n, dx_m=grid.dx,
        n_steps=run.n_steps, dt_min_s=run.dt_min_s if run.n_steps else 0.0, dt_max_s=run.dt_max_s,
        steps_limited_by=run.steps_limited_by, mass_initial_m2=mass0, mass_final_m2=mass1,
        mass_inflow_m2=run.mass_inflow_m2, mass_outflow_m2=run.mass_outflow_m2, mass_sponge_m2=run.mass_sponge_m2,
        mass_balance_error=err, min_h_m=run.min_h_m, wall_time_s=run.wall_time_s,
        x_m=grid.x if store_final else None, final_h_m=h.copy() if store_final else None,
        final_q_m2_s=q.copy() if store_final else None,
    )


SOLVERS: dict[str, Callable[..., Solution]] = {"muscl-hll": solve}
"""Registered nonlinear solvers: name -> ``solve(problem, **options)``."""
