"""Running a campaign: one run at a time per flow, chained in frequency, stored as each finishes.

**Cycle counts.** Runs on the same flow are chained in increasing frequency: the phase velocity a
run measures (close probe pair first, unambiguous at low frequency) is the speed guess that fixes
the integer cycle count of the next frequency up. The theory's v_phi is used only when the sweep
has no earlier run on that flow. Each run's results say which was used (``speed_guess_source``).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from granchute._fileio import json_safe
from granchute.campaign._executors import DaskExecutor, LocalExecutor, make_executor, sigterm_interrupts
from granchute.campaign._reduce import flows_frame, thresholds_from_flows
from granchute.campaign._schema import conform
from granchute.campaign._store import OutdirLock, RunStore, open_store, write_outputs
from granchute.campaign._sweep import Campaign, RunSpec, load_campaign
from granchute.errors import GranchuteError, SceneError
from granchute.threshold import Threshold

__all__ = ["CampaignResult", "ExperimentFn", "run_campaign", "run_experiment"]

log = logging.getLogger("granchute.campaign")

ExperimentFn = Callable[[dict[str, Any], float | None, str | None], list[dict[str, Any]]]
"""``(scene tables, speed_guess_m_s, speed_guess_source) -> rows`` of one run."""


CHAINED_GUESS_REL_ERR = 0.05
"""Relative uncertainty of a speed guess chained from the same flow's run at the next lower frequency:
the change of v_phi over an octave that ``analyze --same-flow`` allows too (the sweep's steps are at
most about an octave)."""


def run_experiment(scene: dict[str, Any], speed_guess_m_s: float | None,
                   speed_guess_source: str | None) -> list[dict[str, Any]]:
    """One virtual experiment and its analysis: simulate the scene, analyse the recording.

    Returns the small table of the run: one row per (harmonic, probe pair or fit) with the
    dispersion keys (``docs/cli.md``, "analyze --json"), plus the flow's ``froude``, ``h_m`` and
    ``velocity_m_s``.
    """
    from granchute import dispersion
    from granchute import scene as scene_mod

    rec = scene_mod.run_scene(scene_mod.load_scene(scene))
    # a guess chained from the flow's run at the next lower frequency is good to the dispersion one
    # octave allows; the theory's seed keeps the analysis's default uncertainty (docs/cycles.md)
    rel_err = CHAINED_GUESS_REL_ERR if speed_guess_source == "sweep" else None
    table = dispersion.analyze_recording(rec, harmonics=10, speed_guess_m_s=speed_guess_m_s,
                                         speed_guess_rel_err=rel_err, emit_warnings=False)
    truth = rec.truth() or {}
    rows = table.to_dict()
    for row in rows:
        row["probe_indices"] = ",".join(str(i) for i in row["probe_indices"])
        row["froude"] = truth.get("froude")
        row["h_m"] = truth.get("h_m")
        row["velocity_m_s"] = truth.get("velocity_m_s")
        row["speed_guess_m_s"] = speed_guess_m_s
        row["speed_guess_source"] = speed_guess_source
        row["warnings"] = " | ".join(table.warnings)
        row["flow_path"] = truth.get("flow_path")
    return rows


def _execute(spec: RunSpec, speed_guess: float | None, source: str | None,
             experiment: ExperimentFn) -> pd.DataFrame:
    """Run one spec and return its table, tagged with the run's identity (runs in a worker)."""
    t0 = time.perf_counter()
    rows = experiment(spec.scene, speed_guess, source)
    df = pd.DataFrame(rows)
    df["compute_s"] = time.perf_counter() - t0
    df.insert(0, "run", spec.index)
    df.insert(1, "seed", spec.seed)
    df.insert(2, "theta_deg", spec.theta_deg)
    df.insert(3, "frequency_hz_forcing", spec.frequency_hz)
    df["sweep_froude"] = spec.froude
    df["sweep_h_mm"] = spec.h_mm
    return conform(df)


