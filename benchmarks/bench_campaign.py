"""Benchmark: the minimal campaign of docs/cli.md end to end, where its time goes, and error against run time.

Run:  python benchmarks/bench_campaign.py [--durations 1,2,5,10] [--workers 2] [--out benchmarks/results]

1. **Campaign speed.** The minimal campaign (glass beads 29 deg, 5 F x 9 f x 3 probes, 10 s at
   100 kHz) runs end to end through ``granchute.campaign.run_campaign`` on this machine's cores. The
   table gives the wall time, the summed per-run compute time by flow path (exact linear
   propagator or finite-volume solver), and a profile of one run of each path split into
   simulate (flow + detector) and analyse.
2. **Error against run time.** The same campaign at several record durations: the error of F_c
   against the exact 2/3 and of h_c against 1.955 mm, the reported 1-sigma errors, and the total
   compute time, as a table (CSV) and a plot (PNG) in ``--out``. ``granchute plan`` calibrates its
   durations the same way, on pilot campaigns at the user's angle.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from granchute import theory
from granchute.campaign import load_campaign, run_campaign

MINIMAL = {
    "base": {"flow": {"material": "glass-beads", "model": "viscous"}, "forcing": {"amplitude_mm": 0.05},
             "probes": {"x_m": [0.06, 0.16, 0.66]}, "record": {"duration_s": 10.0, "fs_hz": 100000, "seed": 1}},
    "sweep": {"theta_deg": [29.0], "froude": [0.75, 0.85, 0.95, 1.05, 1.15],
              "frequency_hz": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0]},
}


def _campaign(duration_s: float, workers: int | None) -> tuple[dict, pd.DataFrame, float]:
    doc = json.loads(json.dumps(MINIMAL))
    doc["base"]["record"]["duration_s"] = duration_s
    with tempfile.TemporaryDirectory(prefix="granchute-bench-") as tmp:
        t0 = time.perf_counter()
        res = run_campaign(load_campaign(doc), Path(tmp) / "c", workers=workers, progress=False)
        wall = time.perf_counter() - t0
    return res.to_dict()["angles"][0], res.runs, wall


def _profile_one_run(scene: dict) -> dict[str, float]:
    from granchute import dispersion
    from granchute import scene as scene_mod

    t0 = time.perf_counter()
    plan = scene_mod.plan(scene_mod.load_scene(scene))
    rec = scene_mod.run_scene(plan)
    t1 = time.perf_counter()
    dispersion.analyze_recording(rec)
    t2 = time.perf_counter()
    return {"path": plan.path, "simulate_s": t1 - t0, "analyse_s": t2 - t1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="1,2,5,10", help="record durations [s] for the error table")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    Fc_true = 2.0 / 3.0
    hc_true = float(theory.critical_thickness_m("glass-beads", 29.0) or np.nan)

    rows = []
    for T in sorted(float(d) for d in args.durations.split(",")):
        ang, runs, wall = _campaign(T, args.workers)
        per_path = runs.groupby("run").first().groupby("flow_path")["compute_s"].agg(["count", "sum"])
        rows.append({
            "duration_s": T, "wall_s": wall, "compute_s": float(runs.groupby("run")["compute_s"].first().sum()),
            "n_linear": int(per_path["count"].get("linear", 0)),
            "n_nonlinear": int(per_path["count"].get("nonlinear", 0)),
            "nonlinear_compute_s": float(per_path["sum"].get("nonlinear", 0.0)),
            "critical_froude": ang["critical_froude"], "critical_froude_err": ang["critical_froude_err"],
            "froude_abs_error": abs(ang["critical_froude"] - Fc_true),
            "critical_thickness_mm": ang["critical_thickness_m"] * 1e3,
            "critical_thickness_err_mm": ang["critical_thickness_err_m"] * 1e3,
            "thickness_rel_error": abs(ang["critical_thickness_m"] / hc_true - 1),
        })
        print(f"duration {T:5.1f} s: wall {wall:6.1f} s, F_c = {ang['critical_froude']:.4f} +/- "
              f"{ang['critical_froude_err']:.4f} (error {rows[-1]['froude_abs_error']:.4f})", flush=True)
    table = pd.DataFrame(rows)
    table.to_csv(out / "campaign_error_vs_runtime.csv", index=False)
    print()
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))

    scene_lin = {**MINIMAL["base"], "flow": {"material": "glass-beads", "model": "viscous", "theta_deg": 29.0,
                                             "froude": 0.75}, "forcing": {"amplitude_mm": 0.05, "frequency_hz": 5.0}}
    scene_nl = {**scene_lin, "flow": {**scene_lin["flow"], "froude": 1.15},
                "forcing": {"amplitude_mm": 0.05, "frequency_hz": 3.0}}
    print("\nwhere one run's time goes (10 s at 100 kHz, 3 probes):")
    for sc in (scene_lin, scene_nl):
        p = _profile_one_run(sc)
        print(f"  {p['path']:9s} path: simulate {p['simulate_s']:.2f} s, analyse {p['analyse_s']:.2f} s")

    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), layout="constrained")
    a1, a2 = fig.subplots(1, 2)
    for a, x, lab in ((a1, table["compute_s"], "total compute time [s]"), (a2, table["duration_s"],
                                                                             "record duration per run [s]")):
        a.loglog(x, table["froude_abs_error"], "o-", label="|F_c - 2/3|")
        a.loglog(x, table["critical_froude_err"], "s--", label="reported 1σ of F_c")
        a.loglog(x, table["thickness_rel_error"], "^-", label="|h_c/1.955 mm - 1|")
        a.set(xlabel=lab, ylabel="error")
        a.legend(fontsize=8)
    a1.set_title("campaign error against compute time")
    a2.set_title("campaign error against record duration")
    fig.savefig(out / "campaign_error_vs_runtime.png", dpi=120)
    print(f"\nwrote {out / 'campaign_error_vs_runtime.csv'} and .png")


if __name__ == "__main__":
    main()
