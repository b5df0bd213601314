"""``granchute report``: the figures and tables of a campaign or of analysed recordings.

For a campaign OUTDIR it draws the paper's figures 8/16 (sigma and v_phi per flow, with theory),
11 (sigma(f) for several F), 12 and 14 (neutral curves with their fits), 15 (stability diagrams
against theory), 17 (v_phi/u0 against F with c+), and the theory's sigma_max(F) for sand (eq. 6.3).
For recordings it draws figures 6 (traces and spectra at two probes), 7 (amplitude against x) and
8 (dispersion relation). PNG by default, PDF too when asked, with the CSV tables beside them.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from granchute._fileio import atomic_path
from granchute.errors import CampaignError

__all__ = ["unique_labels", "write_campaign_report", "write_report"]

log = logging.getLogger("granchute.report")


def _write_csv(df: pd.DataFrame, path: Path) -> Path:
    with atomic_path(path) as tmp:
        df.to_csv(tmp, index=False)
    return path


def unique_labels(paths: Sequence[str | Path]) -> list[str]:
    """Distinct file-name labels for report sources, so that no source's figures overwrite another's.

    Each label is the source's stem, lengthened by as many parent folders as it takes to tell it apart
    from every other source (``a/run.npz``, ``b/run.npz`` -> ``a_run``, ``b_run``); sources that differ
    only by extension keep it (``run_npz``, ``run_csv``).

    Parameters
    ----------
    paths : sequence of str or Path
        Distinct sources (the same file given twice is the caller's to drop).

    Returns
    -------
    list of str
        One label per path, in order.
    """
    full = [Path(p).resolve() for p in paths]
    keys = [(*f.parent.parts[1:], f.stem) for f in full]
    labels: list[str] = []
    for i, key in enumerate(keys):
        others = [k for j, k in enumerate(keys) if j != i and k != key]
        depth = 1
        while depth < len(key) and any(k[-depth:] == key[-depth:] for k in others):
            depth += 1
        label = "_".join(key[-depth:])
        if any(k == key for j, k in enumerate(keys) if j != i):  # same folder and stem: the extension differs
            label += "_" + full[i].suffix.lstrip(".")
        labels.append(label)
    return labels


def write_campaign_report(outdir: str | Path, figdir: str | Path, *, pdf: bool = False) -> list[Path]:
    """Figures and tables of a finished campaign in ``outdir``, written to ``figdir``.

    Returns the paths written.
    """
    from granchute import plots, theory
    from granchute.campaign import RunStore, flows_frame, fundamental_rows, thresholds_from_flows
    from granchute.materials import get_material
    from granchute.threshold import thresholds_frame

    out, figs = Path(outdir), Path(figdir)
    spec_path = out / "campaign.json"
    if not spec_path.exists():
        raise CampaignError(f"{out}: no campaign.json; give a folder written by `granchute campaign -o`")
    spec = json.loads(spec_path.read_text())
    runs_map = RunStore(out).done()
    if not runs_map:
        raise CampaignError(f"{out}: no finished runs; run or resume the campaign first")
    runs = pd.concat([runs_map[i] for i in sorted(runs_map)], ignore_index=True)
    flows = flows_frame(runs)
    thresholds = thresholds_from_flows(flows, runs)
    flow_base = spec["base"].get("flow", {})
    mat = get_material(flow_base.get("material", "glass-beads"))
    alpha = float(flow_base.get("alpha", 1.0))
    model = flow_base.get("model", "viscous")
    written: list[Path] = []
    figs.mkdir(parents=True, exist_ok=True)
    fund = fundamental_rows(runs)
    fgrid = np.linspace(0.25, max(float(fund["frequency_hz"].max()) * 1.1, 1.0), 120)  # the forcing range

    for th in thresholds:
        tag = f"theta{th.theta_deg:g}"
        fl = flows[flows["theta_deg"] == th.theta_deg]
        curves: dict[str, pd.DataFrame] = {}
        theo: dict[str, pd.DataFrame] = {}
        for _, row in fl.iterrows():
            lab = f"F = {row['froude']:.3f}"
            sel = fund[(fund["theta_deg"] == th.theta_deg) & np.isclose(fund["froude"], row["froude"])]
            curves[lab] = sel.sort_values("frequency_hz")
            st = theory.flow_state(mat, th.theta_deg, froude=float(row["froude"]), alpha=alpha, model=model)
            theo[lab] = theory.dispersion(st, fgrid).to_frame()
            fig = plots.plot_dispersion(curves[lab], theo[lab], title=f"θ = {th.theta_deg:g}°, {lab}")
            written += plots.save_figure(fig, figs / f"dispersion_{tag}_F{row['froude']:.3f}", pdf=pdf)
        written += plots.save_figure(plots.plot_growth_rates(curves, theo), figs / f"growth_rates_{tag}", pdf=pdf)
        hc = theory.critical_thickness_m(mat, th.theta_deg, alpha=alpha) or float(fl["h_m"].min()) * 0.5
        h_lo = max(hc, float(mat.min_flowing_thickness_m(th.theta_deg))) * (1 + 1e-9)
        hs = h_lo + (float(fl["h_m"].max()) * 1.1 - h_lo) * np.linspace(0, 1, 80) ** 2
        nc = theory.neutral_curve(mat, th.theta_deg, hs, alpha=alpha).to_frame()
        written += plots.save_figure(plots.plot_neutral_curves(fl, th.fits, nc), figs / f"neutral_curves_{tag}",
                                     pdf=pdf)
        written.append(_write_csv(nc, figs / f"theory_neutral_curve_{tag}.csv"))

    measured = thresholds_frame(thresholds)
    lo, hi = mat.delta1_deg + 1.0, mat.delta2_deg - 0.3
    thetas = np.linspace(lo, hi, 60)
    diag = {f"theory α = {name}": theory.stability_diagram(mat, thetas, alpha=a)
            for name, a in (("1", 1.0), ("5/4", 1.25), ("4/3", 4 / 3))}
    written += plots.save_figure(plots.plot_stability_diagram(measured, diag), figs / "stability_diagram", pdf=pdf)
    written.append(_write_csv(diag["theory α = 1"], figs / "theory_stability_diagram.csv"))

    per_flow = (fund.groupby(["theta_deg", "froude"], as_index=False)
                .agg(phase_velocity_m_s=("phase_velocity_m_s", "median"), velocity_m_s=("velocity_m_s", "first")))
    Fg = np.linspace(max(0.2, float(per_flow["froude"].min()) * 0.8), float(per_flow["froude"].max()) * 1.2, 60)
    speeds = pd.DataFrame({"froude": Fg, "c_plus": theory.gravity_wave_speeds(Fg, alpha)[0]})
    c0 = {t: np.array([theory.flow_state(mat, t, froude=float(F), alpha=alpha).coeffs.c0 for F in Fg])
          for t in sorted(per_flow["theta_deg"].unique())}
    first = next(iter(c0.values()))
    if all(np.allclose(v, first, rtol=1e-9) for v in c0.values()):  # beads: c0 depends on neither F nor theta
        speeds["c0"] = first
    else:  # sand (gamma > 0): one kinematic-wave curve per angle
        for t, v in c0.items():
            speeds[f"c0 θ = {t:g}°"] = v
    ratio = per_flow["phase_velocity_m_s"] / per_flow["velocity_m_s"]
    written += plots.save_figure(plots.plot_phase_velocity_vs_froude(per_flow["froude"], ratio, theory=speeds),
                                 figs / "phase_velocity_vs_froude", pdf=pdf)

    Fs = np.linspace(0.15, 1.5, 100)
    smax = {f"θ = {t:g}°": theory.sigma_max_per_m("sand", t, Fs) for t in (32.0, 34.0, 36.0)}
    written += plots.save_figure(plots.plot_sigma_max(Fs, smax), figs / "sigma_max_sand", pdf=pdf)
    written.append(_write_csv(pd.DataFrame({"froude": Fs, **smax}), figs / "sigma_max_sand.csv"))

    written.append(_write_csv(runs, figs / "runs.csv"))
    written.append(_write_csv(flows, figs / "flows.csv"))
    written.append(_write_csv(measured, figs / "thresholds.csv"))
    return written


def write_recording_report(paths: Sequence[str | Path], figdir: str | Path, *, pdf: bool = False,
                           reader: Callable[[str | Path], Any] | None = None,
                           **analysis_options: Any) -> list[Path]:
    """Figures 6, 7 and 8 and the dispersion table of each recording, written to ``figdir``.

    ``reader`` reads one recording (default :func:`granchute.recording.read_recording`; the
    command line passes its input mapping through :func:`granchute.recording.read_mapped`).
    """
    from granchute import dispersion, plots, signal
    from granchute.recording import read_recording

    read = reader or read_recording
    figs = Path(figdir)
    figs.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for path, stem in zip(paths, unique_labels(paths), strict=True):
        rec = read(path)
        table = dispersion.analyze_recording(rec, **analysis_options)
        df = table.to_frame()
        written.append(_write_csv(df, figs / f"{stem}_dispersion.csv"))
        spec = signal.averaged_spectrum_for_report(rec, **analysis_options)
        fig = plots.plot_traces_and_spectra(spec.t_s, spec.dh, spec.x_m, spec.frequency_hz, spec.psd,
                                            forcing_hz=table.forcing_hz, unit=spec.unit)
        written += plots.save_figure(fig, figs / f"{stem}_traces_spectra", pdf=pdf)
        probes = table.probes_frame()
        written += plots.save_figure(plots.plot_amplitude_vs_x(**probes), figs / f"{stem}_amplitude_vs_x", pdf=pdf)
        truth = rec.truth()
        theo = None
        if truth and "harmonics" in truth:
            theo = pd.DataFrame(truth["harmonics"])
        written += plots.save_figure(plots.plot_dispersion(df, theo), figs / f"{stem}_dispersion", pdf=pdf)
    return written


def write_report(sources: Sequence[str | Path], figdir: str | Path, *, pdf: bool = False,
                 reader: Callable[[str | Path], Any] | None = None, **analysis_options: Any) -> list[Path]:
    """Report each source: a campaign OUTDIR (folder) or recordings (files)."""
    written: list[Path] = []
    first: dict[Path, int] = {}
    for i, s in enumerate(sources):
        first.setdefault(Path(s).resolve(), i)
    unique = [s for i, s in enumerate(sources) if first[Path(s).resolve()] == i]
    if len(unique) < len(sources):
        log.warning("a source given more than once is reported once")
    files = [s for s in unique if not Path(s).is_dir()]
    dirs = [s for s in unique if Path(s).is_dir()]
    for s, label in zip(dirs, unique_labels(dirs), strict=True):
        written += write_campaign_report(s, Path(figdir) / label if len(unique) > 1 else figdir, pdf=pdf)
    if files:
        written += write_recording_report(files, figdir, pdf=pdf, reader=reader, **analysis_options)
    return written
