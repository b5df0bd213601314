"""Benchmark of the photodetector model: synthesise and write a 2-probe, 60 s, 100 kHz recording (12 M samples).

Usage::

    python benchmarks/bench_detector.py [--repeat 5] [--duration-s 60] [--outdir DIR]

It times, side by side in one run (best of ``--repeat``):

- **floor**: one pass writing the same int16 array to an uncompressed ``.npz`` (``write_npz``:
  temporary file, fsync, rename), the least any synthesiser that ends in a granchute file must
  spend; and the stricter **raw pass** (``ndarray.tofile`` into the page cache, no fsync);
- **detect**: :func:`granchute.optics.detect` from a 2 kHz thickness series (two harmonics and
  broadband noise at each probe) to int16 counts at 100 kHz: interpolation, Beer–Lambert, lamp
  flicker and drift, shot and electronic noise, ADC;
- **synthesise + write**: the thickness series, ``detect`` and ``write_npz``;
- the same with ``Detector(noise="gaussian")`` (numpy's normals), for comparison;

and prints samples/s and the ratio to the floor. The goal (issue 3) is synthesise + write <= 10x
the floor. The machine has 2 cores shared with other work: take the numbers as indicative.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from granchute.optics import Detector, detect
from granchute.recording import Recording, write_npz


def thickness(duration_s: float, flow_fs_hz: float, x_m: np.ndarray, seed: int) -> np.ndarray:
    """h(x_p, t) on the flow grid: h0 + two growing, travelling harmonics + broadband noise."""
    n = round(duration_s * flow_fs_hz)
    t = np.arange(n) / flow_fs_hz
    rng = np.random.default_rng(seed)
    noise = np.fft.irfft(np.fft.rfft(rng.standard_normal(n)) * (np.fft.rfftfreq(n, 1 / flow_fs_hz) < 30.0), n)
    noise *= 1e-5 / noise.std()
    h = np.empty((x_m.size, n))
    for j, x in enumerate(x_m):
        h[j] = (3e-3 + 5e-5 * np.exp(2.0 * x) * np.cos(2 * np.pi * 3.0 * (t - x / 0.33))
                + 2e-5 * np.exp(1.2 * x) * np.cos(2 * np.pi * 6.0 * (t - x / 0.32)) + np.roll(noise, int(x * 3000)))
    return h


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--outdir", default=None, help="where to write (default: a temporary folder)")
    args = ap.parse_args(argv)
    x = np.array([0.06, 0.66])
    flow_fs, fs = 2000.0, 100_000.0
    out = Path(args.outdir or tempfile.mkdtemp(prefix="granchute-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    target = out / "bench.npz"
    h = thickness(args.duration_s, flow_fs, x, 1)
    rec = detect(h, flow_fs, x, la_m=3.7e-3, fs_hz=fs, seed=1)  # warm-up (imports, tables)
    n = rec.intensity.size
    floor_rec = Recording(intensity=rec.intensity.copy(), fs_hz=fs, probe_x_m=x)

    rows = []
    raw_path = out / "bench.raw"
    t_raw = best(lambda: floor_rec.intensity.tofile(raw_path), args.repeat)
    raw_path.unlink(missing_ok=True)
    rows.append(("raw pass: ndarray.tofile, no fsync", t_raw))
    t_floor = best(lambda: write_npz(floor_rec, target), args.repeat)
    rows.append(("floor: write_npz of the int16 array (atomic)", t_floor))
    rows.append(("detect (quantile-table noise)", best(lambda: detect(h, flow_fs, x, la_m=3.7e-3, seed=2),
                                                        args.repeat)))

    def synth_write(det: Detector | None = None) -> None:
        det = det or Detector()
        hh = thickness(args.duration_s, flow_fs, x, 3)
        write_npz(detect(hh, flow_fs, x, la_m=3.7e-3, detector=det, seed=3, theta_deg=29.0), target)

    rows.append(("synthesise + detect + write", best(synth_write, args.repeat)))
    gauss = Detector(noise="gaussian")
    rows.append(("synthesise + detect + write, gaussian noise", best(lambda: synth_write(gauss), args.repeat)))
    print(f"granchute detector benchmark: {x.size} probes x {args.duration_s:g} s x {fs:g} Hz = {n / 1e6:.1f} M "
          f"samples; best of {args.repeat}; {os.cpu_count()} cores; file {target.stat().st_size / 2**20:.1f} MiB")
    print(f"{'step':48s} {'time [ms]':>10s} {'M samples/s':>12s} {'x floor':>8s} {'x raw':>7s}")
    for name, t in rows:
        print(f"{name:48s} {1e3 * t:10.1f} {n / t / 1e6:12.1f} {t / t_floor:8.2f} {t / t_raw:7.2f}")
    target.unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
