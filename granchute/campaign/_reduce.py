"""Reductions of a campaign's run tables: the cutoff of each flow, then the threshold of each angle.

Each flow's cutoff frequency comes from the fundamental's sigma(f) of its runs (the multi-probe fit
first, else the first probe pair); each angle's neutral curve is then extrapolated to f_c -> 0
(Forterre & Pouliquen 2003, figures 12 and 14; :mod:`granchute.threshold`).
"""

from __future__ import annotations

import pandas as pd

from granchute.threshold import Threshold, cutoff_frequency, extrapolate_threshold

__all__ = ["FLOW_COLUMNS", "flows_frame", "fundamental_rows", "thresholds_from_flows"]

FLOW_COLUMNS = ("theta_deg", "froude", "h_m", "cutoff_frequency_hz", "cutoff_frequency_err_hz")
"""Columns of an empty flows table (a non-empty one also has n_frequencies and the cutoff's fields)."""


def fundamental_rows(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per run: the fundamental's multi-probe fit, or its first probe pair where no fit exists."""
    fund = runs[runs["harmonic"] == 1]
    rank = (fund["method"] != "fit").astype(int)  # fits first
    return (fund.assign(_rank=rank).sort_values(["run", "_rank"], kind="stable").drop_duplicates("run")
            .drop(columns="_rank"))


def flows_frame(runs: pd.DataFrame) -> pd.DataFrame:
    """Cutoff frequency of each flow from its runs' sigma(f) (fundamental, multi-probe fit first)."""
    rows = []
    if runs.empty:
        return pd.DataFrame(columns=list(FLOW_COLUMNS))
    key_cols = ["theta_deg", "sweep_froude", "sweep_h_mm"]
    for key, grp in fundamental_rows(runs).groupby(key_cols, dropna=False, sort=True):
        sel = grp.sort_values("frequency_hz")
        c = cutoff_frequency(sel["frequency_hz"].to_numpy(float), pd.to_numeric(sel["sigma_per_m"]).to_numpy(float),
                             pd.to_numeric(sel["sigma_err_per_m"]).to_numpy(float))
        rows.append({"theta_deg": key[0], "froude": float(grp["froude"].iloc[0]), "h_m": float(grp["h_m"].iloc[0]),
                     "n_frequencies": int(sel.shape[0]), **c.to_dict()})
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
