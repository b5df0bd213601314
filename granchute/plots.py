"""Figures of granchute, after the paper's figures, drawn from result tables only.

Every function takes plain arrays or DataFrames (the tables granchute writes) and returns a
``matplotlib.figure.Figure`` made without pyplot, so nothing global changes and any backend works.
In a Jupyter kernel each figure is also shown once, at the end of the cell that made it (as the
cell's value or after it), unless it was written with :func:`save_figure` (as ``report`` does).
matplotlib itself is imported on the first figure, not with this module (its first import writes a
font cache).
Theory curves are handed in by the caller; this module imports no part of the chain.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

if TYPE_CHECKING:  # matplotlib is imported on first use: importing it writes its font cache
    from matplotlib.figure import Figure

__all__ = [
    "plot_amplitude_vs_x",
    "plot_dispersion",
    "plot_growth_rates",
    "plot_neutral_curves",
    "plot_phase_velocity_vs_froude",
    "plot_sigma_max",
    "plot_stability_diagram",
    "plot_traces_and_spectra",
    "save_figure",
    "spectrum_extent_hz",
]


_PENDING: list[Figure] = []  # figures made in the running notebook cell, shown when it ends
_HOOKED: list[int] = []      # id of the IPython shell whose post_run_cell shows them


def _show_in_notebook(fig: Figure) -> None:
    """In a Jupyter kernel, queue ``fig`` to be displayed once when the running cell ends."""
    if "ipykernel" not in sys.modules:
        return
    from IPython import get_ipython

    shell = get_ipython()
    if shell is None or not hasattr(shell, "kernel"):
        return
    if id(shell) not in _HOOKED:
        from IPython.core.pylabtools import print_figure
        from matplotlib.figure import Figure

        png = shell.display_formatter.formatters["image/png"]
        try:  # the cell's value renders as a PNG even when pyplot was never imported
            png.lookup_by_type(Figure)
        except KeyError:
            png.for_type(Figure, lambda f: print_figure(f, "png", bbox_inches="tight"))
        shell.events.register("post_run_cell", _display_pending)
        _HOOKED.append(id(shell))
    _PENDING.append(fig)


def _display_pending(result: Any) -> None:
    """post_run_cell hook: display the cell's figures, except the one IPython showed as its value."""
    from IPython.display import display

    shown = getattr(result, "result", None)
    figures, _PENDING[:] = list(_PENDING), []
    for fig in figures:
        if fig is not shown:
            display(fig)


def save_figure(fig: Figure, path: str | Path, *, pdf: bool = False, dpi: int = 130) -> list[Path]:
    """Save ``fig`` as PNG (and PDF when asked), atomically; returns the written paths.

    In a notebook, a saved figure is not shown at the end of the cell (make it the cell's value to see it).
    """
    from granchute._fileio import atomic_path

    if fig in _PENDING:
        _PENDING.remove(fig)
    out = []
    p = Path(path)
    stem = p.name[: -len(p.suffix)] if p.suffix.lower() in (".png", ".pdf") else p.name
    for ext in ("png", "pdf") if pdf else ("png",):
        target = p.with_name(f"{stem}.{ext}")
        with atomic_path(target) as tmp:
            fig.savefig(tmp, format=ext, dpi=dpi, bbox_inches="tight")
        out.append(target)
    return out


def _fig(ncols: int = 1, nrows: int = 1, *, size: tuple[float, float] = (6.0, 4.0)) -> tuple[Figure, Any]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size[0] * ncols, size[1] * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    _show_in_notebook(fig)
    return fig, axes


