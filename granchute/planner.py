"""``granchute plan``: design a threshold campaign before anyone pours 150 litres of beads.

The paper could not measure below 24 deg because runs near threshold outlasted the silo. Given a
material, an angle and a target 1-sigma precision on F_c, the planner proposes

- the Froude numbers (and thicknesses) to run: five flows from 1.125 F_c to 1.725 F_c, the span of
  the paper's 29 deg campaign (F = 0.75 ... 1.15 with F_c = 2/3), where the cutoff is measurable and
  the even fit F = a + b f_c^2 extrapolates with a bias below 0.002 (tests/test_threshold.py);
- the forcing frequencies: nine, from 0.25 of the lowest theory cutoff to 1.3 times the highest,
  so that every flow's sigma(f) crosses zero inside the grid;
- the probe positions: a close pair unambiguous at the lowest frequency (spacing below lambda/2,
  v_phi from theory) and a far probe where the forced wave is still linear
  (A exp(sigma_max x) < 0.05 h0);
- the record duration of each run, from **pilot virtual campaigns**: the full chain (virtual chute,
  detector, analysis, extrapolation) is run at two short durations (8 and 16 cycles of the lowest
  frequency by default); their reported F_c errors are fitted by err^2 = A^2/T + S^2, a
  statistical part that longer records shrink and a floor S (the even fit's truncation) that no
  duration removes; the duration reaching the target, times a safety factor, is chosen, or the
  plan says the target is below the floor. The exponent of the two pilots' statistical errors is
  reported as a check;
- the material each run consumes: flow rate per unit width h u x plane width (default 35 cm) x
  (duration + settling time), in litres of flowing material.

It says how sure it is: the pilots' errors, the fitted exponent, and the predicted error of the
plan. A virtual campaign of the plan (``granchute campaign`` on the TOML it writes) checks it.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from granchute import theory
from granchute.errors import OptionError, PhysicsDomainError
from granchute.materials import MATERIALS, Material, get_material

__all__ = ["Plan", "design_campaign", "plan_experiment"]

FROUDE_SPAN = (1.125, 1.725)
"""Flows in units of F_c: the span of the paper's 29 deg campaign (0.75 ... 1.15 with F_c = 2/3)."""


@dataclass(frozen=True)
class Plan:
    """A proposed threshold campaign and the planner's confidence in it.

    Attributes
    ----------
    material : str or dict
        Material name, or the table of a user material (:meth:`granchute.materials.Material.to_dict`).
    theta_deg : float
        Inclination [deg].
    froude : list of float
        Flows to run.
    h_m, velocity_m_s : list of float
        Their thicknesses [m] and velocities [m/s] (velocity law).
    frequency_hz : list of float
        Forcing frequencies [Hz].
    probe_x_m : list of float
        Probe positions downstream of the nozzle [m].
    amplitude_mm : float
        Forcing amplitude [mm].
    duration_s : float
        Record duration of each run [s].
    settling_s : float
        Time for the flow to settle before recording, counted in the material [s].
    litres_per_run : list of float
        Flowing material consumed by one run of each flow [L].
    total_litres : float
        All runs [L].
    target_froude_err : float
        Requested 1-sigma precision of F_c.
    predicted_froude_err : float
        Precision predicted for the plan from the pilots.
    pilots : list of dict
        The pilot campaigns: duration_s, critical_froude and its total, statistical and systematic
        errors, compute_s.
    exponent : float
        Exponent p of the pilots' statistical errors, err ~ T^-p (0.5 expected).
    notes : list of str
        How sure the planner is and why.
    """

    material: str | dict[str, Any]
    theta_deg: float
    froude: list[float]
    h_m: list[float]
    velocity_m_s: list[float]
    frequency_hz: list[float]
    probe_x_m: list[float]
    amplitude_mm: float
    duration_s: float
    settling_s: float
    litres_per_run: list[float]
    total_litres: float
    target_froude_err: float
    predicted_froude_err: float
    pilots: list[dict[str, Any]] = field(default_factory=list)
    exponent: float = 0.5
    notes: list[str] = field(default_factory=list)

    def campaign(self, *, seed: int = 1, fs_hz: float = 100_000.0, duration_s: float | None = None,
                 model: str = "viscous", alpha: float = 1.0) -> dict[str, Any]:
        """The plan as a campaign document (the tables of a CAMPAIGN.toml, ``docs/cli.md``)."""
        from granchute.scene import scene_tables

        base = scene_tables(material=self.material, model=model, alpha=alpha, amplitude_mm=self.amplitude_mm,
                            x_m=self.probe_x_m, duration_s=float(duration_s or self.duration_s), fs_hz=fs_hz,
                            seed=seed)
        return {"base": base,
                "sweep": {"theta_deg": [self.theta_deg], "froude": self.froude, "frequency_hz": self.frequency_hz}}

    def campaign_toml(self, **kwargs: Any) -> str:
        """The plan as CAMPAIGN.toml text (``docs/cli.md``, "Campaign TOML"; written with tomli-w)."""
        from granchute._fileio import dump_toml

        name = self.material if isinstance(self.material, str) else self.material.get("name", "custom")
        header = (f"# granchute plan: {name} at {self.theta_deg:g} deg, target F_c error "
                  f"{self.target_froude_err:g} (predicted {self.predicted_froude_err:.3g})\n")
        return header + dump_toml(self.campaign(**kwargs))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready plan."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def to_frame(self) -> pd.DataFrame:
        """One row per flow: froude, h_m, velocity_m_s, litres_per_run."""
        return pd.DataFrame({"froude": self.froude, "h_m": self.h_m, "velocity_m_s": self.velocity_m_s,
                             "litres_per_run": self.litres_per_run})


