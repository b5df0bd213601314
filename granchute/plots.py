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
                            unit: str = "m") -> Figure:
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
        (δh/L_a = −δ ln I, drawn as it is).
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
                 title="thickness deformation")
    ax[0, 1].set(xlabel="f [Hz]", ylabel="PSD [m²/Hz]" if metres else "PSD of δh / L_a [1/Hz]",
                 title="averaged power spectrum",
                 xlim=(0, (forcing_hz or 5.0) * 6))
    if forcing_hz:
        for k in range(1, 6):
            ax[0, 1].axvline(k * forcing_hz, color="0.8", lw=0.6, zorder=0)
    for a in ax.flat:
        a.legend(fontsize=8)
    return fig


def plot_amplitude_vs_x(x_m: ArrayLike, amplitude_m: ArrayLike, *, frequency_hz: Sequence[float] | None = None,
                        sigma_per_m: Sequence[float] | None = None) -> Figure:
    """Amplitude of each harmonic against distance from the nozzle, log scale (paper figure 7).

    Parameters
    ----------
    x_m : array_like, shape (n_probes,)
        Probe positions [m].
    amplitude_m : array_like, shape (n_probes, n_harmonics)
        Harmonic amplitudes [m].
    frequency_hz : sequence, optional
        Frequencies of the harmonics (legend).
    sigma_per_m : sequence, optional
        Fitted growth rates; drawn as exp(sigma x) through the first probe.
    """
    x = np.asarray(x_m, dtype=float)
    A = np.asarray(amplitude_m, dtype=float).reshape(x.size, -1)
    fig, ax = _fig()
    a = ax[0, 0]
    xs = np.linspace(0, x.max() * 1.05, 50)
    for k in range(A.shape[1]):
        lab = f"{frequency_hz[k]:g} Hz" if frequency_hz is not None else f"harmonic {k + 1}"
        line = a.semilogy(x, A[:, k] * 1e3, "o", label=lab)[0]
        if sigma_per_m is not None and np.isfinite(sigma_per_m[k]):
            a.semilogy(xs, A[0, k] * 1e3 * np.exp(sigma_per_m[k] * (xs - x[0])), "-", color=line.get_color(), lw=0.8)
    a.set(xlabel="x [m]", ylabel="amplitude [mm]", title="spatial growth of the forced wave")
    a.legend(fontsize=8)
    return fig


def plot_dispersion(measured: pd.DataFrame, theory: pd.DataFrame | Mapping[str, pd.DataFrame] | None = None, *,
                    title: str = "") -> Figure:
    """Growth rate sigma(f) and phase velocity v_phi(f), measured with 1-sigma bars, and theory (figures 8, 16).

    Parameters
    ----------
    measured : DataFrame
        Columns ``frequency_hz, sigma_per_m, sigma_err_per_m, phase_velocity_m_s, phase_velocity_err_m_s``;
        an optional ``label`` column separates series (e.g. harmonics, pairs).
    theory : DataFrame or mapping label -> DataFrame, optional
        Columns ``frequency_hz, sigma_per_m, phase_velocity_m_s``.
    """
    fig, ax = _fig(2, 1, size=(5.0, 3.8))
    groups = measured.groupby("label", sort=False) if "label" in measured else [("measured", measured)]
    for lab, g in groups:
        ax[0, 0].errorbar(g["frequency_hz"], g["sigma_per_m"], yerr=g.get("sigma_err_per_m"), fmt="o", ms=4,
                          capsize=2, label=str(lab))
        ax[0, 1].errorbar(g["frequency_hz"], g["phase_velocity_m_s"] * 100, fmt="o", ms=4, capsize=2,
                          yerr=None if "phase_velocity_err_m_s" not in g else g["phase_velocity_err_m_s"] * 100,
                          label=str(lab))
    curves = {"theory": theory} if isinstance(theory, pd.DataFrame) else dict(theory or {})
    for lab, c in curves.items():
        ax[0, 0].plot(c["frequency_hz"], c["sigma_per_m"], "-", lw=1, label=lab)
        ax[0, 1].plot(c["frequency_hz"], c["phase_velocity_m_s"] * 100, "-", lw=1, label=lab)
    ax[0, 0].axhline(0, color="0.5", lw=0.6)
    ax[0, 0].set(xlabel="f [Hz]", ylabel="σ [1/m]", title=f"spatial growth rate {title}".strip())
    ax[0, 1].set(xlabel="f [Hz]", ylabel="v_φ [cm/s]", title="phase velocity")
    for a in ax.flat:
        a.legend(fontsize=7)
    return fig


