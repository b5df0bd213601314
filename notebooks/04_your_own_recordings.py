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
# # Your own recordings
#
# This tutorial takes a lab's own files through granchute, in the order of a lab's day
# (Forterre & Pouliquen 2003, §3):
#
# 1. **once per bench**: the dark level (a recording with the lamp off) and the calibration of the
#    light attenuation length $L_a$ from uniform layers of known thickness (the paper's figure 4);
#    both go into a *lab profile*, a small TOML file that names the channels and positions, so
#    that the daily command needs no flags;
# 2. **every run**: one recording per forcing frequency on one flow, analysed into the growth
#    rate $\sigma(f)$ and phase velocity $v_\varphi(f)$ (the paper's figure 8);
# 3. the comparison with the theory, done last, so that nothing measured depends on it.
#
# Your files are not here, so the notebook first writes **stand-in files**: what a two-probe bench
# with a 16-bit DAQ card would save from MATLAB, with a growth rate and a phase velocity we
# planted and can check at the end. The last cell is the one you edit with your own paths.
# It runs in about half a minute.

# %%
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import scipy.io
import scipy.stats

from granchute import dispersion, plots, signal, theory
from granchute.calibration import load_calibration, mean_light_of_file
from granchute.recording import InputMapping, load_lab_profile, read_mapped

DATA = Path(tempfile.mkdtemp(prefix="granchute-lab-"))


def granchute_cli(*args):
    """Run a `granchute` command, as in a terminal, and return what it printed."""
    done = subprocess.run([sys.executable, "-m", "granchute", *map(str, args)], capture_output=True, text=True,
                          check=False)
    if done.returncode != 0:
        raise RuntimeError(done.stderr)
    return done.stdout


# %% [markdown]
# ## 0. The stand-in bench (skip this part with your own files)
#
# Two photodetectors under the plate, 10 cm and 50 cm downstream of the air-jet nozzle, read by a
# DAQ card on ±10 V that MATLAB saves as `data` (one column per channel, in volts) and `Fs` (the
# sampling rate). The light through a layer of thickness $h$ follows Beer–Lambert,
# $I = I_0 e^{-h/L_a}$; the detector adds its dark offset (its output with no light) and noise,
# and the lamp flickers at 100 Hz (twice the mains frequency).
#
# The "nature" of the stand-in: a flow of glass beads at 29° whose forced waves grow and travel as
# the viscous theory says at h = 2.99 mm. Your flow will not follow any theory exactly; here it
# lets us check the analysis against known numbers.

# %%
rng = np.random.default_rng(2024)
FS_HZ = 20_000.0                  # the card's sampling rate
X_M = np.array([0.10, 0.50])      # probe positions downstream of the nozzle [m]
LA_M = 3.62e-3                    # this bench's attenuation length [m]: what the calibration must find
I0_V = np.array([4.2, 3.6])       # each detector's output on a bare plate, above dark [V]
DARK_V = np.array([0.081, 0.064])  # each detector's output with the lamp off [V]
NATURE = theory.flow_state("glass-beads", 29.0, froude=1.02)   # the planted flow: h = 2.99 mm


def daq(h_m, lamp=True):
    """Thickness at the probes (2, n) [m] -> what the card writes: (n, 2) volts."""
    t = np.arange(h_m.shape[1]) / FS_HZ
    flicker = 1 + 2e-3 * np.cos(2 * np.pi * 100 * t)                  # lamp flicker
    light = I0_V[:, None] * np.exp(-h_m / LA_M) * flicker if lamp else 0.0
    volts = DARK_V[:, None] + light + 1.5e-3 * rng.standard_normal(h_m.shape)   # + detector noise
    lsb = 20.0 / 2**16                                                 # 16 bits on ±10 V
    return (np.round(volts / lsb) * lsb).T


def save(name, h_m, lamp=True):
    scipy.io.savemat(DATA / name, {"data": daq(h_m, lamp), "Fs": FS_HZ})
    return DATA / name


def forced_layer(f_hz, duration_s, amplitude_m=(6e-5, 1.5e-5)):
    """h at the probes: harmonics k f of the forcing, growing as exp(sigma x), travelling at v_phi."""
    t = np.arange(round(duration_s * FS_HZ)) / FS_HZ
    planted = theory.dispersion(NATURE, f_hz * np.arange(1, len(amplitude_m) + 1))
    h = np.full((2, t.size), NATURE.h_m)
    for k, a in enumerate(amplitude_m):
        s, v, phase = planted.sigma_per_m[k], planted.phase_velocity_m_s[k], rng.uniform(0, 2 * np.pi)
        h += a * np.exp(s * X_M[:, None]) * np.cos(2 * np.pi * (k + 1) * f_hz * (t - X_M[:, None] / v) + phase)
    return h


