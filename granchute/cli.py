"""The ``granchute`` command line: parse, call the library, print.

Each subcommand registers its arguments in :data:`COMMANDS` and imports what it needs inside its
``run`` function, so that ``granchute theory`` never imports the signal chain, and ``granchute
analyze`` never imports the virtual chute.

Exit codes: 0 success, 1 data / physics / runtime error (one line on stderr; ``--debug`` shows
the traceback), 2 usage error.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["COMMANDS", "Command", "main"]

log = logging.getLogger("granchute")


@dataclass(frozen=True)
class Command:
    """A subcommand: its name, one-line help, argument builder and runner."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


COMMANDS: list[Command] = []


class UsageError(Exception):
    """A combination of command-line arguments that argparse cannot check; exit status 2."""


# ----------------------------------------------------------------------------- helpers
def float_list(text: str) -> list[float]:
    """Parse ``"1,2.5,3"`` into floats (argparse type)."""
    try:
        return [float(v) for v in text.replace(";", ",").split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from exc


def print_json(obj: Any) -> None:
    """One JSON document on stdout; never NaN or Infinity tokens."""
    from granchute._fileio import json_safe

    sys.stdout.write(json.dumps(json_safe(obj), indent=2, allow_nan=False) + "\n")


# ----------------------------------------------------------------------------- theory
def _run_theory(args: argparse.Namespace) -> int:
    import numpy as np

    from granchute import theory
    from granchute.materials import get_material

    mat = get_material(args.material)
    if args.velocity_m_s is not None and args.h_mm is None:
        raise UsageError("--velocity-m-s needs --h-mm (a measured base state)")
    state = theory.flow_state(
        mat, args.theta_deg, froude=args.froude,
        h_m=None if args.h_mm is None else args.h_mm * 1e-3,
        u_m_s=args.velocity_m_s, alpha=args.alpha, model=args.model, convention=args.convention,
    )
    freqs = np.asarray(args.frequencies_hz if args.frequencies_hz else np.arange(1, 41) * 0.5)
    curve = theory.dispersion(state, freqs)
    fc = theory.cutoff_frequency_hz(state)
    Fc = theory.critical_froude(alpha=args.alpha, gamma=mat.gamma, theta_deg=args.theta_deg,
                                convention=args.convention)
    hc = theory.critical_thickness_m(mat, args.theta_deg, alpha=args.alpha, convention=args.convention)
    out = {
        "material": mat.name,
        "theta_deg": state.theta_deg,
        "model": state.model,
        "alpha": state.alpha,
        "velocity_convention": args.convention,
        "froude": state.froude,
        "h_m": state.h_m,
        "velocity_m_s": state.u_m_s,
        "hstop_m": float(mat.hstop_m(args.theta_deg)),
        "a": state.coeffs.a,
        "b": state.coeffs.b,
        "reynolds": None if state.model == "inviscid" else 1.0 / state.inv_reynolds,
        "nu_m32_s": state.nu_m32_s if state.model == "viscous" else None,
        "critical_froude": Fc,
        "critical_thickness_m": hc,
        "unstable": state.unstable,
        "cutoff_frequency_hz": fc,
        "kinematic_wave_speed_m_s": state.kinematic_wave_speed_m_s,
        "gravity_wave_speed_m_s": state.gravity_wave_speed_m_s,
        "inviscid_sigma_max_per_m": theory.sigma_max_dimless(state.coeffs, state.froude, state.alpha) / state.h_m,
        "dispersion": curve.to_dict(),
    }
    if args.json:
        print_json(out)
        return 0
    p = print
    p(f"granchute theory: {mat.name}, theta = {state.theta_deg:g} deg, {state.model} model, alpha = {state.alpha:g}")
    p(f"  base state   h = {state.h_m * 1e3:.4f} mm, u = {state.u_m_s * 100:.3f} cm/s, F = {state.froude:.4f}"
      f" (h_stop = {out['hstop_m'] * 1e3:.4f} mm)")
    p(f"  friction     a = {state.coeffs.a:.5f}, b = {state.coeffs.b:.5f}"
      + (f", Re = {out['reynolds']:.3f}" if out["reynolds"] else ""))
    p(f"  waves        c0 u0 = {state.kinematic_wave_speed_m_s:.4f} m/s (kinematic), "
      f"c+ u0 = {state.gravity_wave_speed_m_s:.4f} m/s (gravity)")
    hc_txt = "none (unstable for every flowing layer)" if hc is None else f"{hc * 1e3:.4f} mm"
    p(f"  threshold    F_c = {Fc:.4f}, h_c = {hc_txt}; this flow is {'UNSTABLE' if state.unstable else 'stable'}")
    p(f"  cutoff       f_c = {'none' if fc is None else f'{fc:.4f} Hz'}")
    p("")
    p(curve.to_frame().to_string(index=False, float_format=lambda v: f"{v:11.5f}"))
    return 0


def _add_theory(p: argparse.ArgumentParser) -> None:
    p.add_argument("--material", default="glass-beads", help="glass-beads (default) or sand")
    p.add_argument("--theta-deg", type=float, required=True, help="inclination [deg]")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--froude", type=float, help="Froude number F = u/sqrt(g h cos theta)")
    g.add_argument("--h-mm", type=float, help="thickness [mm]; u from the velocity law unless --velocity-m-s")
    p.add_argument("--velocity-m-s", type=float, help="measured depth-averaged velocity [m/s], with --h-mm")
    p.add_argument("--alpha", type=float, default=1.0, help="shape factor <u^2>/<u>^2 (default 1)")
    p.add_argument("--model", choices=("inviscid", "viscous"), default="viscous",
                   help="viscous (default; Gray & Edwards term, with a cutoff) or inviscid (the paper's)")
    p.add_argument("--convention", choices=("paper", "gray-edwards"), default="paper",
                   help="velocity-law convention: u/sqrt(gh) (paper, default) or u/sqrt(gh cos theta)")
    p.add_argument("--frequencies-hz", type=float_list, help="comma-separated frequencies (default 0.5..20 Hz)")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")


COMMANDS.append(Command("theory", "linear stability theory: threshold, cutoff and dispersion relation",
                        _add_theory, _run_theory))


# ----------------------------------------------------------------------------- simulate
def _run_simulate(args: argparse.Namespace) -> int:
    from granchute import scene
    from granchute.recording import write_recording

    sc = scene.load_scene(args.scene)
    overrides = {k: getattr(args, k) for k in ("theta_deg", "froude", "frequency_hz", "seed")
                 if getattr(args, k) is not None}
    if args.solver is not None:
        overrides["solver"] = args.solver
    if overrides:
        sc = sc.with_overrides(**overrides)
    p = scene.plan(sc)
    print(f"granchute simulate: {p.path} flow path: {p.reason}", file=sys.stderr)  # the run log: which path, why
    rec = scene.run_scene(p)
    write_recording(rec, args.output)
    if args.json:
        print_json({"output": str(args.output), "flow_path": p.path, "reason": p.reason, "stages": list(p.stages),
                    "n_probes": rec.n_probes, "n_samples": rec.n_samples, "fs_hz": rec.fs_hz})
    return 0


def _add_simulate(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="SCENE.toml (see DESIGN.md: [flow], [forcing], [probes], [record], [detector])")
    p.add_argument("-o", "--output", required=True, metavar="RECORDING.npz", help="recording to write (atomically)")
    p.add_argument("--solver", choices=("auto", "linear", "nonlinear"), help="override [flow] solver")
    p.add_argument("--theta-deg", type=float, help="override [flow] theta_deg")
    p.add_argument("--froude", type=float, help="override [flow] froude")
    p.add_argument("--frequency-hz", type=float, help="override [forcing] frequency_hz")
    p.add_argument("--seed", type=int, help="override [record] seed")
    p.add_argument("--json", action="store_true", help="print the plan summary as JSON on stdout")


COMMANDS.append(Command("simulate", "run a scene (virtual chute + detector) and write its recording",
                        _add_simulate, _run_simulate))


# ----------------------------------------------------------------------------- campaign
def _run_campaign(args: argparse.Namespace) -> int:
    from granchute.campaign import run_campaign

    result = run_campaign(args.campaign, args.outdir, resume=args.resume, scheduler=args.scheduler,
                          workers=args.workers, progress=not args.no_progress)
    doc = result.to_dict()
    if args.json:
        print_json(doc)
        return 0
    print(f"granchute campaign: {doc['n_runs']} runs in {result.outdir}")
    for a in doc["angles"]:
        def fmt(v: float | None, e: float | None, scale: float = 1.0, unit: str = "") -> str:
            if v is None:
                return "undetermined"
            return f"{v * scale:.4f}" + (f" +/- {e * scale:.4f}" if e is not None else "") + unit

        print(f"  theta = {a['theta_deg']:g} deg: F_c = {fmt(a['critical_froude'], a['critical_froude_err'])}, "
              f"h_c = {fmt(a['critical_thickness_m'], a['critical_thickness_err_m'], 1e3, ' mm')} "
              f"({a['n_with_cutoff']} of {a['n_flows']} flows with a cutoff, {a['n_runs']} runs)")
        for w in a["warnings"]:
            print(f"    warning: {w}")
    return 0


def _add_campaign(p: argparse.ArgumentParser) -> None:
    p.add_argument("campaign", help="CAMPAIGN.toml: a [base] scene and a [sweep]")
    p.add_argument("-o", "--outdir", required=True, help="result folder (refused if it holds results, unless --resume)")
    p.add_argument("--resume", action="store_true", help="skip the runs already finished in OUTDIR")
    p.add_argument("--scheduler", metavar="ADDR", help="Dask scheduler address, e.g. tcp://127.0.0.1:8786 "
                   "(needs granchute[distributed]); default: a process pool on this machine")
    p.add_argument("--workers", type=int, help="local worker processes (default: the machine's cores)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout (the angles' thresholds)")


COMMANDS.append(Command("campaign", "sweep virtual experiments and extrapolate the stability threshold",
                        _add_campaign, _run_campaign))


# ----------------------------------------------------------------------------- analyze
def _add_analyze(p: argparse.ArgumentParser) -> None:
    from granchute import _cli_analyze

    _cli_analyze.add_arguments(p)


def _run_analyze(args: argparse.Namespace) -> int:
    from granchute import _cli_analyze

    return _cli_analyze.run(args)


COMMANDS.append(Command("analyze", "recordings -> harmonics -> growth rate and phase velocity per harmonic",
                        _add_analyze, _run_analyze))


# ----------------------------------------------------------------------------- plan
def _run_plan(args: argparse.Namespace) -> int:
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
    if args.output:
        print(f"  campaign written to {args.output}: run it with `granchute campaign {args.output} -o OUTDIR`")
    return 0


def _add_plan(p: argparse.ArgumentParser) -> None:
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


COMMANDS.append(Command("plan", "plan a threshold campaign: flows, frequencies, probes, durations, material",
                        _add_plan, _run_plan))


# ----------------------------------------------------------------------------- report
def _run_report(args: argparse.Namespace) -> int:
    from granchute.report import write_report

    opts = {} if args.speed_guess_m_s is None else {"speed_guess_m_s": args.speed_guess_m_s}
    written = write_report(args.sources, args.outdir, pdf=args.pdf, **opts)
    for p in written:
        print(p)
    return 0


def _add_report(p: argparse.ArgumentParser) -> None:
    p.add_argument("sources", nargs="+", metavar="OUTDIR_OR_RECORDING",
                   help="campaign folders (from `granchute campaign -o`) or recording files")
    p.add_argument("-o", "--outdir", required=True, metavar="FIGDIR", help="folder for the figures and tables")
    p.add_argument("--pdf", action="store_true", help="write PDF beside each PNG")
    p.add_argument("--speed-guess-m-s", type=float, help="phase-velocity guess for the recordings' cycle counts")


COMMANDS.append(Command("report", "figures and tables of a campaign or of recordings", _add_report, _run_report))


# ----------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    parser = argparse.ArgumentParser(prog="granchute", description=__doc__.split("\n")[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for cmd in COMMANDS:
        sp = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(sp)
        sp.set_defaults(_run=cmd.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``granchute`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.debug else (logging.INFO if args.verbose else logging.WARNING)
    logging.basicConfig(level=level, format="granchute: %(message)s", stream=sys.stderr)
    from granchute.errors import GranchuteError

    try:
        return int(args._run(args))
    except UsageError as exc:
        parser.print_usage(sys.stderr)
        print(f"granchute {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("granchute: interrupted", file=sys.stderr)
        return 130
    except (GranchuteError, OSError) as exc:
        if args.debug:
            raise
        msg = " ".join(str(exc).split())
        print(f"granchute {args.command}: error: {msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
