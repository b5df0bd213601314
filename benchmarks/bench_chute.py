"""Benchmarks of the virtual chute: accuracy against run time, the linear propagator, and PyClaw side by side.

Usage::

    python benchmarks/bench_chute.py [--quick] [--outdir benchmarks/results] [--skip-pyclaw]

Everything is measured in one run, side by side, so that the ratios hold on a shared machine:

1. **sigma against compute time** (``chute_sigma_sweep.csv``, ``chute_sigma_sweep.png``): the solver's
   spatial growth rate and phase velocity, measured from its probe traces (0.06 and 0.66 m) for a
   0.001 mm, 5 Hz sine on glass beads at 29 deg, F = 1.02, viscous model, against the theory, over a grid
   sweep, for the default scheme (Koren-limited kappa = 1/3 reconstruction, SSP-RK3) and a classic
   second-order one (MC limiter, SSP-RK2); with wall time and cell-updates per second.
2. **the linear propagator's cost per probe-sample**: 10 s at 1 kHz, 3 probes, an air-jet forcing at 3 Hz
   (all its harmonics), and broadband noise.
3. **PyClaw** (Clawpack 5, ``riemann.shallow_roe_with_efix_1D``, MC limiter, Strang-split friction using
   granchute's own implicit friction update as ``step_source``) and granchute on the same periodic
   roll-wave problem: glass beads, 29 deg, F = 1.02, inviscid (PyClaw has no viscous term), 1 m box, a 1%
   sine, 5 s. Error = mean |h - h_ref| / h0 against a granchute reference on 16000 cells; PyClaw's own
   16000-cell solution is compared with it too. PyClaw without the friction source is timed as well (its
   bare throughput; a different problem, no error). ``chute_vs_pyclaw.csv``. Compare at equal wall time:
   one granchute step is 3 Runge-Kutta stages and 2 friction half steps, one PyClaw step is one
   wave-propagation sweep at CFL 0.9.
4. **where the time goes**: the compiled step's friction and transport parts, and the Python overhead per
   step, at 2000 cells; the numpy backend for comparison.

PyClaw is optional: ``apt-get install gfortran && pip install clawpack``; without it part 3 is skipped.
The machine has 2 cores shared with other work: take absolute numbers as indicative, ratios as measured.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from granchute.chute import forcing as fz
from granchute.chute.friction import FrictionLaw
from granchute.chute.linear import propagate
from granchute.chute.solver import ModeInflow, Problem, SolverConfig, _friction_step, numba_available, solve
from granchute.materials import GLASS_BEADS, GRAVITY_M_S2
from granchute.theory import dispersion, flow_state

SCHEMES = {"koren+rk3 (default)": SolverConfig(), "mc+rk2": SolverConfig(limiter="mc", integrator="ssp-rk2")}


def fit(t: np.ndarray, y: np.ndarray, f: float) -> complex:
    A = np.stack([np.ones_like(t), np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)], axis=1)
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    return complex(c[1] + 1j * c[2])


# ----------------------------------------------------------------------------- 1. sigma sweep
def sigma_sweep(dx_list_mm: list[float]) -> list[dict]:
    st = flow_state(GLASS_BEADS, 29.0, froude=1.02, model="viscous")
    f = 5.0
    th = dispersion(st, [f])
    x = np.array([0.06, 0.66])
    rows = []
    for cfg in SCHEMES.values():  # warm-up: load the compiled kernel before timing
        solve(Problem.from_state(GLASS_BEADS, st, boundary="periodic"), n_cells=50, length_m=0.1, t_end_s=0.01,
              probe_x_m=[0.05], output_fs_hz=100, config=cfg)
    for name, cfg in SCHEMES.items():
        for dx_mm in dx_list_mm:
            dx = dx_mm * 1e-3
            inlet = fz.InletSignal(periodic=fz.sine(f, 1e-6))
            pb = Problem.from_state(GLASS_BEADS, st, boundary="open", inflow=ModeInflow(st, inlet, dx),
                                    sponge_length_m=0.3)
            L = 1.0
            sol = solve(pb, n_cells=round(L / dx), length_m=L, t_end_s=4.5, probe_x_m=x, output_fs_hz=400,
                        t_output_start_s=3.5, config=cfg)
            C = [fit(sol.t_s, d, f) for d in sol.h_m - st.h_m]
            sigma = math.log(abs(C[1]) / abs(C[0])) / 0.6
            dphi = (np.angle(C[1]) - np.angle(C[0])) % (2 * math.pi)
            dphi += 2 * math.pi * round((th.k_per_m.real[0] * 0.6 - dphi) / (2 * math.pi))
            vphi = 2 * math.pi * f * 0.6 / dphi
            rows.append({"scheme": name, "dx_mm": dx_mm, "n_cells": sol.n_cells, "n_steps": sol.n_steps,
                         "wall_s": sol.wall_time_s, "cell_updates_per_s": sol.cell_updates_per_s,
                         "sigma_per_m": sigma, "sigma_theory_per_m": float(th.sigma_per_m[0]),
                         "sigma_rel_err": abs(sigma / th.sigma_per_m[0] - 1),
                         "phase_velocity_rel_err": abs(vphi / th.phase_velocity_m_s[0] - 1)})
            print(f"  {name:20s} dx = {dx_mm:5.3f} mm: sigma err {rows[-1]['sigma_rel_err']:.2e}, "
                  f"v_phi err {rows[-1]['phase_velocity_rel_err']:.2e}, {sol.wall_time_s:6.2f} s, "
                  f"{sol.cell_updates_per_s:.3g} cell-updates/s", flush=True)
    return rows


# ----------------------------------------------------------------------------- 2. linear cost
def linear_cost() -> dict:
    st = flow_state(GLASS_BEADS, 29.0, froude=1.02, model="viscous")
    x = [0.06, 0.16, 0.66]
    t = np.arange(10_000) / 1000.0
    out = {}
    for name, inlet in {
        "air-jet 3 Hz (66 harmonics)": fz.InletSignal(periodic=fz.air_jet(3.0, 5e-5)),
        "sine 3 Hz": fz.InletSignal(periodic=fz.sine(3.0, 5e-5)),
        "pink noise 0.1-30 Hz": fz.InletSignal(noise=fz.natural_noise(1e-5, duration_s=10.0, fs_hz=1000.0, seed=1)),
    }.items():
        propagate(inlet, st, x, t)
        best = math.inf
        for _ in range(5):
            t0 = time.perf_counter()
            propagate(inlet, st, x, t)
            best = min(best, time.perf_counter() - t0)
        out[name] = {"wall_s": best, "ns_per_probe_sample": best / (len(x) * t.size) * 1e9}
        print(f"  {name:28s}: {best * 1e3:7.2f} ms for 3 x 10000 samples = "
              f"{out[name]['ns_per_probe_sample']:.1f} ns per probe-sample", flush=True)
    return out


# ----------------------------------------------------------------------------- 3. PyClaw
def rollwave_problem():
    st = flow_state(GLASS_BEADS, 29.0, froude=1.02, model="inviscid")
    return st, Problem.from_state(GLASS_BEADS, st, boundary="periodic", static_branch=False)


def initial(st, n: int) -> tuple[np.ndarray, np.ndarray]:
    x = (np.arange(n) + 0.5) / n
    k = 2 * np.pi
    dx = 1.0 / n
    h = st.h_m * (1 + 0.01 * (np.cos(k * (x - dx / 2)) - np.cos(k * (x + dx / 2))) / (k * dx))
    return h, h * st.u_m_s


def run_granchute(n: int, T: float, cfg: SolverConfig) -> tuple[np.ndarray, float, int]:
    st, pb = rollwave_problem()
    sol = solve(pb, n_cells=n, length_m=1.0, t_end_s=T, probe_x_m=[0.5], output_fs_hz=10, initial=initial(st, n),
                store_final=True, config=cfg)
    assert sol.final_h_m is not None
    return sol.final_h_m, sol.wall_time_s, sol.n_steps


def run_pyclaw(n: int, T: float, *, friction: bool = True) -> tuple[np.ndarray, float, int]:
    from clawpack import pyclaw, riemann

    st, _ = rollwave_problem()
    law = FrictionLaw.from_material(GLASS_BEADS, static=False)
    gp = GRAVITY_M_S2 * math.cos(math.radians(29.0))
    tan_t = math.tan(math.radians(29.0))

    def step_source(solver, state, dt):  # the same implicit pointwise friction as granchute
        q = state.q
        q[1, :] = _friction_step(q[0, :], q[1, :], dt, law, gp=gp, tan_t=tan_t, scheme="trapezoidal", h_dry=1e-9)

    solver = pyclaw.ClawSolver1D(riemann.shallow_roe_with_efix_1D)
    solver.kernel_language = "Fortran"
    solver.limiters = pyclaw.limiters.tvd.MC
    solver.order = 2
    solver.cfl_desired, solver.cfl_max = 0.9, 1.0
    solver.bc_lower[0] = solver.bc_upper[0] = pyclaw.BC.periodic
    solver.max_steps = 10**8
    if friction:
        solver.source_split = 2
        solver.step_source = step_source
    domain = pyclaw.Domain(pyclaw.Dimension(0.0, 1.0, n, name="x"))
    state = pyclaw.State(domain, 2)
    state.problem_data["grav"] = gp
    state.problem_data["dry_tolerance"] = 1e-9
    state.problem_data["sea_level"] = 0.0
    h, q = initial(st, n)
    state.q[0, :], state.q[1, :] = h, q
    claw = pyclaw.Controller()
    claw.solution = pyclaw.Solution(state, domain)
    claw.solver = solver
    claw.tfinal = T
    claw.num_output_times = 1
    claw.output_format = None
    claw.keep_copy = True
    claw.verbosity = 0
    t0 = time.perf_counter()
    claw.run()
    wall = time.perf_counter() - t0
    return claw.frames[-1].q[0, :].copy(), wall, int(solver.status["numsteps"])


def pyclaw_compare(ns: list[int], n_ref: int, T: float) -> list[dict]:
    st, _ = rollwave_problem()
    ref, wall_ref, _ = run_granchute(n_ref, T, SolverConfig())
    print(f"  reference: granchute, {n_ref} cells, {wall_ref:.1f} s", flush=True)
    if importlib.util.find_spec("clawpack") is not None:
        refp, wall_p, _ = run_pyclaw(n_ref, T)
        print(f"  PyClaw on {n_ref} cells ({wall_p:.1f} s) differs from it by "
              f"{np.mean(np.abs(refp - ref)) / st.h_m:.2e} h0 (mean |dh|)", flush=True)

    def err(h: np.ndarray) -> float:
        r = ref.reshape(h.size, -1).mean(axis=1)
        return float(np.mean(np.abs(h - r)) / st.h_m)

    rows = []
    have = importlib.util.find_spec("clawpack") is not None
    for n in ns:
        runs = {f"granchute {k}": (lambda n=n, c=c: run_granchute(n, T, c)) for k, c in SCHEMES.items()}
        if have:
            runs["pyclaw roe+efix MC"] = lambda n=n: run_pyclaw(n, T)
            runs["pyclaw without friction (throughput only)"] = lambda n=n: run_pyclaw(n, T, friction=False)
        for name, fn in runs.items():
            h, wall, steps = fn()
            e = err(h) if "without" not in name else float("nan")
            rows.append({"solver": name, "n_cells": n, "n_steps": steps, "wall_s": wall,
                         "cell_updates_per_s": n * steps / wall, "error_l1_rel": e})
            print(f"  {name:30s} {n:5d} cells: error {rows[-1]['error_l1_rel']:.3e}, {wall:6.3f} s, "
                  f"{rows[-1]['cell_updates_per_s']:.3g} cell-updates/s", flush=True)
    if not have:
        print("  PyClaw not installed (apt-get install gfortran && pip install clawpack): skipped", flush=True)
    return rows


# ----------------------------------------------------------------------------- 4. profile
def profile(n: int = 2000) -> dict:
    st, pb = rollwave_problem()
    h, q = initial(st, n)
    out: dict = {}
    for be in ["numpy", "numba"] if numba_available() else ["numpy"]:
        run = solve(pb, n_cells=n, length_m=1.0, t_end_s=0.05, probe_x_m=[0.5], output_fs_hz=10, initial=(h, q),
                    config=SolverConfig(backend=be))  # warm-up / compile
        run = solve(pb, n_cells=n, length_m=1.0, t_end_s=1.0, probe_x_m=[0.5], output_fs_hz=10, initial=(h, q),
                    config=SolverConfig(backend=be))
        out[be] = {"cell_updates_per_s": run.cell_updates_per_s, "us_per_step": run.wall_time_s / run.n_steps * 1e6}
        print(f"  backend {be:6s}: {run.cell_updates_per_s:.3g} cell-updates/s, "
              f"{out[be]['us_per_step']:.1f} us per step at {n} cells", flush=True)
    if numba_available():
        from granchute.chute import _numba as K
        from granchute.chute._scheme import SchemeParameters, friction_parameters, scheme_record

        law = FrictionLaw.from_material(GLASS_BEADS, static=False)
        gp = GRAVITY_M_S2 * math.cos(math.radians(29.0))
        tt = math.tan(math.radians(29.0))
        prm = SchemeParameters(dx=1.0 / n, gp=gp, tan_t=tt, alpha=1.0, nu=0.0, h_dry=1e-9, base_h=st.h_m,
                               base_q=st.h_m * st.u_m_s, limiter=4, rk3=True, trapezoidal=True, periodic=True,
                               friction=friction_parameters(law), sponge_idx=np.zeros(0, np.int64),
                               sponge_rate=np.zeros(0))
        rec = scheme_record(prm)
        W = np.zeros((K.N_WORK_ROWS, n + 4))
        H, Q = W[11], W[12]
        z = np.zeros(2)
        K._fill(H, Q, h, q, z, z, False, True)
        reps = 2000

        def best(fn) -> float:
            fn()
            b = math.inf
            for _ in range(3):
                t0 = time.perf_counter()
                for _ in range(reps):
                    fn()
                b = min(b, (time.perf_counter() - t0) / reps)
            return b * 1e6

        qq = q.copy()
        wk = np.empty(n)
        fr = best(lambda: K._friction(h, qq, 1e-4, rec[0], wk))
        rhs = best(lambda: K._rhs(H, Q, rec[0], W))
        G = np.zeros((3, 2, 2))
        rel = np.zeros(3, dtype=np.int64)
        W2 = np.zeros((K.N_WORK_ROWS, n + 4))
        hh, qq2 = h.copy(), q.copy()
        kern = best(lambda: K.step(hh, qq2, 1e-5, G, rel, rec, prm.sponge_idx, prm.sponge_rate, W2))
        step = out["numba"]["us_per_step"]
        out["breakdown_us"] = {"friction_half_step": fr, "transport_stage": rhs, "kernel_step": kern,
                               "other_kernel_loops": kern - 2 * fr - 3 * rhs, "python_per_step": step - kern}
        print(f"  numba step at {n} cells: {kern:.1f} us of kernel = 2 friction half steps x {fr:.1f} us "
              f"+ 3 RK stages x {rhs:.1f} us + {kern - 2 * fr - 3 * rhs:.1f} us of updates, fill and wave speeds; "
              f"{step - kern:.1f} us of Python per step", flush=True)
    return out


def write_csv(rows: list[dict], path: Path) -> None:
    import pandas as pd

    pd.DataFrame(rows).to_csv(path, index=False)
    print(f"  wrote {path}", flush=True)


def plot_sweep(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for name in SCHEMES:
        r = [x for x in rows if x["scheme"] == name]
        ax.loglog([x["wall_s"] for x in r], [x["sigma_rel_err"] for x in r], "o-", label=f"{name}: sigma")
        ax.loglog([x["wall_s"] for x in r], [x["phase_velocity_rel_err"] for x in r], "s--", label=f"{name}: v_phi")
        for x in r:
            ax.annotate(f"{x['dx_mm']:g} mm", (x["wall_s"], x["sigma_rel_err"]), fontsize=7)
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("relative error against the theory")
    ax.set_title("beads 29 deg, F = 1.02, viscous, 5 Hz: solver vs theory")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"  wrote {path}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer grids (a smoke run)")
    ap.add_argument("--outdir", default=str(Path(__file__).resolve().parent / "results"))
    ap.add_argument("--skip-pyclaw", action="store_true")
    args = ap.parse_args()
    out = Path(args.outdir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    os.chdir(out)  # PyClaw writes pyclaw.log into the working directory when imported
    print("1. solver sigma and v_phi against compute time", flush=True)
    rows = sigma_sweep([2.0, 1.0] if args.quick else [2.0, 1.0, 0.5, 0.25])
    write_csv(rows, out / "chute_sigma_sweep.csv")
    plot_sweep(rows, out / "chute_sigma_sweep.png")
    print("2. linear propagator cost", flush=True)
    linear_cost()
    print("3. granchute and PyClaw on the periodic roll-wave problem", flush=True)
    if not args.skip_pyclaw:
        crow = pyclaw_compare([500, 1000] if args.quick else [500, 1000, 2000, 4000],
                              4000 if args.quick else 16000, 5.0)
        write_csv(crow, out / "chute_vs_pyclaw.csv")
    print("4. where the solver's time goes", flush=True)
    profile()
    return 0


if __name__ == "__main__":
    sys.exit(main())
