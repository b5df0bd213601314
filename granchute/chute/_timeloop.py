"""The time loop of the nonlinear solver, the same for both steppers.

Each step takes the adaptive time step dt = min(cfl dx / max|lambda|, viscous_safety dx^2 / (2 nu
sqrt(h_max))) (``docs/solver.md``, "Time step"), refuses runs that would exceed the step budget, lets
the stepper advance the fields, checks positivity and finiteness, accumulates the boundary and sponge
mass fluxes, and records h at the probes, linearly interpolated in time between steps.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from granchute.chute._scheme import Stepper
from granchute.errors import NumericalError

__all__ = ["LoopResult", "ProbeRecorder", "TimeStepping", "check_step_budget", "run_time_loop", "time_step_limit"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TimeStepping:
    """Settings of the time loop.

    Attributes
    ----------
    t_end_s : float
        Final time [s].
    dx_m : float
        Cell size [m].
    cfl, viscous_safety : float
        Fractions of the CFL and explicit viscous limits.
    nu_m32_s : float
        Viscosity [m^{3/2}/s].
    max_steps, check_every : int
        Step budget; steps between NaN checks.
    periodic : bool
        No boundary mass fluxes to accumulate.
    """

    t_end_s: float
    dx_m: float
    cfl: float
    viscous_safety: float
    nu_m32_s: float
    max_steps: int
    check_every: int
    periodic: bool


class ProbeRecorder:
    """h at the probes, linearly interpolated in space between cell centres and in time between steps.

    Parameters
    ----------
    cell : ndarray of int
        Left cell of each probe's interpolation.
    weight : ndarray
        Weight of the right cell, in [0, 1].
    t_out_s : ndarray
        Output times [s].
    """

    def __init__(self, cell: NDArray[np.int64], weight: FloatArray, t_out_s: FloatArray):
        self.cell, self.weight, self.t_out = cell, weight, t_out_s
        self.traces = np.empty((cell.size, t_out_s.size))
        self.count = 0
        self.previous = np.zeros(cell.size)

    def at_probes(self, h: FloatArray) -> FloatArray:
        """h interpolated at the probes [m]."""
        return h[self.cell] * (1 - self.weight) + h[self.cell + 1] * self.weight

    def start(self, h: FloatArray, t: float) -> None:
        """Record the initial field at every output time <= t."""
        self.previous = self.at_probes(h)
        while self.count < self.t_out.size and self.t_out[self.count] <= t + 1e-12:
            self.traces[:, self.count] = self.previous
            self.count += 1

    def advance(self, h: FloatArray, t: float, dt: float) -> None:
        """Record every output time in (t, t + dt] from the fields before and after the step."""
        cur = self.at_probes(h)
        t_new = t + dt
        while self.count < self.t_out.size and self.t_out[self.count] <= t_new + 1e-12:
            a = (self.t_out[self.count] - t) / dt
            self.traces[:, self.count] = self.previous + a * (cur - self.previous)
            self.count += 1
        self.previous = cur


@dataclass
class LoopResult:
    """What the time loop leaves: the final fields, step statistics and the boundary mass budget [m^2]."""

    h: FloatArray
    q: FloatArray
    n_steps: int
    dt_min_s: float
    dt_max_s: float
    steps_limited_by: dict[str, int]
    mass_inflow_m2: float
    mass_outflow_m2: float
    mass_sponge_m2: float
    min_h_m: float
    wall_time_s: float


def time_step_limit(s_max: float, h_max: float, ts: TimeStepping, t: float) -> tuple[float, str]:
    """The stable time step [s] and the constraint that sets it, ``"cfl"`` or ``"viscous"``."""
    if not s_max > 0:
        raise NumericalError(f"no wave speed at t={t:g} s (h = 0 everywhere?)")
    dx = ts.dx_m
    dt = ts.cfl * dx / s_max
    lim = "cfl"
    if ts.nu_m32_s > 0:
        dt_v = ts.viscous_safety * (dx * dx) / (2.0 * ts.nu_m32_s * math.sqrt(h_max))
        if dt_v < dt:
            dt, lim = dt_v, "viscous"
    return dt, lim


def check_step_budget(ts: TimeStepping, t: float, dt: float, lim: str, steps: int) -> None:
    """Refuse a run whose remaining steps at ``dt`` would exceed ``max_steps`` (the message names the limit)."""
    need = (ts.t_end_s - t) / dt
    if steps + need > ts.max_steps:
        which = ("viscous limit dt = viscous_safety dx^2/(2 nu sqrt(h))" if lim == "viscous"
                 else "CFL limit dt = cfl dx / max|lambda|")
        raise NumericalError(
            f"the {which} = {dt:.3g} s (dx = {ts.dx_m:.3g} m) needs about {steps + need:.3g} steps, more than "
            f"max_steps={ts.max_steps}; use a coarser grid (larger dx), a shorter run, or raise max_steps"
        )


def _check_fields(h: FloatArray, q: FloatArray, *, h_min: float, t_new: float, steps: int, ts: TimeStepping,
                  x_m: FloatArray) -> None:
    """Positivity every step, finiteness every ``check_every`` steps."""
    if h_min < 0:
        i = int(np.argmin(h))
        raise NumericalError(
            f"h = {h_min:.3g} m < 0 at x = {x_m[i]:.4g} m, t = {t_new:.4g} s: the scheme lost positivity; "
            f"lower cfl (now {ts.cfl})"
        )
    if steps % ts.check_every == 0 and not math.isfinite(float(h.sum() + q.sum())):
        raise NumericalError(f"NaN or infinity at t = {t_new:.4g} s; lower cfl or refine the grid")


def run_time_loop(stepper: Stepper, h: FloatArray, q: FloatArray, *, ts: TimeStepping, s_max: float,
                  probes: ProbeRecorder, x_m: FloatArray) -> LoopResult:
    """Advance (h, q) from t = 0 to ``ts.t_end_s`` with ``stepper``, recording the probes.

    Parameters
    ----------
    stepper : Stepper
        The numpy or the numba stepper.
    h, q : ndarray
        Initial fields [m], [m^2/s].
    ts : TimeStepping
        Loop settings.
    s_max : float
        Largest wave speed of the initial fields [m/s].
    probes : ProbeRecorder
        Receives h after every step (its initial record already taken).
    x_m : ndarray
        Cell centres [m], for messages.
    """
    t_end = ts.t_end_s
    counts = {"cfl": 0, "viscous": 0, "output": 0}
    m_in = m_out = m_sponge = 0.0
    t = 0.0
    steps = 0
    dt_min, dt_max = math.inf, 0.0
    h_min = float(h.min())
    h_max = float(h.max())
    wall0 = time.perf_counter()
    while t < t_end - 1e-12 * max(1.0, t_end):
        dt, lim = time_step_limit(s_max, h_max, ts, t)
        if steps % 1000 == 0:
            check_step_budget(ts, t, dt, lim, steps)
        if t + dt >= t_end:
            dt, lim = t_end - t, "output"
        if dt < 1e-14 * max(1.0, t_end):
            raise NumericalError(f"dt={dt:.3g} s collapsed at t={t:g} s; the solution is singular there")
        counts[lim] += 1
        r = stepper.step(h, q, t, dt)
        h, q, h_max, s_max = r.h, r.q, r.h_max, r.s_max
        if not ts.periodic:
            m_in += r.mass_in
            m_out += r.mass_out
            m_sponge += r.mass_sponge
        t_new = t + dt
        steps += 1
        dt_min, dt_max = min(dt_min, dt), max(dt_max, dt)
        _check_fields(h, q, h_min=r.h_min, t_new=t_new, steps=steps, ts=ts, x_m=x_m)
        h_min = min(h_min, r.h_min)
        probes.advance(h, t, dt)
        t = t_new
    wall = time.perf_counter() - wall0
    return LoopResult(h=h, q=q, n_steps=steps, dt_min_s=dt_min, dt_max_s=dt_max, steps_limited_by=counts,
                      mass_inflow_m2=m_in, mass_outflow_m2=m_out, mass_sponge_m2=m_sponge, min_h_m=h_min,
                      wall_time_s=wall)
