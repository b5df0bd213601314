"""``granchute simulate SCENE.toml -o RECORDING.npz``: one virtual experiment (chute + detector)."""

from __future__ import annotations

import argparse
import sys

from granchute.cli._common import Command, print_json

__all__ = ["COMMAND"]

_OVERRIDES = ("theta_deg", "froude", "frequency_hz", "seed", "solver")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``granchute simulate`` (docs/cli.md)."""
    p.add_argument("scene", help="SCENE.toml with [flow], [forcing], [probes], [record], [detector] "
                   "(see docs/cli.md)")
    p.add_argument("-o", "--output", required=True, metavar="RECORDING.npz", help="recording to write (atomically)")
    p.add_argument("--solver", choices=("auto", "linear", "nonlinear"), help="override [flow] solver")
    p.add_argument("--theta-deg", type=float, help="override [flow] theta_deg")
    p.add_argument("--froude", type=float, help="override [flow] froude")
    p.add_argument("--frequency-hz", type=float, help="override [forcing] frequency_hz")
    p.add_argument("--seed", type=int, help="override [record] seed")
    p.add_argument("--allow-large", action="store_true", help="run a scene whose estimated memory or time "
                   "exceeds the limits (refused otherwise)")
    p.add_argument("--json", action="store_true", help="print the plan summary as JSON on stdout")


def run(args: argparse.Namespace) -> int:
    """Load the scene, apply the overrides, run it and write the recording."""
    from granchute import scene
    from granchute.recording import write_recording
    from granchute.scene._cost import check_cost

    sc = scene.load_scene(args.scene)
    overrides = {k: getattr(args, k) for k in _OVERRIDES if getattr(args, k) is not None}
    if overrides:
        sc = sc.with_overrides(**overrides)
    check_cost(sc, allow_large=args.allow_large, where=args.scene)  # the record's size, before planning
    p = scene.plan(sc)
    check_cost(sc, p, allow_large=args.allow_large, where=args.scene)  # and the solver's cells x steps
    print(f"granchute simulate: {p.path} flow path: {p.reason}", file=sys.stderr)  # the run log: which path, why
    rec = scene.run_scene(p)
    write_recording(rec, args.output)
    if args.json:
        print_json({"output": str(args.output), "flow_path": p.path, "reason": p.reason, "stages": list(p.stages),
                    "n_probes": rec.n_probes, "n_samples": rec.n_samples, "fs_hz": rec.fs_hz})
    return 0


COMMAND = Command("simulate", "run a scene (virtual chute + detector) and write its recording", add_arguments, run)
