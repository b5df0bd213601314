"""The ``granchute`` command line: parse, call the library, print.

One module per subcommand (``theory``, ``simulate``, ``campaign``, ``analyze``, ``plan``, ``report``,
``convert``, ``calibrate``, ``fit-rheology``),
each with ``add_arguments`` and ``run``; ``run`` imports the library it needs, so that ``granchute
theory`` never imports the signal chain and ``granchute analyze`` never imports the virtual chute.
:mod:`granchute.cli._common` holds what they share. The commands are described in docs/cli.md.

Exit codes: 0 success, 1 data / physics / runtime error (one line on stderr; ``--debug`` shows the
traceback), 2 usage error (a misuse of options, :class:`~granchute.errors.OptionError` included),
130 interrupted, 141 stdout closed by its reader (``granchute ... | head``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from granchute.cli import analyze, calibrate, campaign, convert, fit_rheology, plan, report, simulate, theory
from granchute.cli._common import (
    EXIT_BROKEN_PIPE,
    EXIT_ERROR,
    EXIT_INTERRUPTED,
    EXIT_USAGE,
    Command,
    UsageError,
    add_global_options,
    configure_logging,
    exit_status,
    float_list,
    internal_error_line,
    memory_error_line,
    one_line,
    print_json,
    silence_stdout,
)

__all__ = ["COMMANDS", "Command", "UsageError", "build_parser", "float_list", "main", "print_json"]

COMMANDS: list[Command] = [theory.COMMAND, simulate.COMMAND, campaign.COMMAND, analyze.COMMAND, plan.COMMAND,
                           report.COMMAND, convert.COMMAND, calibrate.COMMAND, fit_rheology.COMMAND]
"""The subcommands, in the order ``granchute --help`` lists them."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    import granchute

    parser = argparse.ArgumentParser(prog="granchute", description=(__doc__ or "").split("\n")[0])
    parser.add_argument("--version", action="version", version=f"granchute {granchute.__version__}")
    add_global_options(parser)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for cmd in COMMANDS:
        sp = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(sp)
        add_global_options(sp, on_subcommand=True)
        sp.set_defaults(_run=cmd.run, _parser=sp)
    return parser


def _dispatch(argv: Sequence[str] | None) -> int:
    """Parse, run the subcommand, and turn a reported error into its exit status."""
    import warnings

    args = build_parser().parse_args(argv)
    shown = warnings.showwarning
    configure_logging(debug=args.debug, verbose=args.verbose)
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        print("granchute: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        raise
    except MemoryError as exc:  # a real shortage (or a ulimit): one line, and what lowers the need
        if args.debug:
            raise
        print(f"granchute {args.command}: error: {memory_error_line(exc)}", file=sys.stderr)
        return EXIT_ERROR
    except Exception as exc:
        status = exit_status(exc)
        if args.debug and not isinstance(exc, UsageError):
            raise
        if status is None:  # not a planned error: still one line, and the way to the traceback
            print(f"granchute {args.command}: {internal_error_line(exc)}", file=sys.stderr)
            return EXIT_ERROR
        if status == EXIT_USAGE:
            args._parser.print_usage(sys.stderr)
        print(f"granchute {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return status
    finally:
        warnings.showwarning = shown  # the process's own warning display is left as it was


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``granchute`` console script; returns the exit status.

    Output piped to a reader that leaves early (``granchute theory ... --json | head -1``) ends the
    command quietly with status 141, as a shell reports a process stopped by SIGPIPE.
    """
    try:
        try:
            return _dispatch(argv)
        finally:
            sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's last flush
    except BrokenPipeError:
        silence_stdout()
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
