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
# $I = I_0 e^{-h/L_a}$ ($L_a$, the attenuation length, is about 7 bead diameters), at 100 kHz.
# From the thickness deformation $\delta h = -L_a(\ln I - \langle \ln I \rangle)$ at two probes
# a distance $x_2 - x_1$ apart they get the spatial growth rate $\sigma(f)$ and the phase velocity
# $v_\varphi(f)$ of the forced wave (their §3.3), from the amplitudes $a$ and phases $\varphi$ of the
# wave at the forcing frequency $f$:
#
# $$\sigma = \frac{\ln(a_2/a_1)}{x_2 - x_1}, \qquad v_\varphi = \frac{2\pi f (x_2 - x_1)}{\varphi_2 - \varphi_1}.$$
#
# This tutorial runs one **virtual experiment** (glass beads, 29°, Froude number
# $F = u/\sqrt{g h\cos\theta} = 1.02$, forced at 3 Hz), takes its recording through granchute's
# analysis exactly as a lab recording would go, and only then compares the result with the
# theory and with the answer the virtual chute knows. It runs in a few seconds.

# %%
import numpy as np

from granchute import dispersion, plots, scene, signal, theory

# %% [markdown]
# ## 1. The scene: what the virtual chute simulates
#
# A scene is the TOML file of `granchute simulate`; here a dict. Three probes: two close together
# near the nozzle (6 and 10 cm) and one far downstream (66 cm), where the wave has grown. The plan
# says how the flow is computed and why: while the forced wave is small (linear), each frequency
# simply grows and travels as the theory's dispersion relation says, which is exact and much
# faster than solving the flow equations step by step.

# %%
SCENE = {
    "flow": {"material": "glass-beads", "theta_deg": 29.0, "froude": 1.02, "model": "viscous"},
    "forcing": {"frequency_hz": 3.0, "amplitude_mm": 0.01, "waveform": "air-jet", "noise_mm": 0.003},
    "probes": {"x_m": [0.06, 0.10, 0.66]},
    "record": {"duration_s": 8.0, "fs_hz": 100000, "seed": 1},
}
plan = scene.plan(scene.load_scene(SCENE))
print(plan.path, "--", plan.reason)

# %%
rec = scene.run_scene(plan)
print(rec.intensity.shape, rec.intensity.dtype, f"{rec.fs_hz:g} Hz, probes at {rec.probe_x_m} m")

# %% [markdown]
# ## 2. Detector counts to thickness deformation
#
# The detector's dark offset (its output with no light) is removed, the counts are averaged over
# short blocks of samples (fewer logarithms to take, and a smaller bias of the log of a noisy
# number; the slight smoothing this causes at the forcing frequency is corrected later), and the
# log gives $\delta h$. It does not depend on the lamp's $I_0$ or on the detector's gain.

# %%
dh = signal.recording_to_dh(rec)
print(f"dh at {dh.fs_hz:g} Hz (blocks of {dh.block} samples), rms = {np.std(dh.dh, axis=1) * 1e3} mm")

# %% [markdown]
# The traces and their spectra. The forced wave is the line at 3 Hz and its harmonics (the air
# jet blows but does not suck, so its forcing is far from a sine); it grows from the near probes to
# the far one. The fast ripple on the traces is the lamp's flicker at 100 Hz (twice the mains
# frequency): a line far from the harmonics, so the spectrum's axis is extended to show it. The
# harmonic fit below looks only at multiples of 3 Hz and does not see it.

# %%
spec = signal.averaged_spectrum_for_report(rec)
fig = plots.plot_traces_and_spectra(spec.t_s, spec.dh, spec.x_m, spec.frequency_hz, spec.psd,
                                    forcing_hz=rec.forcing_hz, unit=spec.unit)
fig.axes[1].set_xlim(0, 120)
fig.axes[1].annotate("lamp flicker", (100, spec.psd[0][np.argmin(abs(spec.frequency_hz - 100))]),
                     xytext=(55, 1e-10), arrowprops={"arrowstyle": "->"}, fontsize=8)
