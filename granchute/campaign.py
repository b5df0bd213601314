"""Campaigns: sweeps of virtual experiments, their analysis, and the threshold per angle.

A CAMPAIGN.toml has a ``[base]`` scene (the tables of a scene file) and a ``[sweep]`` whose lists
form a Cartesian product: ``theta_deg``, ``froude`` or ``h_mm`` set ``[flow]``, ``frequency_hz`` sets
``[forcing]`` (DESIGN.md, campaign contract). Each run is a virtual experiment followed by its
analysis; the threshold extrapolation then runs for each angle (:mod:`granchute.threshold`).

**Cycle counts.** Runs on the same flow are chained in increasing frequency: the phase velocity a
run measures (close probe pair first, unambiguous at low frequency) is the speed guess that fixes
the integer cycle count of the next frequency up. The theory's v_phi is used only when the sweep
has no earlier run on that flow. Each run's results say which was used (``speed_guess_source``).

**Seeds.** A run's seed is derived from the base seed and the run's index with
``numpy.random.SeedSequence``, and stored with the run, so a resumed or distributed campaign gives
the same numbers.

**Storage.** OUTDIR/campaign.json holds the campaign; OUTDIR/runs/run-NNNNN.{parquet,csv} one small
table per finished run, written atomically as each completes; OUTDIR/thresholds.csv the result.
A crash loses at most the runs in flight; ``--resume`` skips finished runs. An OUTDIR that already
holds results is refused unless resuming: nothing is overwritten.

**Executors.** A process pool over the machine's cores (default), or Dask distributed when a
scheduler address is given (optional extra ``distributed``; imported only then, ``pure=False``).
Dask workers run whatever code the scheduler sends: a cluster granchute starts itself binds to
127.0.0.1; a remote cluster is the user's, and should use distributed's TLS security settings.
"""

from __future__ import annotations

import copy
import itertools
import json
import logging
import math
import os
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from granchute._fileio import atomic_path, atomic_write_text, json_safe, load_toml
from granchute.errors import CampaignError, GranchuteError, SceneError
from granchute.threshold import Threshold, cutoff_frequency, extrapolate_threshold

__all__ = [
    "Campaign",
    "CampaignResult",
    "RunSpec",
    "load_campaign",
    "run_campaign",
    "run_seed",
]

log = logging.getLogger("granchute.campaign")

SWEEP_KEYS = ("theta_deg", "froude", "h_mm", "frequency_hz")


# =============================================================================== specification
@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: a scene (base + overrides) with its index and seed.

    Attributes
    ----------
    index : int
        Position in the Cartesian product (stable across resumes).
    flow_key : tuple
        Identifies the flow (theta_deg, froude or h_mm): runs sharing it are chained in frequency.
    theta_deg : float
        Inclination [deg].
    froude, h_mm : float or None
        The swept flow parameter (one of them, or both None if the base scene fixes the flow).
    frequency_hz : float
        Forcing frequency [Hz].
    seed : int
        Seed of this run, derived from the base seed and the index.
    scene : dict
        The complete scene tables of this run.
    """

    index: int
    flow_key: tuple[Any, ...]
    theta_deg: float
    froude: float | None
    h_mm: float | None
    frequency_hz: float
    seed: int
    scene: dict[str, Any] = field(hash=False, compare=False)


def run_seed(base_seed: int, index: int) -> int:
    """Deterministic seed of run ``index`` from the campaign's base seed (SeedSequence entropy mixing)."""
    return int(np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1, dtype=np.uint32)[0])


