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
                 "sigma_max_sand", "dispersion_theta29_F0.950"):
        assert f"{stem}.png" in names and f"{stem}.pdf" in names, stem
    for table in ("runs.csv", "flows.csv", "thresholds.csv", "theory_stability_diagram.csv"):
        assert table in names
    for p in written:
        assert p.stat().st_size > 1000 or p.suffix == ".csv"
    th = pd.read_csv(tmp_path / "figs" / "thresholds.csv")
    assert th["critical_froude"].iloc[0] == pytest.approx(2 / 3, abs=0.02)


def test_report_cli_and_bad_folder(campaign_dir, tmp_path):
    p = subprocess.run([sys.executable, "-m", "granchute", "report", str(campaign_dir), "-o", str(tmp_path / "f")],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert len(list((tmp_path / "f").glob("*.png"))) >= 8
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