fig

# %% [markdown]
# ## 3. Harmonics at the forcing frequency
#
# Each probe's amplitude and phase at 3, 6, 9 and 12 Hz come from a least-squares fit of sines
# at those known frequencies: unbiased for any record length, and as precise as the noise allows.

# %%
h = signal.extract_harmonics(dh, f0_hz=rec.forcing_hz, harmonics=4)
for p, x in enumerate(rec.probe_x_m):
    amps = ", ".join(f"{a * 1e3:.4f}" for a in h.amplitude[p])
    print(f"x = {x:.2f} m: amplitudes [mm] {amps}")

# %% [markdown]
# ## 4. Dispersion relation, and the whole number of cycles
#
# The phases are measured modulo one cycle, and between 6 cm and 66 cm the 3 Hz wave travels
# about five and a half wavelengths: the whole number of cycles $n$ in $\varphi_2 - \varphi_1$ is not in
# the harmonics. Here it comes from the data. The two near probes are 4 cm apart, about a third
# of a wavelength at 3 Hz, so their phase difference is less than one cycle ($n = 0$: the
# *close pair*); that pair's wavenumber then predicts the phase at 66 cm well enough to fix $n$
# there (*progressive*), and each harmonic likewise. Each row says how (`cycle_resolution`).
# When no way is safe, granchute leaves $v_\varphi$ empty (NaN) and says why: it never guesses.

# %%
table = dispersion.analyze_recording(rec, harmonics=4)
df = table.to_frame()
fits = df[df["method"] == "fit"][["harmonic", "frequency_hz", "sigma_per_m", "sigma_err_per_m",
                                  "phase_velocity_m_s", "phase_velocity_err_m_s", "cycle_resolution"]]
print(*[w for w in table.warnings if "cycle" in w], sep="\n")
fits

# %% [markdown]
# The amplitudes against distance on a log scale (the paper's figure 7): a straight line is a wave
# growing (or decaying) as $e^{\sigma x}$, and its slope is $\sigma$.

# %%
plots.plot_amplitude_vs_x(**table.probes_frame())

# %% [markdown]
# ## 5. Against the theory, and against the known answer
#
# Nothing above used the theory. Now the viscous theory's $\sigma(f)$ and $v_\varphi(f)$ for this
# flow:

# %%
state = theory.flow_state("glass-beads", 29.0, froude=1.02)
curve = theory.dispersion(state, np.linspace(0.25, 14, 120)).to_frame()
plots.plot_dispersion(fits, curve, title="(glass beads, 29°, F = 1.02)")

# %% [markdown]
# The virtual recording also carries the answer it was made with (`truth_json`). The chain's
# error, in units of its own reported 1σ uncertainty:

# %%
truth = {t["harmonic"]: t for t in rec.truth()["harmonics"]}
for _, row in fits.iterrows():
    t = truth[int(row["harmonic"])]
    z = (row["sigma_per_m"] - t["sigma_per_m"]) / row["sigma_err_per_m"]
    v = row["phase_velocity_m_s"]
    dv = "unresolved" if v is None or np.isnan(v) else f"{(v / t['phase_velocity_m_s'] - 1) * 100:+.3f} %"
    print(f"harmonic {int(row['harmonic'])} ({row['frequency_hz']:g} Hz): sigma {row['sigma_per_m']:.3f} "
          f"vs {t['sigma_per_m']:.3f} 1/m ({z:+.1f} sigma), v_phi off by {dv}")

# %% [markdown]
# The theory line has a **cutoff** near 8.4 Hz, where σ crosses zero: shorter waves decay. It comes
# from the viscous term of the depth-averaged equations (Gray & Edwards 2014); the paper's
# Saint-Venant model without it (`model = "inviscid"`) has no cutoff. `granchute analyze
# RECORDING.npz --json` runs steps 2–4 on any recording file.
