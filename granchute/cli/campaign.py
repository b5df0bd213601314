"""``granchute campaign CAMPAIGN.toml -o OUTDIR``: sweep virtual experiments, extrapolate the threshold."""

from __future__ import annotations

import argparse
import sys

from granchute.cli._common import Command, print_json

__all__ = ["COMMAND"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``granchute campaign`` (docs/cli.md)."""
    p.add_argument("campaign", help="CAMPAIGN.toml: a [base] scene and a [sweep] (see docs/cli.md)")
    p.add_argument("-o", "--outdir", required=True, help="result folder (refused if it holds results, unless --resume)")
    p.add_argument("--resume", action="store_true", help="skip the runs already finished in OUTDIR")
    p.add_argument("--scheduler", metavar="ADDR", help="Dask scheduler address, e.g. tcp://127.0.0.1:8786 "
                   "(needs granchute[distributed]); default: a process pool on this machine")
    p.add_argument("--workers", type=int, help="local worker processes (default: the machine's cores)")
    p.add_argument("--allow-large", action="store_true", help="run scenes whose estimated memory or time "
                   "exceeds the limits (refused otherwise, before anything is written)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout (the angles' thresholds)")


def _value(v: float | None, e: float | None, scale: float = 1.0, unit: str = "") -> str:
    """``v +/- e unit`` scaled, or ``undetermined``."""
    if v is None:
        return "undetermined"
    return f"{v * scale:.4f}" + (f" +/- {e * scale:.4f}" if e is not None else "") + unit


def run(args: argparse.Namespace) -> int:
    """Run (or resume) the campaign and print each angle's threshold."""
    from granchute.campaign import run_campaign
    from granchute.campaign._executors import Interrupted

    try:
        result = run_campaign(args.campaign, args.outdir, resume=args.resume, scheduler=args.scheduler,
                              workers=args.workers, progress=not args.no_progress, allow_large=args.allow_large)
    except KeyboardInterrupt as exc:  # SIGINT, or SIGTERM (Interrupted): the workers are ended already
        term = isinstance(exc, Interrupted)
        print(f"granchute campaign: interrupted by {'SIGTERM' if term else 'SIGINT'}; the finished runs are stored "
              f"in {args.outdir}: continue with --resume", file=sys.stderr)
        return 143 if term else 130
    doc = result.to_dict()
    if args.json:
        print_json(doc)
        return 0
    print(f"granchute campaign: {doc['n_runs']} runs in {result.outdir}")
    for a in doc["angles"]:
        print(f"  theta = {a['theta_deg']:g} deg: F_c = {_value(a['critical_froude'], a['critical_froude_err'])}, "
              f"h_c = {_value(a['critical_thickness_m'], a['critical_thickness_err_m'], 1e3, ' mm')} "
              f"({a['n_with_cutoff']} of {a['n_flows']} flows with a cutoff, {a['n_runs']} runs)")
        for w in a["warnings"]:
            print(f"    warning: {w}")
    return 0


COMMAND = Command("campaign", "sweep virtual experiments and extrapolate the stability threshold",
                  add_arguments, run)
