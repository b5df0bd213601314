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
# # The measurement chain on one virtual run
#
# Forterre & Pouliquen (2003) force a granular layer flowing down a rough incline with an air jet,
# and measure the light transmitted through the layer at probes under the glass plane,
# $I = I_0 e^{-h/L_a}$, at 100 kHz. From the thickness deformation
# $\delta h = -L_a(\ln I - \langle \ln I \rangle)$ at two probes they get the spatial growth rate
# $\sigma(f)$ and the phase velocity $v_\varphi(f)$ of the forced wave (their §3.3):
#
# $$\sigma = \frac{\ln(a_2/a_1)}{x_2 - x_1}, \qquad v_\varphi = \frac{2\pi f (x_2 - x_1)}{\varphi_2 - \varphi_1}.$$
#
# This tutorial runs one **virtual experiment** (glass beads, 29°, F = 1.02, forced at 3 Hz), then
# takes its recording through granchute's analysis chain exactly as a lab recording would go, and
# compares the result with the answer the virtual chute knows. It runs in a few seconds.

# %%
import numpy as np

from granchute import dispersion, plots, scene, signal, theory

# %% [markdown]
# ## 1. The scene: what the virtual chute simulates
#
# A scene is the TOML of `granchute simulate`; here as a dict. The plan says which flow path runs
# and why: while the forced wave stays linear, the exact linear propagator (each Fourier
# component carried by $e^{ik(\omega)x}$ on the theory's branch) replaces the finite-volume solver.

# %%
SCENE = {
    "flow": {"material": "glass-beads", "theta_deg": 29.0, "froude": 1.02, "model": "viscous"},
    "forcing": {"frequency_hz": 3.0, "amplitude_mm": 0.01, "waveform": "air-jet", "noise_mm": 0.003},
    "probes": {"x_m": [0.06, 0.16, 0.66]},
    "record": {"duration_s": 8.0, "fs_hz": 100000, "seed": 1},
}
plan = scene.plan(scene.load_scene(SCENE))
print(plan.path, "--", plan.reason)

# %%
rec = scene.run_scene(plan)
print(rec.intensity.shape, rec.intensity.dtype, f"{rec.fs_hz:g} Hz, probes at {rec.probe_x_m} m")

# %% [markdown]
# ## 2. Counts to thickness deformation
#
# The dark offset is removed, counts are averaged over short blocks (which lowers the log's bias
# and its cost; the block mean's gain and delay at the harmonics are corrected later), and the
# float32 log gives $\delta h$. It does not depend on $I_0$ or on the detector gain.

# %%
dh = signal.recording_to_dh(rec)
print(f"dh at {dh.fs_hz:g} Hz (blocks of {dh.block}), rms = {np.std(dh.dh, axis=1) * 1e3} mm")

# %% [markdown]
# ## 3. Harmonics at the forcing frequency
#
# Least squares at the known frequency (the IEEE 1057 sine fit) is unbiased for any number of
# cycles and attains the Cramér–Rao bound; the air jet blows but does not suck, so the forcing is
# rich in harmonics.

# %%
h = signal.extract_harmonics(dh, f0_hz=rec.forcing_hz, harmonics=4)
for p, x in enumerate(rec.probe_x_m):
    amps = ", ".join(f"{a * 1e3:.4f}" for a in h.amplitude[p])
    print(f"x = {x:.2f} m: amplitudes [mm] {amps}")

# %%
spec = signal.averaged_spectrum_for_report(rec)
plots.plot_traces_and_spectra(spec.t_s, spec.dh, spec.x_m, spec.frequency_hz, spec.psd, forcing_hz=rec.forcing_hz, unit=spec.unit)

# %% [markdown]
# ## 4. Dispersion relation, and the integer cycle count
#
# Between the probes at 6 cm and 66 cm there are several cycles of phase, and the harmonics of one
# forcing say nothing about that integer. granchute fixes it from a close pair (here 10 cm apart,
# about one wavelength at 3 Hz: too far to be safe), progressively from probe to probe, from the
# cross-spectral phase of propagating broadband noise, or from a speed guess. When none is safe it
# says so and leaves v_φ null: it never guesses.

# %%
table = dispersion.analyze_recording(rec, harmonics=4)
print([w for w in table.warnings if "cycle count" in w][:2])

# %% [markdown]
# A speed prior good to ±1/(2 × cycles) fixes it: about ±9 % for the 5.5 cycles of the far pair.
# The theory's phase velocity is such a prior (a campaign uses the run at the next lower frequency).

# %%
state = theory.flow_state("glass-beads", 29.0, froude=1.02)
guess = float(theory.dispersion(state, [3.0]).phase_velocity_m_s[0])
table = dispersion.analyze_recording(rec, harmonics=4, speed_guess_m_s=guess)
df = table.to_frame()
fits = df[df["method"] == "fit"][["harmonic", "frequency_hz", "sigma_per_m", "sigma_err_per_m",
                                  "phase_velocity_m_s", "phase_velocity_err_m_s", "cycle_resolution"]]
fits

# %% [markdown]
# ## 5. Against the known answer
#
# The recording carries the theory's σ and v_φ for each harmonic (`truth_json`). The chain's
# error is measured against it, in units of its own reported 1σ uncertainty.

# %%
truth = {t["harmonic"]: t for t in rec.truth()["harmonics"]}
for _, row in fits.iterrows():
    t = truth[int(row["harmonic"])]
    z = (row["sigma_per_m"] - t["sigma_per_m"]) / row["sigma_err_per_m"]
    v = row["phase_velocity_m_s"]
    dv = "unresolved" if v is None or np.isnan(v) else f"{(v / t['phase_velocity_m_s'] - 1) * 100:+.3f} %"
    print(f"harmonic {int(row['harmonic'])} ({row['frequency_hz']:g} Hz): sigma {row['sigma_per_m']:.3f} "
          f"vs {t['sigma_per_m']:.3f} 1/m ({z:+.1f} sigma), v_phi off by {dv}")

# %%
curve = theory.dispersion(state, np.linspace(0.25, 14, 120)).to_frame()
plots.plot_dispersion(fits, curve, title="(glass beads, 29°, F = 1.02)")

# %% [markdown]
# The theory line has a **cutoff** near 8.4 Hz: the depth-averaged viscous term of Gray & Edwards
# (2014) damps short waves. The paper's Saint-Venant model (`model = "inviscid"`) has none.
# `granchute analyze RECORDING.npz --json` runs steps 2–4 on any recording file.
