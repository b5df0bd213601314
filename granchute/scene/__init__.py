"""Scenes: a virtual experiment described in TOML, planned into only the stages it needs, then run.

A scene (``docs/cli.md``, "Scene TOML") names the flow, the forcing, the probes, the record and the detector::

    [flow]
    material = "glass-beads"      # or "sand", or a [flow.material] table
    theta_deg = 29.0
    froude = 1.02                 # or h_mm = 3.0 (with velocity_m_s for a measured base state)
    model = "viscous"             # or "inviscid"
    [forcing]
    frequency_hz = 3.0
    amplitude_mm = 0.25
    [probes]
    x_m = [0.06, 0.16, 0.66]
    [record]
    duration_s = 20.0
    fs_hz = 100000
    seed = 1

Every key, with its table, type, default, unit and check, is an entry of :data:`SCENE_KEYS`
(``granchute/scene/_schema.py``), which drives :func:`load_scene`, :meth:`Scene.with_overrides` and
:meth:`Scene.to_dict`; a ``[detector]`` table holds :class:`granchute.optics.Detector` settings.

:func:`plan` turns a scene into a :class:`Plan`: the base state, the inlet signal, and the flow path.
``solver = "auto"`` takes the exact linear propagator while A exp(sigma_max x_max) < 0.05 h0, A the
amplitude at the nozzle (the fundamental's plus 4 noise RMS) and sigma_max the largest growth rate among
the components carried, and the finite-volume solver otherwise; the plan says why, and the run logs it
(logger ``granchute.scene``, on stderr through the CLI). Only the probe series are ever computed: the
linear path never builds a grid, and the solver stores h at the probes only. :func:`run_scene` hands
the series to :func:`granchute.optics.detect`, with ``truth_json`` holding the theory's sigma and v_phi
per harmonic and the scene itself.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from granchute.chute import forcing as fz
from granchute.chute.friction import FrictionLaw
from granchute.chute.linear import propagate, transfer
from granchute.errors import GranchuteError, PhysicsDomainError, SceneError
from granchute.materials import Material
from granchute.scene._schema import (
    SCENE_KEYS,
    SCENE_TABLES,
    WAVEFORM_OPTIONS,
    SceneKey,
    check_layout,
    override_values,
    read_document,
    read_values,
    scene_tables,
)

__all__ = [
    "FLOW_PATHS",
    "LINEAR_THRESHOLD",
    "SCENE_KEYS",
    "SCENE_TABLES",
    "FlowPath",
    "FlowSeries",
    "GridPlan",
    "Plan",
    "Scene",
    "SceneKey",
    "load_scene",
    "plan",
    "run_flow",
    "run_scene",
    "scene_tables",
]

log = logging.getLogger("granchute.scene")

FloatArray = NDArray[np.float64]
FlowPath = Literal["linear", "nonlinear"]
SolverChoice = Literal["auto", "linear", "nonlinear"]
FLOW_PATHS: tuple[FlowPath, ...] = ("linear", "nonlinear")
"""Registered flow paths of a scene."""

LINEAR_THRESHOLD = 0.05
"""The default linearity rule: A exp(sigma_max x_max) < LINEAR_THRESHOLD h0 (``docs/cli.md``, "Scene TOML")."""


# =============================================================================== scene
@dataclass(frozen=True, eq=False)
class Scene:
    """A validated scene: the tables of the TOML file, with defaults filled in.

    Attributes
    ----------
    material : Material
        The granular material.
    theta_deg : float
        Inclination [deg].
    froude : float or None
        Froude number of the base state (or None when ``h_m`` is given).
    h_m : float or None
        Base thickness [m] (or None when ``froude`` is given).
    velocity_m_s : float or None
        Measured base velocity [m/s], with ``h_m``.
    model : {"inviscid", "viscous"}
        Flow model of the theory and of the solver.
    alpha : float
        Shape factor.
    solver : {"auto", "linear", "nonlinear"}
        Flow path choice.
    dx_m : float or None
        Cell size of the nonlinear solver [m]; None chooses it.
    static_branch : bool
        Static branch of the friction in the nonlinear solver.
    frequency_hz : float or None
        Forcing frequency [Hz]; None for natural noise only.
    amplitude_m : float
        Amplitude of the fundamental of dh at the nozzle [m].
    waveform : str
        Registered waveform name (:data:`granchute.chute.forcing.WAVEFORMS`).
    waveform_options : dict
        Options of the waveform (``threshold``, ``response_hz``, ``n_harmonics``, ``phase_rad``).
    noise_m : float
        RMS of the natural noise at the nozzle [m].
    noise_spectrum : str
        Noise spectrum shape.
    noise_band_hz : (float, float)
        Noise band [Hz].
    probe_x_m : tuple of float
        Probe positions downstream of the nozzle [m].
    duration_s : float
        Record length [s].
    fs_hz : float
        Acquisition rate [Hz].
    seed : int or None
        Seed of the noise and the detector.
    flow_fs_hz : float or None
        Rate of the flow series [Hz]; None chooses it.
    detector : dict
        Settings of :class:`granchute.optics.Detector`.
    """

    material: Material
    theta_deg: float
    froude: float | None
    h_m: float | None
    velocity_m_s: float | None
    model: Literal["inviscid", "viscous"]
    alpha: float
    solver: SolverChoice
    dx_m: float | None
    static_branch: bool
    frequency_hz: float | None
    amplitude_m: float
    waveform: str
    waveform_options: dict[str, Any]
    noise_m: float
    noise_spectrum: str
    noise_band_hz: tuple[float, float]
    probe_x_m: tuple[float, ...]
    duration_s: float
    fs_hz: float
    seed: int | None
    flow_fs_hz: float | None
    detector: dict[str, Any] = field(default_factory=dict)

    def with_overrides(self, *, theta_deg: float | None = None, froude: float | None = None,
                       h_mm: float | None = None, frequency_hz: float | None = None,
                       seed: int | None = None, amplitude_mm: float | None = None,
                       solver: SolverChoice | None = None) -> Scene:
        """A copy with per-run values replaced (for campaigns), checked as the file's values are.

        The keys are the file's (``docs/cli.md``, "Scene TOML"). ``froude`` and ``h_mm`` replace each
        other; ``froude`` also drops a measured ``velocity_m_s``, which ``h_mm`` keeps.
        """
        given = {"theta_deg": theta_deg, "froude": froude, "h_mm": h_mm, "frequency_hz": frequency_hz,
                 "seed": seed, "amplitude_mm": amplitude_mm, "solver": solver}
        out = replace(self, **override_values({k: v for k, v in given.items() if v is not None}))
        _validate(out)
        return out

    def flow_state(self) -> Any:
        """The theory's base state of this scene (:class:`granchute.theory.FlowState`)."""
        return _flow_state(self)

    def to_dict(self) -> dict[str, Any]:
        """The scene as the tables of a scene file (``docs/cli.md``), in the file's units.

        Keys without a value are left out; ``load_scene(scene.to_dict())`` gives the same scene.
        """
        tables: dict[str, dict[str, Any]] = {name: {} for name in SCENE_TABLES}
        for spec in SCENE_KEYS:
            if spec.attr == "waveform_options":
                value = self.waveform_options.get(spec.key)
            else:
                value = getattr(self, spec.attr)
            if value is not None:
                tables[spec.table][spec.key] = spec.write(value)
        tables["detector"] = dict(self.detector)
        return tables



