"""What every ``granchute`` command shares: the command record, argument types, JSON output, the
global options and logging, the input flags of a lab's files, and the mapping of errors to exit statuses.

Only argparse, os and sys are imported at start-up (json and logging when they are used), so that
``import granchute.cli`` and ``granchute --help`` stay fast.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:  # pragma: no cover - the library is imported when a command runs
    from granchute.calibration import CalibrationSet
    from granchute.recording import InputMapping

__all__ = [
    "EXIT_BROKEN_PIPE",
    "EXIT_ERROR",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_USAGE",
    "Command",
    "UsageError",
    "add_global_options",
    "add_input_arguments",
    "configure_logging",
    "exit_status",
    "float_list",
    "input_mapping",
    "one_line",
    "print_json",
    "silence_stdout",
]

EXIT_OK = 0
EXIT_ERROR = 1  # data, physics, file or runtime error: one line on stderr
EXIT_USAGE = 2  # misuse of the options, as argparse reports it
EXIT_INTERRUPTED = 130  # 128 + SIGINT
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE: the reader of stdout left (``granchute ... | head``)


class Command(NamedTuple):
    """A subcommand: its name, one-line help, argument builder and runner."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


class UsageError(Exception):
    """A combination of command-line arguments that argparse cannot check; exit status 2."""


def float_list(text: str) -> list[float]:
    """Parse ``"1,2.5,3"`` into floats (argparse type)."""
    try:
        return [float(v) for v in text.replace(";", ",").split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from exc


def finite_list(text: str) -> list[float]:
    """Parse ``"1,2.5,3"`` into at least one finite float (argparse type: NaN, inf or nothing is a usage error)."""
    import math

    vals = float_list(text)
    if not vals or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r}: give finite numbers, comma-separated (e.g. 0.06,0.66)")
    return vals


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from exc


def finite(text: str) -> float:
    """Parse a finite number (argparse type: NaN or inf is a usage error)."""
    import math

    v = _number(text)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: give a finite number")
    return v


def positive(text: str) -> float:
    """Parse a finite number > 0 (argparse type)."""
    import math

    v = _number(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: give a finite number > 0")
    return v


def print_json(obj: Any) -> None:
    """One JSON document on stdout; never NaN or Infinity tokens."""
    import json

    from granchute._fileio import json_safe

    sys.stdout.write(json.dumps(json_safe(obj), indent=2, allow_nan=False) + "\n")


def add_global_options(parser: argparse.ArgumentParser, *, on_subcommand: bool = False) -> None:
    """``--debug`` and ``-v/--verbose``, accepted before and after the subcommand.

    On a subcommand their default is suppressed, so that a flag given before the subcommand is not
    reset by the subcommand's parser.
    """
    default: Any = argparse.SUPPRESS if on_subcommand else False
    parser.add_argument("--debug", action="store_true", default=default, help="show tracebacks and debug logs")
    parser.add_argument("-v", "--verbose", action="store_true", default=default, help="log progress to stderr")


def configure_logging(*, debug: bool, verbose: bool) -> None:
    """Log granchute's messages to stderr: DEBUG with ``--debug``, INFO with ``-v``, else WARNING."""
    import logging

    level = logging.DEBUG if debug else (logging.INFO if verbose else logging.WARNING)
    logging.basicConfig(level=level, format="granchute: %(message)s", stream=sys.stderr)
    if not debug:
        import warnings

        warnings.showwarning = _show_warning


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,  # noqa: PLR0917
                  file: Any = None, line: str | None = None) -> None:
    """A Python warning on the command line: one ``warning:`` line, without the source line
    (the signature of :func:`warnings.showwarning`)."""
    print(f"warning: {' '.join(str(message).split())}", file=sys.stderr if file is None else file)


def refuse_overwriting_inputs(output: str | os.PathLike[str], inputs: Sequence[str | os.PathLike[str]],
                              flag: str) -> None:
    """Raise when ``output`` names one of the ``inputs`` (an input is never overwritten, ``--force`` or not)."""
    import pathlib

    out = pathlib.Path(output)
    for src in inputs:
        s = pathlib.Path(src)
        same = out.resolve() == s.resolve() or (out.exists() and s.exists() and os.path.samefile(out, s))
        if same:
            raise UsageError(f"{flag} {output} is the input {src}; granchute never overwrites an input: "
                             f"choose another output path")


def exit_status(exc: BaseException) -> int | None:
    """The exit status of an error the command line reports in one line; None for a bug.

    :class:`UsageError` and :class:`~granchute.errors.OptionError` (a misuse of options) give 2; any
    other :class:`~granchute.errors.GranchuteError` (data, physics, numerics) and :class:`OSError`
    (files) give 1. Anything else is a bug in granchute and keeps its traceback.
    """
    from granchute.errors import GranchuteError, OptionError

    if isinstance(exc, (UsageError, OptionError)):
        return EXIT_USAGE
    if isinstance(exc, (GranchuteError, OSError)):
        return EXIT_ERROR
    return None


def internal_error_line(exc: BaseException) -> str:
    """The one line for an exception granchute did not plan for: a bug, said as one."""
    return (f"internal error ({type(exc).__name__}: {one_line(exc)[:300]}); this is a bug in granchute: rerun "
            f"with --debug for the traceback and report it")


