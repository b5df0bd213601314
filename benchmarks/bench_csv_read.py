"""Reading an oscilloscope CSV through granchute against ``pandas.read_csv(engine="pyarrow")`` alone.

A 6 M-row, 3-column CSV (a time column and two probes, after a free-text oscilloscope preamble) is
written once into a temporary folder (``--keep DIR`` keeps it and reuses it). Then, in one run,
alternating and best of ``--rounds``:

(a) :func:`granchute.recording.read_mapped` with only ``probe_x_m`` given: the preamble is skipped,
    the header row and the time column found, fs taken from the time column and checked against
    it, the samples checked (a whole read parses with pandas' pyarrow engine when pyarrow is
    installed, else its C engine; chunked reads use the C engine);
(b) ``pandas.read_csv(path, skiprows=..., engine="pyarrow")`` and ``to_numpy()``: parsing alone,
    told where the header is.

It prints both times, the ratio (a)/(b) (goal: within 1.5×) and the rate in rows per second.

Run: ``nice python benchmarks/bench_csv_read.py`` (about a minute on 2 shared cores, most of it
writing the file).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

PREAMBLE = ("Model,DSO-X 2002A\nSerial Number,MY52120000\nAcquisition,Normal,Real time\n"
            "Sample Interval,1e-05\n\nTime (s),Channel A (V),Channel B (V)\n")
HEADER_LINE = 5  # 0-based line of the header row


def make_csv(path: Path, rows: int) -> None:
    """Write the test file: time [s] with 8 digits, volts with 6, in 1 M-row blocks."""
    rng = np.random.default_rng(0)
    fs = 1e5
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(PREAMBLE)
        for a in range(0, rows, 1 << 20):
            m = min(1 << 20, rows - a)
            t = (a + np.arange(m)) / fs
            v = 2.0 + 0.1 * np.sin(2 * np.pi * 20 * t[:, None] + [0.0, 1.0]) + 0.01 * rng.standard_normal((m, 2))
            np.savetxt(fh, np.column_stack([t, v]), fmt=["%.8g", "%.6g", "%.6g"], delimiter=",")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=int, default=6_000_000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--keep", metavar="DIR", help="keep the CSV in DIR and reuse it")
    args = ap.parse_args()

    import pandas as pd

    from granchute.recording import InputMapping, read_mapped

    folder = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_csv_"))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"scope_{args.rows}.csv"
    if not path.exists():
        t0 = time.perf_counter()
        make_csv(path, args.rows)
        print(f"wrote {path} ({path.stat().st_size / 2**20:.0f} MiB) in {time.perf_counter() - t0:.1f} s")
    mapping = InputMapping(probe_x_m=(0.1, 0.3))
    best_g = best_p = float("inf")
    for _ in range(args.rounds):
        t0 = time.perf_counter()
        rec = read_mapped(path, mapping)
        best_g = min(best_g, time.perf_counter() - t0)
        t0 = time.perf_counter()
        arr = pd.read_csv(path, skiprows=HEADER_LINE, engine="pyarrow").to_numpy()
        best_p = min(best_p, time.perf_counter() - t0)
    assert rec.intensity.shape == (2, args.rows) and arr.shape == (args.rows, 3)
    assert rec.fs_hz == 1e5, rec.fs_hz
    np.testing.assert_allclose(rec.intensity, arr[:, 1:].T, rtol=1e-15)
    print(f"rows: {args.rows:,}, 3 columns (time + 2 probes), best of {args.rounds}")
    print(f"(a) granchute read_mapped:                 {best_g:7.3f} s  ({args.rows / best_g / 1e6:.2f} M rows/s)")
    print(f"(b) pandas.read_csv(engine='pyarrow'):      {best_p:7.3f} s  ({args.rows / best_p / 1e6:.2f} M rows/s)")
    print(f"ratio (a)/(b): {best_g / best_p:.2f}  (goal <= 1.5)")


if __name__ == "__main__":
    main()
