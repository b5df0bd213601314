"""FFTW planner effort: the analysis of one virtual run with FFTW_ESTIMATE plans against FFTW_MEASURE plans.

granchute plans with FFTW_ESTIMATE so that the same campaign gives the same bits (a measured plan
is chosen by timing, and may differ between processes). This measures what that costs: the
analysis of one run of the README's glass-beads campaign (3 probes, 10 s at 100 kHz), and the
transforms alone on the shapes that analysis uses, each planner keeping its own plans (planning
excluded), timed round-robin (best of 7 rounds), so that a shared machine's load falls on both.

Run: ``nice python benchmarks/bench_fft_planner.py`` (about a minute on 2 shared cores).
"""

from __future__ import annotations

import time

import numpy as np

from granchute import dispersion, fft, scene

SCENE = {"flow": {"material": "glass-beads", "model": "viscous", "theta_deg": 29.0, "froude": 0.95},
         "forcing": {"amplitude_mm": 0.05, "frequency_hz": 4.0}, "probes": {"x_m": [0.06, 0.16, 0.66]},
         "record": {"duration_s": 10.0, "fs_hz": 100000, "seed": 1}}
PLANNERS = ("FFTW_ESTIMATE", "FFTW_MEASURE")


def _with(planner, caches, fn):
    """Run ``fn`` with ``planner``'s plans (kept apart per planner)."""
    fft._PLANNER = planner
    fft._LOCAL.plans = caches[planner]
    try:
        return fn()
    finally:
        fft._LOCAL.plans = {}


def _best(fns, rounds=7):
    ts = [[] for _ in fns]
    for _ in range(rounds):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            ts[i].append(time.perf_counter() - t0)
    return [min(t) for t in ts]


def main() -> None:
    if fft.backend() != "pyfftw":
        raise SystemExit("pyfftw is not in use: nothing to compare")
    rec = scene.run_scene(SCENE)
    shapes: list[tuple[tuple[int, ...], np.dtype]] = []
    new_plan = fft._new_plan

    def record(shape, dtype):
        shapes.append((shape, dtype))
        return new_plan(shape, dtype)

    caches = {p: {} for p in PLANNERS}
    fft._new_plan = record
    results = {p: _with(p, caches, lambda: dispersion.analyze_recording(rec).to_dict()) for p in PLANNERS}
    fft._new_plan = new_plan
    shapes = list(dict.fromkeys(shapes))
    arrays = [np.random.default_rng(0).standard_normal(s).astype(d) for s, d in shapes]

    def transforms():
        for a in arrays:
            fft.rfft(a)

    t_an = _best([lambda p=p: _with(p, caches, lambda: dispersion.analyze_recording(rec)) for p in PLANNERS])
    t_fft = _best([lambda p=p: _with(p, caches, transforms) for p in PLANNERS])
    sig = [np.array([r["sigma_per_m"] for r in results[p]], dtype=float) for p in PLANNERS]
    diff = float(np.nanmax(np.abs(sig[0] - sig[1]) / np.abs(sig[1])))
    print(f"analysis of one run ({rec.n_probes} probes x {rec.n_samples} samples), best of 7: "
          f"ESTIMATE {t_an[0]:.3f} s, MEASURE {t_an[1]:.3f} s, ratio {t_an[0] / t_an[1]:.3f}")
    print(f"its {len(arrays)} transform shapes alone ({', '.join(str(s) for s, _ in shapes[:6])}"
          f"{', ...' if len(shapes) > 6 else ''}): ESTIMATE {t_fft[0] * 1e3:.2f} ms, MEASURE {t_fft[1] * 1e3:.2f} ms, "
          f"ratio {t_fft[0] / t_fft[1]:.3f}")
    print(f"largest relative difference of sigma between the planners: {diff:.2e}")


if __name__ == "__main__":
    main()
