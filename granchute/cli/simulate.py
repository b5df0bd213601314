"""``granchute simulate SCENE.toml -o RECORDING.npz``: one virtual experiment (chute + detector)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from granchute.cli._common import Command, finite, print_json, refuse_overwriting_inputs
from granchute.errors import SceneError

__all__ = ["COMMAND"]

_OVERRIDES = ("theta_deg", "froude", "frequency_hz", "seed", "solver")


def _seed(text: str) -> int:
    """argparse type: a seed, an integer >= 0 (numpy's seeds are non-negative)."""
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"--seed {text!r}: give an integer >= 0")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``granchute simulate`` (docs/cli.md)."""
    p.add_argument("scene", help="SCENE.toml with [flow], [forcing], [probes], [record], [detector] "
                   "(see docs/cli.md)")
    p.add_argument("-o", "--output", required=True, metavar="RECORDING.npz", help="recording to write (atomically)")
    p.add_argument("--solver", choices=("auto", "linear", "nonlinear"), help="override [flow] solver")
    p.add_argument("--theta-deg", type=finite, help="override [flow] theta_deg")
    p.add_argument("--froude", type=finite, help="override [flow] froude")
    p.add_argument("--frequency-hz", type=finite, help="override [forcing] frequency_hz")
    p.add_argument("--seed", type=_seed, help="override [record] seed (an integer >= 0)")
    p.add_argument("--force", action="store_true", help="replace RECORDING if it exists")
    p.add_argument("--allow-large", action="store_true", help="run a scene whose estimated memory or time "
                   "exceeds the limits (refused otherwise)")
    p.add_argument("--json", action="store_true", help="print the plan summary as JSON on stdout")


def run(args: argparse.Namespace) -> int:
    """Load the scene, apply the overrides, run it and write the recording."""
    from granchute import scene
    from granchute.recording import write_recording
    from granchute.scene._cost import check_cost

    refuse_overwriting_inputs(args.output, [args.scene], "-o")
    if Path(args.output).exists() and not args.force:
        raise SceneError(f"{args.output} exists; give --force to replace it, or another -o")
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
