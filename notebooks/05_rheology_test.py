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
# # Does the rheology pass the test?
#
# Forterre & Pouliquen (2003, §5–§7) use the instability to **test the rheology**: the
# depth-averaged equations with the friction law predict the threshold, the dispersion relation and,
# once a viscous term is added, a cutoff frequency $f_c$ above which forced waves decay. granchute's
# viscous model takes Gray & Edwards' (2014) depth-averaged viscosity
#
# $$\nu = \frac{2}{9}\,\frac{h_{stop}(\theta)}{\beta}\,\sqrt{g}\,\frac{\sin\theta}{\sqrt{\cos\theta}},$$
#
# which comes from the $\mu(I)$ rheology. `granchute.rheology` turns measured cutoffs (and σ, $v_\varphi$)
# back into the model's parameters: a factor `nu_factor` on that ν, the profile shape factor α,
# optionally the velocity law's β. This notebook fits the paper's own numbers at 29°, then
# recovers a rheology planted in a virtual campaign. It runs in well under a minute.

# %%
import tempfile
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from granchute import rheology, theory
from granchute.campaign import load_campaign, run_campaign
from granchute.errors import DataQualityWarning
from granchute.materials import GLASS_BEADS

warnings.simplefilter("ignore", DataQualityWarning)  # the fits' warnings are read from .warnings below

# %% [markdown]
# ## 1. The paper's numbers at 29°
#
# One flow, $h = 5.3$ mm, $u = 21.7$ cm/s ($F = 1.02$): the cutoff $f_c \approx 7$ Hz "with a
# precision of about 0.5 Hz" (§5.1), the growth rates of figure 10's caption, and $v_\varphi \approx 45$
# cm/s. The errors of σ follow from the stated precision of δh (0.05 mm) at two probes 60 cm apart;
# the docstring of `rheology.PAPER_29DEG` lists every assumption (the error of $v_\varphi$ is not
# stated in the paper).

# %%
paper = rheology.paper_29deg()
paper.to_frame()[["kind", "frequency_hz", "value", "err"]]

# %% [markdown]
# With Gray & Edwards' ν (`nu_factor = 1`) the model gives $f_c = 8.34$ Hz at this measured state,
# above the measured 7 Hz, and σ(12 Hz) = −1.5 m⁻¹ against the measured −3.9 m⁻¹: the data damp short
# waves more than the model. Fitting `nu_factor` alone (α = 1, the paper's plug flow):

# %%
fit_nu = rheology.fit_rheology(paper, fit=("nu_factor",))
fit_nu.to_frame()

# %%
t = fit_nu.default_tests["nu_factor"]
print(f"nu_factor = {fit_nu.values['nu_factor']:.3f} +- {fit_nu.errors['nu_factor']:.3f}; "
      f"chi2 = {fit_nu.chi2:.2f} for {fit_nu.dof} dof (p = {fit_nu.p_value:.2f})")
print(f"Gray & Edwards' nu (factor 1): delta chi2 = {t['delta_chi2_default']:.2f}, p = {t['p_value_default']:.4f}")
print(f"all defaults: chi2 = {fit_nu.chi2_defaults:.2f} for {len(paper)} data, p = {fit_nu.p_value_defaults:.3f}")
lo, hi = fit_nu.profiles["nu_factor"].interval
print(f"profile interval (delta chi2 <= 1): {lo:.3f} .. {hi:.3f} (the chi2 is not a parabola in nu)")

# %% [markdown]
# The cutoff alone gives the same answer in closed form: $f_c \propto \mathrm{Re}^{1/2} \propto
# \nu^{-1/2}$, so `nu_factor` $= (8.34/7)^2 = 1.42$, with an error of twice the cutoff's relative one.
# σ(f) agrees, and its 12 Hz point pulls the same way.
#
# Now α free as well: the phase velocity fixes α (the gravity-wave speed $c_+$ depends on it), and
# the fit shows whether the data want a non-plug profile.

# %%
fit_both = rheology.fit_rheology(paper, fit=("nu_factor", "alpha"))
print(fit_both.to_frame().to_string(index=False))
print("correlation nu_factor, alpha:", round(float(fit_both.correlation[0, 1]), 3))
for w in fit_both.warnings:
    print("warning:", w)

# %%
f = np.linspace(0.5, 14.0, 120)
st0 = theory.flow_state(GLASS_BEADS, 29.0, h_m=5.3e-3, u_m_s=0.217)
st1 = theory.flow_state(fit_nu.material, 29.0, h_m=5.3e-3, u_m_s=0.217)
sig = paper.table[paper.table["kind"] == "sigma"]
fig, ax = plt.subplots(figsize=(6.4, 4.0))
ax.plot(f, theory.dispersion(st0, f).sigma_per_m, "--", label="Gray & Edwards' ν (factor 1)")
ax.plot(f, theory.dispersion(st1, f).sigma_per_m, "-",
        label=f"fitted ν factor {fit_nu.values['nu_factor']:.2f}")