def _validate(scene: Scene) -> None:
    """The checks that tie keys together (each key's own check is its validator)."""
    if (scene.froude is None) == (scene.h_m is None):
        raise SceneError("[flow] give exactly one of froude = F or h_mm = H (with velocity_m_s for a measured state)")
    if scene.velocity_m_s is not None and scene.h_m is None:
        raise SceneError("[flow] velocity_m_s goes with h_mm (a measured base state), not with froude")
    if scene.frequency_hz is None and scene.noise_m <= 0:
        raise SceneError("[forcing] needs frequency_hz (and amplitude_mm), or noise_mm > 0 for natural noise only")
    bad = sorted(set(scene.waveform_options) - WAVEFORM_OPTIONS.get(scene.waveform, set()))
    if bad:
        raise SceneError(f"[forcing] keys {bad} do not apply to waveform={scene.waveform!r}")


def load_scene(source: str | Path | Mapping[str, Any], **overrides: Any) -> Scene:
    """Read and validate a scene from a TOML file or from a mapping of tables (``docs/cli.md``).

    Parameters
    ----------
    source : str, Path or mapping
        A path to a scene TOML file, or the parsed tables (``{"flow": {...}, "forcing": {...}, ...}``).
    **overrides
        File keys replacing the file's values, as :meth:`Scene.with_overrides` does (a campaign's
        base scene leaves its swept keys to them).

    Raises
    ------
    SceneError
        For unknown tables or keys, missing keys, and out-of-range values; the message names them.
    OptionError
        For an override that is not a key of a scene file.
    """
    doc, where = read_document(source)
    try:
        check_layout(doc, set(overrides))
        values = read_values(doc)
        values.update(override_values(overrides))
        scene = Scene(**values)
        _validate(scene)
    except SceneError as exc:
        raise SceneError(f"{where}: {exc}") from exc
    return scene


