"""The cost of a scene before it runs: peak memory and wall time, estimated from its sizes.

A scene's size is known before any work: the record holds ``duration_s * fs_hz`` samples per probe,
and the nonlinear solver advances ``n_cells`` cells over ``t_end / dt`` steps, with the CFL step
dt = cfl dx / max|lambda| and max|lambda| = u + sqrt(g h cos(theta)) = u (1 + 1/F) for the base
state (a lower bound of the steps: the viscous limit only shortens dt). :func:`check_cost` refuses
a scene whose estimate exceeds a limit, with a one-line message naming the value, the estimate and
the limit, unless ``allow_large``.

The constants are measured on a 2-core machine: the detector and the analysis take about
:data:`SECONDS_PER_SAMPLE` per probe sample (the glass-beads campaign of the README, 45 runs of
3 probes x 1e6 samples, 32 s on 2 cores), the solver about :data:`CELL_UPDATES_PER_S`
(``benchmarks/bench_chute.py`` at dx = 1 mm), and the detector holds about
:data:`BYTES_PER_SAMPLE` bytes per probe sample at once (five float64 arrays of the record).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from granchute.errors import SceneError

if TYPE_CHECKING:
    from granchute.scene import Plan, Scene

__all__ = ["BYTES_PER_SAMPLE", "CELL_UPDATES_PER_S", "MAX_SECONDS", "SECONDS_PER_SAMPLE", "Cost", "check_cost",
           "estimate_cost", "memory_limit_bytes"]

BYTES_PER_SAMPLE = 40.0
"""Peak bytes per probe sample of the record (detector: about five float64 arrays at once)."""
SECONDS_PER_SAMPLE = 5e-7
"""Wall time per probe sample of the record, detector and analysis [s]."""
CELL_UPDATES_PER_S = 6e6
"""Nonlinear solver throughput [cell-updates/s]."""
MAX_SECONDS = 3600.0
"""Longest estimated wall time of one scene run without ``allow_large`` [s]."""
_G = 9.81


def memory_limit_bytes() -> float:
    """Half of this machine's physical memory (4 GiB where it cannot be read)."""
    try:
        return 0.5 * os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 4.0 * 2**30


@dataclass(frozen=True)
class Cost:
    """The estimated cost of one scene run.

    Attributes
    ----------
    samples : int
        Record samples per probe (duration_s x fs_hz).
    n_probes : int
        Probes.
    memory_bytes : float
        Peak memory [bytes].
    seconds : float
        Wall time [s].
    cell_updates : float
        Solver cells x steps (0 on the linear path, or before planning).
    what : str
        The sizes the estimate comes from, for the messages.
    """

    samples: int
    n_probes: int
    memory_bytes: float
    seconds: float
    cell_updates: float
    what: str

    def to_dict(self) -> dict[str, Any]:
        """Plain data."""
        return {"samples": self.samples, "n_probes": self.n_probes, "memory_bytes": self.memory_bytes,
                "seconds": self.seconds, "cell_updates": self.cell_updates, "what": self.what}


def estimate_cost(scene: Scene, plan: Plan | None = None) -> Cost:
    """The memory and time of running ``scene`` (and its solver, when ``plan`` is on the nonlinear path).

    Parameters
    ----------
    scene : Scene
        The scene (enough for the record's cost; cheap, before :func:`granchute.scene.plan`).
    plan : Plan, optional
        Its plan: adds the flow series and the solver's cells x steps.
    """
    n_probes = len(scene.probe_x_m)
    samples = float(scene.duration_s) * float(scene.fs_hz)
    flow_fs = plan.flow_fs_hz if plan is not None else float(scene.flow_fs_hz or scene.fs_hz)
    flow_samples = (float(scene.duration_s) + 1.0) * flow_fs  # series, and the inlet noise over the same span
    memory = BYTES_PER_SAMPLE * n_probes * samples + 16.0 * max(n_probes, 2) * flow_samples
    what = f"{n_probes} probes x {samples:.3g} samples (duration_s = {scene.duration_s:g}, fs_hz = {scene.fs_hz:g})"
    cells = 0.0
    if plan is not None and plan.grid is not None:
        st = plan.state
        speed = st.u_m_s * (1.0 + 1.0 / st.froude) if st.froude > 0 else math.sqrt(_G * st.h_m)
        dt = 0.45 * plan.grid.dx_m / max(speed, 1e-9)
        steps = (plan.t0_s + float(scene.duration_s)) / dt
        cells = plan.grid.n_cells * steps
        memory += 8.0 * 16 * plan.grid.n_cells
        what += f", solver {plan.grid.n_cells} cells (dx = {plan.grid.dx_m * 1e3:.3g} mm) x {steps:.3g} steps"
    seconds = SECONDS_PER_SAMPLE * n_probes * samples + cells / CELL_UPDATES_PER_S
    return Cost(samples=int(min(samples, 2**62)), n_probes=n_probes, memory_bytes=memory, seconds=seconds,
                cell_updates=cells, what=what)


def _size(n_bytes: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if n_bytes >= scale:
            return f"{n_bytes / scale:.3g} {unit}"
    return f"{n_bytes / 1024:.3g} KiB"


def _duration(s: float) -> str:
    return f"{s / 3600:.3g} h" if s >= 3600 else f"{s:.3g} s"


def check_cost(scene: Scene, plan: Plan | None = None, *, allow_large: bool = False,
               where: str = "scene") -> Cost:
    """The cost of ``scene``; refused when above the memory or time limit, unless ``allow_large``.

    Raises
    ------
    SceneError
        Naming the sizes, the estimate, the limit, and the way out (smaller values, or the flag).
    """
    cost = estimate_cost(scene, plan)
    if allow_large:
        return cost
    mem_limit = memory_limit_bytes()
    if cost.memory_bytes > mem_limit:
        raise SceneError(f"{where}: {cost.what} needs about {_size(cost.memory_bytes)} of memory, above the limit "
                         f"{_size(mem_limit)} (half this machine's memory); shorten duration_s, lower fs_hz or use "
                         f"fewer probes, or give --allow-large")
    if cost.seconds > MAX_SECONDS:
        raise SceneError(f"{where}: {cost.what} takes about {_duration(cost.seconds)} per run, above the limit "
                         f"{_duration(MAX_SECONDS)}; shorten duration_s, lower fs_hz, use a coarser dx_mm or the "
                         f"linear solver, or give --allow-large")
    return cost