dark_file = save("lamp_off.mat", np.zeros((2, 20_000)), lamp=False)
LAYERS_MM = [1.5, 2.5, 3.5, 4.5, 6.0]      # nominal; each layer is really off by ~0.02 mm
layer_files = [save(f"layer_{h:g}mm.mat", np.full((2, 20_000), h * 1e-3 + rng.normal(0, 2e-5)))
               for h in LAYERS_MM]
FREQS_HZ = [0.5, 1.0, 2.0, 3.0, 4.5, 6.0, 7.5]
run_files = {f: save(f"run_{f:g}Hz.mat", forced_layer(f, duration_s=max(6.0, 4 / f))) for f in FREQS_HZ}
print(f"wrote {len(list(DATA.iterdir()))} files in {DATA}")

# %% [markdown]
# ## 1. Once per bench: the lab profile, the dark level and $L_a$
#
# The profile says where the probes are in the file (`variable`), where they are on the chute
# (`probe_x_m`, upstream first), the card's range (samples at its limits are clipped and get
# masked), and the lamp-off file: its mean per channel is the dark level subtracted from every
# recording before the logarithm. Without it, $\ln I$ keeps the detector offset and the measured
# amplitudes, hence $\sigma$, are biased.

# %%
profile_path = DATA / "bench.toml"
profile_path.write_text(f"""\
variable = "data"               # the MATLAB variable holding the samples
probe_x_m = [{X_M[0]}, {X_M[1]}]        # downstream of the nozzle [m], upstream first
adc_range_v = [-10.0, 10.0]     # the card's input range [V]
dark_file = "lamp_off.mat"      # lamp-off recording, relative to this file
material = "glass-beads"
theta_deg = 29.0
""")
print(granchute_cli("calibrate", *layer_files, "--thickness-mm", ",".join(map(str, LAYERS_MM)),
                    "--lab", profile_path, "-o", DATA / "calibration.toml"))

# %% [markdown]
# The calibration fits $I = I_0 e^{-h/L_a}$ to each probe's mean light through each layer. A
# straight line on a log scale is the check that Beer–Lambert holds on your bench (a curve would
# mean stray light, or a dark level that is off).

# %%
cal = load_calibration(DATA / "calibration.toml")
bench = load_lab_profile(profile_path)
light = np.array([mean_light_of_file(p, flags=InputMapping(), profile=bench)[0] for p in layer_files])
fig, ax = plt.subplots(figsize=(5.5, 3.6), layout="constrained")
hs = np.linspace(0, 6.5, 50)
for p, probe in enumerate(cal.probes):
    ax.semilogy(LAYERS_MM, light[:, p], "o", label=f"probe {p} (x = {X_M[p]:.2f} m)")
    ax.semilogy(hs, probe.i0 * np.exp(-hs * 1e-3 / probe.la_m), "-", lw=0.8, color=f"C{p}",
                label=f"fit: L_a = {probe.la_m * 1e3:.3f} ± {probe.la_err_m * 1e3:.3f} mm")
ax.set(xlabel="layer thickness h [mm]", ylabel="mean light above dark [V]",
       title="calibration (paper figure 4)")
ax.legend(fontsize=8)
print(f"common L_a = {cal.la_m * 1e3:.3f} ± {cal.la_err_m * 1e3:.3f} mm")

# %% [markdown]
# Add the calibration to the profile: from now on $L_a$ comes from it, and each probe's mean
# layer thickness is measured from its mean light.

# %%
with profile_path.open("a") as f:
    f.write('calibration = "calibration.toml"\n')
print(profile_path.read_text())

# %% [markdown]
# ## 2. One run: look at the traces first
#
# `granchute analyze run.mat --lab bench.toml` is the daily command. Before trusting numbers,
# look at a trace: the thickness deformation $\delta h = -L_a \ln(I/\langle I\rangle)$ at both
# probes and their power spectra. The forced wave is the line at the forcing frequency and its
# harmonics; the lamp's 100 Hz flicker appears as a line too, far from them, and the harmonic
# fit at the forcing frequency does not see it.