def plot_traces_and_spectra(t_s: ArrayLike, dh_m: ArrayLike, x_m: Sequence[float], freqs_hz: ArrayLike,
                            psd: ArrayLike, *, forcing_hz: float | None = None, window_s: float = 2.0,
                            unit: str = "m", title: str = "") -> Figure:
    """Thickness deformation at two probes and their cycle-averaged power spectra (paper figure 6).

    Parameters
    ----------
    t_s : array_like, shape (n,)
        Sample times [s].
    dh_m : array_like, shape (n_probes, n)
        delta h [m] per probe (two or more).
    x_m : sequence of float
        Probe positions [m].
    freqs_hz, psd : array_like, shapes (m,) and (n_probes, m)
        Averaged power spectral density [m^2/Hz] per probe.
    forcing_hz : float, optional
        Marks f0 and its harmonics.
    window_s : float
        Length of trace shown [s].
    unit : {"m", "L_a"}
        The unit of ``dh_m`` and ``psd``: metres (drawn in mm), or units of L_a when L_a is unknown
        (δh/L_a = −δ ln I, drawn as it is). The spectrum axis reaches what the traces hold
        (:func:`spectrum_extent_hz`).
    title : str
        The flow (e.g. ``"θ = 29°, F = 1.02"``), on both panels.
    """
    t = np.asarray(t_s)
    dh = np.atleast_2d(np.asarray(dh_m))
    fq = np.asarray(freqs_hz)
    p = np.atleast_2d(np.asarray(psd))
    fig, ax = _fig(2, 1, size=(5.5, 3.6))
    sel = t - t[0] <= window_s
    metres = unit == "m"
    for i, x in enumerate(x_m):
        ax[0, 0].plot(t[sel], dh[i, sel] * (1e3 if metres else 1.0), lw=0.8, label=f"x = {x:.2f} m")
        ax[0, 1].semilogy(fq[1:], p[i, 1:], lw=0.8, label=f"x = {x:.2f} m")
    ax[0, 0].set(xlabel="t [s]", ylabel="δh [mm]" if metres else "δh / L_a  (L_a unknown)",
                 title=f"thickness deformation {title}".strip())
    ax[0, 1].set(xlabel="f [Hz]", ylabel="PSD [m²/Hz]" if metres else "PSD of δh / L_a [1/Hz]",
                 title=f"averaged power spectrum {title}".strip(),
                 xlim=(0, spectrum_extent_hz(fq, p, forcing_hz=forcing_hz)))
    if forcing_hz:
        for k in range(1, 6):
            ax[0, 1].axvline(k * forcing_hz, color="0.8", lw=0.6, zorder=0)
    for a in ax.flat:
        a.legend(fontsize=8)
    return fig


def spectrum_extent_hz(freqs_hz: ArrayLike, psd: ArrayLike, *, forcing_hz: float | None = None,
                       fraction: float = 0.999) -> float:
    """Upper frequency of a spectrum axis that shows what the traces hold [Hz].

    The smallest frequency below which ``fraction`` of every probe's power lies (a lamp's 100 Hz
    flicker that dominates the traces is then on the axis), and at least six forcing harmonics.
    """
    fq = np.asarray(freqs_hz, dtype=float)
    p = np.nan_to_num(np.atleast_2d(np.asarray(psd, dtype=float)))
    top = (forcing_hz or 5.0) * 6
    for row in p:
        c = np.cumsum(row[1:])
        if c.size and c[-1] > 0:
            top = max(top, float(fq[1:][np.searchsorted(c, fraction * c[-1])]) * 1.1)
    return min(top, float(fq.max())) if fq.size else top


