"""What every ``granchute`` command shares: the command record, argument types, JSON output, the
global options and logging, and the mapping of errors to exit statuses.

Only argparse, os and sys are imported at start-up (json and logging when they are used), so that
``import granchute.cli`` and ``granchute --help`` stay fast.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from typing import Any, NamedTuple

__all__ = [
    "EXIT_BROKEN_PIPE",
    "EXIT_ERROR",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_USAGE",
    "Command",
    "UsageError",
    "add_global_options",
    "configure_logging",
    "exit_status",
    "float_list",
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