# =============================================================================== plan
@dataclass(frozen=True)
class GridPlan:
    """The nonlinear solver's grid: only built on the nonlinear path.

    Attributes
    ----------
    n_cells : int
        Cells.
    length_m : float
        Domain length [m] (probes, a buffer, and the sponge).
    dx_m : float
        Cell size [m].
    sponge_length_m : float
        Outlet sponge [m].
    ramp_s : float
        Switch-on ramp of the forcing [s].
    """

    n_cells: int
    length_m: float
    dx_m: float
    sponge_length_m: float
    ramp_s: float


@dataclass(frozen=True, eq=False)
class Plan:
    """What a scene will compute, and why.

    Attributes
    ----------
    scene : Scene
        The scene.
    state : FlowState
        The theory's base state (:func:`granchute.theory.flow_state`).
    inlet : InletSignal
        The nozzle signal (periodic forcing and/or noise), band-limited to what reaches the probes.
    path : {"linear", "nonlinear"}
        Flow path.
    reason : str
        Why that path (the linearity rule with its numbers, or the user's choice).
    stages : tuple of str
        The stages that will run, in order.
    flow_fs_hz : float
        Rate of the probe series handed to the detector [Hz].
    t0_s : float
        Time of the first recorded sample [s] (after the solver's spin-up; the same on both paths).
    n_flow_samples : int
        Samples per probe series.
    grid : GridPlan or None
        The solver grid (None on the linear path: no grid is built).
    growth_bound_m : float
        A exp(sigma_max x_max) [m].
    sigma_max_per_m : float
        Largest growth rate among the carried components [1/m] (>= 0).
    """

    scene: Scene
    state: Any
    inlet: fz.InletSignal
    path: FlowPath
    reason: str
    stages: tuple[str, ...]
    flow_fs_hz: float
    t0_s: float
    n_flow_samples: int
    grid: GridPlan | None
    growth_bound_m: float
    sigma_max_per_m: float

    def to_dict(self) -> dict[str, Any]:
        """The plan as plain data: path, reason, stages, time grid, and the grid if any."""
        return {"flow_path": self.path, "reason": self.reason, "stages": list(self.stages),
                "flow_fs_hz": self.flow_fs_hz, "t0_s": self.t0_s, "n_flow_samples": self.n_flow_samples,
                "growth_bound_m": self.growth_bound_m, "sigma_max_per_m": self.sigma_max_per_m,
                "grid": None if self.grid is None else {f.name: getattr(self.grid, f.name) for f in fields(self.grid)}}


def _flow_state(scene: Scene) -> Any:
    from granchute import theory

    try:
        return theory.flow_state(scene.material, scene.theta_deg, froude=scene.froude, h_m=scene.h_m,
                                 u_m_s=scene.velocity_m_s, alpha=scene.alpha, model=scene.model)
    except GranchuteError as exc:
        raise SceneError(f"[flow] {exc}") from exc


def _choose_flow_fs(scene: Scene, f_top: float) -> float:
    if scene.flow_fs_hz is not None:
        return scene.flow_fs_hz
    # an integer divisor of fs (the detector's interpolation ratio p/q = m/1), >= 5 f_top and >= 200 Hz
    want = max(5.0 * f_top, 200.0)
    m = max(1, math.floor(scene.fs_hz / want))
    return scene.fs_hz / m