def _round_hz(f: float) -> float:
    step = 0.05 if f < 1 else (0.25 if f < 5 else 0.5)
    return round(max(step, round(f / step) * step), 3)


def design_campaign(material: Material | str, theta_deg: float, *, alpha: float = 1.0, amplitude_mm: float = 0.05,
                    n_flows: int = 5, n_frequencies: int = 9, first_probe_m: float = 0.06,
                    max_length_m: float = 1.5) -> dict[str, Any]:
    """Flows, frequencies and probe positions of a threshold campaign, from the theory (no duration yet).

    Returns a dict with ``froude, h_m, velocity_m_s, frequency_hz, probe_x_m, amplitude_mm``.
    """
    mat = get_material(material)
    Fc = theory.critical_froude(alpha=alpha, gamma=mat.gamma, theta_deg=theta_deg)
    if Fc <= 0:
        raise PhysicsDomainError(
            f"{mat.name} at theta_deg={theta_deg:g} is unstable for every flowing layer (F_c = 0): there is no "
            f"threshold to extrapolate; plan sigma measurements instead"
        )
    Fs = [round(float(Fc * r), 4) for r in np.linspace(*FROUDE_SPAN, n_flows)]
    states = [theory.flow_state(mat, theta_deg, froude=F, alpha=alpha) for F in Fs]
    cut = [theory.cutoff_frequency_hz(s) for s in states]
    fcs = [f for f in cut if f is not None]
    if len(fcs) < len(cut):
        raise PhysicsDomainError(f"no viscous cutoff for some flows at theta_deg={theta_deg:g}; check alpha={alpha}")
    f_lo, f_hi = 0.25 * min(fcs), 1.3 * max(fcs)
    freqs = sorted({_round_hz(f) for f in np.geomspace(f_lo, f_hi, n_frequencies)})
    # close pair: unambiguous (below half a wavelength) at the lowest frequency, for every flow
    v_min = min(float(theory.dispersion(s, [freqs[0]]).phase_velocity_m_s[0]) for s in states)
    close = round(min(0.1, 0.4 * v_min / freqs[0]), 3)
    # far probe: linear while A exp(sigma_max x) < 0.05 h0 (the scene's auto solver rule, docs/cli.md)
    A = amplitude_mm * 1e-3
    x_far = max_length_m
    for s in states:
        smax = max(float(theory.dispersion(s, np.asarray(freqs)).sigma_per_m.max()), 1e-6)
        x_far = min(x_far, math.log(0.05 * s.h_m / A) / smax)
    x_far = round(max(x_far, first_probe_m + 2 * close), 2)
    probes = [first_probe_m, round(first_probe_m + close, 3), x_far]
    return {"froude": Fs, "h_m": [s.h_m for s in states], "velocity_m_s": [s.u_m_s for s in states],
            "frequency_hz": freqs, "probe_x_m": probes, "amplitude_mm": amplitude_mm}


