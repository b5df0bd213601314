"""Campaigns: sweeps of virtual experiments, their analysis, and the threshold per angle.

A CAMPAIGN.toml has a ``[base]`` scene (the tables of a scene file) and a ``[sweep]`` whose lists
form a Cartesian product: ``theta_deg``, ``froude`` or ``h_mm`` set ``[flow]``, ``frequency_hz`` sets
``[forcing]`` (``docs/cli.md``, "Campaign TOML"). Each run is a virtual experiment followed by its
analysis; the threshold extrapolation then runs for each angle (:mod:`granchute.threshold`).

The package's parts:

- ``_sweep``: the campaign file, the Cartesian product of runs and their seeds (a run's seed is
  derived from the base seed and its index with ``numpy.random.SeedSequence``, so a resumed or
  distributed campaign gives the same numbers);
- ``_run``: the runs, chained in frequency on each flow (a run's measured phase velocity is the
  next run's speed guess; the theory's only for the first run on a flow, ``speed_guess_source``);
- ``_executors``: a process pool over the machine's cores (default), or Dask distributed when a
  scheduler address is given (optional extra ``distributed``; a remote cluster should use TLS);
- ``_schema``: the run table's declared columns and dtypes, the same in both stores;
- ``_store``: OUTDIR/campaign.json and OUTDIR/runs/run-NNNNN.{parquet,csv}, one table per finished
  run written atomically as it completes; a crash loses at most the runs in flight, ``--resume``
  skips finished runs, and an OUTDIR holding results is refused unless resuming;
- ``_reduce``: the cutoff of each flow (OUTDIR/flows.csv) and the threshold of each angle
  (OUTDIR/thresholds.csv).
"""

from __future__ import annotations

from granchute.campaign._reduce import flows_frame as flows_frame
from granchute.campaign._reduce import fundamental_rows as fundamental_rows
from granchute.campaign._reduce import thresholds_from_flows as thresholds_from_flows
from granchute.campaign._run import CampaignResult, run_campaign
from granchute.campaign._run import ExperimentFn as ExperimentFn
from granchute.campaign._run import log as log
from granchute.campaign._run import run_experiment as run_experiment
from granchute.campaign._schema import RUN_COLUMNS as RUN_COLUMNS
from granchute.campaign._store import RunStore as RunStore
from granchute.campaign._sweep import SWEEP_KEYS as SWEEP_KEYS
from granchute.campaign._sweep import Campaign, RunSpec, load_campaign, run_seed

__all__ = [
    "Campaign",
    "CampaignResult",
    "RunSpec",
    "load_campaign",
    "run_campaign",
    "run_seed",
]