def _precheck(specs: list[RunSpec], *, allow_large: bool, where: str) -> None:
    """Every run's physics and plan checks and its cost, before anything is written.

    Each run's scene is planned (base state, inclination range, forcing, flow path and solver
    grid, :func:`granchute.scene.plan`) and its cost estimated (:func:`granchute.scene._cost.check_cost`);
    the forcing frequency must lie below the Nyquist frequency of the record and the record hold
    two periods of it.

    Raises
    ------
    SceneError
        Naming the first run that fails, its values, and the check's message.
    """
    from granchute import scene as scene_mod
    from granchute.scene._cost import check_cost

    for spec in specs:
        flow = (f", froude={spec.froude:g}" if spec.froude is not None else "") + (
            f", h_mm={spec.h_mm:g}" if spec.h_mm is not None else "")
        label = f"{where}: run {spec.index} (theta_deg={spec.theta_deg:g}{flow}, frequency_hz={spec.frequency_hz:g})"
        try:
            sc = scene_mod.load_scene(spec.scene)
            if spec.frequency_hz >= sc.fs_hz / 2:
                raise SceneError(f"frequency_hz = {spec.frequency_hz:g} is not below the Nyquist frequency "
                                 f"{sc.fs_hz / 2:g} Hz of [record] fs_hz = {sc.fs_hz:g}; raise fs_hz or drop it")
            if spec.frequency_hz * sc.duration_s < 2:
                raise SceneError(f"[record] duration_s = {sc.duration_s:g} holds fewer than 2 periods of "
                                 f"frequency_hz = {spec.frequency_hz:g}; record longer")
            check_cost(sc, allow_large=allow_large, where="scene")  # before planning: the noise is made there
            p = scene_mod.plan(sc)
            check_cost(sc, p, allow_large=allow_large, where="scene")
            _check_detector(sc, p.state.h_m)
        except GranchuteError as exc:
            raise SceneError(f"{label}: {exc}") from exc


def _check_detector(sc: Any, h_m: float) -> None:
    """The detector of a run, set as :func:`granchute.scene.run_scene` sets it (gain raised for thick layers)."""
    import math

    from granchute.optics import Detector

    try:
        det = Detector(**sc.detector)
        if "i0_v" not in sc.detector and math.exp(-h_m / sc.material.la_m) < 0.2:
            det.for_layer(h_m, la_m=sc.material.la_m)
    except (TypeError, ZeroDivisionError, OverflowError, GranchuteError) as exc:
        why = f"{type(exc).__name__}: {exc}"
        raise SceneError(f"[detector] no detector gain shows a layer of h = {h_m * 1e3:.4g} mm (L_a = "
                         f"{sc.material.la_m * 1e3:.3g} mm; {why}); lower froude or h_mm") from exc


def _speed_from(df: pd.DataFrame) -> float | None:
    """The fundamental's phase velocity a finished run measured (multi-probe fit first), for the next run."""
    from granchute.dispersion import fundamental_speed_m_s

    rows = ({str(k): v for k, v in r.items()} for r in df.to_dict(orient="records"))
    return None if df.empty else fundamental_speed_m_s(rows)


def _theory_speed(spec: RunSpec) -> float | None:
    """The theory's v_phi of the fundamental: the fallback guess for the first run on a flow."""
    from granchute import scene as scene_mod
    from granchute import theory

    try:
        st = scene_mod.load_scene(spec.scene).flow_state()
        return float(theory.dispersion(st, [spec.frequency_hz]).phase_velocity_m_s[0])
    except GranchuteError as exc:  # a guess only: the run then reports that it had none
        log.debug("no theory speed for run %d: %s", spec.index, exc)
        return None


@dataclass(frozen=True, eq=False)
class CampaignResult:
    """A finished campaign: every run's table and the threshold per angle.

    Attributes
    ----------
    runs : pandas.DataFrame
        All runs' rows (columns of :data:`granchute.campaign.RUN_COLUMNS`).
    flows : pandas.DataFrame
        One row per flow: theta_deg, froude, h_m, cutoff_frequency_hz and its error.
    thresholds : list of Threshold
        One per angle.
    outdir : Path
        Where the results are stored.
    """

    runs: pd.DataFrame
    flows: pd.DataFrame
    thresholds: list[Threshold]
    outdir: Path

    def to_dict(self) -> dict[str, Any]:
        """The ``granchute campaign --json`` document (``angles``; ``docs/cli.md``)."""
        return {"outdir": str(self.outdir), "n_runs": int(self.runs["run"].nunique()) if len(self.runs) else 0,
                "angles": [t.to_dict() for t in self.thresholds]}


class _Chains:
    """The runs left on each flow, in increasing frequency, and the speed guess of the next one."""

    def __init__(self, specs: list[RunSpec], results: dict[int, pd.DataFrame]) -> None:
        self.specs = specs
        self.results = results
        self.left: dict[tuple[Any, ...], list[RunSpec]] = {}
        for s in specs:
            if s.index not in results:
                self.left.setdefault(s.flow_key, []).append(s)

    def next_run(self, key: tuple[Any, ...]) -> tuple[RunSpec, float | None, str | None] | None:
        """The next run on flow ``key`` with its speed guess and the guess's source, or None when done."""
        chain = self.left.get(key)
        if not chain:
            return None
        spec = chain.pop(0)
        prev = [self.results[s.index] for s in self.specs if s.flow_key == key and s.index in self.results
                and s.frequency_hz < spec.frequency_hz]
        guess, source = (_speed_from(prev[-1]), "sweep") if prev else (None, None)
        if guess is None:
            guess, source = _theory_speed(spec), "theory"
            if guess is None:
                source = None
        return spec, guess, source