def plan(scene: Scene) -> Plan:
    """Plan a scene: base state, inlet signal, flow path (with its reason), time grid, and grid if needed.

    Notes
    -----
    The linearity rule of ``solver = "auto"`` is A exp(sigma_max x_max) < 0.05 h0 (``docs/cli.md``,
    "Scene TOML"): A is the amplitude of the fundamental at the nozzle plus 4 noise RMS, sigma_max =
    max(0, max sigma) over the harmonics that carry at least 1e-5 of the fundamental and over the
    noise band, x_max the farthest probe.
    """
    if scene.frequency_hz is not None and not scene.frequency_hz < scene.fs_hz / 2:
        raise SceneError(f"[forcing] frequency_hz={scene.frequency_hz:g} is not below the Nyquist frequency "
                         f"fs_hz/2 = {scene.fs_hz / 2:g} Hz of [record]; lower it or raise fs_hz")
    state = _flow_state(scene)
    x_max = max(scene.probe_x_m)
    seed = scene.seed
    periodic = None
    try:
        if scene.frequency_hz is not None and scene.amplitude_m > 0:
            periodic = fz.make_forcing(scene.waveform, scene.frequency_hz, scene.amplitude_m, **scene.waveform_options)
    except GranchuteError as exc:
        raise SceneError(f"[forcing] {exc}") from exc
    freqs_carried: list[float] = []
    if periodic is not None:
        tr = transfer(state, periodic.frequencies_hz)
        gain = np.where(tr.kept, np.exp(np.clip(-tr.k_per_m.imag * x_max, -700, 700)), 0.0)
        at_probe = np.abs(periodic.coefficients_m) * np.maximum(gain, 1.0 * (periodic.harmonics == 1))
        keep = at_probe >= 1e-5 * periodic.amplitude_m
        keep[0] = True
        last = int(np.flatnonzero(keep).max()) + 1
        periodic = fz.HarmonicSignal(periodic.frequency_hz, periodic.coefficients_m[:last].copy(), periodic.waveform)
        freqs_carried += periodic.frequencies_hz.tolist()
    if scene.noise_m > 0:
        freqs_carried += list(np.linspace(max(scene.noise_band_hz[0], 1e-3), scene.noise_band_hz[1], 64))
    f_top = max(freqs_carried)
    # sigma_max over what is carried
    sig = transfer(state, np.asarray(freqs_carried))
    sigma_max = float(max(0.0, float(np.max(-sig.k_per_m.imag[sig.kept])) if np.any(sig.kept) else 0.0))
    A = (periodic.amplitude_m if periodic is not None else 0.0) + 4.0 * scene.noise_m
    bound = A * math.exp(min(sigma_max * x_max, 700.0))
    limit = LINEAR_THRESHOLD * state.h_m
    if scene.solver == "auto":
        path: FlowPath = "linear" if bound < limit else "nonlinear"
        reason = (f"solver=auto: A exp(sigma_max x_max) = {bound * 1e3:.4g} mm "
                  f"{'<' if path == 'linear' else '>='} {LINEAR_THRESHOLD:g} h0 = {limit * 1e3:.4g} mm "
                  f"(A = {A * 1e3:.4g} mm, sigma_max = {sigma_max:.4g} 1/m, x_max = {x_max:g} m), so the "
                  f"{'exact linear propagator' if path == 'linear' else 'finite-volume solver'} runs")
    else:
        path = scene.solver
        reason = (f"solver={scene.solver} chosen in the scene (A exp(sigma_max x_max) = {bound * 1e3:.4g} mm "
                  f"against {LINEAR_THRESHOLD:g} h0 = {limit * 1e3:.4g} mm)")
    # the flow series' rate: 5x the highest carried frequency; the nonlinear path also carries the steep
    # fronts it makes (content up to ~100 Hz), so it records at >= 1 kHz
    # (and so does any scene with noise, whose samples both paths then share exactly)
    fast = path == "nonlinear" or scene.noise_m > 0
    flow_fs = _choose_flow_fs(scene, max(f_top, 200.0) if fast else f_top)
    # spin-up: the solver starts from the uniform state; both paths refer to the same absolute time
    if periodic is not None:
        v = transfer(state, periodic.frequencies_hz[:1])
        v_phi = float(2 * math.pi * periodic.frequency_hz / v.k_per_m.real[0])
    else:
        v_phi = state.kinematic_wave_speed_m_s
    v_min = 0.8 * min(v_phi, state.kinematic_wave_speed_m_s)
    ramp_s = 0.5
    t0 = math.ceil((ramp_s + 1.25 * x_max / v_min + 0.5) * flow_fs) / flow_fs  # on the flow grid
    n_samples = max(2, round(scene.duration_s * flow_fs))
    noise = None
    if scene.noise_m > 0:
        period = t0 + scene.duration_s + 1.0
        noise = fz.natural_noise(scene.noise_m, duration_s=period, fs_hz=flow_fs, seed=seed,
                                 spectrum=scene.noise_spectrum, band_hz=scene.noise_band_hz)  # type: ignore[arg-type]
    inlet = fz.InletSignal(periodic=periodic, noise=noise)
    grid = None
    stages: tuple[str, ...]
    if path == "linear":
        stages = ("forcing", "linear-propagation (probes only)", "detector")
    else:
        lam1 = v_phi / (periodic.frequency_hz if periodic is not None else scene.noise_band_hz[1])
        # 80 cells per wavelength of the fundamental, at most 1 mm: sigma within 0.6 % at 5 Hz
        # (benchmarks/bench_chute.py), and the minimal campaign's F_c and h_c unchanged to 4 digits
        # against 0.5 mm, at a quarter of the cost
        dx = scene.dx_m if scene.dx_m is not None else min(1e-3, lam1 / 80.0)
        sponge = max(0.3, 1.5 * lam1)
        length = x_max + max(0.05, 0.5 * lam1) + sponge
        grid = GridPlan(n_cells=math.ceil(length / dx), length_m=length, dx_m=length / math.ceil(length / dx),
                        sponge_length_m=sponge, ramp_s=ramp_s)
        stages = ("forcing", f"finite-volume solver ({grid.n_cells} cells, probes only)", "detector")
        try:
            FrictionLaw.from_material(scene.material, static=scene.static_branch).check_base_flow(
                state.h_m, state.u_m_s, state.theta_deg, material_name=scene.material.name)
        except PhysicsDomainError as exc:
            raise SceneError(f"[flow] {exc}") from exc
    return Plan(scene=scene, state=state, inlet=inlet, path=path, reason=reason, stages=stages, flow_fs_hz=flow_fs,
                t0_s=t0, n_flow_samples=n_samples, grid=grid, growth_bound_m=bound, sigma_max_per_m=sigma_max)


