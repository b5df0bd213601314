"""``granchute report SOURCE... -o FIGDIR``: figures and tables of campaigns or recordings."""

from __future__ import annotations

import argparse
import os

from granchute.cli._common import Command, add_input_arguments, calibration_from_inputs, input_mapping

__all__ = ["COMMAND"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``granchute report`` (docs/cli.md)."""
    p.add_argument("sources", nargs="+", metavar="OUTDIR_OR_RECORDING",
                   help="campaign folders (from `granchute campaign -o`) or recording files")
    p.add_argument("-o", "--outdir", required=True, metavar="FIGDIR", help="folder for the figures and tables")
    p.add_argument("--pdf", action="store_true", help="write PDF beside each PNG")
    p.add_argument("--speed-guess-m-s", type=float, help="phase-velocity guess for the recordings' cycle counts")
    add_input_arguments(p)


def run(args: argparse.Namespace) -> int:
    """Write the report and print the path of every file written."""
    from granchute.recording import read_mapped
    from granchute.report import write_report

    flags, profile = input_mapping(args)
    flags, _ = calibration_from_inputs(flags, profile)  # L_a from the calibration, as analyze takes it
    opts = {} if args.speed_guess_m_s is None else {"speed_guess_m_s": args.speed_guess_m_s}
    fresh = not os.path.lexists(args.outdir)
    try:
        written = write_report(args.sources, args.outdir, pdf=args.pdf,
                               reader=lambda p: read_mapped(p, flags, profile), **opts)
    except BaseException:
        if fresh and os.path.isdir(args.outdir) and not os.listdir(args.outdir):
            os.rmdir(args.outdir)  # a failed report leaves no empty FIGDIR of its own behind
        raise
    for path in written:
        print(path)
    return 0


COMMAND = Command("report", "figures and tables of a campaign or of recordings", add_arguments, run)
