"""The conventions of the ``granchute`` command line: --version, global flags after the subcommand,
quiet exit on a closed pipe, ``python -m granchute``, the exit-status mapping, and a light import."""

import argparse
import json
import logging
import os
import subprocess
import sys

import pytest

import granchute
from granchute import cli
from granchute.cli import COMMANDS, Command, main
from granchute.cli._common import EXIT_BROKEN_PIPE, exit_status
from granchute.errors import OptionError, PhysicsDomainError, RecordingError

THEORY = ["theory", "--theta-deg", "29", "--froude", "1.02"]


def _granchute(*args, **kw):
    return subprocess.run([sys.executable, "-m", "granchute", *args], capture_output=True, text=True, timeout=120,
                          **kw)


def test_version_names_the_package(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"granchute {granchute.__version__}"


def test_python_dash_m_runs_the_command():
    p = _granchute("--version")
    assert p.returncode == 0 and p.stdout.strip() == f"granchute {granchute.__version__}"
    p = _granchute(*THEORY, "--json")
    assert p.returncode == 0 and json.loads(p.stdout)["critical_froude"] == pytest.approx(2 / 3)


def test_every_command_is_registered_with_a_runner():
    assert [c.name for c in COMMANDS] == ["theory", "simulate", "campaign", "analyze", "plan", "report", "convert",
                                          "calibrate", "fit-rheology"]
    assert all(isinstance(c, Command) and callable(c.run) for c in COMMANDS)


@pytest.mark.parametrize("before", [True, False])
def test_debug_and_verbose_work_before_and_after_the_subcommand(before, monkeypatch):
    seen = {}
    monkeypatch.setattr(logging, "basicConfig", lambda **kw: seen.update(kw))
    flags = ["--debug", "-v"]
    argv = [*flags, *THEORY, "--json"] if before else [*THEORY, "--json", *flags]
    args = cli.build_parser().parse_args(argv)
    assert args.debug and args.verbose
    assert main(argv) == 0 and seen["level"] == logging.DEBUG


def test_flags_default_off_and_one_position_does_not_reset_the_other():
    parse = cli.build_parser().parse_args
    args = parse(THEORY)
    assert not args.debug and not args.verbose
    args = parse(["-v", *THEORY, "--debug"])
    assert args.debug and args.verbose


def test_debug_after_the_subcommand_shows_the_traceback():
    bad = ["theory", "--theta-deg", "19", "--froude", "1"]
    quiet = _granchute(*bad)
    assert quiet.returncode == 1 and "Traceback" not in quiet.stderr
    for argv in (["--debug", *bad], [*bad, "--debug"]):
        loud = _granchute(*argv)
        assert loud.returncode == 1 and "Traceback" in loud.stderr and "PhysicsDomainError" in loud.stderr


@pytest.mark.parametrize("shell", [
    "{exe} -m granchute theory --theta-deg 29 --froude 1.02 --json | head -1",
    "{exe} -m granchute theory --theta-deg 29 --froude 1.02 --frequencies-hz {many} | head -2",
    "{exe} -m granchute --help | head -1",
])
def test_output_piped_to_head_ends_quietly(shell):
    many = ",".join(str(0.01 * i) for i in range(1, 3000))  # far more than a pipe buffer of text
    p = subprocess.run(["bash", "-c", "set -o pipefail; " + shell.format(exe=sys.executable, many=many)],
                       capture_output=True, text=True, timeout=120)
    assert p.stderr == ""
    assert p.returncode in (0, EXIT_BROKEN_PIPE)
    assert p.stdout.strip()


def test_a_reader_that_left_gives_141_without_a_message():
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader has left before anything is written, whatever the pipe's capacity
    try:
        p = subprocess.run([sys.executable, "-m", "granchute", *THEORY, "--json"], stdout=write_end,
                           stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert p.returncode == EXIT_BROKEN_PIPE
    assert p.stderr == ""


def test_error_to_exit_status_mapping():
    assert exit_status(cli.UsageError("x")) == 2
    assert exit_status(OptionError("method='x' is not one of 'lsq', 'fft'")) == 2
    assert exit_status(PhysicsDomainError("x")) == 1
    assert exit_status(RecordingError("x")) == 1
    assert exit_status(FileNotFoundError("x")) == 1
    assert exit_status(ZeroDivisionError()) is None  # a bug keeps its traceback


def _option_error_command(args):
    raise OptionError("limiter='x' is not one of 'mc', 'minmod'")


def test_option_error_from_the_library_is_a_usage_error(monkeypatch, capsys):
    def add(p: argparse.ArgumentParser) -> None:
        p.add_argument("--json", action="store_true")

    monkeypatch.setattr(cli, "COMMANDS", [*cli.COMMANDS, Command("misuse", "raise OptionError", add,
                                                                 _option_error_command)])
    assert main(["misuse"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: granchute misuse") and "error: limiter='x' is not one of" in err
    with pytest.raises(OptionError):
        main(["misuse", "--debug"])


def test_help_texts_cite_no_file_outside_the_repository():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    texts = [parser.format_help(), *(p.format_help() for p in sub.choices.values())]
    assert not [t for t in texts if "DESIGN.md" in t or "REFERENCE" in t]
    assert "docs/cli.md" in sub.choices["simulate"].format_help()


def test_importing_the_cli_loads_no_library_module():
    code = ("import sys, granchute.cli; "
            "heavy = [m for m in ('numpy', 'pandas', 'scipy', 'granchute.theory', 'granchute.dispersion', "
            "'granchute.scene', 'granchute.campaign') if m in sys.modules]; print(heavy); sys.exit(1 if heavy else 0)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr


def test_analyze_csv_columns_are_the_dispersion_entry_fields():
    from dataclasses import fields

    from granchute.cli.analyze import PROBE_SEPARATOR, csv_columns
    from granchute.dispersion import DispersionEntry

    assert csv_columns() == ("recording", *(f.name for f in fields(DispersionEntry)))
    assert csv_columns()[:4] == ("recording", "harmonic", "frequency_hz", "probe_indices")
    assert PROBE_SEPARATOR == ","  # as in the campaign's run table and DispersionTable.to_frame


def test_analyze_csv_writes_probe_indices_with_the_separator(tmp_path):
    import csv

    from granchute.cli.analyze import _write_csv, csv_columns

    row = {"recording": "r.npz", "harmonic": 1, "frequency_hz": 5.0, "probe_indices": [0, 2], "method": "pair",
           "sigma_per_m": float("nan"), "cycles": None}
    _write_csv(str(tmp_path / "t.csv"), [row])
    header, cells = list(csv.reader((tmp_path / "t.csv").open()))
    assert tuple(header) == csv_columns()
    got = dict(zip(header, cells, strict=True))
    assert got["probe_indices"] == "0,2" and got["sigma_per_m"] == "" and got["cycles"] == ""
