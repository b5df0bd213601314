"""Reading an oscilloscope CSV through granchute against ``pandas.read_csv(engine="pyarrow")`` alone.

A 6 M-row, 3-column CSV (a time column and two probes, after a free-text oscilloscope preamble) is
written once into a temporary folder (``--keep DIR`` keeps it and reuses it). Then, in one run,
alternating and best of ``--rounds``:

(a) :func:`granchute.recording.read_mapped` with only ``probe_x_m`` given: the preamble is skipped,
    the header row and the time column found, fs taken from the time column and checked against
    it, the samples checked (a whole read parses with pandas' pyarrow engine when pyarrow is
    installed, else its C engine);
(c) :func:`granchute.recording.open_mapped` and its blocks of ``--chunk`` samples, as
    ``granchute analyze`` reads: a file up to ``WHOLE_CSV_BYTES`` (256 MiB) is parsed whole, then
    handed out in blocks;
(d) the same, streamed as a larger file would be (``WHOLE_CSV_BYTES = 0``: rows counted, first and
    last times read, then pyarrow's streaming reader when installed, else pandas' C engine in
    chunks);
(b) ``pandas.read_csv(path, skiprows=..., engine="pyarrow")`` and ``to_numpy()``: parsing alone,
    told where the header is.

It prints the four times, their ratios to (b) (goal: (c) within 1.5×), the rates in rows per
second, and the peak traced memory (tracemalloc: numpy's and pyarrow's buffers) of one pass of
(c) and of (d) against the file size.

Run: ``nice python benchmarks/bench_csv_read.py`` (about a minute on 2 shared cores, most of it
writing the file).
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tracemalloc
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
    ap.add_argument("--chunk", type=int, default=1 << 20, help="samples per block of the chunked read")
    args = ap.parse_args()

    import pandas as pd

    import granchute.recording._mapping as mapping_module
    from granchute.recording import InputMapping, open_mapped, read_mapped

    folder = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_csv_"))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"scope_{args.rows}.csv"
    if not path.exists():
        t0 = time.perf_counter()
        make_csv(path, args.rows)
        print(f"wrote {path} ({path.stat().st_size / 2**20:.0f} MiB) in {time.perf_counter() - t0:.1f} s")
    mapping = InputMapping(probe_x_m=(0.1, 0.3))

    whole_bound = mapping_module.WHOLE_CSV_BYTES

    def streamed() -> tuple[int, float]:
        mapping_module.WHOLE_CSV_BYTES = 0
        try:
            return chunked()
        finally:
            mapping_module.WHOLE_CSV_BYTES = whole_bound

    def chunked() -> tuple[int, float]:
        header, blocks = open_mapped(path, mapping, chunk_samples=args.chunk)
        total, n = 0.0, 0
        for _start, block in blocks:
            total += float(block[0].sum())
            n += block.shape[1]
        assert header.fs_hz == 1e5 and n == header.n_samples == args.rows, (header.fs_hz, n)
        return n, total

    best_g = best_c = best_s = best_p = float("inf")
    for _ in range(args.rounds):
        t0 = time.perf_counter()
        rec = read_mapped(path, mapping)
        best_g = min(best_g, time.perf_counter() - t0)
        del rec
        t0 = time.perf_counter()
        chunked()
        best_c = min(best_c, time.perf_counter() - t0)
        t0 = time.perf_counter()
        streamed()
        best_s = min(best_s, time.perf_counter() - t0)
        t0 = time.perf_counter()
        arr = pd.read_csv(path, skiprows=HEADER_LINE, engine="pyarrow").to_numpy()
        best_p = min(best_p, time.perf_counter() - t0)
    rec = read_mapped(path, mapping)
    assert rec.intensity.shape == (2, args.rows) and arr.shape == (args.rows, 3)
    assert rec.fs_hz == 1e5, rec.fs_hz
    np.testing.assert_allclose(rec.intensity, arr[:, 1:].T, rtol=1e-15)
    expected = float(sum(rec.intensity[0, a:a + args.chunk].sum() for a in range(0, args.rows, args.chunk)))
    assert chunked()[1] == expected and streamed()[1] == expected
    del rec, arr
    peaks = []
    for fn in (chunked, streamed):
        tracemalloc.start()
        fn()
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    size = path.stat().st_size
    rate = args.rows / 1e6
    print(f"rows: {args.rows:,}, 3 columns (time + 2 probes), {size / 2**20:.0f} MiB, best of {args.rounds}")
    print(f"(a) granchute read_mapped (whole):          {best_g:7.3f} s  ({rate / best_g:.2f} M rows/s)")
    print(f"(c) granchute open_mapped (blocks of {args.chunk}): {best_c:7.3f} s  ({rate / best_c:.2f} M rows/s)")
    print(f"(d) the same, streamed:                     {best_s:7.3f} s  ({rate / best_s:.2f} M rows/s)")
    print(f"(b) pandas.read_csv(engine='pyarrow'):      {best_p:7.3f} s  ({rate / best_p:.2f} M rows/s)")
    print(f"ratios to (b): (a) {best_g / best_p:.2f}, (c) {best_c / best_p:.2f} (goal <= 1.5), "
          f"(d) {best_s / best_p:.2f}")
    for name, peak in zip(("(c)", "(d)"), peaks, strict=True):
        print(f"{name} peak traced memory: {peak / 2**20:.1f} MiB = {peak / size:.3f} × the file size")

if __name__ == "__main__":
    main()