def plan_experiment(material: Material | str, theta_deg: float, *, target_froude_err: float = 0.01,
                    alpha: float = 1.0, plane_width_m: float = 0.35, settling_s: float = 10.0,
                    pilot_cycles: tuple[float, float] = (8.0, 16.0), fs_hz: float = 100_000.0,
                    safety: float = 1.3, max_duration_s: float = 600.0, silo_litres: float = 150.0, seed: int = 11,
                    experiment: Callable[..., Any] | None = None, workers: int | None = None,
                    progress: bool = False) -> Plan:
    """Plan a threshold campaign reaching ``target_froude_err`` (1 sigma) on F_c.

    Parameters
    ----------
    material : Material or str
        Material.
    theta_deg : float
        Inclination [deg].
    target_froude_err : float, keyword-only
        Requested 1-sigma precision of F_c.
    alpha : float
        Shape factor of the virtual flows.
    plane_width_m : float
        Width of the chute [m] (the paper's is 35 cm), for the material budget.
    settling_s : float
        Flow time before recording starts, per run [s] (counted in the material).
    pilot_cycles : (float, float)
        Record durations of the two pilot virtual campaigns, in cycles of the lowest frequency.
    fs_hz : float
        Sampling rate of the pilots and of the plan [Hz].
    safety : float
        Factor on the duration predicted to reach the target.
    max_duration_s : float
        Longest run proposed [s]; beyond it the plan says the target is out of reach.
    silo_litres : float
        Material one filling of the silo holds [L] (the paper's: 150 L); runs needing more are noted.
    seed : int
        Base seed of the pilots.
    experiment : callable, optional
        The campaign's experiment function (default: the virtual chute and the analysis).
    workers : int, optional
        Local worker processes for the pilots.
    progress : bool
        Progress bars of the pilots on stderr.

    Raises
    ------
    OptionError
        For a target that is not a positive precision, pilot cycles that are not two increasing
        positive numbers, or a non-positive safety factor.
    PhysicsDomainError
        When the material has no threshold at this angle, or the pilots do not determine F_c.
    """
    mat = get_material(material)
    if not (math.isfinite(target_froude_err) and target_froude_err > 0):
        raise OptionError(f"target_froude_err={target_froude_err!r} must be a positive 1-sigma precision")
    if len(pilot_cycles) != 2 or not 0 < pilot_cycles[0] < pilot_cycles[1]:
        raise OptionError(f"pilot_cycles={pilot_cycles!r} must be two increasing positive numbers of cycles")
    if not safety > 0:
        raise OptionError(f"safety={safety!r} must be a positive factor on the duration")
    design = design_campaign(mat, theta_deg, alpha=alpha)
    registered = MATERIALS.get(mat.name) == mat
    draft = Plan(material=mat.name if registered else mat.to_dict(), theta_deg=float(theta_deg),
                 froude=design["froude"], h_m=design["h_m"],
                 velocity_m_s=design["velocity_m_s"], frequency_hz=design["frequency_hz"],
                 probe_x_m=design["probe_x_m"], amplitude_mm=design["amplitude_mm"], duration_s=0.0,
                 settling_s=settling_s, litres_per_run=[], total_litres=0.0, target_froude_err=target_froude_err,
                 predicted_froude_err=math.nan)
    pilot_durations_s = [round(c / draft.frequency_hz[0], 2) for c in pilot_cycles]
    pilots = _run_pilots(draft, pilot_durations_s, seed=seed, fs_hz=fs_hz, alpha=alpha, experiment=experiment,
                         workers=workers, progress=progress)
    fit = _fit_pilots(pilots)
    duration, predicted, notes = _choose_duration(fit, target_froude_err, safety=safety,
                                                  max_duration_s=max_duration_s)
    litres = [h * u * plane_width_m * (duration + settling_s) * 1e3 for h, u in zip(draft.h_m, draft.velocity_m_s,
                                                                                    strict=True)]
    n_freq = len(draft.frequency_hz)
    over = [F for F, L in zip(draft.froude, litres, strict=True) if L > silo_litres]
    if over:
        notes.append(f"runs at F = {', '.join(f'{F:g}' for F in over)} need more than one silo "
                     f"({silo_litres:g} L) each: {max(litres):.0f} L at most, {sum(litres) * n_freq:.0f} L in all")
    return Plan(**{**draft.to_dict(), "duration_s": float(duration), "litres_per_run": litres,
                   "total_litres": float(sum(litres) * n_freq), "predicted_froude_err": predicted,
                   "pilots": pilots, "exponent": fit.exponent, "notes": notes})


