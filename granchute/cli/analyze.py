"""``granchute analyze RECORDING... [--json] [-o TABLE.csv]``: the signal chain on recordings.

Only argparse is imported at start-up; the signal chain is imported when the command runs (and
never the simulator).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from granchute.cli._common import (
    Command,
    UsageError,
    add_input_arguments,
    calibration_from_inputs,
    input_mapping,
    print_json,
    refuse_overwriting_inputs,
)

if TYPE_CHECKING:  # pragma: no cover - the library is imported when the command runs
    from granchute.calibration import CalibrationSet
    from granchute.dispersion import DispersionTable
    from granchute.recording import InputMapping, Recording

__all__ = ["COMMAND", "PROBE_SEPARATOR", "add_arguments", "csv_columns", "run"]

PROBE_SEPARATOR = ","
"""Separator of ``probe_indices`` in a CSV cell, as in the campaign's run table (``"0,2"``)."""


def _positive_int(text: str, flag: str = "--harmonics") -> int:
    """argparse type: an integer >= 1 (a usage error, exit 2, otherwise)."""
    try:
        v = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{flag} {text!r}: give a positive integer") from exc
    if v < 1:
        raise argparse.ArgumentTypeError(f"{flag} {v}: give a positive integer")
    return v


def _speed_guess(text: str) -> tuple[float, float | None]:
    """argparse type: ``V`` or ``V±DV`` (``V+-DV``) [m/s], V > 0 and DV ≥ 0: (V, DV/V or None)."""
    parts = text.replace("+-", "±").split("±")
    try:
        v = float(parts[0])
        dv = float(parts[1]) if len(parts) == 2 else None
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--speed-guess-m-s {text!r}: give a speed such as 0.45 or 0.45±0.05") from exc
    if len(parts) > 2 or not (math.isfinite(v) and v > 0) or (dv is not None and not (math.isfinite(dv) and dv >= 0)):
        raise argparse.ArgumentTypeError(f"--speed-guess-m-s {text!r}: give a positive speed such as 0.45 or 0.45±0.05")
    return v, None if dv is None else dv / v


