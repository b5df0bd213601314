"""``granchute calibrate (TABLE.csv | RECORDING... --thickness-mm H1,H2,...) -o CALIBRATION.toml``.

The paper's figure 4 (Forterre & Pouliquen 2003): I = I0 exp(-h/L_a) fitted per probe, from a
table of mean intensities or from one recording per layer of known thickness; the output holds
each probe's (I0, L_a) with errors and the weighted common L_a (docs/signal.md, "Calibrating L_a").
Only argparse is imported at start-up.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from granchute.cli._common import (
    Command,
    UsageError,
    add_input_arguments,
    float_list,
    input_mapping,
    print_json,
    refuse_overwriting_inputs,
)

__all__ = ["COMMAND", "add_arguments", "run"]

_TABLE_SUFFIXES = (".csv", ".txt")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``granchute calibrate`` (docs/cli.md)."""
    p.add_argument("inputs", nargs="+", metavar="TABLE.csv | RECORDING",
                   help="a table (h_mm, then one column per probe), or one recording per layer")
    p.add_argument("--thickness-mm", type=float_list, metavar="H1,H2,...",
                   help="thickness of each recording's layer [mm], in the order of the recordings")
    p.add_argument("-o", "--output", required=True, metavar="CALIBRATION.toml", help="calibration file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.add_argument("--json", action="store_true", help="print the calibration as one JSON document")
    add_input_arguments(p)


def run(args: argparse.Namespace) -> int:
    """Fit the calibration, write CALIBRATION.toml and, with ``--json``, print it; returns the exit status."""
    from granchute.calibration import calibrate_from_recordings, calibrate_from_table

    out = Path(args.output)
    refuse_overwriting_inputs(out, [*args.inputs, *([args.dark_file] if args.dark_file else [])], "-o")
    if out.exists() and not args.force:
        raise FileExistsError(f"{out} exists; give --force to overwrite it, or another -o")
    flags, profile = input_mapping(args)
    dark = flags.dark
    is_table = len(args.inputs) == 1 and Path(args.inputs[0]).suffix.lower() in _TABLE_SUFFIXES \
        and args.thickness_mm is None
    if is_table:
        cal = calibrate_from_table(args.inputs[0], dark=dark)
    else:
        if args.thickness_mm is None:
            raise UsageError(f"{len(args.inputs)} recordings: give --thickness-mm H1,H2,... (one per recording), "
                             f"or a single table TABLE.csv with an h_mm column")
        cal = calibrate_from_recordings(args.inputs, [h * 1e-3 for h in args.thickness_mm], flags=flags,
                                        profile=profile)
    cal.write_toml(out)
    if args.json:
        print_json(cal.to_dict())
    else:
        print(f"granchute calibrate: {len(cal.probes)} probes, L_a = {cal.la_m * 1e3:.4f} ± "
              f"{cal.la_err_m * 1e3:.2g} mm; wrote {out}")
    return 0


COMMAND = Command("calibrate", "layers of known thickness -> I0 and L_a per probe (CALIBRATION.toml)",
                  add_arguments, run)
