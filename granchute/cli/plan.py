"""``granchute plan``: plan a threshold campaign a lab can run (flows, frequencies, probes, light, material)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from granchute.cli._common import Command, UsageError, add_input_arguments, finite, positive, print_json

if TYPE_CHECKING:  # pragma: no cover - the library is imported when the command runs
    from granchute.planner import Plan

__all__ = ["COMMAND"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``granchute plan`` (docs/cli.md)."""
    p.add_argument("--material", help="glass-beads (default, or the lab profile's) or sand")
    p.add_argument("--theta-deg", type=finite, required=True, help="inclination [deg]")
    p.add_argument("--target-froude-err", type=positive, default=0.01, help="1-sigma precision wanted on F_c")
    p.add_argument("--chute-length-m", type=positive,
                   help="chute length [m] (else the lab profile's chute_length_m, else the paper's 2 m)")
    p.add_argument("--plane-width-cm", type=positive, default=35.0, help="chute width [cm] (default 35)")
    p.add_argument("--amplitude-mm", type=positive, default=0.05, help="forcing amplitude at the nozzle [mm]")
    noise = p.add_mutually_exclusive_group()
    noise.add_argument("--noise-mm", type=positive,
                       help="the lab's rms delta-h noise of the quiet flow in 0.1-30 Hz [mm]")
    noise.add_argument("--noise-file", metavar="REC",
                       help="a quiet recording (the flow without forcing), read with the input flags; its "
                            "delta-h noise in 0.1-30 Hz is measured")
    p.add_argument("--alpha", type=positive, default=1.0, help="shape factor of the virtual flows")
    p.add_argument("--max-duration-s", type=positive, default=600.0, help="longest run to propose [s]")
    p.add_argument("--workers", type=int, help="local worker processes for the pilot campaigns")
    p.add_argument("-o", "--output", help="write the plan as CAMPAIGN.toml")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    add_input_arguments(p)  # --lab, --probe-x-m, --fs-hz, --la-mm, and how to read --noise-file


def _lab_values(args: argparse.Namespace) -> dict[str, Any]:
    """Material, chute length, probes, L_a and rate: flags first, then the lab profile, then defaults."""
    from granchute.cli._common import input_mapping

    flags, profile = input_mapping(args)

    def pick(flag: Any, name: str, default: Any = None) -> Any:
        if flag is not None:
            return flag
        v = getattr(profile, name) if profile is not None else None
        return default if v is None else v

    return {"material": pick(args.material, "material", "glass-beads"),
            "chute_length_m": pick(args.chute_length_m, "chute_length_m"),
            "probe_x_m": pick(flags.probe_x_m, "probe_x_m"), "la_m": pick(flags.la_m, "la_m"),
            "fs_hz": pick(flags.fs_hz, "fs_hz", 100_000.0), "flags": flags, "profile": profile}


def _noise_from_file(args: argparse.Namespace, lab: dict[str, Any]) -> tuple[float, str]:
    import math

    from granchute.materials import get_material
    from granchute.planner import measure_noise_mm
    from granchute.recording import read_mapped

    rec = read_mapped(args.noise_file, lab["flags"], lab["profile"])
    la = rec.la_m or lab["la_m"] or get_material(lab["material"]).la_m
    level, per_probe = measure_noise_mm(rec, la_m=la)
    if not (math.isfinite(level) and level > 0):
        raise UsageError(f"--noise-file {args.noise_file}: no noise measured ({level!r} mm); is it a recording "
                         f"of the flowing layer?")
    return level, (f"the lab's noise, {level:.4g} mm rms in 0.1-30 Hz, is the largest of its probes' "
                   f"({', '.join(f'{v:.4g}' for v in per_probe)} mm) in {args.noise_file}")


def run(args: argparse.Namespace) -> int:
    """Plan the campaign, optionally write it as CAMPAIGN.toml, print the plan."""
    import warnings

    from granchute._fileio import atomic_write_text
    from granchute.errors import GranchuteWarning
    from granchute.planner import plan_experiment

    lab = _lab_values(args)
    noise_mm, noise_note = (args.noise_mm or 0.0), None
    if args.noise_file:
        noise_mm, noise_note = _noise_from_file(args, lab)
    with warnings.catch_warnings():
        if args.json:  # the notes carry the light warning
            warnings.simplefilter("ignore", GranchuteWarning)
        plan = plan_experiment(lab["material"], args.theta_deg, target_froude_err=args.target_froude_err,
                               alpha=args.alpha, plane_width_m=args.plane_width_cm / 100.0,
                               chute_length_m=lab["chute_length_m"], probe_x_m=lab["probe_x_m"], noise_mm=noise_mm,
                               la_m=lab["la_m"], amplitude_mm=args.amplitude_mm, fs_hz=lab["fs_hz"],
                               max_duration_s=args.max_duration_s, workers=args.workers, progress=not args.json)
    if noise_note:
        plan.notes.insert(0, noise_note)
    if args.output:
        atomic_write_text(args.output, plan.campaign_toml(fs_hz=lab["fs_hz"], alpha=args.alpha))
    if args.json:
        print_json(plan.to_dict())
        return 0
    _print_text(plan)
    if args.output:
        print(f"  campaign written to {args.output}: run it with `granchute campaign {args.output} -o OUTDIR`")
    return 0


def _print_text(plan: Plan) -> None:
    print(f"granchute plan: {plan.material_name} at {plan.theta_deg:g} deg, target F_c error "
          f"{plan.target_froude_err:g}, chute {plan.chute_length_m:g} m x {plan.plane_width_m * 100:g} cm")
    print("     F   h [mm]  u [m/s]  q [m^2/s]  Q [L/s]  light  f_c [Hz]  frequencies [Hz]")
    for i, F in enumerate(plan.froude):
        print(f"  {F:5.3g}  {plan.h_m[i] * 1e3:6.2f}  {plan.velocity_m_s[i]:7.3f}  {plan.discharge_m2_s[i]:9.2e}  "
              f"{plan.discharge_l_s[i]:7.2f}  {plan.transmitted_fraction[i]:5.1%}  {plan.cutoff_hz[i]:8.2f}  "
              f"{', '.join(f'{f:g}' for f in plan.frequency_hz[i])}")
    print(f"  probes x [m]     {', '.join(f'{x:g}' for x in plan.probe_x_m)}")
    print(f"  duration         {plan.duration_s:g} s per run (+ {plan.settling_s:g} s settling), {plan.n_runs} runs")
    print(f"  material         {', '.join(f'{v:.0f}' for v in plan.litres_per_run)} L per run; "
          f"{plan.total_litres:.0f} L in all")
    print(f"  predicted F_c error {plan.predicted_froude_err:.4f} (1 sigma)")
    for n in plan.notes:
        print(f"  note: {n}")


COMMAND = Command("plan", "plan a threshold campaign: flows, frequencies, probes, durations, light, material",
                  add_arguments, run)