@dataclass(frozen=True)
class Campaign:
    """A parsed CAMPAIGN.toml: the base scene and the sweep lists.

    Attributes
    ----------
    base : dict
        Scene tables (``flow``, ``forcing``, ``probes``, ``record``, optional ``detector``).
    sweep : dict
        Lists keyed by ``theta_deg``, ``froude`` or ``h_mm``, and ``frequency_hz``.
    """

    base: dict[str, Any]
    sweep: dict[str, list[float]]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (stored in OUTDIR/campaign.json, compared on resume)."""
        return {"base": self.base, "sweep": self.sweep}

    @property
    def base_seed(self) -> int:
        """The base seed, ``[record] seed`` (default 0)."""
        return int(self.base.get("record", {}).get("seed", 0))

    def runs(self) -> list[RunSpec]:
        """The Cartesian product of the sweep as run specifications, in a stable order."""
        flow = self.base.get("flow", {})
        if not self.sweep.get("theta_deg") and flow.get("theta_deg") is None:
            raise SceneError("the campaign sets no theta_deg: give [sweep] theta_deg = [...] or [base] flow.theta_deg")
        thetas = [float(t) for t in (self.sweep.get("theta_deg") or [flow["theta_deg"]])]
        if "froude" in self.sweep and "h_mm" in self.sweep:
            raise SceneError("sweep either froude or h_mm, not both")
        flow_name = "froude" if "froude" in self.sweep else ("h_mm" if "h_mm" in self.sweep else None)
        flows: list[float | None] = list(self.sweep[flow_name]) if flow_name else [None]
        forcing = self.base.get("forcing", {})
        if not self.sweep.get("frequency_hz") and forcing.get("frequency_hz") is None:
            raise SceneError("the campaign sets no forcing frequency: give [sweep] frequency_hz = [...]")
        freqs = sorted(float(f) for f in (self.sweep.get("frequency_hz") or [forcing["frequency_hz"]]))
        out = []
        for index, (th, fl, f) in enumerate(itertools.product(thetas, flows, freqs)):
            scene = copy.deepcopy(self.base)
            fs = scene.setdefault("flow", {})
            fs["theta_deg"] = th
            if flow_name == "froude":
                fs.pop("h_mm", None)
                fs.pop("velocity_m_s", None)
                fs["froude"] = fl
            elif flow_name == "h_mm":
                fs.pop("froude", None)
                fs["h_mm"] = fl
            scene.setdefault("forcing", {})["frequency_hz"] = f
            seed = run_seed(self.base_seed, index)
            scene.setdefault("record", {})["seed"] = seed
            out.append(RunSpec(index=index, flow_key=(th, flow_name, fl), theta_deg=th,
                               froude=fl if flow_name == "froude" else None,
                               h_mm=fl if flow_name == "h_mm" else None, frequency_hz=f, seed=seed, scene=scene))
        return out


def load_campaign(source: str | Path | Mapping[str, Any]) -> Campaign:
    """Parse and check a CAMPAIGN.toml (a path or an already-parsed mapping).

    Raises
    ------
    SceneError
        For a missing ``[base]`` or ``[sweep]``, unknown sweep keys, or non-numeric lists.
    """
    if isinstance(source, Mapping):
        doc: dict[str, Any] = dict(source)
        where = "campaign"
    else:
        where = str(source)
        doc = load_toml(source, what="campaign")
    if "base" not in doc or not isinstance(doc["base"], Mapping):
        raise SceneError(f"{where}: no [base] table (the scene used for every run)")
    sweep = doc.get("sweep", {})
    unknown = sorted(set(sweep) - set(SWEEP_KEYS))
    if unknown:
        raise SceneError(f"{where}: unknown [sweep] keys {unknown}; known are {list(SWEEP_KEYS)}")
    clean: dict[str, list[float]] = {}
    for key, raw in sweep.items():
        vals = raw if isinstance(raw, list) else [raw]
        try:
            clean[key] = [float(v) for v in vals]
        except (TypeError, ValueError) as exc:
            raise SceneError(f"{where}: [sweep] {key} = {vals!r} must be a list of numbers") from exc
        if not clean[key] or not all(math.isfinite(v) for v in clean[key]):
            raise SceneError(f"{where}: [sweep] {key} = {vals!r} must be a non-empty list of finite numbers")
    def finite(obj: Any, path: str) -> None:
        if isinstance(obj, float) and not math.isfinite(obj):
            raise SceneError(f"{where}: {path} = {obj!r} is not a finite number")
        if isinstance(obj, Mapping):
            for k, v in obj.items():
                finite(v, f"{path}.{k}")
        elif isinstance(obj, list):
            for i, v in enumerate(obj):
                finite(v, f"{path}[{i}]")

    finite(doc["base"], "base")
    extra = sorted(set(doc) - {"base", "sweep"})
    if extra:
        raise SceneError(f"{where}: unknown top-level tables {extra}; a campaign has [base] and [sweep]")
    return Campaign(base=json.loads(json.dumps(doc["base"])), sweep=clean)


# =============================================================================== one run
ExperimentFn = Callable[[dict[str, Any], float | None, str | None], list[dict[str, Any]]]


def run_experiment(scene: dict[str, Any], speed_guess_m_s: float | None,
                   speed_guess_source: str | None) -> list[dict[str, Any]]:
    """One virtual experiment and its analysis: simulate the scene, analyse the recording.

    Returns the small table of the run: one row per (harmonic, probe pair or fit) with the
    DESIGN.md dispersion keys, plus the flow's ``froude``, ``h_m`` and ``velocity_m_s``.
    """
    from granchute import dispersion
    from granchute import scene as scene_mod

    rec = scene_mod.run_scene(scene_mod.load_scene(scene))
    table = dispersion.analyze_recording(rec, speed_guess_m_s=speed_guess_m_s)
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
    import time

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
    return df


def _speed_from(df: pd.DataFrame) -> float | None:
    """The fundamental's phase velocity a finished run measured (multi-probe fit first), for the next run."""
    if df.empty:
        return None
    fund = df[df["harmonic"] == 1]
    for method in ("fit", "pair"):
        v = pd.to_numeric(fund.loc[fund["method"] == method, "phase_velocity_m_s"], errors="coerce").dropna()
        if not v.empty:
            return float(v.iloc[0])
    return None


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


