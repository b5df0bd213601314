"""`granchute report` on a campaign folder: every figure of the issue, as PNG (and PDF), with CSV tables."""

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from data_synth.theory_runs import planted_run
from granchute.campaign import load_campaign, run_campaign
from granchute.report import write_campaign_report

DOC = {
    "base": {"flow": {"material": "glass-beads", "model": "viscous"}, "forcing": {"amplitude_mm": 0.05},
             "probes": {"x_m": [0.06, 0.16, 0.66]}, "record": {"duration_s": 10.0, "fs_hz": 100000, "seed": 1}},
    "sweep": {"theta_deg": [29.0], "froude": [0.85, 0.95, 1.05],
              "frequency_hz": [2.0, 4.0, 6.0, 8.0, 10.0, 12.0]},
}


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("camp") / "o"
    run_campaign(load_campaign(DOC), out, experiment=planted_run, workers=1, progress=False)
    return out


def test_campaign_report_writes_every_figure_and_table(campaign_dir, tmp_path):
    written = write_campaign_report(campaign_dir, tmp_path / "figs", pdf=True)
    names = {p.name for p in written}
    for stem in ("growth_rates_theta29", "neutral_curves_theta29", "stability_diagram", "phase_velocity_vs_froude",
                 "dispersion_theta29_F0.950"):
        assert f"{stem}.png" in names and f"{stem}.pdf" in names, stem
    assert not any("sand" in n for n in names)  # a glass-beads campaign: no sand figure
    assert "theory_stability_diagram.csv" in names and "index.md" in names
    assert not {"runs.csv", "flows.csv", "thresholds.csv"} & names  # the campaign's own tables are named, not copied
    index = (tmp_path / "figs" / "index.md").read_text()
    assert str(campaign_dir / "flows.csv") in index and str(campaign_dir / "runs") in index
    for p in written:
        assert p.stat().st_size > 1000 or p.suffix in (".csv", ".md")
    th = pd.read_csv(campaign_dir / "thresholds.csv")
    assert th["critical_froude"].iloc[0] == pytest.approx(2 / 3, abs=0.02)


