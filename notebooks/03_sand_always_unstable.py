# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.7
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Sand: unstable from the very onset of the flow
#
# For sand the velocity law is $u/\sqrt{gh} = -\gamma + \beta h/h_{stop}(\theta)$ with γ = 0.77 and
# β = 0.65 (Forterre & Pouliquen 2003, eq. 6.1). Long waves grow when kinematic waves (a bump
# carried by the flow, at speed $c_0$) outrun gravity waves (at $c_+$): the criterion $c_0 > c_+$ gives
#
# $$F_c = \tfrac{2}{3}\left(1 - \frac{0.77}{\sqrt{\cos\theta}}\right) \approx 0.10$$
#
# over 32–36° (eq. 6.2): far below the smallest Froude number the experiment reaches. The inviscid
# theory has no cutoff; its growth rate tends to $\sigma_{max}$ (eq. 6.3) at high frequency.
# Sand also attenuates light strongly ($L_a$ = 1.46 mm), so a 6 mm layer passes only ~1.6 % of
# the light: a hard case for the detector chain.

# %%
import numpy as np

from granchute import dispersion, plots, scene, theory
from granchute.materials import SAND

# %%
for theta in (32.0, 34.0, 36.0):
    print(f"theta = {theta:g} deg: F_c = {theory.critical_froude(gamma=SAND.gamma, theta_deg=theta):.3f}, "
          f"the velocity law reaches u = 0 at {SAND.min_flowing_thickness_m(theta) * 1e3:.2f} mm")

# %% [markdown]
# ## σ_max(F): what the equation says
#
# The paper's text says σ_max decreases with F for F ≳ 0.25; its own equation (6.3) peaks near
# F ≈ 0.6. granchute evaluates the equation.

# %%
F = np.linspace(0.15, 1.5, 100)
smax = {f"θ = {t:g}°": theory.sigma_max_per_m(SAND, t, F) for t in (32.0, 34.0, 36.0)}
for lab, s in smax.items():
    print(f"{lab}: peak sigma_max = {s.max():.2f} 1/m at F = {F[np.argmax(s)]:.2f}")
plots.plot_sigma_max(F, smax)

# %% [markdown]
# ## A virtual sand run at 34°, F = 0.8: 6 mm of sand
#
# The detector gain is raised for the thick, dark layer as an experimenter would. The analysis
# averages the counts over short blocks before taking their logarithm: the log of a noisy number is
# biased, and averaging first keeps that bias small at such low light. The whole number of cycles
# between the probes is fixed here with the theory's phase velocity as a guess (a shortcut for a
# virtual run; notebooks 01 and 04 fix it from the data), and σ does not need it at all.

# %%
SCENE = {
    "flow": {"material": "sand", "theta_deg": 34.0, "froude": 0.8, "model": "viscous"},
    "forcing": {"frequency_hz": 2.0, "amplitude_mm": 0.01, "waveform": "air-jet"},
    "probes": {"x_m": [0.06, 0.11, 0.46]},
    "record": {"duration_s": 6.0, "fs_hz": 100000, "seed": 3},
}
p = scene.plan(scene.load_scene(SCENE))
print(p.path, "--", p.reason)
rec = scene.run_scene(p)
truth = rec.truth()
print(f"h = {truth['h_m'] * 1e3:.2f} mm: transmitted light I/I0 = {np.exp(-truth['h_m'] / SAND.la_m):.3%}")

# %%
state = theory.flow_state(SAND, 34.0, froude=0.8)
guess = float(theory.dispersion(state, [2.0]).phase_velocity_m_s[0])
table = dispersion.analyze_recording(rec, harmonics=4, speed_guess_m_s=guess)
df = table.to_frame()
fits = df[df["method"] == "fit"][["harmonic", "frequency_hz", "sigma_per_m", "sigma_err_per_m",
                                  "phase_velocity_m_s", "cycle_resolution"]]
fits

# %%
for t in truth["harmonics"][:4]:
    row = fits[fits["harmonic"] == t["harmonic"]].iloc[0]
    print(f"{t['frequency_hz']:g} Hz: sigma {row['sigma_per_m']:+.3f} +/- {row['sigma_err_per_m']:.3f} "
          f"(theory {t['sigma_per_m']:+.3f}) 1/m")

# %%
curve = theory.dispersion(state, np.linspace(0.2, 10, 100)).to_frame()
plots.plot_dispersion(fits, curve, title="(sand, 34°, F = 0.8)")

# %% [markdown]
# At F = 0.8, eight times F_c, the flow is strongly unstable; the viscous term still gives a cutoff
# (printed below), as the experiment observes for short waves.

# %%
print(f"viscous cutoff: {theory.cutoff_frequency_hz(state):.2f} Hz; inviscid model: "
      f"{theory.cutoff_frequency_hz(theory.flow_state(SAND, 34.0, froude=0.8, model='inviscid'))}")

# %% [markdown]
# ## Beyond the linear regime: surges separated by material at rest
#
# The paper ends (§7) on what this instability at the onset of flow does once it saturates: the
# troughs become thinner than the thinnest layer that can flow, and the flow becomes "a succession of
# surges separated by material at rest". The nonlinear solver reproduces this. Its static branch ends
# sand's flowing law at the slowest steady flow of the experiment, F_min ≈ 0.25 (§6.1; 3.2 mm at 35°);
# a thinner layer decelerates at nearly constant friction and stops (`granchute.chute.friction`).
#
# A 1 m periodic box at 35°, F = 0.3, seeded with two wavelengths of a 5% perturbation:

# %%
import matplotlib.pyplot as plt

from granchute.chute import Problem, solve

base = theory.flow_state(SAND, 35.0, froude=0.3)
L, n = 1.0, 500
x = (np.arange(n) + 0.5) * L / n
h0 = base.h_m * (1 + 0.05 * np.sin(4 * np.pi * x / L))
run = solve(Problem.from_state(SAND, base, boundary="periodic"), n_cells=n, length_m=L, t_end_s=15.0,
            probe_x_m=[0.0], output_fs_hz=50, initial=(h0, h0 * base.u_m_s), store_final=True)
at_rest = run.final_q_m2_s == 0.0
h_min_flow = SAND.hstop_m(35.0) * (SAND.fr_min + SAND.gamma) / SAND.beta
print(f"mean layer {base.h_m * 1e3:.2f} mm; after 15 s: {at_rest.mean():.0%} of the box at rest, "
      f"{run.final_h_m[at_rest].max() * 1e3:.2f} mm thick (thinnest steady flow {h_min_flow * 1e3:.2f} mm), "
      f"surges up to {run.final_h_m.max() * 1e3:.1f} mm; mass balance error {run.mass_balance_error:.1e}")

# %%
fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5), layout="constrained")
ax1.plot(x, run.final_h_m * 1e3, "k-")
ax1.fill_between(x, 0, run.final_h_m * 1e3, where=at_rest, color="tab:orange", alpha=0.4, label="at rest")
ax1.axhline(h_min_flow * 1e3, color="tab:blue", ls="--", lw=1, label="thinnest steady flow")
ax1.set(xlabel="x [m]", ylabel="h [mm]", title="sand, 35°, F = 0.3: t = 15 s")
ax1.legend(loc="upper left")
ax2.plot(run.t_s, run.h_m[0] * 1e3, "k-", lw=0.8)
ax2.set(xlabel="t [s]", ylabel="h(x = 0) [mm]", title="what a probe sees: surges, then a layer at rest")
