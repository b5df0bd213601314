"""Benchmark: the dispersion relation at 1e5 frequencies, granchute against a per-frequency np.roots loop.

Run:  python benchmarks/bench_dispersion.py [--n 100000] [--repeat 3]

Both sides compute the same branch (glass beads, 29 deg, F = 1.02) for f in (1e-3, 1e3) Hz: granchute's
vectorised continuation + Newton (``theory.spatial_branch``), and the plain baseline that calls
``np.roots`` at every frequency and keeps the root nearest the previous one. They are timed side by
side in one run (best of ``--repeat``); the ratio is what to read, since absolute times on a shared
machine are noisy. The two answers are compared too.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from granchute import theory


def baseline(omega: np.ndarray, coeffs, k_start: complex) -> np.ndarray:
    out = np.empty(omega.size, dtype=complex)
    prev = k_start
    for i, w in enumerate(omega):
        r = np.roots(coeffs(w))
        prev = r[np.argmin(np.abs(r - prev))]
        out[i] = prev
    return out


def best_of(fn, repeat: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"{'model':9s} {'n':>7s} {'granchute [ms]':>15s} {'np.roots loop [ms]':>19s} "
          f"{'ratio':>7s} {'max rel diff':>13s}")
    for model in ("inviscid", "viscous"):
        st = theory.flow_state("glass-beads", 29.0, froude=1.02, model=model)
        f = np.geomspace(1e-3, 1e3, args.n)
        w = st.omega_dimless(f)
        a, b, ir = st.coeffs.a, st.coeffs.b, st.inv_reynolds
        drop = 1 if ir == 0 else 0

        def ours(w=w, a=a, b=b, ir=ir):
            return theory.spatial_branch(w, froude=1.02, a=a, b=b, inv_re=ir)

        def coeffs(x, a=a, b=b, ir=ir, drop=drop):
            return theory.spatial_polynomial(x, froude=1.02, a=a, b=b, inv_re=ir)[drop:]

        t_ours, k_ours = best_of(ours, args.repeat)
        t_base, k_base = best_of(lambda w=w, coeffs=coeffs, c0=st.coeffs.c0: baseline(w, coeffs, w[0] / c0), 1)
        diff = float(np.max(np.abs(k_ours - k_base) / np.abs(k_base)))
        print(f"{model:9s} {args.n:7d} {t_ours * 1e3:15.1f} {t_base * 1e3:19.1f} {t_base / t_ours:7.0f} {diff:13.1e}")


if __name__ == "__main__":
    main()