# %%
rec3 = read_mapped(run_files[3.0], InputMapping(forcing_hz=3.0, la_m=cal.la_m), bench)
spec = signal.averaged_spectrum_for_report(rec3)
plots.plot_traces_and_spectra(spec.t_s, spec.dh, spec.x_m, spec.frequency_hz, spec.psd,
                              forcing_hz=3.0, unit=spec.unit)

# %% [markdown]
# ## 3. The whole frequency sweep, with the cycle count from the data
#
# The phase delay between the probes, $\Delta\varphi = 2\pi f \Delta x / v_\varphi$, is measured
# only modulo one cycle, and the wave can travel several wavelengths between them: the whole number
# of cycles $n$ must come from somewhere. Taking it from the theory would make the comparison
# with the theory circular. We take it from the data, as the paper's experiment can:
#
# - at the lowest frequency, 0.5 Hz, the wavelength (about 75 cm) is longer than the 40 cm between
#   the probes, so $0 < \Delta\varphi < 2\pi$: $n = 0$ (the *close-pair premise*, checked below);
# - each higher frequency takes as its speed guess the phase velocity just measured one frequency
#   lower. A guess good to $\pm 1/(2n)$ fixes $n$: ±20 % at 2.4 cycles, ±5 % at 9 cycles, while
#   $v_\varphi$ changes by a few % from one frequency to the next. We tell the analysis that the
#   guess is good to 5 % (`speed_guess_rel_err=0.05`); it refuses a count the guess cannot fix, and
#   a guess the data contradict. (`granchute analyze run-*.mat --same-flow` chains the same way.)
#
# Each row says how its cycle count was fixed (`cycle_resolution`).

# %%
def analyze_sweep(files, bench, la_m, harmonics=2):
    """The dispersion table of one flow's runs {f: file}, the cycle count chained from low to high f."""
    rows, v_prev = [], None
    for i, (f_hz, path) in enumerate(sorted(files.items())):
        rec = read_mapped(path, InputMapping(forcing_hz=f_hz, la_m=la_m), bench)
        if i == 0:   # the lowest frequency: the probes are less than a wavelength apart
            dh = signal.recording_to_dh(rec)
            h = signal.extract_harmonics(dh, f0_hz=f_hz, harmonics=harmonics)
            table = dispersion.dispersion_from_probes(h, rec.probe_x_m, dh=dh, close_pair_premise=True)
        else:
            # the guess is good to the few % v_phi changes between neighbouring frequencies: say so
            table = dispersion.analyze_recording(rec, harmonics=harmonics, speed_guess_m_s=v_prev,
                                                 speed_guess_rel_err=0.05)
        df = table.to_frame().assign(run_hz=f_hz)
        rows.append(df)
        fundamental = df[(df["harmonic"] == 1) & (df["method"] == "pair")].iloc[0]
        if pd.isna(fundamental["phase_velocity_m_s"]):   # not fixed: say so, keep the last guess
            print(f"{f_hz:4g} Hz: cycle count not fixed by a guess good to 5 % (v_phi null)")
            continue
        v_prev = fundamental["phase_velocity_m_s"]
        print(f"{f_hz:4g} Hz: {fundamental['cycles']} cycles between the probes "
              f"({fundamental['cycle_resolution']}, margin {fundamental['cycle_margin']:.2f})")
    return pd.concat(rows, ignore_index=True)


sweep = analyze_sweep(run_files, bench, cal.la_m)

# %% [markdown]
# The dispersion table: one row per run and harmonic. With two probes the "pair" row is the
# measurement; $\sigma = \ln(a_2/a_1)/\Delta x$ and $v_\varphi = 2\pi f\Delta x/\Delta\varphi$ with
# 1σ errors from the noise around each harmonic.

# %%
cols = ["run_hz", "harmonic", "frequency_hz", "sigma_per_m", "sigma_err_per_m", "phase_velocity_m_s",
        "phase_velocity_err_m_s", "cycle_resolution"]
measured = sweep[sweep["method"] == "pair"][cols].sort_values("frequency_hz").reset_index(drop=True)
measured

# %% [markdown]
# ## 4. The comparison with the theory, last
#
# The theory needs the flow's thickness. The calibration gives it from each probe's mean light,
# $h = L_a \ln(I_0/\langle I\rangle)$; `granchute analyze --json` reports it per probe.