def _check_scenes(specs: list[RunSpec], where: str) -> None:
    """Validate every run's scene before anything is written (cheap: nothing is simulated)."""
    from granchute import scene as scene_mod

    for spec in specs:
        try:
            scene_mod.load_scene(spec.scene)
        except SceneError as exc:
            raise SceneError(f"{where}: run {spec.index} (theta_deg={spec.theta_deg:g}, "
                             f"frequency_hz={spec.frequency_hz:g}): {exc}") from exc


# =============================================================================== store
class RunStore:
    """Per-run result files under OUTDIR/runs, written atomically (Parquet when pyarrow is present)."""

    def __init__(self, outdir: Path, *, fmt: str | None = None) -> None:
        self.outdir = outdir
        self.dir = outdir / "runs"
        if fmt is None:
            try:
                import pyarrow  # noqa: F401

                fmt = "parquet"
            except ImportError:
                fmt = "csv"
        self.fmt = fmt

    def path(self, index: int) -> Path:
        """File of run ``index``."""
        return self.dir / f"run-{index:05d}.{self.fmt}"

    def done(self) -> dict[int, pd.DataFrame]:
        """Finished runs found on disk (either format)."""
        out: dict[int, pd.DataFrame] = {}
        if not self.dir.is_dir():
            return out
        for p in sorted(self.dir.glob("run-*.*")):
            if p.name.startswith("."):
                continue
            idx = int(p.stem.split("-")[1])
            out[idx] = pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)
        return out

    def write(self, index: int, df: pd.DataFrame) -> Path:
        """Write one run's table atomically."""
        path = self.path(index)
        with atomic_path(path) as tmp:
            if self.fmt == "parquet":
                df.to_parquet(tmp, index=False)
            else:
                df.to_csv(tmp, index=False)
        return path


# =============================================================================== executors
class _LocalExecutor:
    def __init__(self, workers: int | None) -> None:
        n = workers or os.cpu_count() or 1
        self.pool: ProcessPoolExecutor | None = ProcessPoolExecutor(max_workers=n) if n > 1 else None

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        if self.pool is None:
            fut: Future[Any] = Future()
            try:
                fut.set_result(fn(*args))
            except BaseException as exc:
                fut.set_exception(exc)
            return fut
        return self.pool.submit(fn, *args)

    def wait(self, futures: Iterable[Any]) -> set[Any]:
        done, _ = wait(list(futures), return_when=FIRST_COMPLETED)
        return done

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)