# =============================================================================== run
@dataclass(frozen=True, eq=False)
class FlowSeries:
    """The thickness series at the probes, before the detector.

    Attributes
    ----------
    h_m : ndarray, shape (n_probes, n_samples)
        Thickness [m] at the probes (base + perturbation).
    flow_fs_hz : float
        Sampling rate [Hz].
    t0_s : float
        Time of the first sample [s].
    path : {"linear", "nonlinear"}
        Which path computed it.
    solution : object or None
        The solver's :class:`~granchute.chute.solver.Solution` (nonlinear path).
    """

    h_m: FloatArray
    flow_fs_hz: float
    t0_s: float
    path: FlowPath
    solution: Any = None


def run_flow(p: Plan) -> FlowSeries:
    """Compute h at the probes along the planned path (no detector)."""
    sc = p.scene
    st = p.state
    t = p.t0_s + np.arange(p.n_flow_samples) / p.flow_fs_hz
    log.info("scene: %s", p.reason)
    if p.path == "linear":
        dh = propagate(p.inlet, st, np.asarray(sc.probe_x_m), t)
        return FlowSeries(h_m=st.h_m + dh, flow_fs_hz=p.flow_fs_hz, t0_s=p.t0_s, path="linear")
    from granchute.chute.solver import ModeInflow, Problem, solve

    g = p.grid
    assert g is not None
    inflow = ModeInflow(st, p.inlet, g.dx_m, ramp_s=g.ramp_s)
    problem = Problem.from_state(sc.material, st, boundary="open", inflow=inflow, sponge_length_m=g.sponge_length_m,
                                 static_branch=sc.static_branch)
    sol = solve(problem, n_cells=g.n_cells, length_m=g.length_m, t_end_s=float(t[-1]) + 0.5 / p.flow_fs_hz,
                probe_x_m=np.asarray(sc.probe_x_m), output_fs_hz=p.flow_fs_hz, t_output_start_s=p.t0_s)
    log.info("scene: solver ran %d steps on %d cells in %.3g s (%.3g cell-updates/s), dt limits %s, "
             "mass balance error %.2e", sol.n_steps, sol.n_cells, sol.wall_time_s, sol.cell_updates_per_s,
             sol.steps_limited_by, sol.mass_balance_error)
    h = sol.h_m[:, :p.n_flow_samples]
    return FlowSeries(h_m=h, flow_fs_hz=p.flow_fs_hz, t0_s=p.t0_s, path="nonlinear", solution=sol)