def _block(text: str) -> int | str:
    return "auto" if text == "auto" else _positive_int(text, "--block")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``granchute analyze`` (docs/cli.md)."""
    p.add_argument("recordings", nargs="+", metavar="RECORDING", help="recording files (.npz, .csv, .tdms, .mat, .h5)")
    p.add_argument("--harmonics", type=_positive_int, default=None, metavar="K",
                   help="harmonics to extract (default: those above the noise, at most 10)")
    p.add_argument("--speed-guess-m-s", type=_speed_guess, metavar="V[±DV]",
                   help="phase-velocity guess for the cycle count [m/s], with its uncertainty (0.45±0.05, "
                        "0.45+-0.05; default ±20 %%)")
    p.add_argument("--method", choices=("lsq", "fft"), default="lsq", help="harmonic extraction (default lsq)")
    p.add_argument("--block", type=_block, default="auto", help="counts averaged before the log (default auto)")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.add_argument("-o", "--output", metavar="TABLE.csv", help="write the dispersion table as CSV (atomically)")
    joint = p.add_mutually_exclusive_group()
    joint.add_argument("--same-flow", action="store_true",
                       help="recordings of one flow: chain cycle counts across frequency, check linearity in amplitude")
    joint.add_argument("--scan", action="store_true",
                       help="a fixed reference probe and a moved one: the profile along x, sigma and v_phi over x")
    add_input_arguments(p)


def run(args: argparse.Namespace) -> int:
    """Analyse every recording and print (or write) the results; returns the exit status."""
    if args.output:
        refuse_overwriting_inputs(args.output, args.recordings, "-o")
    if (args.same_flow or args.scan) and len(args.recordings) < 2:
        raise UsageError(f"{'--same-flow' if args.same_flow else '--scan'} takes several recordings; "
                         f"{len(args.recordings)} given")
    flags, profile = input_mapping(args)
    flags, calibration = calibration_from_inputs(flags, profile)
    _check_headers(args.recordings, flags, profile)
    analysed = [_analyze_one(path, flags, profile, args) for path in args.recordings]
    probes_of = _probes_with_thickness(calibration, flags, profile)
    tables, rows, joint_warns, joint_probes, extra = _joint(args, analysed)
    if rows is None:
        rows = [r for t in tables for r in t.to_dict()]
    warns = [w for t in tables for w in t.warnings] + joint_warns
    recs = [_recording_info(t) for t in tables]
    probes = [p for t in tables for p in probes_of(t)] + joint_probes
    if args.output:
        _write_csv(args.output, rows, extra)
    if args.json:
        print_json({"recordings": recs, "dispersion": rows, "probes": probes, "warnings": warns})
        return 0
    for t, info in zip(tables, recs, strict=True):
        _print_table(t, info)
    if args.scan:
        sys.stdout.write(f"granchute analyze --scan: {len(tables)} recordings\n")
        _print_rows([r for r in rows if r["method"] == "scan"])
    for w in warns:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _probes_with_thickness(cal: CalibrationSet | None, flags: InputMapping,
                           profile: InputMapping | None) -> Callable[[DispersionTable], list[dict[str, Any]]]:
    """A table's ``probes`` entries; with a calibration, each gains ``mean_thickness_m`` and
    ``mean_thickness_err_m``, from the recording's mean light and that probe's (I0, L_a)
    (docs/signal.md, "Calibrating L_a")."""
    if cal is None:
        return lambda t: t.probes()
    from granchute.calibration import CalibrationError, mean_light_of_file

    def probes_of(t: DispersionTable) -> list[dict[str, Any]]:
        entries = t.probes()
        if len(entries) != cal.n_probes:
            raise CalibrationError(f"the calibration calibrates {cal.n_probes} probes but {t.recording} has "
                                   f"{len(entries)}; use the calibration of this bench, or select its probes "
                                   f"with --channels")
        mean, err, unit = mean_light_of_file(str(t.recording), flags=flags, profile=profile)
        if unit is not None and cal.unit is not None and unit.lower() != cal.unit.lower():
            raise CalibrationError(f"{t.recording} holds {unit} but the calibration is in {cal.unit}; calibrate "
                                   f"with recordings in the unit of the runs (or convert them)")
        for p, entry in enumerate(entries):
            entry["mean_thickness_m"], entry["mean_thickness_err_m"] = cal.mean_thickness_m(p, mean[p], err[p])
        return entries

    return probes_of


def _joint(args: argparse.Namespace, analysed: list[tuple[Recording, DispersionTable]]
           ) -> tuple[list[DispersionTable], list[dict[str, Any]] | None, list[str], list[dict[str, Any]],
                      tuple[str, ...]]:
    """``--same-flow`` or ``--scan``: (tables, rows or None, warnings, extra probes entries, extra CSV columns)."""
    from granchute import dispersion

    tables = [t for _, t in analysed]
    if args.same_flow:
        res = dispersion.analyze_same_flow(tables, recordings=[m for m, _ in analysed],
                                           speed_guess_m_s=args.speed_guess_m_s and args.speed_guess_m_s[0])
        return list(res.tables), res.to_dict(), list(res.warnings), [], dispersion.EntryLinearity._fields
    if args.scan:
        dispersion.check_same_flow([m for m, _ in analysed], positions=False)
        scan = dispersion.analyze_scan(tables)
        rows = [r for t in tables for r in t.to_dict()] + scan.to_dict()
        return tables, rows, list(scan.warnings), scan.probes(), ()
    return tables, None, [], [], ()


def _check_headers(paths: list[str], flags: Any, profile: Any) -> None:
    """With several recordings, every header is read before the first is analysed: a damaged or empty
    file stops the command in seconds, before anything is written (docs/cli.md, "granchute analyze")."""
    if len(paths) < 2:
        return
    from granchute.recording import mapped_header

    for path in paths:
        if not str(path).lower().endswith(".csv"):  # a CSV is parsed whole when analysed: checked then
            mapped_header(path, flags, profile)


def _analyze_one(path: str, flags: Any, profile: Any,
                 args: argparse.Namespace) -> tuple[Recording, DispersionTable]:
    """One recording read through the input mapping, chunk by chunk, through the signal chain.

    With ``--same-flow`` the speed guess is kept for the frequency chain (it seeds the chain at the
    lowest frequency instead of fixing every recording's counts on its own).
    """
    from granchute.dispersion import analyze_recording
    from granchute.recording import open_mapped

    chunk_samples = 1 << 20
    header, chunks = open_mapped(path, flags, profile, chunk_samples=chunk_samples)
    meta = header.meta.with_overrides(source=str(path))
    guess, rel = (None, None) if args.same_flow or args.speed_guess_m_s is None else args.speed_guess_m_s
    return meta, analyze_recording(meta, chunks=(blk for _, blk in chunks), chunk_samples=chunk_samples,
                                   harmonics=args.harmonics, method=args.method, speed_guess_m_s=guess,
                                   speed_guess_rel_err=rel, block=args.block, emit_warnings=False)


def _recording_info(t: DispersionTable) -> dict[str, Any]:
    """The ``recordings`` entry of the JSON document: how one recording was analysed."""
    return {"recording": t.recording, "forcing_hz": t.forcing_hz,
            "forcing_hz_source": t.forcing_hz_source, "block": t.block,
            "harmonics": int(t.harmonics.harmonic.size), "extraction": t.harmonics.method,
            "n_nonpositive": None if t.n_nonpositive is None else list(t.n_nonpositive),
            "n_saturated": None if t.n_saturated is None else list(t.n_saturated)}


def _fmt(v: Any, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return format(v, spec)


def _print_table(t: DispersionTable, info: dict[str, Any]) -> None:
    """One recording's dispersion table as aligned text on stdout."""
    out = sys.stdout.write
    out(f"granchute analyze: {t.recording}: f0 = {info['forcing_hz']:.6g} Hz ({info['forcing_hz_source']}), "
        f"{info['harmonics']} harmonics by {info['extraction']}, block {info['block']}\n")
    out(f"  {'k':>2} {'f [Hz]':>8} {'probes':>8} {'kind':>4}  {'sigma [1/m]':>22}  {'v_phi [m/s]':>24}  "
        f"cycles (margin)\n")
    _print_rows(t.to_dict())


def _print_rows(rows: list[dict[str, Any]]) -> None:
    """Dispersion rows as aligned text on stdout."""
    out = sys.stdout.write
    for r in rows:
        sig = f"{_fmt(r['sigma_per_m'], '.4f')} ± {_fmt(r['sigma_err_per_m'], '.2g')}"
        v = f"{_fmt(r['phase_velocity_m_s'], '.5f')} ± {_fmt(r['phase_velocity_err_m_s'], '.2g')}"
        res = "unresolved" if r["cycle_resolution"] is None else (
            f"{r['cycle_resolution']} ({_fmt(r['cycle_margin'], '.2f')})")
        pr = "-".join(str(i) for i in r["probe_indices"])  # on screen "0-2"; in a CSV cell PROBE_SEPARATOR
        out(f"  {r['harmonic']:>2} {r['frequency_hz']:>8.4g} {pr:>8} {r['method']:>4}  {sig:>22}  {v:>24}  "
            f"{res}\n")


def csv_columns(extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    """Columns of ``analyze -o TABLE.csv``: ``recording``, the fields of a dispersion entry in order, then ``extra``
    (``--same-flow``: the linearity columns)."""
    from dataclasses import fields

    from granchute.dispersion import DispersionEntry

    return ("recording", *(f.name for f in fields(DispersionEntry)), *extra)


def _csv_cell(column: str, v: Any) -> Any:
    if column == "probe_indices":
        return PROBE_SEPARATOR.join(str(i) for i in (v or ()))
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return v


def _write_csv(path: str, rows: list[dict[str, Any]], extra: tuple[str, ...] = ()) -> None:
    import csv
    import io

    from granchute._fileio import atomic_write_text

    columns = csv_columns(extra)
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(columns)
    wr.writerows([_csv_cell(c, r.get(c)) for c in columns] for r in rows)
    atomic_write_text(path, buf.getvalue())


COMMAND = Command("analyze", "recordings -> harmonics -> growth rate and phase velocity per harmonic",
                  add_arguments, run)