def _snr_mask(amplitude: np.ndarray, err: np.ndarray | None, snr_min: float) -> np.ndarray:
    """True where the amplitude stands ``snr_min`` errors above zero (all True without errors)."""
    if err is None:
        return np.ones(amplitude.shape, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(amplitude / err >= snr_min)


def plot_amplitude_vs_x(x_m: ArrayLike, amplitude_m: ArrayLike, *, frequency_hz: Sequence[float] | None = None,
                        sigma_per_m: Sequence[float] | None = None, amplitude_err_m: ArrayLike | None = None,
                        snr_min: float = 3.0, unit: str = "m", title: str = "") -> Figure:
    """Amplitude of each harmonic against distance from the nozzle, log scale (paper figure 7).

    Parameters
    ----------
    x_m : array_like, shape (n_probes,)
        Probe positions [m].
    amplitude_m : array_like, shape (n_probes, n_harmonics)
        Harmonic amplitudes [m] (units of L_a when ``unit="L_a"``).
    frequency_hz : sequence, optional
        Frequencies of the harmonics (legend).
    sigma_per_m : sequence, optional
        Fitted growth rates; drawn as exp(sigma x) through the first probe, for harmonics that stand
        ``snr_min`` errors above the noise at every probe.
    amplitude_err_m : array_like, shape (n_probes, n_harmonics), optional
        1-sigma amplitude errors: error bars, and the noise floor ``snr_min`` x error (dotted);
        points below it are drawn hollow.
    snr_min : float
        Signal-to-noise ratio below which a point is noise-dominated.
    unit : {"m", "L_a"}
        Unit of the amplitudes (metres are drawn in mm).
    title : str
        Appended to the title (e.g. the flow's θ and F).
    """
    x = np.asarray(x_m, dtype=float)
    A = np.asarray(amplitude_m, dtype=float).reshape(x.size, -1)
    E = None if amplitude_err_m is None else np.asarray(amplitude_err_m, dtype=float).reshape(A.shape)
    scale = 1e3 if unit == "m" else 1.0
    good = _snr_mask(A, E, snr_min)
    fig, ax = _fig()
    a = ax[0, 0]
    xs = np.linspace(0, x.max() * 1.05, 50)
    for k in range(A.shape[1]):
        lab = f"{frequency_hz[k]:g} Hz" if frequency_hz is not None else f"harmonic {k + 1}"
        yerr = None if E is None else E[:, k] * scale
        bars = a.errorbar(x, A[:, k] * scale, yerr=yerr, fmt="o", ms=5, capsize=2, label=lab)
        color = bars[0].get_color()
        bars[0].set_markerfacecolor("none")
        a.plot(x[good[:, k]], A[good[:, k], k] * scale, "o", ms=5, color=color)  # filled: above the noise
        if E is not None:
            a.plot(x, snr_min * E[:, k] * scale, ":", color=color, lw=0.9)
        if sigma_per_m is not None and np.isfinite(sigma_per_m[k]) and good[:, k].all():
            a.semilogy(xs, A[0, k] * scale * np.exp(sigma_per_m[k] * (xs - x[0])), "-", color=color, lw=0.8)
    a.set_yscale("log")
    note = f"; dotted: noise floor ({snr_min:g} × error), hollow: below it" if E is not None else ""
    a.set(xlabel="x [m]", ylabel="amplitude [mm]" if unit == "m" else "amplitude [L_a]",
          title=f"spatial growth of the forced wave {title}".strip() + note)
    a.title.set_fontsize(9)
    a.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


_HOLLOW_NOTE = "hollow: σ depends on the forcing amplitude (nonlinear)"


def _points(a: Any, x: Any, y: Any, yerr: Any, *, nonlinear: np.ndarray | None, label: str) -> Any:
    """Error-bar points, hollow (same colour, no legend entry) where ``nonlinear``; returns the filled container."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    e = None if yerr is None else np.asarray(yerr, dtype=float)
    nl = np.zeros(x.shape, dtype=bool) if nonlinear is None else nonlinear
    bars = a.errorbar(x[~nl], y[~nl], yerr=None if e is None else e[~nl], fmt="o", ms=5, capsize=2, label=label)
    if nl.any():
        a.errorbar(x[nl], y[nl], yerr=None if e is None else e[nl], fmt="o", ms=6, capsize=2, mfc="none",
                   color=bars[0].get_color(), label="_nonlinear")
    return bars


def _nonlinear(g: pd.DataFrame) -> np.ndarray | None:
    return (g["linearity"] == "nonlinear").to_numpy() if "linearity" in g else None


def plot_dispersion(measured: pd.DataFrame, theory: pd.DataFrame | Mapping[str, pd.DataFrame] | None = None, *,
                    title: str = "", snr_min: float = 3.0) -> Figure:
    """Growth rate sigma(f) and phase velocity v_phi(f), measured with 1-sigma bars, and theory (figures 8, 16).

    Parameters
    ----------
    measured : DataFrame
        Columns ``frequency_hz, sigma_per_m, sigma_err_per_m, phase_velocity_m_s, phase_velocity_err_m_s``;
        an optional ``label`` column separates series (e.g. harmonics, pairs); an optional ``snr``
        column leaves out rows below ``snr_min`` (counted in the title); an optional ``linearity``
        column draws ``"nonlinear"`` rows hollow.
    theory : DataFrame or mapping label -> DataFrame, optional
        Columns ``frequency_hz, sigma_per_m, phase_velocity_m_s``.
    title : str
        The flow (e.g. ``"θ = 29°, F = 0.950"``), on both panels.
    snr_min : float
        Signal-to-noise ratio below which a row is left out.
    """
    fig, ax = _fig(2, 1, size=(5.0, 3.8))
    n_noise = 0
    if "snr" in measured:
        low = ~(pd.to_numeric(measured["snr"]) >= snr_min)
        n_noise = int(low.sum())
        measured = measured[~low]
    groups = measured.groupby("label", sort=False) if "label" in measured else [("measured", measured)]
    hollow = False
    for lab, g in groups:
        nl = _nonlinear(g)
        hollow |= bool(nl is not None and nl.any())
        _points(ax[0, 0], g["frequency_hz"], g["sigma_per_m"], g.get("sigma_err_per_m"), nonlinear=nl, label=str(lab))
        _points(ax[0, 1], g["frequency_hz"], g["phase_velocity_m_s"] * 100,
                None if "phase_velocity_err_m_s" not in g else g["phase_velocity_err_m_s"] * 100, nonlinear=nl,
                label=str(lab))
        if "sigma_second_amplitude_per_m" in g and g["sigma_second_amplitude_per_m"].notna().any():
            ax[0, 0].plot(g["frequency_hz"], g["sigma_second_amplitude_per_m"], "x", ms=5, color="0.3",
                          label="second forcing amplitude")
    curves = {"theory": theory} if isinstance(theory, pd.DataFrame) else dict(theory or {})
    for lab, c in curves.items():
        ax[0, 0].plot(c["frequency_hz"], c["sigma_per_m"], "-", lw=1, label=lab)
        ax[0, 1].plot(c["frequency_hz"], c["phase_velocity_m_s"] * 100, "-", lw=1, label=lab)
    ax[0, 0].axhline(0, color="0.5", lw=0.6)
    notes = [n for n in (_HOLLOW_NOTE if hollow else "",
                         f"{n_noise} point{'s' * (n_noise != 1)} with SNR < {snr_min:g} left out" if n_noise else "")
             if n]
    ax[0, 0].set(xlabel="f [Hz]", ylabel="σ [1/m]", title=f"spatial growth rate {title}".strip())
    ax[0, 1].set(xlabel="f [Hz]", ylabel="v_φ [cm/s]", title=f"phase velocity {title}".strip())
    if notes:
        fig.suptitle("; ".join(notes), fontsize=8)
    for a in ax.flat:
        a.legend(fontsize=7)
    return fig


def plot_growth_rates(curves: Mapping[str, pd.DataFrame], theory: Mapping[str, pd.DataFrame] | None = None, *,
                      title: str = "") -> Figure:
    """sigma(f) for several flows (paper figure 11); the zero crossings are the cutoffs.

    Parameters
    ----------
    curves : mapping label -> DataFrame
        ``frequency_hz, sigma_per_m[, sigma_err_per_m, linearity]`` per flow (e.g. label "F = 0.95");
        ``"nonlinear"`` points are drawn hollow.
    theory : mapping label -> DataFrame, optional
        Theory curves with the same labels.
    title : str
        The angle (e.g. ``"θ = 29°"``).
    """
    fig, ax = _fig(size=(6.5, 4.5))
    a = ax[0, 0]
    hollow = False
    for lab, g in curves.items():
        nl = _nonlinear(g)
        hollow |= bool(nl is not None and nl.any())
        line = _points(a, g["frequency_hz"], g["sigma_per_m"], g.get("sigma_err_per_m"), nonlinear=nl, label=lab)
        if theory and lab in theory:
            c = theory[lab]
            a.plot(c["frequency_hz"], c["sigma_per_m"], "-", lw=0.8, color=line[0].get_color())
    a.axhline(0, color="0.4", lw=0.6)
    head = f"growth rate against frequency {title}".strip() + " (lines: theory)"
    a.set(xlabel="f [Hz]", ylabel="σ [1/m]", title=head + (f"\n{_HOLLOW_NOTE}" if hollow else ""))
    a.legend(fontsize=7, ncol=2)
    return fig


def _pm(value: float, err: float | None, scale: float = 1.0, unit: str = "") -> str:
    """``value ± err unit`` with the error's precision (two significant digits)."""
    if err is None or not np.isfinite(err) or err <= 0:
        return f"{value * scale:.4g}{unit} (no error)"
    digits = max(0, 1 - int(np.floor(np.log10(err * scale))))
    return f"{value * scale:.{digits}f} ± {err * scale:.{digits}f}{unit}"


def plot_neutral_curves(flows: pd.DataFrame, fits: Mapping[str, Any] | None = None,
                        theory: pd.DataFrame | None = None, *, title: str = "",
                        reported_err: Mapping[str, float | None] | None = None) -> Figure:
    """Neutral curves f_c(h) and f_c(F) with the extrapolating fits (paper figures 12 and 14).

    Parameters
    ----------
    flows : DataFrame
        ``h_m, froude, cutoff_frequency_hz, cutoff_frequency_err_hz`` (one angle).
    fits : mapping, optional
        NeutralFit objects keyed ``thickness_even``, ``thickness_quadratic``, ``froude_even``, ... (with ``predict``).
    theory : DataFrame, optional
        ``h_m, froude, cutoff_frequency_hz`` of the theory's neutral curve.
    title : str
        The angle (e.g. ``"θ = 29°"``), on both panels.
    reported_err : mapping, optional
        The reported threshold errors keyed ``thickness`` [m] and ``froude`` (the even fit's
        statistics with its truncation, :class:`granchute.threshold.Threshold`): the even fit's
        legend gives these, not its statistical error alone.
    """
    fig, ax = _fig(2, 1, size=(5.0, 3.8))
    ok = flows["cutoff_frequency_hz"].notna()
    f = flows.loc[ok, "cutoff_frequency_hz"].to_numpy(float)
    ef = flows.loc[ok, "cutoff_frequency_err_hz"].to_numpy(float) if "cutoff_frequency_err_hz" in flows else None
    fs = np.linspace(0, max(f.max() if f.size else 1.0, 1.0) * 1.1, 100)
    for j, (col, scale, lab, unit) in enumerate((("h_m", 1e3, "h [mm]", " mm"), ("froude", 1.0, "F", ""))):
        a = ax[0, j]
        a.errorbar(flows.loc[ok, col] * scale, f, yerr=ef, fmt="o", ms=4, capsize=2, label="measured")
        name = "thickness" if col == "h_m" else "froude"
        for form, style in (("even", "--"), ("quadratic", ":")):
            fit = (fits or {}).get(f"{name}_{form}")
            if fit is not None:
                err = fit.intercept_err
                note = ""
                if form == "even" and (reported_err or {}).get(name) is not None:
                    err, note = (reported_err or {})[name], " (with truncation)"
                a.plot(fit.predict(fs) * scale, fs, style, lw=1,
                       label=f"fit {form}: threshold {_pm(fit.intercept, err, scale, unit)}{note}")
        if theory is not None:
            a.plot(theory[col] * scale, theory["cutoff_frequency_hz"], "-", lw=1, color="0.3", label="theory")
        a.set(xlabel=lab, ylabel="f_c [Hz]", ylim=(0, None))
        a.legend(fontsize=7)
    ax[0, 0].set_title(f"neutral curve f_c(h) {title}".strip())
    ax[0, 1].set_title(f"neutral curve f_c(F) {title}".strip())
    return fig


def plot_stability_diagram(measured: pd.DataFrame, theory: Mapping[str, pd.DataFrame] | None = None, *,
                           deposits: Mapping[str, pd.DataFrame] | None = None) -> Figure:
    """Stability diagrams in the (theta, h) and (theta, F) planes, measured against theory (paper figure 15).

    Parameters
    ----------
    measured : DataFrame
        ``theta_deg, critical_thickness_m, critical_thickness_err_m, critical_froude, critical_froude_err``.
    theory : mapping label -> DataFrame, optional
        ``theta_deg, critical_thickness_m, critical_froude`` per model / alpha.
    deposits : mapping label -> DataFrame, optional
        ``theta_deg, h_m`` curves of the (theta, h) panel, e.g. h_stop(theta) and h_start(theta)
        (nothing flows below h_stop: the paper's figure 15 draws it).
    """
    fig, ax = _fig(2, 1, size=(5.0, 3.8))
    panels = (("critical_thickness_m", "critical_thickness_err_m", 1e3, "h_c [mm]", " mm"),
              ("critical_froude", "critical_froude_err", 1.0, "F_c", ""))
    for j, (col, err_col, scale, lab, unit) in enumerate(panels):
        a = ax[0, j]
        for _, row in measured.iterrows():
            if pd.isna(row[col]):
                continue
            err = row.get(err_col)
            err = None if err is None or pd.isna(err) else float(err)
            a.errorbar([row["theta_deg"]], [float(row[col]) * scale], yerr=None if err is None else [err * scale],
                       fmt="o", capsize=2, color="k",
                       label=f"measured θ = {row['theta_deg']:g}°: {_pm(float(row[col]), err, scale, unit)}")
        for name, c in (theory or {}).items():
            a.plot(c["theta_deg"], c[col] * scale, "-", lw=1, label=name)
        if j == 0:
            for (name, c), style, colour in zip((deposits or {}).items(), ("-.", (0, (5, 2, 1, 2, 1, 2))),
                                                 ("0.3", "tab:brown"), strict=False):
                a.plot(c["theta_deg"], c["h_m"] * 1e3, linestyle=style, color=colour, lw=1.2, label=name)
        a.set(xlabel="θ [deg]", ylabel=lab)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7, loc="lower left" if j == 0 else "center right")
    ax[0, 0].set_yscale("log")
    ax[0, 0].set_title("stability diagram (θ, h): unstable above")
    ax[0, 1].set_title("stability diagram (θ, F): unstable above")
    return fig


