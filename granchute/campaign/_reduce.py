"""Reductions of a campaign's run tables: the cutoff of each flow, then the threshold of each angle.

Each flow's cutoff frequency comes from the fundamental's sigma(f) of its runs (the multi-probe fit
first, else the first probe pair); each angle's neutral curve is then extrapolated to f_c -> 0
(Forterre & Pouliquen 2003, figures 12 and 14; :mod:`granchute.threshold`).

**Linearity check.** A campaign with a ``[linearity]`` table runs every point (flow, forcing
frequency) twice, at two forcing amplitudes; the run with the lower index is the base amplitude.
In the linear regime sigma does not depend on the amplitude, so a point whose two growth rates
differ by more than :data:`LINEARITY_SIGMAS` times their combined 1-sigma error is marked
``"nonlinear"`` (paper §3.2: the air jet's strong harmonics at low frequency interact nonlinearly).
The cutoffs, and so the thresholds, leave those points out unless asked not to.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from granchute.threshold import Threshold, cutoff_frequency, extrapolate_threshold

__all__ = ["FLOW_COLUMNS", "LINEARITY_SIGMAS", "flows_frame", "fundamental_rows", "thresholds_from_flows"]

FLOW_COLUMNS = ("theta_deg", "froude", "h_m", "cutoff_frequency_hz", "cutoff_frequency_err_hz")
"""Columns of an empty flows table (a non-empty one also has n_frequencies and the cutoff's fields)."""

LINEARITY_SIGMAS = 3.0
"""A point is nonlinear when |sigma(A2) - sigma(A1)| exceeds this many combined 1-sigma errors."""

_POINT = ["theta_deg", "sweep_froude", "sweep_h_mm", "frequency_hz_forcing"]
_FLOW = ["theta_deg", "sweep_froude", "sweep_h_mm"]


def _fundamental_per_run(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per run: the fundamental's multi-probe fit, or its first probe pair where no fit exists."""
    fund = runs[runs["harmonic"] == 1]
    rank = (fund["method"] != "fit").astype(int)  # fits first
    return (fund.assign(_rank=rank).sort_values(["run", "_rank"], kind="stable").drop_duplicates("run")
            .drop(columns="_rank"))


def _repeat_of(runs: pd.DataFrame) -> dict[int, int]:
    """Base run -> its linearity repeat (the next run of the same flow and forcing frequency)."""
    ids = runs[["run", *_POINT]].drop_duplicates("run").sort_values("run", kind="stable")
    out: dict[int, int] = {}
    for _, grp in ids.groupby(_POINT, dropna=False, sort=False):
        r = grp["run"].to_numpy()
        if r.size >= 2:
            out[int(r[0])] = int(r[1])
    return out


def fundamental_rows(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per sweep point at the base amplitude: the fundamental (multi-probe fit first), with its linearity.

    Returns
    -------
    DataFrame
        The run table's columns, plus ``second_amplitude_run`` (the repeat's run index),
        ``sigma_second_amplitude_per_m`` and its ``_err``, ``sigma_amplitude_shift_per_m`` =
        sigma(second amplitude) - sigma(base) and its ``_err`` (errors added in quadrature), and
        ``linearity``: ``"linear"``, ``"nonlinear"`` (shift above :data:`LINEARITY_SIGMAS` errors),
        or None (no repeat, or a growth rate missing). Without a linearity check these are null.
    """
    per_run = _fundamental_per_run(runs)
    repeat = _repeat_of(runs)
    base = per_run[~per_run["run"].isin(set(repeat.values()))].copy()
    by_run = per_run.set_index("run")
    rep = pd.Series([repeat.get(int(r)) for r in base["run"]], index=base.index, dtype="Int64")
    found = rep.notna() & rep.isin(by_run.index)
    s2 = pd.Series(np.nan, index=base.index)
    e2 = pd.Series(np.nan, index=base.index)
    s2[found] = pd.to_numeric(by_run.loc[rep[found].astype(int), "sigma_per_m"]).to_numpy(float)
    e2[found] = pd.to_numeric(by_run.loc[rep[found].astype(int), "sigma_err_per_m"]).to_numpy(float)
    shift = s2 - pd.to_numeric(base["sigma_per_m"])
    err = pd.Series(np.hypot(e2, pd.to_numeric(base["sigma_err_per_m"])), index=base.index)
    known = shift.notna() & err.notna()
    verdict = np.where(np.abs(shift) > LINEARITY_SIGMAS * err, "nonlinear", "linear")
    base["second_amplitude_run"] = rep
    base["sigma_second_amplitude_per_m"] = s2
    base["sigma_second_amplitude_err_per_m"] = e2
    base["sigma_amplitude_shift_per_m"] = shift
    base["sigma_amplitude_shift_err_per_m"] = err
    base["linearity"] = pd.Series(verdict, index=base.index, dtype=object).where(known, None)
    return base


def flows_frame(runs: pd.DataFrame, *, exclude_nonlinear: bool = True) -> pd.DataFrame:
    """Cutoff frequency of each flow from its runs' sigma(f) (fundamental, multi-probe fit first).

    Parameters
    ----------
    runs : DataFrame
        The campaign's run tables.
    exclude_nonlinear : bool, keyword-only
        Leave points marked ``"nonlinear"`` by the linearity check out of the cutoff fit (only a
        campaign with ``[linearity]`` marks any). ``n_frequencies`` counts the points used; a
        campaign with a linearity check adds ``n_nonlinear``, the points marked on the flow.
    """
    rows = []
    if runs.empty:
        return pd.DataFrame(columns=list(FLOW_COLUMNS))
    fund = fundamental_rows(runs)
    checked = bool(fund["linearity"].notna().any())
    for key, grp in fund.groupby(_FLOW, dropna=False, sort=True):
        nonlinear = grp["linearity"] == "nonlinear"
        sel = (grp[~nonlinear] if exclude_nonlinear else grp).sort_values("frequency_hz")
        c = cutoff_frequency(sel["frequency_hz"].to_numpy(float), pd.to_numeric(sel["sigma_per_m"]).to_numpy(float),
                             pd.to_numeric(sel["sigma_err_per_m"]).to_numpy(float))
        row = {"theta_deg": key[0], "froude": float(grp["froude"].iloc[0]), "h_m": float(grp["h_m"].iloc[0]),
               "n_frequencies": int(sel.shape[0]), **c.to_dict()}
        if checked:
            row["n_nonlinear"] = int(nonlinear.sum())
        rows.append(row)
    return pd.DataFrame(rows)


def thresholds_from_flows(flows: pd.DataFrame, runs: pd.DataFrame | None = None) -> list[Threshold]:
    """Extrapolate each angle's neutral curves to f_c -> 0 (Forterre & Pouliquen 2003, figures 12 and 14).

    ``runs`` (the campaign's run tables) gives the number of runs per angle; without it, the
    number of frequencies with a usable fundamental is counted.
    """
    out = []
    for _, grp in flows.groupby("theta_deg", sort=True):
        th = float(grp["theta_deg"].iloc[0])
        if runs is not None and not runs.empty:
            n_runs = int(runs.loc[runs["theta_deg"] == th, "run"].nunique())
        else:
            n_runs = int(grp["n_frequencies"].sum())
        out.append(extrapolate_threshold(th, grp["froude"].to_numpy(float), grp["h_m"].to_numpy(float),
                                         grp["cutoff_frequency_hz"].tolist(), grp["cutoff_frequency_err_hz"].tolist(),
                                         n_runs=n_runs))
    return out
