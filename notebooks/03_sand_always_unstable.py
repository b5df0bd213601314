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
# # Sand: unstable from the very onset of the flow
#
# For sand the velocity law is $u/\sqrt{gh} = -\gamma + \beta h/h_{stop}(\theta)$ with γ = 0.77 and
# β = 0.65 (Forterre & Pouliquen 2003, eq. 6.1). The long-wave criterion $c_0 > c_+$ then gives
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
          f"thinnest flowing layer {SAND.min_flowing_thickness_m(theta) * 1e3:.2f} mm")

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
# The detector gain is raised for the thick, dark layer as an experimenter would; the log inversion
# averages counts over short blocks, which keeps the bias of the log small at such low light.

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