# %%
doc = json.loads(granchute_cli("analyze", run_files[3.0], "--lab", profile_path, "--forcing-hz", 3, "--json"))
h_probes = [(p["mean_thickness_m"], p["mean_thickness_err_m"]) for p in doc["probes"]]
h_m = float(np.mean([h for h, _ in h_probes]))
print("mean thickness: " + ", ".join(f"{h * 1e3:.3f} ± {e * 1e3:.3f} mm" for h, e in h_probes))
flow = theory.flow_state("glass-beads", 29.0, h_m=h_m)
print(f"theory at h = {h_m * 1e3:.3f} mm: F = {flow.froude:.3f}, cutoff {theory.cutoff_frequency_hz(flow):.2f} Hz")

# %%
fs = np.linspace(0.25, 16, 120)
h_err = float(np.hypot(*[e for _, e in h_probes]) / 2)
curves = {f"viscous theory, h = {hh * 1e3:.3f} mm": theory.dispersion(
    theory.flow_state("glass-beads", 29.0, h_m=hh), fs).to_frame() for hh in (h_m - h_err, h_m + h_err)}
plots.plot_dispersion(measured.assign(label=measured["harmonic"].map({1: "fundamental", 2: "2nd harmonic"})),
                      curves, title="(glass beads, 29°, stand-in bench)")

# %% [markdown]
# The two lines are the theory at the measured thickness ± its 1σ error: the comparison's own
# uncertainty. Where the points and the lines part, your flow departs from the model (or the model's
# parameters, $h_{stop}(\theta)$ and β, from your beads'). Noise-dominated harmonics (an amplitude
# below 3 times its noise, flagged in the table's warnings) are the points with the large bars.
#
# **Check against the planted answer** (only the stand-in has one), in units of each point's own
# error bar. With 28 numbers (σ and $v_\varphi$ at 14 frequencies), honest 1σ errors put one of them beyond
# 3.6 errors in only 1 % of
# stand-ins: that is the bound asserted. Where the cycle count rests on the speed guess alone (no
# second estimate from the data confirms it), $v_\varphi$'s error includes the guess's own 5 %: those
# rows sit at a small fraction of their error. Where even the guess cannot fix the count (9 Hz and
# up, where 5 % is half a cycle or more), $v_\varphi$ is null with a warning: a closer probe pair, or
# natural noise in a longer record, would fix it from the data.

# %%
planted = theory.dispersion(NATURE, measured["frequency_hz"].to_numpy())
z_sigma = (measured["sigma_per_m"] - planted.sigma_per_m) / measured["sigma_err_per_m"]
z_v = (measured["phase_velocity_m_s"] - planted.phase_velocity_m_s) / measured["phase_velocity_err_m_s"]
print(pd.DataFrame({"f [Hz]": measured["frequency_hz"], "sigma off [errors]": z_sigma.round(2),
                    "v_phi off [errors]": z_v.round(2)}).to_string(index=False))
bound = scipy.stats.norm.isf(0.01 / (2 * 2 * len(measured)))   # 1 % family-wise, two-sided, σ and v_φ
print(f"bound: {bound:.2f} errors")
resolved = z_v.notna()   # v_phi is null where the guess could not fix the cycle count (say why: warnings)
print(f"v_phi resolved in {int(resolved.sum())} of {len(z_v)} rows")
assert np.all(np.abs(z_sigma) < bound) and np.all(np.abs(z_v[resolved]) < bound), "the chain missed the planted answer"
assert abs(cal.la_m / LA_M - 1) < 3 * cal.la_err_m / LA_M, "the calibration missed the planted L_a"

# %% [markdown]
# ## 5. Your turn
#
# Edit the paths and values below and run the cell. The channels of a TDMS file are named with
# `channels = ["Dev1/ai0", "Dev1/ai1"]` instead of `variable` (reading TDMS needs
# `pip install 'granchute[io]'`); a CSV file names its columns the same way. `docs/formats.md`
# lists every key; `docs/cli.md` the same steps as terminal commands.

# %%
MY_PROFILE = None            # e.g. Path("~/bench/bench.toml").expanduser(), written as in step 1
MY_RUNS = {}                 # e.g. {1.0: Path("~/runs/f1.tdms").expanduser(), 2.0: ...}: forcing [Hz] -> file

if MY_PROFILE is not None and MY_RUNS:
    my_bench = load_lab_profile(MY_PROFILE)
    my_cal = load_calibration(Path(MY_PROFILE).parent / my_bench.calibration)
    my_table = analyze_sweep(MY_RUNS, my_bench, my_cal.la_m)
    from IPython.display import display

    display(my_table[my_table["method"] == "pair"][cols])