def truth(p: Plan) -> dict[str, Any]:
    """The known answer a virtual recording carries: the theory's sigma and v_phi per harmonic, and the scene."""
    from granchute import theory

    st = p.state
    harmonics: list[dict[str, Any]] = []
    if p.inlet.periodic is not None:
        per = p.inlet.periodic
        curve = theory.dispersion(st, per.frequencies_hz)
        for n, (f, s, v, c) in enumerate(zip(per.frequencies_hz, curve.sigma_per_m, curve.phase_velocity_m_s,
                                             per.coefficients_m, strict=True), start=1):
            harmonics.append({"harmonic": n, "frequency_hz": float(f), "sigma_per_m": float(s),
                              "phase_velocity_m_s": float(v), "inlet_amplitude_m": float(abs(c)),
                              "inlet_phase_rad": float(np.angle(c))})
    return {
        "source": "granchute simulate",
        "flow_path": p.path,
        "flow_path_reason": p.reason,
        "model": st.model,
        "alpha": st.alpha,
        "material": st.material,
        "theta_deg": st.theta_deg,
        "froude": st.froude,
        "h_m": st.h_m,
        "velocity_m_s": st.u_m_s,
        "cutoff_frequency_hz": theory.cutoff_frequency_hz(st),
        "forcing_hz": p.inlet.periodic.frequency_hz if p.inlet.periodic is not None else None,
        "harmonics": harmonics,
        "scene": p.scene.to_dict(),
    }


def run_scene(scene: Scene | Plan | str | Path | Mapping[str, Any]) -> Any:
    """Plan (if needed) and run a scene; return its :class:`~granchute.recording.Recording`.

    The flow series at the probes go through :func:`granchute.optics.detect` (Beer-Lambert light,
    detector noise, int16 counts at ``fs_hz``), with ``truth_json`` from :func:`truth`. When the scene's
    ``[detector]`` leaves ``i0_v`` unset and the layer passes less than 20% of the light (sand), the
    gain is set as an experimenter would (:meth:`granchute.optics.Detector.for_layer`).
    """
    from granchute._fileio import json_safe
    from granchute.optics import Detector, detect

    p = scene if isinstance(scene, Plan) else plan(scene if isinstance(scene, Scene) else load_scene(scene))
    sc = p.scene
    try:
        det = Detector(**sc.detector)
        if "i0_v" not in sc.detector and math.exp(-p.state.h_m / sc.material.la_m) < 0.2:
            det = det.for_layer(p.state.h_m, la_m=sc.material.la_m)  # thick layers: raise the gain
    except (TypeError, GranchuteError) as exc:
        raise SceneError(f"[detector] {exc}") from exc
    series = run_flow(p)
    if not np.all(np.isfinite(series.h_m)):
        raise SceneError("the flow series holds non-finite thickness; see the log")
    truth_json = json.dumps(json_safe(truth(p)), allow_nan=False)
    return detect(series.h_m, series.flow_fs_hz, np.asarray(sc.probe_x_m), la_m=sc.material.la_m, fs_hz=sc.fs_hz,
                  detector=det, seed=sc.seed, t0_s=series.t0_s, truth_json=truth_json, theta_deg=sc.theta_deg,
                  h_m=p.state.h_m, material=sc.material.name,
                  forcing_hz=p.inlet.periodic.frequency_hz if p.inlet.periodic is not None else None)
