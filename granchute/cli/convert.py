"""``granchute convert IN OUT [input flags] [--force]``: any readable recording into any supported format.

OUT's extension chooses the format (.npz, .csv, .tdms, .mat, .h5/.hdf5). The input flags map the
file as ``analyze`` does, and the mapped metadata (fs, probe positions, dark level, ADC range, ...)
are written with the samples, so that ``granchute analyze OUT`` equals ``granchute analyze IN``
with the same flags. The write is atomic; an existing OUT is replaced only with ``--force``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from granchute.cli._common import Command, add_input_arguments, input_mapping, refuse_overwriting_inputs

__all__ = ["COMMAND", "add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``granchute convert`` (docs/cli.md)."""
    p.add_argument("source", metavar="IN", help="recording to read (.npz, .csv, .tdms, .mat, .h5)")
    p.add_argument("target", metavar="OUT", help="file to write; its extension chooses the format")
    p.add_argument("--force", action="store_true", help="replace OUT if it exists")
    p.add_argument("--mat-version", choices=("5", "7.3"), default="5",
                   help="MAT file version for a .mat OUT (default 5; 7.3 for records above 2 GB)")
    add_input_arguments(p)


def run(args: argparse.Namespace) -> int:
    """Read IN through the input mapping and write it as OUT; prints OUT's path."""
    from granchute.errors import RecordingError
    from granchute.recording import FORMATS, read_mapped, write_recording

    src, out = Path(args.source), Path(args.target)
    if out.suffix.lower() not in FORMATS:
        raise RecordingError(f"{out}: unknown output format {out.suffix!r}; give OUT one of the extensions "
                             f"{sorted(FORMATS)}")
    refuse_overwriting_inputs(out, [src, *(x for x in (getattr(args, "dark_file", None),) if x)], "OUT")
    if out.exists() and not args.force:
        raise RecordingError(f"{out} exists; give --force to replace it, or another OUT")
    flags, profile = input_mapping(args)
    rec = read_mapped(src, flags, profile)
    options = {"version": args.mat_version} if out.suffix.lower() == ".mat" else {}
    print(write_recording(rec, out, **options))
    return 0


COMMAND = Command("convert", "a recording in any readable layout -> any supported format, with its metadata",
                  add_arguments, run)