def test_report_cli_and_bad_folder(campaign_dir, tmp_path):
    p = subprocess.run([sys.executable, "-m", "granchute", "report", str(campaign_dir), "-o", str(tmp_path / "f")],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert len(list((tmp_path / "f").glob("*.png"))) >= 7
    (tmp_path / "empty").mkdir()
    p = subprocess.run([sys.executable, "-m", "granchute", "report", str(tmp_path / "empty"), "-o",
                        str(tmp_path / "g")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and "no campaign.json" in p.stderr and "Traceback" not in p.stderr


def test_report_of_a_recording_draws_figures_6_7_8(tmp_path):
    from granchute import scene
    from granchute.recording import write_recording

    sc = {"flow": {"material": "glass-beads", "theta_deg": 29.0, "froude": 1.02},
          "forcing": {"frequency_hz": 3.0, "amplitude_mm": 0.01},
          "probes": {"x_m": [0.06, 0.10, 0.66]}, "record": {"duration_s": 3.0, "fs_hz": 100000, "seed": 4}}
    path = write_recording(scene.run_scene(scene.load_scene(sc)), tmp_path / "run.npz")
    p = subprocess.run([sys.executable, "-m", "granchute", "report", str(path), "-o", str(tmp_path / "figs"),
                        "--speed-guess-m-s", "0.33"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    names = {q.name for q in (tmp_path / "figs").iterdir()}
    assert {"run_traces_spectra.png", "run_amplitude_vs_x.png", "run_dispersion.png", "run_dispersion.csv"} <= names
    table = pd.read_csv(tmp_path / "figs" / "run_dispersion.csv")
    fund = table[(table["harmonic"] == 1) & (table["method"] == "fit")].iloc[0]
    assert fund["phase_velocity_m_s"] == pytest.approx(0.326, rel=0.01)


def test_sources_with_the_same_name_get_distinct_labels(tmp_path):
    """Two labs' run.npz, or run.npz beside run.csv, never overwrite each other's figures."""
    from granchute.report import unique_labels

    paths = [tmp_path / "lab-a" / "day1" / "run.npz", tmp_path / "lab-b" / "day1" / "run.npz",
             tmp_path / "lab-a" / "other.npz", tmp_path / "lab-a" / "day1" / "run.csv"]
    labels = unique_labels(paths)
    assert labels == ["lab-a_day1_run_npz", "lab-b_day1_run", "other", "lab-a_day1_run_csv"]
    assert len(set(labels)) == len(labels)
    assert unique_labels([tmp_path / "x" / "run.npz"]) == ["run"]  # the usual case keeps its stem


def test_report_of_two_recordings_with_one_name_keeps_both(tmp_path):
    from data_synth.planted import planted_recording
    from granchute.recording import write_recording
    from granchute.report import write_report

    paths = []
    for lab, seed in (("lab-a", 1), ("lab-b", 2)):
        rec = planted_recording(f0_hz=3.0, sigma_per_m=1.0, phase_velocity_m_s=0.33, duration_s=2.0, seed=seed)
        paths.append(write_recording(rec, tmp_path / lab / "run.npz"))
    written = write_report([paths[0], paths[1], paths[0]], tmp_path / "figs", speed_guess_m_s=0.33)
    names = {p.name for p in written}
    assert {"lab-a_run_dispersion.csv", "lab-b_run_dispersion.csv"} <= names
    a = pd.read_csv(tmp_path / "figs" / "lab-a_run_dispersion.csv")
    b = pd.read_csv(tmp_path / "figs" / "lab-b_run_dispersion.csv")
    assert not a.equals(b)


def test_phase_velocity_figure_draws_one_kinematic_curve_per_angle_when_c0_depends_on_it():
    from granchute import plots, theory
    from granchute.materials import SAND

    F = np.linspace(0.3, 1.0, 5)
    th = pd.DataFrame({"froude": F, "c_plus": theory.gravity_wave_speeds(F, 1.0)[0]})
    for t in (32.0, 36.0):
        th[f"c0 θ = {t:g}°"] = [theory.flow_state(SAND, t, froude=float(f)).coeffs.c0 for f in F]
    assert not np.allclose(th["c0 θ = 32°"], th["c0 θ = 36°"], rtol=1e-3)  # sand: c0 varies with theta
    fig = plots.plot_phase_velocity_vs_froude(F, th["c0 θ = 32°"], theory=th)
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
    assert "c0 (kinematic waves) θ = 32°" in labels and "c0 (kinematic waves) θ = 36°" in labels


def test_traces_say_their_unit_when_la_is_unknown():
    """δh in units of L_a is drawn as it is and labelled so, never as millimetres."""
    import numpy as np

    from granchute import plots

    t = np.arange(1000) / 500.0
    dh = np.vstack([0.03 * np.sin(2 * np.pi * 3 * t), 0.1 * np.sin(2 * np.pi * 3 * t)])
    f = np.linspace(0, 50, 26)
    psd = np.ones((2, 26))
    for unit, label, top in (("L_a", "δh / L_a", 0.1), ("m", "δh [mm]", 100.0)):
        fig = plots.plot_traces_and_spectra(t, dh, [0.1, 0.7], f, psd, forcing_hz=3.0, unit=unit)
        ax = fig.axes[0]
        assert ax.get_ylabel().startswith(label)
        drawn = max(float(np.max(line.get_ydata())) for line in ax.get_lines() if len(line.get_ydata()) > 2)
        assert np.isclose(drawn, top, rtol=1e-3)  # the largest trace value as drawn


# ---------------------------------------------------------------- figure contents, read from the artists
def _legend(ax):
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg else []


def _containers(ax):
    from matplotlib.container import ErrorbarContainer

    return [c for c in ax.containers if isinstance(c, ErrorbarContainer)]


def test_every_threshold_in_a_legend_carries_its_error(campaign_dir):
    from granchute import plots
    from granchute.campaign import RunStore, flows_frame, thresholds_from_flows
    from granchute.threshold import thresholds_frame

    runs = pd.concat(RunStore(campaign_dir).done().values(), ignore_index=True)
    flows = flows_frame(runs)
    th = thresholds_from_flows(flows, runs)[0]
    fig = plots.plot_neutral_curves(flows, th.fits, title="θ = 29°")
    for ax in fig.axes:
        fits = [t for t in _legend(ax) if "threshold" in t]
        assert fits and all("±" in t for t in fits), fits
        assert "θ = 29°" in ax.get_title()
    fig = plots.plot_stability_diagram(thresholds_frame([th]))
    for ax in fig.axes:
        measured = [t for t in _legend(ax) if t.startswith("measured")]
        assert measured and all("±" in t for t in measured)


def test_both_dispersion_panels_name_theta_and_froude_and_nonlinear_points_are_hollow():
    from granchute import plots

    m = pd.DataFrame({"frequency_hz": [1.0, 2.0, 6.0], "sigma_per_m": [2.3, 2.2, 0.8],
                      "sigma_err_per_m": [0.01] * 3, "phase_velocity_m_s": [0.31, 0.30, 0.30],
                      "phase_velocity_err_m_s": [0.001] * 3, "linearity": ["nonlinear", "nonlinear", "linear"]})
    fig = plots.plot_dispersion(m, title="θ = 29°, F = 0.950")
    for ax in fig.axes:
        assert "θ = 29°" in ax.get_title() and "F = 0.950" in ax.get_title()
        bars = _containers(ax)
        filled = [c for c in bars if c[0].get_markerfacecolor() != "none"]
        hollow = [c for c in bars if c[0].get_markerfacecolor() == "none"]
        assert [len(c[0].get_xdata()) for c in filled] == [1] and [len(c[0].get_xdata()) for c in hollow] == [2]
        assert list(hollow[0][0].get_xdata()) == [1.0, 2.0]
    assert "nonlinear" in fig.get_suptitle()
    fig = plots.plot_growth_rates({"F = 0.95": m}, title="θ = 29°")
    assert "θ = 29°" in fig.axes[0].get_title() and "nonlinear" in fig.axes[0].get_title()


def test_rows_below_snr_3_are_left_out_and_counted():
    from granchute import plots

    m = pd.DataFrame({"frequency_hz": [3.0, 6.0, 9.0, 12.0], "sigma_per_m": [2.0, 1.0, -0.5, 4.0],
                      "sigma_err_per_m": [0.1] * 4, "phase_velocity_m_s": [0.33] * 4,
                      "phase_velocity_err_m_s": [0.01] * 4, "snr": [50.0, 10.0, 3.5, 0.8]})
    fig = plots.plot_dispersion(m)
    drawn = [x for c in _containers(fig.axes[0]) for x in c[0].get_xdata()]
    assert drawn == [3.0, 6.0, 9.0]
    assert "1 point with SNR < 3 left out" in fig.get_suptitle()


def test_stability_diagram_draws_hstop_and_hstart(campaign_dir, tmp_path):
    from granchute import plots
    from granchute.materials import GLASS_BEADS
    from granchute.report import _hstart_m

    th = np.linspace(22.0, 32.0, 21)
    hstart = _hstart_m(GLASS_BEADS, th)
    assert np.all(np.isnan(hstart) | (hstart > GLASS_BEADS.hstop_m(th)))
    ok = ~np.isnan(hstart)
    t3 = np.tan(np.radians(GLASS_BEADS.delta3_deg))
    t21 = np.tan(np.radians(GLASS_BEADS.delta2_deg)) - np.tan(np.radians(GLASS_BEADS.delta1_deg))
    mu = t3 + t21 * np.exp(-hstart[ok] / GLASS_BEADS.L_m)  # mu_start(h_start) = tan theta
    assert mu == pytest.approx(np.tan(np.radians(th[ok])), rel=1e-12)
    dep = {"h_stop(θ)": pd.DataFrame({"theta_deg": th, "h_m": GLASS_BEADS.hstop_m(th)})}
    fig = plots.plot_stability_diagram(pd.DataFrame(), deposits=dep)
    line = next(ln for ln in fig.axes[0].get_lines() if ln.get_label() == "h_stop(θ)")
    assert np.allclose(line.get_ydata(), GLASS_BEADS.hstop_m(th) * 1e3)
    written = write_campaign_report(campaign_dir, tmp_path / "f")
    assert any(p.name == "stability_diagram.png" for p in written)


def test_phase_velocity_figure_has_error_bars_and_names_its_frequencies():
    from granchute import plots

    fig = plots.plot_phase_velocity_vs_froude([0.9, 1.0], [2.1, 2.0], err=[0.01, 0.02],
                                              title="v_φ averaged (weighted) over f = 1-12 Hz")
    ax = fig.axes[0]
    bars = _containers(ax)
    assert bars and bars[0].has_yerr
    seg = bars[0][2][0].get_segments()
    assert [s[1][1] - s[0][1] for s in seg] == pytest.approx([0.02, 0.04])
    assert "f = 1-12 Hz" in ax.get_title()


def test_amplitude_vs_x_draws_error_bars_the_noise_floor_and_no_growth_line_through_noise():
    from granchute import plots

    x = np.array([0.06, 0.16, 0.66])
    A = np.array([[1e-5, 1e-7], [1.2e-5, 1e-7], [2e-5, 1e-7]])
    E = np.full_like(A, 1e-7)
    fig = plots.plot_amplitude_vs_x(x, A, frequency_hz=[3.0, 6.0], sigma_per_m=[1.0, 1.0], amplitude_err_m=E)
    ax = fig.axes[0]
    bars = _containers(ax)
    assert len(bars) == 2 and all(c.has_yerr for c in bars)
    floors = [ln for ln in ax.get_lines() if ln.get_linestyle() == ":"]
    assert len(floors) == 2 and np.allclose(floors[0].get_ydata(), 3 * 1e-7 * 1e3)
    growth = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-" and len(ln.get_xdata()) > 3]
    assert len(growth) == 1  # the 6 Hz harmonic is noise (SNR 1): no growth line through it
    assert "noise floor" in ax.get_title()


def test_spectrum_axis_reaches_the_lamp_flicker_the_traces_show():
    from granchute import plots

    fs = 1000.0
    t = np.arange(4000) / fs
    dh = np.vstack([1e-5 * np.sin(2 * np.pi * 3 * t) + 5e-5 * np.sin(2 * np.pi * 100 * t)] * 2)
    f = np.fft.rfftfreq(t.size, 1 / fs)
    psd = np.abs(np.fft.rfft(dh, axis=1)) ** 2
    fig = plots.plot_traces_and_spectra(t, dh, [0.1, 0.7], f, psd, forcing_hz=3.0, title="θ = 29°, F = 1.02")
    assert fig.axes[1].get_xlim()[1] >= 100.0
    assert all("θ = 29°" in ax.get_title() for ax in fig.axes)
    quiet = plots.plot_traces_and_spectra(t, dh[:, :] * 0 + 1e-5 * np.sin(2 * np.pi * 3 * t), [0.1, 0.7], f,
                                          np.abs(np.fft.rfft(1e-5 * np.sin(2 * np.pi * 3 * t))) ** 2 * np.ones((2, 1)),
                                          forcing_hz=3.0)
    assert quiet.axes[1].get_xlim()[1] == pytest.approx(18.0)  # six harmonics when nothing else is there


def test_sand_campaign_report_draws_sigma_max_for_its_own_material(tmp_path):
    from granchute.campaign import load_campaign, run_campaign

    doc = {"base": {"flow": {"material": "sand", "model": "viscous"}, "forcing": {"amplitude_mm": 0.05},
                    "probes": {"x_m": [0.06, 0.16, 0.66]}, "record": {"duration_s": 10.0, "fs_hz": 100000, "seed": 1}},
           "sweep": {"theta_deg": [34.0], "froude": [0.6, 0.8, 1.0], "frequency_hz": [2.0, 4.0, 8.0, 12.0, 16.0]}}
    run_campaign(load_campaign(doc), tmp_path / "o", experiment=planted_run, workers=1, progress=False)
    names = {p.name for p in write_campaign_report(tmp_path / "o", tmp_path / "f")}
    assert "sigma_max_sand.png" in names