class _DaskExecutor:
    def __init__(self, address: str, timeout_s: float) -> None:
        from granchute.errors import require

        require("distributed", extra="distributed", feature="--scheduler (Dask distributed campaigns)")
        from distributed import Client

        try:
            self.client = Client(address, timeout=f"{timeout_s}s")
        except (OSError, TimeoutError) as exc:
            raise CampaignError(
                f"cannot reach the Dask scheduler at {address!r} within {timeout_s:g} s ({exc}); start one "
                f"(`dask scheduler`) or drop --scheduler to run on this machine's cores"
            ) from exc

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self.client.submit(fn, *args, pure=False)

    def wait(self, futures: Iterable[Any]) -> set[Any]:
        from distributed import wait as dwait

        return set(dwait(list(futures), return_when="FIRST_COMPLETED").done)

    def close(self) -> None:
        self.client.close()


# =============================================================================== campaign run
@dataclass(frozen=True, eq=False)
class CampaignResult:
    """A finished campaign: every run's table and the threshold per angle.

    Attributes
    ----------
    runs : pandas.DataFrame
        All runs' rows.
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
        """The ``granchute campaign --json`` document (``angles`` per DESIGN.md)."""
        return {"outdir": str(self.outdir), "n_runs": int(self.runs["run"].nunique()) if len(self.runs) else 0,
                "angles": [t.to_dict() for t in self.thresholds]}


def _prepare_outdir(outdir: Path, campaign: Campaign, resume: bool) -> None:
    spec_path = outdir / "campaign.json"
    has_results = spec_path.exists() or (outdir / "runs").is_dir()
    if has_results and not resume:
        raise CampaignError(
            f"{outdir} already holds campaign results; nothing is overwritten: give --resume to continue "
            f"that campaign, or choose another -o OUTDIR"
        )
    if resume and spec_path.exists():
        stored = json.loads(spec_path.read_text())
        if stored != json.loads(json.dumps(campaign.to_dict())):
            raise CampaignError(
                f"{outdir} holds a different campaign than the one given; --resume needs the same CAMPAIGN.toml "
                f"(or use another -o OUTDIR)"
            )
    outdir.mkdir(parents=True, exist_ok=True)
    if not spec_path.exists():
        atomic_write_text(spec_path, json.dumps(campaign.to_dict(), indent=2))


def fundamental_rows(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per run: the fundamental's multi-probe fit, or its first probe pair where no fit exists."""
    fund = runs[runs["harmonic"] == 1]
    rank = (fund["method"] != "fit").astype(int)  # fits first
    return (fund.assign(_rank=rank).sort_values(["run", "_rank"], kind="stable").drop_duplicates("run")
            .drop(columns="_rank"))


def flows_frame(runs: pd.DataFrame) -> pd.DataFrame:
    """Cutoff frequency of each flow from its runs' sigma(f) (fundamental, multi-probe fit first)."""
    rows = []
    if runs.empty:
        return pd.DataFrame(columns=["theta_deg", "froude", "h_m", "cutoff_frequency_hz", "cutoff_frequency_err_hz"])
    key_cols = ["theta_deg", "sweep_froude", "sweep_h_mm"]
    for key, grp in fundamental_rows(runs).groupby(key_cols, dropna=False, sort=True):
        sel = grp.sort_values("frequency_hz")
        c = cutoff_frequency(sel["frequency_hz"].to_numpy(float), pd.to_numeric(sel["sigma_per_m"]).to_numpy(float),
                             pd.to_numeric(sel["sigma_err_per_m"]).to_numpy(float))
        rows.append({"theta_deg": key[0], "froude": float(grp["froude"].iloc[0]), "h_m": float(grp["h_m"].iloc[0]),
                     "n_frequencies": int(sel.shape[0]), **c.to_dict()})
    return pd.DataFrame(rows)