ax.errorbar(sig["frequency_hz"], sig["value"], yerr=sig["err"], fmt="o", color="k", label="paper, figure 10")
ax.errorbar([7.0], [0.0], xerr=[0.5], fmt="s", color="C3", label="paper's $f_c$ = 7 ± 0.5 Hz")
ax.axhline(0.0, color="0.6", lw=0.8)
ax.set(xlabel="frequency f [Hz]", ylabel="σ [1/m]", title="29°, h = 5.3 mm, u = 21.7 cm/s")
ax.legend(fontsize=8)
plt.show()

# %%
prof = fit_nu.profiles["nu_factor"]
fig, ax = plt.subplots(figsize=(6.4, 3.6))
ax.plot(prof.values, prof.delta_chi2, "o-")
ax.axhline(1.0, color="0.5", ls=":", label="Δχ² = 1 (1σ)")
ax.axvline(1.0, color="C3", ls="--", label="Gray & Edwards (factor 1)")
ax.set(xlabel="nu_factor", ylabel="χ² − χ²_min", title="χ² profile of the ν factor, paper's 29° data")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# **What the fitted factor means.** Gray & Edwards derive ν by depth-averaging $\mu(I)$ for a
# Bagnold profile; the paper's cutoff, σ(f) and $v_\varphi$ at 29° prefer a viscosity about 1.4 times
# theirs, and their ν itself is disfavoured at the level the p-value above gives (about 1 %, once the
# stated precisions are taken at face value). The factor is of order one: the depth-averaged
# $\mu(I)$ viscosity has the right size and the right dependence to produce the cutoff, and the
# data say its prefactor is somewhat larger. One flow at one angle cannot say more: it tests the
# prefactor at one $(θ, h)$, not the $h_{stop}(θ)/β$ scaling, and the σ errors rest on the assumed
# forcing amplitude. Cutoffs over a range of $F$ (figure 14 of the paper) would test that.

# %% [markdown]
# ## 2. A virtual campaign with a planted rheology
#
# The virtual chute takes ν from the same function, so a campaign can plant a rheology that the fit
# must find: here glass beads with `nu_factor = 1.6` at 29°, two flows, six frequencies each
# bracketing the cutoffs (the truth: 4.78 and 6.90 Hz), 4 s records.

# %%
CAMPAIGN = {
    "base": {"flow": {"material": {"base": "glass-beads", "nu_factor": 1.6}, "model": "viscous"},
             "forcing": {"amplitude_mm": 0.05},
             "probes": {"x_m": [0.06, 0.16, 0.66]},
             "record": {"duration_s": 4.0, "fs_hz": 20000, "seed": 5}},
    "sweep": {"theta_deg": [29.0], "froude": [0.85, 1.05], "frequency_hz": [3.0, 4.0, 5.0, 6.0, 7.0, 8.0]},
}
outdir = Path(tempfile.mkdtemp(prefix="granchute-rheology-")) / "nu1.6"
result = run_campaign(load_campaign(CAMPAIGN), outdir, progress=False)
result.flows[["froude", "h_m", "cutoff_frequency_hz", "cutoff_frequency_err_hz"]]

# %% [markdown]
# `granchute fit-rheology OUTDIR` reads the campaign's cutoffs (OUTDIR/flows.csv) and its material;
# the library call is the same. The fit does not know the planted value:

# %%
virtual = rheology.read_sources([outdir])
fit_v = rheology.fit_rheology(virtual, fit=("nu_factor",))
nu, err = fit_v.values["nu_factor"], fit_v.errors["nu_factor"]
print(f"nu_factor = {nu:.4f} +- {err:.4f} (planted 1.6: {(nu - 1.6) / err:+.2f} sigma)")
print(f"chi2 = {fit_v.chi2:.2f} for {fit_v.dof} dof; Gray & Edwards' nu: "
      f"p = {fit_v.default_tests['nu_factor']['p_value_default']:.2g}")

# %%
F = np.linspace(0.75, 1.2, 60)
fig, ax = plt.subplots(figsize=(6.4, 4.0))
for mat, label, ls in ((GLASS_BEADS, "Gray & Edwards' ν", "--"), (fit_v.material, f"fitted factor {nu:.3f}", "-")):
    ax.plot(F, [theory.cutoff_frequency_hz(theory.flow_state(mat, 29.0, froude=x)) or 0.0 for x in F], ls,
            label=label)
ax.errorbar(result.flows["froude"], result.flows["cutoff_frequency_hz"],
            yerr=result.flows["cutoff_frequency_err_hz"], fmt="o", color="k", label="virtual campaign (planted 1.6)")
ax.set(xlabel="Froude number F", ylabel="cutoff $f_c$ [Hz]", title="29°: the neutral curve $f_c(F)$")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# Fitting α too on these two flows shows the degeneracy the data leave: at one angle, and for glass
# beads at any angle (the relative change of $f_c$ with α depends on $F$ alone, with ν it is $-1/2$),
# the cutoffs fix mainly a combination of α and ν. The fit says so, and its profile shows it; flows
# closer to the threshold, or σ and $v_\varphi$ rows, separate them (docs/rheology.md, "Degeneracy").

# %%
fit_va = rheology.fit_rheology(virtual, fit=("nu_factor", "alpha"))
print(fit_va.to_frame().to_string(index=False))
for w in fit_va.warnings:
    print("warning:", w)
