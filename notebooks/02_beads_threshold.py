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
# A granchute **campaign** does the same on virtual experiments, where the answer is known: with the
# viscous model and α = 1, $F_c = 2/3$ and $h_c = (2/3)(\sqrt{\cos\theta}/\beta)\,h_{stop}(\theta)$
# = 1.955 mm at 29°. This tutorial runs a small campaign (4 flows × 7 frequencies, 4 s records) in
# well under a minute; `granchute campaign data_synth/campaigns/beads-29deg.toml -o OUTDIR` runs
# the full one of `docs/cli.md`.

# %%
import tempfile
from pathlib import Path

import numpy as np

from granchute import plots, theory
from granchute.campaign import load_campaign, run_campaign

# %% [markdown]
# The forcing is kept small and the exact linear propagator is asked for explicitly
# (`solver = "linear"`), which is what `"auto"` picks while the wave stays linear.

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
# Each run's σ and v_φ came from its own recording; the cycle count of each run was fixed with the
# phase velocity of the run one frequency lower on the same flow (`speed_guess_source`).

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
# ## Extrapolation to the threshold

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
# The even fit $F = a + b f_c^2$ is the one to trust: near threshold $f_c^2$ grows linearly with
# $F - F_c$, so the quadratic term in $f_c$ only adds variance. `granchute report OUTDIR -o FIGDIR`
# draws all the paper's figures for a campaign folder; `granchute plan` proposes the flows,
# frequencies, probe spacings and durations that reach a target precision at a given angle.
