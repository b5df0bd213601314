"""Signal-chain benchmarks, measured side by side in one run (ratios, not absolute times).

1. Error against run time of the harmonic extraction methods on the same recordings: ``"lsq"``,
   ``"fft"`` (the paper's: integer cycles, resampled) and the plain nearest-bin baseline (full
   rfft of the record, nearest bin), at 10.37 cycles.
2. The full chain per probe on a 6 M-sample int16 recording (counts → δh → 10 harmonics) against
   the read floor (``np.add.reduce`` of the counts; goal ≤ 5×) and against a plain numpy baseline
   (float64 log + full rfft + nearest bins; goal ≥ 8× slower than ours), with both errors. The
   three are timed round-robin (best of 7 rounds each), so that a shared machine's load falls on
   all of them alike.

Run: ``nice python benchmarks/signal_chain.py`` (about 30 s on 2 shared cores).
"""

from __future__ import annotations

import time

import numpy as np

from granchute import signal


def _interleaved_best(fns, rounds=7):
    """Best time of each function, measured round-robin so that all see the same machine load."""
    for fn in fns:
        fn()
    ts = [[] for _ in fns]
    for _ in range(rounds):
        for i, fn in enumerate(fns):
            t = time.perf_counter()
            fn()
            ts[i].append(time.perf_counter() - t)
    return [min(v) for v in ts]


def _best(fn, repeat=5):
    fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def nearest_bin(y, fs, f0, K):
    X = np.fft.rfft(y, axis=-1)
    n = y.shape[-1]
    idx = np.round(np.arange(1, K + 1) * f0 * n / fs).astype(int)
    return 2 * X[..., idx] / n


def methods_table(trials=200, N=20000, fs=2000.0, K=4):
    rng = np.random.default_rng(1)
    f0 = 10.37 * fs / N
    t = np.arange(N) / fs
    amps = np.array([1.0, 0.5, 0.3, 0.2])
    phis = np.array([0.3, -0.7, 1.1, 2.0])
    clean = sum(a * np.cos(2 * np.pi * (k + 1) * f0 * t - p) for k, (a, p) in enumerate(zip(amps, phis, strict=True)))
    s = 0.05
    Y = clean + rng.normal(0, s, (trials, N))
    c_true = amps * np.exp(-1j * phis)
    crb = 2 * s**2 / N
    rows = []
    for name, fn in [("lsq", lambda: signal.extract_harmonics(Y, fs, f0, harmonics=K).complex_amplitude),
                     ("fft", lambda: signal.extract_harmonics(Y, fs, f0, harmonics=K, method="fft").complex_amplitude),
                     ("nearest-bin", lambda: nearest_bin(Y, fs, f0, K))]:
        c = fn()
        mse = np.mean(np.abs(c - c_true) ** 2, axis=0) / 2  # per real component
        rows.append((name, 10 * np.log10(mse / crb), _best(fn, 3) / trials))
    print(f"methods, {trials} recordings of {N} samples at 10.37 cycles, K = {K} harmonics")
    print(f"  {'method':12s} {'error above CRB per harmonic [dB]':>40s} {'time per recording':>20s}")
    for name, db, tt in rows:
        print(f"  {name:12s} {'  '.join(f'{v:6.2f}' for v in db):>40s} {tt * 1e3:17.2f} ms")


def full_chain(n=6_000_000, fs=100_000.0, f0=3.07, K=10):
    rng = np.random.default_rng(2)
    t = np.arange(n) / fs
    la = 3.7e-3
    amps = 1e-4 * 0.7 ** np.arange(K)
    dh = sum(a * np.cos(2 * np.pi * (k + 1) * f0 * t - 0.1 * k) for k, a in enumerate(amps))
    counts = np.round(200 + 15000 * np.exp(-dh / la) + rng.normal(0, 5, n)).astype(np.int16)[None, :]
    del dh, t
    c_true = amps * np.exp(-1j * 0.1 * np.arange(K))

    def read_floor():
        return np.add.reduce(counts, axis=1)

    def ours():
        d = signal.counts_to_dh(counts, fs, la_m=la, dark_counts=200.0)
        return signal.extract_harmonics(d, f0_hz=f0, harmonics=K).complex_amplitude[0]

    def baseline():
        x = -la * np.log(counts[0].astype(np.float64) - 200.0)
        return nearest_bin(x - x.mean(), fs, f0, K)

    t_read, t_ours, t_base = _interleaved_best([read_floor, ours, baseline])
    e_ours = np.max(np.abs(ours() - c_true) / amps)
    e_base = np.max(np.abs(baseline() - c_true) / amps)
    print(f"full chain per probe, {n} int16 samples, {K} harmonics (block {signal._auto_block(fs)})")
    print(f"  read floor      {t_read * 1e3:8.2f} ms")
    print(f"  granchute       {t_ours * 1e3:8.2f} ms  = {t_ours / t_read:5.2f} x read floor; "
          f"max relative error {e_ours:.2e}")
    print(f"  numpy baseline  {t_base * 1e3:8.2f} ms  = {t_base / t_ours:5.2f} x granchute;   "
          f"max relative error {e_base:.2e}")


if __name__ == "__main__":
    methods_table()
    full_chain()
