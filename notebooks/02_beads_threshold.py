# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The glass-beads threshold campaign
#
# Forterre & Pouliquen (2003, §5.2) find the stability threshold of glass beads in three steps:
#
# 1. at each thickness (Froude number), the **cutoff frequency** $f_c$ where the measured growth
#    rate $\sigma(f)$ crosses zero (their figure 11);
# 2. the **neutral curve** $f_c(h)$ or $f_c(F)$, fitted by $F = a + b f_c^2$ (figure 14) or
#    $h = a + c f_c^2$ (figure 12);
# 3. the extrapolation $f_c \to 0$: the intercept is the threshold $F_c$ or $h_c$.
#
# A granchute **campaign** does the same on virtual experiments, where the answer is known: one
# virtual recording per (flow, forcing frequency), each analysed as a lab recording would be. With
# the viscous model and a flat velocity profile across the depth (shape factor α = 1), the
# threshold is $F_c = 2/3$ and $h_c = (2/3)(\sqrt{\cos\theta}/\beta)\,h_{stop}(\theta)$ = 1.955 mm at
# 29° ($h_{stop}(\theta)$ is the thickness at which a layer stops flowing, β a constant of the flow
# rule, both measured by Pouliquen 1999). This tutorial runs a small campaign (4 flows × 7
# frequencies, 4 s records) in well under a minute; `granchute campaign
# data_synth/campaigns/beads-29deg.toml -o OUTDIR` runs the full one of `docs/cli.md`.

# %%
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from granchute import plots, theory
from granchute.campaign import load_campaign, run_campaign

# %% [markdown]
# The forcing is kept small, so the wave stays *linear* (proportional to the forcing), and the
# virtual chute is told so (`solver = "linear"`): each frequency then grows and travels exactly as
# the dispersion relation says, which is fast. Section 3 shows what a stronger forcing does.

# %%
CAMPAIGN = {
    "base": {"flow": {"material": "glass-beads", "model": "viscous", "solver": "linear"},
             "forcing": {"amplitude_mm": 0.02},
             "probes": {"x_m": [0.06, 0.16, 0.66]},
             "record": {"duration_s": 4.0, "fs_hz": 100000, "seed": 1}},
    "sweep": {"theta_deg": [29.0], "froude": [0.8, 0.9, 1.0, 1.1],
              "frequency_hz": [1.0, 2.0, 3.5, 5.0, 7.0, 9.0, 11.0]},
}
outdir = Path(tempfile.mkdtemp(prefix="granchute-tutorial-")) / "beads-29"
result = run_campaign(load_campaign(CAMPAIGN), outdir, progress=False)
result.flows[["froude", "h_m", "cutoff_frequency_hz", "cutoff_frequency_err_hz"]]

# %% [markdown]
# ## 1. Growth rate against frequency
#
# Each run's σ and v_φ came from its own recording. The phase delay between probes is known only
# modulo a whole cycle; each run's whole number of cycles was fixed with the phase velocity that
# the run one frequency lower measured on the same flow (`speed_guess_source = "sweep"`); only the
# lowest frequency of each flow was seeded with the theory's (`"theory"`). Notebook 04 seeds it from
# the data instead.

# %%
fund = result.runs[(result.runs["harmonic"] == 1) & (result.runs["method"] == "fit")]
fund[["froude", "frequency_hz", "sigma_per_m", "sigma_err_per_m", "phase_velocity_m_s",
      "speed_guess_source"]].head(8)

# %%
curves, theo = {}, {}
for F, g in fund.groupby("froude"):
    lab = f"F = {F:.2f}"
    curves[lab] = g.sort_values("frequency_hz")
    theo[lab] = theory.dispersion(theory.flow_state("glass-beads", 29.0, froude=F),
                                  np.linspace(0.25, 12, 100)).to_frame()
plots.plot_growth_rates(curves, theo)

# %% [markdown]
# Each σ(f) crosses zero at the cutoff frequency $f_c$: longer waves grow, shorter ones decay.
#
# ## 2. Extrapolation to the threshold