def plot_phase_velocity_vs_froude(froude: ArrayLike, phase_velocity_over_u0: ArrayLike, *,
                                  err: ArrayLike | None = None, theory: pd.DataFrame | None = None,
                                  title: str = "") -> Figure:
    """Dimensionless phase velocity v_phi/u0 against F, with the gravity-wave speed c+ (paper figure 17).

    Parameters
    ----------
    froude, phase_velocity_over_u0 : array_like
        Measured points.
    err : array_like, optional
        1-sigma errors of v_phi/u0.
    theory : DataFrame, optional
        ``froude, c_plus`` and one or more ``c0...`` columns (e.g. ``"c0 θ = 34°"``, one per angle when
        the kinematic-wave speed depends on it, as for sand).
    title : str
        Which frequencies v_phi is taken at (e.g. ``"v_φ averaged over f = 1-12 Hz"``).
    """
    fig, ax = _fig()
    a = ax[0, 0]
    a.errorbar(froude, phase_velocity_over_u0, yerr=err, fmt="o", ms=4, capsize=2, label="measured")
    if theory is not None:
        a.plot(theory["froude"], theory["c_plus"], "-", label="c+ (gravity waves)")
        for col in (c for c in theory.columns if c.startswith("c0")):
            a.plot(theory["froude"], theory[col], "--", label=f"c0 (kinematic waves){col[2:]}")
    a.set(xlabel="F", ylabel="v_φ / u0", title="phase velocity against Froude number" + (f"\n{title}" if title else ""))
    a.legend(fontsize=8)
    return fig


def plot_sigma_max(froude: ArrayLike, sigma_max_per_m: Mapping[str, ArrayLike]) -> Figure:
    """Inviscid maximum growth rate sigma_max(F) for several angles (sand; paper eq. 6.3, figure 18a)."""
    fig, ax = _fig()
    a = ax[0, 0]
    for lab, s in sigma_max_per_m.items():
        a.plot(froude, s, label=lab)
    a.set(xlabel="F", ylabel="σ_max [1/m]", title="maximum growth rate (eq. 6.3)")
    a.legend(fontsize=8)
    return fig
