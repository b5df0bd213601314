"""``granchute report``: the figures and tables of a campaign or of analysed recordings.

For a campaign OUTDIR it draws the paper's figures 8/16 (sigma and v_phi per flow, with theory),
11 (sigma(f) for several F), 12 and 14 (neutral curves with their fits, thresholds with their
errors), 15 (stability diagrams against theory, with h_stop and h_start), 17 (v_phi/u0 against F
with c+), and, for a material with the sand's velocity law, sigma_max(F) (eq. 6.3); points a
linearity check marks nonlinear are hollow. An index.md says what each figure draws and names the
campaign's own tables (not copied). For recordings it draws figures 6 (traces and spectra at two
probes), 7 (amplitude against x, with the noise floor) and 8 (dispersion relation; rows below SNR 3
left out and counted). PNG by default, PDF too when asked, with the CSV tables beside them.
"""

from __future__ import annotations

import json
import logging
import math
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


def _hstart_m(mat: Any, theta_deg: np.ndarray) -> np.ndarray:
    """h_start(theta) [m] from mu_start(h) = tan delta3 + (tan delta2 - tan delta1) exp(-h/L), NaN where none.

    The law of Pouliquen & Forterre (2002) the chute uses; NaN where it falls below h_stop (the flowing
    law's end then decides when a layer starts)."""
    t = np.tan(np.radians(theta_deg))
    t1, t2, t3 = (math.tan(math.radians(d)) for d in (mat.delta1_deg, mat.delta2_deg, mat.delta3_deg))
    with np.errstate(divide="ignore", invalid="ignore"):
        h = mat.L_m * np.log((t2 - t1) / (t - t3))
    return np.where((t > t3) & (h > mat.hstop_m(theta_deg)), h, np.nan)  # where the static branch governs


def _mean_speed(g: pd.DataFrame) -> pd.Series:
    """Weighted mean of v_phi/u0 over a flow's frequencies (linear points), error from the errors or the scatter."""
    ok = g[(g["linearity"] != "nonlinear") & g["phase_velocity_m_s"].notna()]
    v = pd.to_numeric(ok["phase_velocity_m_s"]).to_numpy(float)
    e = pd.to_numeric(ok["phase_velocity_err_m_s"]).to_numpy(float)
    u0 = float(g["velocity_m_s"].iloc[0])
    if v.size == 0:
        return pd.Series({"ratio": np.nan, "err": np.nan, "f_lo": np.nan, "f_hi": np.nan})
    w = np.where(np.isfinite(e) & (e > 0), 1.0 / np.where(e > 0, e, 1.0) ** 2, 0.0)
    w = w if w.sum() > 0 else np.ones_like(v)
    mean = float(np.sum(w * v) / np.sum(w))
    err = max(1.0 / math.sqrt(np.sum(w)) if np.any(e > 0) else 0.0,
              float(np.std(v, ddof=1) / math.sqrt(v.size)) if v.size > 1 else 0.0)
    f = ok["frequency_hz"].to_numpy(float)
    return pd.Series({"ratio": mean / u0, "err": (err / u0) or np.nan, "f_lo": f.min(), "f_hi": f.max()})