def _execute_all(specs: list[RunSpec], results: dict[int, pd.DataFrame], store: RunStore,
                 ex: LocalExecutor | DaskExecutor, experiment: ExperimentFn, *, progress: bool) -> None:
    """Run every unfinished spec, one in flight per flow, storing each table as it completes."""
    from tqdm import tqdm

    chains = _Chains(specs, results)
    bar = tqdm(total=len(specs), initial=len(results), disable=not progress, desc="runs", unit="run", leave=False)
    inflight: dict[Any, tuple[tuple[Any, ...], RunSpec]] = {}

    def submit_next(key: tuple[Any, ...]) -> None:
        nxt = chains.next_run(key)
        if nxt is not None:
            spec, guess, source = nxt
            inflight[ex.submit(_execute, spec, guess, source, experiment)] = (key, spec)

    try:
        for key in list(chains.left):
            submit_next(key)
        while inflight:
            for fut in ex.wait(inflight):
                key, spec = inflight.pop(fut)
                df = ex.result(fut)
                store.write(spec.index, df)
                results[spec.index] = df
                bar.update(1)
                submit_next(key)
    finally:
        bar.close()


def _write_results(out: Path, campaign: Campaign, flows: pd.DataFrame, thresholds: list[Threshold]) -> None:
    """OUTDIR/flows.csv, thresholds.csv and result.json, each written atomically and recorded as this campaign's."""
    from granchute.threshold import thresholds_frame

    doc = json.dumps(json_safe({"angles": [t.to_dict() for t in thresholds]}), indent=2, allow_nan=False)
    write_outputs(out, campaign, {"flows.csv": flows.to_csv(index=False),
                                  "thresholds.csv": thresholds_frame(thresholds).to_csv(index=False),
                                  "result.json": doc})


def run_campaign(campaign: Campaign | str | Path, outdir: str | Path, *, resume: bool = False,
                 scheduler: str | None = None, workers: int | None = None, progress: bool = True,
                 experiment: ExperimentFn = run_experiment, scheduler_timeout_s: float = 10.0,
                 allow_large: bool = False) -> CampaignResult:
    """Run (or resume) a campaign, storing each run as it completes, then extrapolate the thresholds.

    Parameters
    ----------
    campaign : Campaign or path
        The campaign (a CAMPAIGN.toml, ``docs/cli.md``).
    outdir : path
        Result folder; refused if it holds results, unless ``resume``.
    resume : bool, keyword-only
        Skip finished runs of the same campaign in ``outdir``.
    scheduler : str, optional
        Dask scheduler address (``tcp://host:port``); default: a local process pool.
    workers : int, optional
        Local pool size (default: the machine's cores).
    progress : bool
        A tqdm progress bar on stderr.
    experiment : callable
        ``(scene, speed_guess_m_s, speed_guess_source) -> rows``; the default simulates and analyses.
    scheduler_timeout_s : float
        How long to wait for a Dask scheduler before giving up.
    allow_large : bool, keyword-only
        Run scenes whose estimated memory or time is above the limits (:mod:`granchute.scene._cost`).

    Raises
    ------
    SceneError
        For an invalid campaign, or a run whose scene, physics, plan or cost fails its check (every
        run is checked before anything is written).
    CampaignError
        For an OUTDIR holding other results, or an unreachable scheduler.
    OptionError
        For ``workers`` < 1.
    """
    camp = campaign if isinstance(campaign, Campaign) else load_campaign(campaign)
    out = Path(outdir)
    where = "campaign" if isinstance(campaign, Campaign) else str(campaign)
    try:
        specs = camp.runs()
    except SceneError as exc:
        raise SceneError(f"{where}: {exc}") from exc
    if experiment is run_experiment:  # a virtual experiment: its scenes are planned and costed first
        _precheck(specs, allow_large=allow_large, where=where)
    n_flows = len({s.flow_key for s in specs})
    ex = make_executor(scheduler, workers, n_flows, scheduler_timeout_s)  # an unreachable scheduler: nothing written
    try:
        with OutdirLock(out):
            store, results = open_store(out, camp, [s.index for s in specs], resume=resume)
            if results:
                log.info("resuming: %d of %d runs already finished", len(results), len(specs))
            with sigterm_interrupts():
                try:
                    _execute_all(specs, results, store, ex, experiment, progress=progress)
                except BaseException:
                    ex.abort()  # SIGTERM, SIGINT, a failed run: the workers end now
                    raise
            runs = pd.concat([results[i] for i in sorted(results)], ignore_index=True) if results else pd.DataFrame()
            flows = flows_frame(runs)
            thresholds = thresholds_from_flows(flows, runs) if not flows.empty else []
            _write_results(out, camp, flows, thresholds)
    finally:
        ex.close()
    return CampaignResult(runs=runs, flows=flows, thresholds=thresholds, outdir=out)