def _run_pilots(draft: Plan, durations_s: list[float], *, seed: int, fs_hz: float, alpha: float,
                experiment: Callable[..., Any] | None, workers: int | None, progress: bool) -> list[dict[str, Any]]:
    """The pilot virtual campaigns of the draft plan, one per duration: F_c, its errors, and the compute time."""
    from granchute.campaign import load_campaign, run_campaign, run_experiment

    pilots = []
    for i, T in enumerate(durations_s):
        with tempfile.TemporaryDirectory(prefix="granchute-plan-") as tmp:
            t0 = time.perf_counter()
            res = run_campaign(load_campaign(draft.campaign(seed=seed + i, fs_hz=fs_hz, duration_s=T, alpha=alpha)),
                               Path(tmp) / "pilot", experiment=experiment or run_experiment, workers=workers,
                               progress=progress)
            ang = res.to_dict()["angles"][0]
            pilots.append({"duration_s": T, "critical_froude": ang["critical_froude"],
                           "critical_froude_err": ang["critical_froude_err"],
                           "critical_froude_stat_err": ang["critical_froude_stat_err"],
                           "critical_froude_sys_err": ang["critical_froude_sys_err"],
                           "compute_s": time.perf_counter() - t0})
    return pilots


class PilotFit(NamedTuple):
    """The pilots' errors fitted by err^2 = A^2 / T + S^2.

    Attributes
    ----------
    durations_s : ndarray
        The two pilots' durations [s].
    total_err : ndarray
        Their total F_c errors.
    exponent : float
        p of the statistical errors, err ~ T^-p (0.5 expected).
    amplitude : float
        A [s^0.5].
    floor : float
        S, the systematic floor no duration removes.
    notes : list of str
        What the fit says about itself.
    """

    durations_s: NDArray[np.float64]
    total_err: NDArray[np.float64]
    exponent: float
    amplitude: float
    floor: float
    notes: list[str]


def _fit_pilots(pilots: list[dict[str, Any]]) -> PilotFit:
    """Fit err^2 = A^2/T + S^2 through the two pilots (A^2 from their difference, S^2 >= 0 the floor)."""
    stat = np.array([p["critical_froude_stat_err"] or math.nan for p in pilots], dtype=float)
    total = np.array([p["critical_froude_err"] or math.nan for p in pilots], dtype=float)
    Ts = np.array([p["duration_s"] for p in pilots], dtype=float)
    notes = []
    if not (np.all(np.isfinite(total)) and np.all(np.isfinite(stat))) or np.any(stat <= 0):
        raise PhysicsDomainError(f"the pilot campaigns did not determine F_c (errors {total.tolist()}); "
                                 f"check the angle and the material")
    p = float(-np.log(stat[1] / stat[0]) / np.log(Ts[1] / Ts[0]))
    if p < 0.25:
        notes.append(f"the pilots' statistical errors fall only as T^-{p:.2f} (statistics give T^-0.5): "
                     f"scatter in the error estimates; the promise below may be optimistic")
    A2 = (total[0] ** 2 - total[1] ** 2) / (1.0 / Ts[0] - 1.0 / Ts[1])
    if A2 <= 0:  # no statistical decrease seen: take the statistics of the longer pilot as they are
        A2 = stat[1] ** 2 * Ts[1]
    floor = math.sqrt(max(total[1] ** 2 - A2 / Ts[1], 0.0))
    return PilotFit(durations_s=Ts, total_err=total, exponent=p, amplitude=math.sqrt(A2), floor=floor, notes=notes)


def _choose_duration(fit: PilotFit, target_froude_err: float, *, safety: float,
                     max_duration_s: float) -> tuple[int, float, list[str]]:
    """The run duration reaching the target (times ``safety``, capped), its predicted error, and the notes."""
    Ts, A, floor, p = fit.durations_s, fit.amplitude, fit.floor, fit.exponent
    notes = list(fit.notes)
    room = target_froude_err**2 - floor**2
    if room <= 0:
        notes.append(f"the target {target_froude_err:g} is below the systematic floor {floor:.4f} of the even "
                     f"fit (its truncation error at these flows): no duration reaches it; add flows nearer "
                     f"F_c, or accept the floor")
        T_need = max_duration_s
    else:
        T_need = A**2 / room * safety
    T_plan = float(min(max(T_need, Ts[0]), max_duration_s))
    if T_need > max_duration_s:
        notes.append(f"the target needs about {T_need:.0f} s per run, more than max_duration_s={max_duration_s:g}: "
                     f"the plan is capped and will not reach it")
    duration = math.ceil(T_plan)
    predicted = math.hypot(A / math.sqrt(duration), floor)
    errs = fit.total_err
    notes.append(f"pilots of {Ts[0]:g} s and {Ts[1]:g} s gave F_c errors {errs[0]:.4f} and {errs[1]:.4f} "
                 f"(statistical parts scaling as T^-{p:.2f}), a floor {floor:.4f}; with "
                 f"err^2 = ({A:.4f})^2 s / T + ({floor:.4f})^2 the plan's {duration:g} s runs are predicted to give "
                 f"{predicted:.4f} (safety factor {safety:g} on the duration)")
    return duration, predicted, notes