def _write_index(figs: Path, out: Path, written: list[Path], linearity: bool) -> Path:
    """FIGDIR/index.md: what each figure draws, and where the campaign's own tables are."""
    lines = [f"# Report of the campaign {out}", "",
             f"Run tables: `{out / 'runs'}/run-NNNNN.*`; flows and cutoffs: `{out / 'flows.csv'}`; "
             f"thresholds: `{out / 'thresholds.csv'}` (not copied here).", ""]
    about = {"dispersion_": "σ(f) and v_φ(f) of one flow with the theory (paper figures 8, 16)",
             "growth_rates_": "σ(f) of every flow of one angle (figure 11)",
             "neutral_curves_": "f_c(h) and f_c(F) with the extrapolating fits to f_c → 0 (figures 12, 14)",
             "stability_diagram": "measured thresholds against theory, with h_stop and h_start (figure 15)",
             "phase_velocity_vs_froude": "v_φ/u0 averaged over the frequencies, against F, with c+ (figure 17)",
             "sigma_max_": "the inviscid maximum growth rate of eq. 6.3"}
    for p in written:
        if p.suffix == ".png":
            lines.append(f"- `{p.name}`: " + next((v for k, v in about.items() if p.stem.startswith(k)), "table"))
    if linearity:
        lines += ["", "Hollow markers: points whose σ changes with the forcing amplitude by more than 3 combined "
                  "errors (the campaign's [linearity] check): the wave is not in its linear evolution there. "
                  "At 1-2 Hz the air jet's harmonics, stronger than the fundamental, interact nonlinearly and "
                  "raise the measured σ above the linear theory (paper §3.2). The cutoffs and thresholds leave "
                  "these points out; `thresholds_all_points.csv` gives the thresholds with them."]
    path = figs / "index.md"
    from granchute._fileio import atomic_write_text

    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def write_campaign_report(outdir: str | Path, figdir: str | Path, *, pdf: bool = False) -> list[Path]:
    """Figures of a finished campaign in ``outdir``, written to ``figdir`` with an index.md naming them.

    The campaign's own tables (runs, flows, thresholds) stay in ``outdir`` and are named, not copied.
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
    try:
        spec = json.loads(spec_path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise CampaignError(f"{spec_path}: not valid JSON ({exc}); it is granchute's record of the campaign: "
                            f"restore it, or run the campaign again into a new -o OUTDIR") from exc
    if not isinstance(spec, dict) or not isinstance(spec.get("base"), dict):
        raise CampaignError(f"{spec_path}: not a campaign record (no 'base' scene); give a folder written by "
                            f"`granchute campaign -o`")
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
    checked = bool(fund["linearity"].notna().any())
    fgrid = np.linspace(0.25, max(float(fund["frequency_hz"].max()) * 1.1, 1.0), 120)  # the forcing range

    for th in thresholds:
        tag, where = f"theta{th.theta_deg:g}", f"θ = {th.theta_deg:g}°"
        fl = flows[flows["theta_deg"] == th.theta_deg]
        curves: dict[str, pd.DataFrame] = {}
        theo: dict[str, pd.DataFrame] = {}
        for _, row in fl.iterrows():
            lab = f"F = {row['froude']:.3f}"
            sel = fund[(fund["theta_deg"] == th.theta_deg) & np.isclose(fund["froude"], row["froude"])]
            curves[lab] = sel.sort_values("frequency_hz")
            st = theory.flow_state(mat, th.theta_deg, froude=float(row["froude"]), alpha=alpha, model=model)
            theo[lab] = theory.dispersion(st, fgrid).to_frame()
            fig = plots.plot_dispersion(curves[lab], theo[lab], title=f"{where}, {lab}")
            written += plots.save_figure(fig, figs / f"dispersion_{tag}_F{row['froude']:.3f}", pdf=pdf)
        written += plots.save_figure(plots.plot_growth_rates(curves, theo, title=where), figs / f"growth_rates_{tag}",
                                     pdf=pdf)
        hc = theory.critical_thickness_m(mat, th.theta_deg, alpha=alpha) or float(fl["h_m"].min()) * 0.5
        h_lo = max(hc, float(mat.min_flowing_thickness_m(th.theta_deg))) * (1 + 1e-9)
        hs = h_lo + (float(fl["h_m"].max()) * 1.1 - h_lo) * np.linspace(0, 1, 80) ** 2
        nc = theory.neutral_curve(mat, th.theta_deg, hs, alpha=alpha).to_frame()
        written += plots.save_figure(plots.plot_neutral_curves(
            fl, th.fits, nc, title=where,
            reported_err={"thickness": th.critical_thickness_err_m, "froude": th.critical_froude_err}),
                                     figs / f"neutral_curves_{tag}", pdf=pdf)
        written.append(_write_csv(nc, figs / f"theory_neutral_curve_{tag}.csv"))

    measured = thresholds_frame(thresholds)
    lo, hi = mat.delta1_deg + 1.0, mat.delta2_deg - 0.3
    thetas = np.linspace(lo, hi, 60)
    diag = {f"theory α = {name}": theory.stability_diagram(mat, thetas, alpha=a)
            for name, a in (("1", 1.0), ("5/4", 1.25), ("4/3", 4 / 3))}
    deposits = {"h_stop(θ): no flow below": pd.DataFrame({"theta_deg": thetas, "h_m": mat.hstop_m(thetas)})}
    if mat.delta3_deg is not None:
        deposits["h_start(θ): a layer at rest starts above"] = pd.DataFrame({"theta_deg": thetas,
                                                                            "h_m": _hstart_m(mat, thetas)})
    written += plots.save_figure(plots.plot_stability_diagram(measured, diag, deposits=deposits),
                                 figs / "stability_diagram", pdf=pdf)
    written.append(_write_csv(diag["theory α = 1"], figs / "theory_stability_diagram.csv"))

    per_flow = fund.groupby(["theta_deg", "froude"]).apply(_mean_speed, include_groups=False).reset_index()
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
    band = (f"v_φ averaged (weighted) over f = {per_flow['f_lo'].min():g}-{per_flow['f_hi'].max():g} Hz"
            + (", nonlinear points left out" if checked else ""))
    written += plots.save_figure(plots.plot_phase_velocity_vs_froude(per_flow["froude"], per_flow["ratio"],
                                                                     err=per_flow["err"], theory=speeds, title=band),
                                 figs / "phase_velocity_vs_froude", pdf=pdf)

    if mat.gamma > 0:  # eq. 6.3 is the paper's analysis of the sand's velocity law (§6)
        Fs = np.linspace(0.15, 1.5, 100)
        smax = {f"θ = {t:g}°": theory.sigma_max_per_m(mat, t, Fs) for t in sorted(flows["theta_deg"].unique())}
        written += plots.save_figure(plots.plot_sigma_max(Fs, smax), figs / f"sigma_max_{mat.name}", pdf=pdf)
        written.append(_write_csv(pd.DataFrame({"froude": Fs, **smax}), figs / f"sigma_max_{mat.name}.csv"))
    if checked:
        all_points = thresholds_from_flows(flows_frame(runs, exclude_nonlinear=False), runs)
        written.append(_write_csv(thresholds_frame(all_points), figs / "thresholds_all_points.csv"))
    written.append(_write_index(figs, out, written, checked))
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
        truth = rec.truth() or {}
        where = ", ".join(f"{k} = {v:{fmt}}{u}" for k, v, fmt, u in (("θ", truth.get("theta_deg"), "g", "°"),
                                                                      ("F", truth.get("froude"), ".3f", ""))
                          if v is not None)
        spec = signal.averaged_spectrum_for_report(rec, **analysis_options)
        fig = plots.plot_traces_and_spectra(spec.t_s, spec.dh, spec.x_m, spec.frequency_hz, spec.psd,
                                            forcing_hz=table.forcing_hz, unit=spec.unit, title=where)
        written += plots.save_figure(fig, figs / f"{stem}_traces_spectra", pdf=pdf)
        h = table.harmonics
        fig = plots.plot_amplitude_vs_x(**table.probes_frame(), amplitude_err_m=h.amplitude_err, unit=h.unit,
                                        title=where)
        written += plots.save_figure(fig, figs / f"{stem}_amplitude_vs_x", pdf=pdf)
        theo = pd.DataFrame(truth["harmonics"]) if "harmonics" in truth else None
        fig = plots.plot_dispersion(df.assign(snr=_row_snr(df, h)), theo, title=where)
        written += plots.save_figure(fig, figs / f"{stem}_dispersion", pdf=pdf)
    return written


def _row_snr(df: pd.DataFrame, harmonics: Any) -> list[float]:
    """Signal-to-noise ratio of each dispersion row: the smallest amplitude / error over the row's probes."""
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = np.asarray(harmonics.amplitude / harmonics.amplitude_err)
    col = {int(k): j for j, k in enumerate(harmonics.harmonic)}
    out = []
    for k, probes in zip(df["harmonic"], df["probe_indices"], strict=True):
        idx = [int(i) for i in (probes.split(",") if isinstance(probes, str) else probes)]
        out.append(float(np.min(snr[idx, col[int(k)]])) if int(k) in col else float("nan"))
    return out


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
