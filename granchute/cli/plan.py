"""``granchute plan``: plan a threshold campaign (flows, frequencies, probes, durations, material)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from granchute.cli._common import Command, print_json

if TYPE_CHECKING:  # pragma: no cover - the library is imported when the command runs
    from granchute.planner import Plan

__all__ = ["COMMAND"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``granchute plan`` (docs/cli.md)."""
    p.add_argument("--material", default="glass-beads", help="glass-beads (default) or sand")
    p.add_argument("--theta-deg", type=float, required=True, help="inclination [deg]")
    p.add_argument("--target-froude-err", type=float, default=0.01, help="1-sigma precision wanted on F_c")
    p.add_argument("--alpha", type=float, default=1.0, help="shape factor of the virtual flows")
    p.add_argument("--plane-width-cm", type=float, default=35.0, help="chute width [cm] (default 35)")
    p.add_argument("--fs-hz", type=float, default=100_000.0, help="acquisition rate [Hz]")
    p.add_argument("--max-duration-s", type=float, default=600.0, help="longest run to propose [s]")
    p.add_argument("--workers", type=int, help="local worker processes for the pilot campaigns")
    p.add_argument("-o", "--output", help="write the plan as CAMPAIGN.toml")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")


def run(args: argparse.Namespace) -> int:
    """Plan the campaign, optionally write it as CAMPAIGN.toml, print the plan."""
    from granchute._fileio import atomic_write_text
    from granchute.planner import plan_experiment

    plan = plan_experiment(args.material, args.theta_deg, target_froude_err=args.target_froude_err,
                           alpha=args.alpha, plane_width_m=args.plane_width_cm / 100.0, fs_hz=args.fs_hz,
                           max_duration_s=args.max_duration_s, workers=args.workers, progress=not args.json)
    if args.output:
        atomic_write_text(args.output, plan.campaign_toml(fs_hz=args.fs_hz, alpha=args.alpha))
    if args.json:
        print_json(plan.to_dict())
        return 0
    _print_text(plan)
    if args.output:
        print(f"  campaign written to {args.output}: run it with `granchute campaign {args.output} -o OUTDIR`")
    return 0


def _print_text(plan: Plan) -> None:
    name = plan.material if isinstance(plan.material, str) else plan.material.get("name", "custom")
    print(f"granchute plan: {name} at {plan.theta_deg:g} deg, target F_c error {plan.target_froude_err:g}")
    print(f"  flows (F)        {', '.join(f'{F:g}' for F in plan.froude)}")
    print(f"  thickness [mm]   {', '.join(f'{h * 1e3:.2f}' for h in plan.h_m)}")
    print(f"  frequencies [Hz] {', '.join(f'{f:g}' for f in plan.frequency_hz)}")
    print(f"  probes x [m]     {', '.join(f'{x:g}' for x in plan.probe_x_m)}")
    print(f"  duration         {plan.duration_s:g} s per run (+ {plan.settling_s:g} s settling), "
          f"{len(plan.froude) * len(plan.frequency_hz)} runs")
    print(f"  material         {', '.join(f'{v:.0f}' for v in plan.litres_per_run)} L per run; "
          f"{plan.total_litres:.0f} L in all")
    print(f"  predicted F_c error {plan.predicted_froude_err:.4f} (1 sigma)")
    for n in plan.notes:
        print(f"  note: {n}")


COMMAND = Command("plan", "plan a threshold campaign: flows, frequencies, probes, durations, material",
                  add_arguments, run)