def memory_error_line(exc: BaseException) -> str:
    """The one line for a MemoryError: what could not be allocated, and the ways to need less or have more."""
    what = one_line(exc)[:200] or "an allocation failed"
    return (f"out of memory ({what}); free memory or raise the process's limit (ulimit -v), or ask for less: "
            f"shorter or fewer recordings, a smaller scene (duration_s, fs_hz, probes)")


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (its whitespace runs collapsed)."""
    return " ".join(str(exc).split())


def silence_stdout() -> None:
    """Point stdout at the null device once its reader has left, so that the interpreter's final flush
    raises no second BrokenPipeError (the recipe of Python's ``signal`` docs, "Note on SIGPIPE")."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # stdout is not a file (a test's StringIO) or is gone
        pass


# ------------------------------------------------------------------ the input flags (a lab's own files)
def _text_list(text: str) -> list[str]:
    """Parse ``"A,B"`` into names (argparse type)."""
    items = [v.strip() for v in text.split(",") if v.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"{text!r}: give comma-separated names or 0-based indices")
    return items


def _range(text: str) -> list[float]:
    vals = float_list(text)
    if len(vals) != 2 or not vals[0] < vals[1]:
        raise argparse.ArgumentTypeError(f"{text!r}: give MIN,MAX with MIN < MAX (e.g. --adc-range-v -5,5)")
    return vals


def _rows(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"--skip-rows {text!r}: give a whole number of lines >= 0")
    return v


def add_input_arguments(parser: argparse.ArgumentParser) -> None:
    """The input flags shared by ``analyze``, ``convert``, ``calibrate`` and ``report`` (docs/formats.md).

    Which channels of a lab's file are the probes, and metadata the file may lack. Precedence:
    these flags, then the file's own metadata, then the ``--lab`` profile.
    """
    # let "--adc-range-v -5,5" and "--probe-x-m -0.1,0.2" read as values, like "--fs-hz -1" does
    if hasattr(parser, "_negative_number_matcher"):
        import re

        parser._negative_number_matcher = re.compile(r"^-\d*\.?\d+(e[-+]?\d+)?(,\s*-?\d*\.?\d+(e[-+]?\d+)?)*,?$",
                                                     re.IGNORECASE)
    g = parser.add_argument_group("input (a lab's own files; docs/formats.md, \"A lab's own files\")")
    g.add_argument("--channels", type=_text_list, metavar="A,B,...",
                   help="probe channels, upstream first: TDMS channel names (group/channel when ambiguous), CSV "
                        "columns, HDF5 dataset paths, or 0-based column indices")
    g.add_argument("--variable", metavar="NAME", help="MAT variable or HDF5 dataset holding a 2-D array "
                                                       "(probes along its short axis)")
    g.add_argument("--time-column", metavar="NAME", help="CSV time column: never a probe; gives fs if none is given")
    g.add_argument("--skip-rows", type=_rows, metavar="N", help="CSV lines before the header row")
    g.add_argument("--probe-x-m", type=finite_list, metavar="X1,X2,...", help="probe positions [m]")
    g.add_argument("--fs-hz", type=positive, help="sampling rate [Hz] (for files without one)")
    g.add_argument("--la-mm", type=positive, help="attenuation length L_a [mm] (else from the file or its material)")
    g.add_argument("--forcing-hz", type=positive, help="forcing frequency [Hz] (else from the file, else estimated)")
    g.add_argument("--adc-range-v", type=_range, metavar="MIN,MAX",
                   help="ADC limits in the file's unit; samples at or beyond them are masked")
    g.add_argument("--dark-counts", type=finite_list, metavar="D[,D2,...]",
                   help="dark level in the file's unit (counts or volts), one or one per probe")
    g.add_argument("--dark-file", metavar="FILE", help="lamp-off recording: its per-channel mean is the dark level")
    g.add_argument("--lab", metavar="PROFILE.toml", help="lab profile: the lab's standing values")
    g.add_argument("--calibration", metavar="CALIBRATION.toml", help="L_a and I0 per probe (granchute calibrate)")


def input_mapping(args: argparse.Namespace) -> tuple[Any, Any]:
    """``(flags, profile)``: the InputMapping of the input flags, and of the ``--lab`` profile (or None)."""
    from granchute.recording import InputMapping, load_lab_profile

    def tup(v: Any) -> Any:
        return None if v is None else tuple(v)

    la_mm = getattr(args, "la_mm", None)
    flags = InputMapping(
        channels=tup(getattr(args, "channels", None)), variable=getattr(args, "variable", None),
        time_column=getattr(args, "time_column", None), skip_rows=getattr(args, "skip_rows", None),
        adc_range=tup(getattr(args, "adc_range_v", None)), dark=tup(getattr(args, "dark_counts", None) or None),
        dark_file=getattr(args, "dark_file", None), probe_x_m=tup(getattr(args, "probe_x_m", None)),
        la_m=None if la_mm is None else la_mm * 1e-3, fs_hz=getattr(args, "fs_hz", None),
        forcing_hz=getattr(args, "forcing_hz", None), calibration=getattr(args, "calibration", None))
    lab = getattr(args, "lab", None)
    return flags, (None if lab is None else load_lab_profile(lab))


def calibration_from_inputs(flags: InputMapping,
                            profile: InputMapping | None) -> tuple[InputMapping, CalibrationSet | None]:
    """The calibration of ``--calibration`` (or the profile's), and L_a from it unless ``--la-mm`` gave one."""
    path = flags.calibration or (profile.calibration if profile is not None else None)
    if path is None:
        return flags, None
    import dataclasses

    from granchute.calibration import load_calibration

    cal = load_calibration(path)
    return (dataclasses.replace(flags, la_m=cal.la_m) if flags.la_m is None else flags), cal
