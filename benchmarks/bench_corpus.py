"""Time of the analysis of the whole lab-like corpus (tests/labsynth/corpus.py), this tree against another.

Usage::

    python benchmarks/bench_corpus.py --before /path/to/other/worktree [--repeat 3]

Writes the corpus once as canonical npz files, then analyses every file with
``granchute.dispersion.analyze_file`` (default options, the case's speed guess) in a fresh
subprocess per run, alternating this tree and ``--before`` so that both see the same machine load.
Prints each run's time (imports excluded), the ratio of the medians, of the best runs (the least
disturbed by other load) and the range of the ratios of the pairs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time, warnings
warnings.simplefilter("ignore")
from granchute.dispersion import analyze_file
jobs = json.loads(sys.argv[1])
t = time.perf_counter()
for path, guess in jobs:
    analyze_file(path, speed_guess_m_s=guess)
print(time.perf_counter() - t)
"""


def write_corpus(folder: Path) -> list[tuple[str, float | None]]:
    """The corpus as npz files in ``folder``: [(path, speed guess)]."""
    sys.path.insert(0, str(ROOT))
    from tests.labsynth.corpus import CASES, build
    from tests.labsynth.layouts import write_canonical_npz

    jobs = []
    for case in CASES:
        rec = build(case)
        t = rec["truth"]
        rng = (rec["adc_min"], rec["adc_max"]) if case.give_adc_range else None
        path = write_canonical_npz(folder / f"{case.name}.npz", rec, la_m=t["la_m"], dark=t["dark"], adc_range=rng,
                                   forcing_hz=t["f0_hz"] if case.give_forcing else None)
        jobs.append((str(path), case.speed_guess_m_s))
    return jobs


def run(tree: Path, jobs: list[tuple[str, float | None]]) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(jobs)], env=env, cwd=tree, check=True,
                         capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, type=Path, help="worktree of the code to compare with")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        jobs = write_corpus(Path(tmp))
        times: dict[str, list[float]] = {"before": [], "after": []}
        for _ in range(args.repeat):
            times["before"].append(run(args.before.resolve(), jobs))
            times["after"].append(run(ROOT, jobs))
            print(f"before {times['before'][-1]:.2f} s   after {times['after'][-1]:.2f} s", flush=True)
    b, a = statistics.median(times["before"]), statistics.median(times["after"])
    pairs = sorted(y / x for x, y in zip(times["before"], times["after"], strict=True))
    print(f"{len(jobs)} recordings: median before {b:.2f} s, after {a:.2f} s, ratio {a / b:.2f}; "
          f"best of each {min(times['after']) / min(times['before']):.2f}; pairs {pairs[0]:.2f}-{pairs[-1]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