def plot_growth_rates(curves: Mapping[str, pd.DataFrame], theory: Mapping[str, pd.DataFrame] | None = None) -> Figure:
    """sigma(f) for several flows (paper figure 11); the zero crossings are the cutoffs.

    Parameters
    ----------
    curves : mapping label -> DataFrame
        ``frequency_hz, sigma_per_m[, sigma_err_per_m]`` per flow (e.g. label "F = 0.95").
    theory : mapping label -> DataFrame, optional
        Theory curves with the same labels.
    """
    fig, ax = _fig(size=(6.5, 4.5))
    a = ax[0, 0]
    for lab, g in curves.items():
        line = a.errorbar(g["frequency_hz"], g["sigma_per_m"], yerr=g.get("sigma_err_per_m"), fmt="o", ms=4,
                          capsize=2, label=lab)
        if theory and lab in theory:
            c = theory[lab]
            a.plot(c["frequency_hz"], c["sigma_per_m"], "-", lw=0.8, color=line[0].get_color())
    a.axhline(0, color="0.4", lw=0.6)
    a.set(xlabel="f [Hz]", ylabel="σ [1/m]", title="growth rate against frequency (lines: theory)")
    a.legend(fontsize=7, ncol=2)
    return fig


def plot_neutral_curves(flows: pd.DataFrame, fits: Mapping[str, Any] | None = None,
                        theory: pd.DataFrame | None = None) -> Figure:
    """Neutral curves f_c(h) and f_c(F) with the extrapolating fits (paper figures 12 and 14).

    Parameters
    ----------
    flows : DataFrame
        ``h_m, froude, cutoff_frequency_hz, cutoff_frequency_err_hz`` (one angle).
    fits : mapping, optional
        NeutralFit objects keyed ``thickness_even``, ``thickness_quadratic``, ``froude_even``, ... (with ``predict``).
    theory : DataFrame, optional
        ``h_m, froude, cutoff_frequency_hz`` of the theory's neutral curve.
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
                a.plot(fit.predict(fs) * scale, fs, style, lw=1,
                       label=f"fit {form}: threshold {fit.intercept * scale:.4g}{unit}")
        if theory is not None:
            a.plot(theory[col] * scale, theory["cutoff_frequency_hz"], "-", lw=1, color="0.3", label="theory")
        a.set(xlabel=lab, ylabel="f_c [Hz]", ylim=(0, None))
        a.legend(fontsize=7)
    ax[0, 0].set_title("neutral curve f_c(h)")
    ax[0, 1].set_title("neutral curve f_c(F)")
    return fig


def plot_stability_diagram(measured: pd.DataFrame, theory: Mapping[str, pd.DataFrame] | None = None) -> Figure:
    """Stability diagrams in the (theta, h) and (theta, F) planes, measured against theory (paper figure 15).

    Parameters
    ----------
    measured : DataFrame
        ``theta_deg, critical_thickness_m, critical_thickness_err_m, critical_froude, critical_froude_err``.
    theory : mapping label -> DataFrame, optional
        ``theta_deg, critical_thickness_m, critical_froude`` per model / alpha.
    """
    fig, ax = _fig(2, 1, size=(5.0, 3.8))
    panels = (("critical_thickness_m", "critical_thickness_err_m", 1e3, "h_c [mm]"),
              ("critical_froude", "critical_froude_err", 1.0, "F_c"))
    for j, (col, err_col, scale, lab) in enumerate(panels):
        a = ax[0, j]
        if not measured.empty:
            err = measured[err_col].to_numpy(float) * scale if err_col in measured else None
            a.errorbar(measured["theta_deg"], measured[col].to_numpy(float) * scale, yerr=err, fmt="o", capsize=2,
                       label="measured")
        for name, c in (theory or {}).items():
            a.plot(c["theta_deg"], c[col] * scale, "-", lw=1, label=name)
        a.set(xlabel="θ [deg]", ylabel=lab)
        a.legend(fontsize=7)
    ax[0, 0].set_yscale("log")
    ax[0, 0].set_title("stability diagram (θ, h): unstable above")
    ax[0, 1].set_title("stability diagram (θ, F): unstable above")
    return fig


def plot_phase_velocity_vs_froude(froude: ArrayLike, phase_velocity_over_u0: ArrayLike, *,
                                  err: ArrayLike | None = None, theory: pd.DataFrame | None = None) -> Figure:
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
    """
    fig, ax = _fig()
    a = ax[0, 0]
    a.errorbar(froude, phase_velocity_over_u0, yerr=err, fmt="o", ms=4, capsize=2, label="measured")
    if theory is not None:
        a.plot(theory["froude"], theory["c_plus"], "-", label="c+ (gravity waves)")
        for col in (c for c in theory.columns if c.startswith("c0")):
            a.plot(theory["froude"], theory[col], "--", label=f"c0 (kinematic waves){col[2:]}")
    a.set(xlabel="F", ylabel="v_φ / u0", title="phase velocity against Froude number")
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
