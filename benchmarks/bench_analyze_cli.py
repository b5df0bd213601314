"""Whole-process cost of ``granchute analyze`` against just reading the same files.

Eight 60 s two-probe 100 kHz int16 recordings (data_synth, with broadband natural noise, so that
the correlated-noise measurement of the errors runs) are written as ``.npz`` into a temporary
folder. Then, side by side (round-robin, best of ``--rounds``):

(a) ``granchute analyze f1 … f8 --json``, one subprocess;
(b) one python subprocess that only reads the same files with
    :func:`granchute.recording.read_recording` and touches the data (a sum);
(c) bare start-up, ``python -c "import granchute.cli"``.

It prints the ratio (a)/(b), the per-file cost of each, and where the time of (a) goes: the
``python -X importtime`` top entries of a one-file ``granchute analyze``, and a cProfile of one
in-process :func:`granchute.dispersion.analyze_file` call (after a warm-up call).

Run: ``nice python benchmarks/bench_analyze_cli.py`` (about 2 minutes on 2 shared cores, most of
it making the recordings; ``--keep DIR`` keeps them there and reuses them on the next run).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

N_FILES = 8
DURATION_S = 60.0
FS_HZ = 100_000.0

READ_ONLY = """
import sys
from granchute.recording import read_recording
total = 0
for p in sys.argv[1:]:
    total += int(read_recording(p).intensity.sum(dtype="int64"))
print(total)
"""


def make_recordings(folder: Path, n: int = N_FILES, duration_s: float = DURATION_S) -> list[Path]:
    """Write (or reuse) ``n`` planted two-probe recordings of ``duration_s`` at 100 kHz as int16 .npz.

    Parameters
    ----------
    folder : Path
        Where the files go.
    n : int
        Number of recordings.
    duration_s : float
        Length of each [s].

    Returns
    -------
    list of Path
        The files.
    """
    from data_synth.planted import planted_from_theory
    from granchute.recording import write_recording

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        path = folder / f"planted_{i}.npz"
        if not path.exists():
            rec = planted_from_theory(duration_s=duration_s, fs_hz=FS_HZ, probe_x_m=(0.10, 0.45), f0_hz=3.0 + 0.1 * i,
                                      noise_mm=0.02, seed=100 + i)
            write_recording(rec, path)
        paths.append(path)
    return paths


def _run(cmd: list[str]) -> tuple[float, str, str]:
    env = dict(os.environ)
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    dt = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:4])} ... exited {p.returncode}:\n{p.stderr[-2000:]}")
    return dt, p.stdout, p.stderr


def side_by_side(paths: list[Path], rounds: int) -> dict[str, float]:
    """Best wall time of (a), (b), (c), measured round-robin.

    Parameters
    ----------
    paths : list of Path
        The recordings.
    rounds : int
        Rounds of the three commands.

    Returns
    -------
    dict
        ``analyze``, ``read`` and ``startup`` [s].
    """
    files = [str(p) for p in paths]
    cmds = {
        "startup": [sys.executable, "-c", "import granchute.cli"],
        "read": [sys.executable, "-c", READ_ONLY, *files],
        "analyze": [sys.executable, "-m", "granchute", "analyze", *files, "--json"],
    }
    best = dict.fromkeys(cmds, float("inf"))
    _run(cmds["read"])  # page cache warm for everyone
    for _ in range(rounds):
        for name, cmd in cmds.items():
            best[name] = min(best[name], _run(cmd)[0])
    return best


def import_time_top(path: Path, top: int = 12) -> list[tuple[float, str]]:
    """Cumulative import times [s] of the slowest modules of a one-file ``granchute analyze``.

    Parameters
    ----------
    path : Path
        One recording.
    top : int
        Entries kept.

    Returns
    -------
    list of (seconds, module)
        The largest cumulative import times, and ``("total", …)`` first.
    """
    _, _, err = _run([sys.executable, "-X", "importtime", "-m", "granchute", "analyze", str(path), "--json"])
    rows = []
    for line in err.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, _, rest = line.partition("import time:")
        _self_us, cum_us, name = rest.split("|", 2)
        name = name.rstrip()[1:]  # one space after the bar, then two per nesting level
        rows.append((int(cum_us) * 1e-6, name))
    top_level = sum(c for c, n in rows if not n.startswith(" "))
    rows.sort(reverse=True)
    return [(top_level, "(all imports)")] + [(c, n.strip()) for c, n in rows[:top]]


def profile_one(path: Path, top: int = 14) -> tuple[float, str]:
    """cProfile of one in-process :func:`granchute.dispersion.analyze_file` call, after a warm-up.

    Parameters
    ----------
    path : Path
        One recording.
    top : int
        Functions listed.

    Returns
    -------
    seconds : float
        Wall time of the profiled call without the profiler.
    table : str
        The profile, by cumulative time.
    """
    from granchute.dispersion import analyze_file

    analyze_file(str(path), harmonics=10)
    t = time.perf_counter()
    analyze_file(str(path), harmonics=10)
    wall = time.perf_counter() - t
    pr = cProfile.Profile()
    pr.enable()
    analyze_file(str(path), harmonics=10)
    pr.disable()
    buf = io.StringIO()
    pstats.Stats(pr, stream=buf).sort_stats("cumulative").print_stats(top)
    lines = buf.getvalue().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls"))
    return wall, "\n".join(lines[start:start + top + 1])


def main(argv: list[str] | None = None) -> int:
    """Make the recordings, time (a), (b), (c) and print the table and the breakdown.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (``--keep DIR``, ``--rounds N``).

    Returns
    -------
    int
        Exit status.
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", metavar="DIR", help="write the recordings here and keep them (reused next time)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds of the three commands (best is kept)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="granchute-bench-") as tmp:
        folder = Path(args.keep) if args.keep else Path(tmp)
        t = time.perf_counter()
        paths = make_recordings(folder)
        t_make = time.perf_counter() - t
        mb = sum(p.stat().st_size for p in paths) / 1e6
        print(f"{len(paths)} recordings of {DURATION_S:g} s, 2 probes, {FS_HZ / 1e3:g} kHz int16 .npz "
              f"({mb:.0f} MB; made or found in {t_make:.1f} s)")
        best = side_by_side(paths, args.rounds)
        n = len(paths)
        a, b, c = best["analyze"], best["read"], best["startup"]
        print(f"\nwall time, best of {args.rounds} round-robin rounds")
        print(f"  {'':44s} {'total [s]':>10s} {'per file [s]':>13s}")
        print(f"  {'(a) granchute analyze f1..f8 --json':44s} {a:10.2f} {(a - c) / n:13.3f}")
        print(f"  {'(b) read_recording + sum, one process':44s} {b:10.2f} {(b - c) / n:13.3f}")
        label_c = '(c) python -c "import granchute.cli"'
        print(f"  {label_c:44s} {c:10.2f}")
        print(f"  (a)/(b) = {a / b:.2f};  start-up is {c / a:.1%} of (a); per-file work of (a) over that of (b): "
              f"{(a - c) / max(b - c, 1e-9):.1f}x")
        print("\nimports of a one-file `granchute analyze --json` (python -X importtime, cumulative):")
        for sec, name in import_time_top(paths[0]):
            print(f"  {sec * 1e3:8.1f} ms  {name}")
        wall, table = profile_one(paths[0])
        print(f"\none in-process analyze_file (warm): {wall:.3f} s; cProfile by cumulative time:")
        print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
