"""Benchmark: ``fit_rheology`` over a campaign's cutoffs, beside the theory's cost per evaluation.

Run:  python benchmarks/bench_rheology.py [OUTDIR] [--repeat 3]

Without OUTDIR, a campaign-like OUTDIR is written to a temporary folder: the flows.csv of glass beads
at 24, 26, 29 deg and F = 0.8 ... 1.2 (15 flows) with cutoffs from the theory planted at
nu_factor = 1.4, alpha = 1.1 and 0.3 % errors (the size of a virtual campaign's). The fit of
nu_factor and alpha (with its two chi^2 profiles of 13 points and the defaults' tests) is timed, and
so is what it costs per evaluation: one base state plus the closed-form cutoff (what the fit calls
per flow), the cutoff as a root of sigma(f) on the followed branch (the slow alternative), and one
evaluation of the model at every datum. Goal: the fit under 5 s.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from granchute import rheology, theory
from granchute.errors import DataQualityWarning
from granchute.materials import GLASS_BEADS
from granchute.rheology._model import ObservationModel


def synthetic_outdir(folder: Path) -> Path:
    mat = dataclasses.replace(GLASS_BEADS, nu_factor=1.4)
    rng = np.random.default_rng(0)
    rows = []
    for th in (24.0, 26.0, 29.0):
        for F in np.linspace(0.8, 1.2, 5):
            st = theory.flow_state(mat, th, froude=float(F), alpha=1.1)
            fc = theory.cutoff_frequency_hz(st)
            rows.append({"theta_deg": th, "froude": float(F), "h_m": st.h_m,
                         "cutoff_frequency_hz": fc * (1 + 0.003 * rng.standard_normal()),
                         "cutoff_frequency_err_hz": 0.003 * fc})
    out = folder / "campaign"
    out.mkdir(parents=True)
    pd.DataFrame(rows).to_csv(out / "flows.csv", index=False)
    (out / "campaign.json").write_text(json.dumps({"base": {"flow": {"material": "glass-beads"}}}))
    return out


def best_of(fn, repeat: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("outdir", nargs="?", help="a campaign OUTDIR (default: a synthetic one)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    outdir = Path(args.outdir) if args.outdir else synthetic_outdir(Path(tmp.name))
    obs = rheology.read_sources([outdir])
    model = ObservationModel(obs, obs.material or GLASS_BEADS)
    calls = {"n": 0}
    original = ObservationModel.predict

    def counting(self, values):
        calls["n"] += 1
        return original(self, values)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataQualityWarning)
        t_fit, fit = best_of(lambda: rheology.fit_rheology(obs, fit=("nu_factor", "alpha")), args.repeat)
        ObservationModel.predict = counting  # type: ignore[method-assign]
        try:
            rheology.fit_rheology(obs, fit=("nu_factor", "alpha"))
        finally:
            ObservationModel.predict = original  # type: ignore[method-assign]
    st = theory.flow_state(GLASS_BEADS, 29.0, froude=1.02)
    n = 2000
    t_closed, _ = best_of(lambda: [theory.cutoff_frequency_hz(theory.flow_state(GLASS_BEADS, 29.0, froude=1.02))
                                   for _ in range(n)], args.repeat)
    t_root, _ = best_of(lambda: theory.cutoff_frequency_root_hz(st), args.repeat)
    t_pred, _ = best_of(lambda: [model.predict({"nu_factor": 1.3, "alpha": 1.05, "beta": GLASS_BEADS.beta})
                                 for _ in range(100)], args.repeat)
    print(f"data: {len(obs)} cutoffs at {obs.n_angles} angles from {outdir}")
    print(f"fit nu_factor, alpha (+ 2 profiles x 13 points, defaults' tests): {t_fit:.3f} s (goal < 5 s), "
          f"{calls['n']} model evaluations")
    print(f"  nu_factor = {fit.values['nu_factor']:.4f} +- {fit.errors['nu_factor']:.4f}, "
          f"alpha = {fit.values['alpha']:.4f} +- {fit.errors['alpha']:.4f}, chi2 = {fit.chi2:.2f} / {fit.dof}")
    print(f"per flow: base state + closed-form cutoff {t_closed / n * 1e6:.1f} us; cutoff as a root of sigma(f) "
          f"{t_root * 1e3:.1f} ms")
    print(f"per model evaluation (all {len(obs)} data): {t_pred / 100 * 1e3:.3f} ms")
    tmp.cleanup()


if __name__ == "__main__":
    main()