# %%
th = result.thresholds[0]
hc_true = theory.critical_thickness_m("glass-beads", 29.0)
print(f"F_c = {th.critical_froude:.4f} +/- {th.critical_froude_err:.4f}   (truth 2/3 = {2 / 3:.4f})")
print(f"h_c = {th.critical_thickness_m * 1e3:.4f} +/- {th.critical_thickness_err_m * 1e3:.4f} mm"
      f"   (truth {hc_true * 1e3:.4f} mm)")
for name, fit in th.fits.items():
    print(f"  {name:20s} intercept {fit.intercept:.5g} +/- {fit.intercept_err:.2g}")

# %%
hs = np.linspace(hc_true * 1.0001, result.flows["h_m"].max() * 1.1, 60)
plots.plot_neutral_curves(result.flows, th.fits, theory.neutral_curve("glass-beads", 29.0, hs).to_frame())

# %% [markdown]
# The fit $F = a + b f_c^2$ ("even": only even powers of $f_c$) is the one to trust: near the
# threshold $f_c^2$ grows linearly with $F - F_c$, so a term in $f_c$ (the "quadratic" fit
# $a + c f_c + b f_c^2$) only adds variance. `granchute report OUTDIR -o FIGDIR`
# draws all the paper's figures for a campaign folder; `granchute plan` proposes the flows,
# frequencies, probe spacings and durations that reach a target precision at a given angle.

# %% [markdown]
# ## 3. Below 2 Hz the forcing is not small: measured σ above the theory
#
# The full campaign of `docs/cli.md` forces harder (0.05 mm) and lets the virtual chute choose
# its solver; at 1–2 Hz the wave is then computed by the nonlinear flow equations, and
# `granchute report` shows its measured σ 0.2–0.4 1/m above the theory at every Froude number. The
# likely cause is nonlinear transfer: the air jet blows but does not suck, so its forcing has strong
# harmonics, and at low frequency those harmonics grow fastest and become large; their interaction
# feeds the fundamental. The paper met the same limit: "no measurement of the linear evolution was
# possible below 1 Hz" (§3.2). The test is the experimenter's: force the same flow at two amplitudes.
# A linear σ does not depend on the amplitude; where it does, the point is not a linear growth rate
# (a campaign can run this check at each point, and the report marks the points that fail it).

# %%
from granchute import dispersion, scene

F_LOW, runs = 0.95, []
state_low = theory.flow_state("glass-beads", 29.0, froude=F_LOW)
for amplitude_mm, freqs in ((0.05, (1.0, 2.0, 3.5)), (0.0125, (1.0, 2.0))):
    for f in freqs:
        run_scene = {"flow": {"material": "glass-beads", "theta_deg": 29.0, "froude": F_LOW,
                              "model": "viscous", "solver": "nonlinear"},
                     "forcing": {"frequency_hz": f, "amplitude_mm": amplitude_mm, "waveform": "air-jet"},
                     "probes": {"x_m": [0.06, 0.16, 0.66]},
                     "record": {"duration_s": 6.0, "fs_hz": 100000, "seed": 1}}
        rec = scene.run_scene(scene.plan(scene.load_scene(run_scene)))
        guess = float(theory.dispersion(state_low, [f]).phase_velocity_m_s[0])
        t = dispersion.analyze_recording(rec, harmonics=3, speed_guess_m_s=guess).to_frame()
        runs.append(t[(t["method"] == "fit") & (t["harmonic"] == 1)].assign(label=f"forcing {amplitude_mm:g} mm"))
amp = pd.concat(runs, ignore_index=True)
amp[["label", "frequency_hz", "sigma_per_m", "sigma_err_per_m", "phase_velocity_m_s"]]

# %%
plots.plot_dispersion(amp, theory.dispersion(state_low, np.linspace(0.25, 6, 80)).to_frame(),
                      title=f"(F = {F_LOW:g}: two forcing amplitudes)")

# %% [markdown]
# At the strong forcing the 1 and 2 Hz points sit above the line by tens of their error bars, and
# at a quarter of the amplitude they come down towards it (still above: even 0.0125 mm is not small
# enough there), while at 3.5 Hz the strong forcing is on the line. σ moving with the amplitude by
# more than its errors means the point measures the nonlinear wave, not the linear growth rate:
# leave it out of the comparison with the linear theory. The cutoffs lie at 5–9 Hz, far from the
# affected frequencies, which is why the threshold of section 2 does not depend on them.