def thresholds_from_flows(flows: pd.DataFrame, runs: pd.DataFrame | None = None) -> list[Threshold]:
    """Extrapolate each angle's neutral curves to f_c -> 0 (paper figures 12 and 14).

    ``runs`` (the campaign's run tables) gives the number of runs per angle; without it, the
    number of frequencies with a usable fundamental is counted.
    """
    out = []
    for _, grp in flows.groupby("theta_deg", sort=True):
        th = float(grp["theta_deg"].iloc[0])
        if runs is not None and not runs.empty:
            n_runs = int(runs.loc[runs["theta_deg"] == th, "run"].nunique())
        else:
            n_runs = int(grp["n_frequencies"].sum())
        out.append(extrapolate_threshold(th, grp["froude"].to_numpy(float), grp["h_m"].to_numpy(float),
                                         grp["cutoff_frequency_hz"].tolist(), grp["cutoff_frequency_err_hz"].tolist(),
                                         n_runs=n_runs))
    return out


def run_campaign(campaign: Campaign | str | Path, outdir: str | Path, *, resume: bool = False,
                 scheduler: str | None = None, workers: int | None = None, progress: bool = True,
                 experiment: ExperimentFn = run_experiment, scheduler_timeout_s: float = 10.0) -> CampaignResult:
    """Run (or resume) a campaign, storing each run as it completes, then extrapolate the thresholds.

    Parameters
    ----------
    campaign : Campaign or path
        The campaign.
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
    """
    camp = campaign if isinstance(campaign, Campaign) else load_campaign(campaign)
    out = Path(outdir)
    specs = camp.runs()
    if experiment is run_experiment:
        _check_scenes(specs, str(campaign) if not isinstance(campaign, Campaign) else "campaign")
    _prepare_outdir(out, camp, resume)
    store = RunStore(out)
    done = store.done() if resume else {}
    if done:
        log.info("resuming: %d of %d runs already finished", len(done), len(specs))
    chains: dict[tuple[Any, ...], list[RunSpec]] = {}
    for s in specs:
        chains.setdefault(s.flow_key, []).append(s)
    # at most one run per flow is in flight (runs on a flow are chained), so more workers would idle
    ex: _LocalExecutor | _DaskExecutor = (_DaskExecutor(scheduler, scheduler_timeout_s) if scheduler
                                          else _LocalExecutor(min(workers or os.cpu_count() or 1, len(chains))))
    from tqdm import tqdm

    bar = tqdm(total=len(specs), initial=len(done), disable=not progress, desc="runs", unit="run", leave=False)
    results: dict[int, pd.DataFrame] = dict(done)
    inflight: dict[Any, tuple[tuple[Any, ...], RunSpec]] = {}

    def next_of(key: tuple[Any, ...]) -> None:
        chain = chains[key]
        while chain and chain[0].index in results:
            chain.pop(0)
        if not chain:
            return
        spec = chain.pop(0)
        prev = [results[s.index] for s in specs if s.flow_key == key and s.index in results
                and s.frequency_hz < spec.frequency_hz]
        guess, source = (_speed_from(prev[-1]), "sweep") if prev else (None, None)
        if guess is None:
            guess, source = _theory_speed(spec), "theory"
            if guess is None:
                source = None
        fut = ex.submit(_execute, spec, guess, source, experiment)
        inflight[fut] = (key, spec)

    try:
        for key in chains:
            next_of(key)
        while inflight:
            for fut in ex.wait(inflight):
                key, spec = inflight.pop(fut)
                df = fut.result()
                store.write(spec.index, df)
                results[spec.index] = df
                bar.update(1)
                next_of(key)
    finally:
        bar.close()
        ex.close()
    runs = pd.concat([results[i] for i in sorted(results)], ignore_index=True) if results else pd.DataFrame()
    flows = flows_frame(runs)
    thresholds = thresholds_from_flows(flows, runs) if not flows.empty else []
    with atomic_path(out / "flows.csv") as tmp:
        flows.to_csv(tmp, index=False)
    from granchute.threshold import thresholds_frame

    with atomic_path(out / "thresholds.csv") as tmp:
        thresholds_frame(thresholds).to_csv(tmp, index=False)
    atomic_write_text(out / "result.json", json.dumps(json_safe({"angles": [t.to_dict() for t in thresholds]}),
                                                      indent=2, allow_nan=False))
    return CampaignResult(runs=runs, flows=flows, thresholds=thresholds, outdir=out)
