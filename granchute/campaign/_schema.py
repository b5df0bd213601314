"""The run table's declared columns: one schema for the Parquet store and the CSV store.

Every run writes one small table (one row per harmonic and probe pair or fit) with the columns
below (``docs/cli.md``, "campaign"). :func:`conform` gives each declared column its dtype when the
table is made and again when it is read back, so that a resumed campaign returns the same table
from either store: floats are ``float64`` (NaN when missing), counts ``int64`` (``Int64`` when a
value may be missing), text is ``object`` with ``None`` when missing (CSV cannot tell an empty
string from a missing one: an empty text reads back as ``None``, except in ``warnings``, where no
warning is ``""``). Columns an experiment function adds beyond these pass through as they are.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import pandas as pd

__all__ = ["RUN_COLUMNS", "Column", "conform", "read_csv_table"]


class Column(NamedTuple):
    """One declared column of a run table.

    Attributes
    ----------
    name : str
        Column name.
    dtype : {"int64", "Int64", "float64", "str"}
        Its dtype (``"str"``: Python strings in an ``object`` column).
    missing : object
        What a missing text value is (``None``, or ``""`` for ``warnings``); NaN for numbers.
    doc : str
        Meaning and unit.
    """

    name: str
    dtype: str
    doc: str
    missing: Any = None


RUN_COLUMNS: tuple[Column, ...] = (
    Column("run", "int64", "index of the run in the sweep"),
    Column("seed", "int64", "seed of the run"),
    Column("theta_deg", "float64", "inclination [deg]"),
    Column("frequency_hz_forcing", "float64", "forcing frequency of the run [Hz]"),
    Column("recording", "str", "recording name, None for a virtual run"),
    Column("harmonic", "int64", "harmonic number k"),
    Column("frequency_hz", "float64", "frequency of the harmonic [Hz]"),
    Column("probe_indices", "str", "probes used, comma-separated (\"0,1,2\")"),
    Column("method", "str", "\"pair\" or \"fit\""),
    Column("extraction", "str", "harmonic extraction (\"lsq\" or \"fft\")"),
    Column("sigma_per_m", "float64", "spatial growth rate [1/m]"),
    Column("sigma_err_per_m", "float64", "its 1-sigma error [1/m]"),
    Column("phase_velocity_m_s", "float64", "phase velocity [m/s]"),
    Column("phase_velocity_err_m_s", "float64", "its 1-sigma error [m/s]"),
    Column("cycle_resolution", "str", "how the cycle count was fixed, None when unresolved"),
    Column("cycle_margin", "float64", "distance to the next cycle-count ambiguity [cycles]"),
    Column("cycles", "Int64", "whole cycles in the phase difference"),
    Column("delta_phase_rad", "float64", "unwrapped phase difference of a pair [rad]"),
    Column("chi2", "float64", "chi^2 of the amplitude fit"),
    Column("froude", "float64", "Froude number of the flow"),
    Column("h_m", "float64", "base thickness [m]"),
    Column("velocity_m_s", "float64", "base velocity [m/s]"),
    Column("speed_guess_m_s", "float64", "phase-velocity guess given to the analysis [m/s]"),
    Column("speed_guess_source", "str", "\"sweep\", \"theory\", or None"),
    Column("warnings", "str", "the analysis' warnings joined by \" | \"", ""),
    Column("flow_path", "str", "\"linear\" or \"nonlinear\""),
    Column("compute_s", "float64", "wall time of the run [s]"),
    Column("sweep_froude", "float64", "the swept Froude number, NaN when froude is not swept"),
    Column("sweep_h_mm", "float64", "the swept thickness [mm], NaN when h_mm is not swept"),
)
"""The declared columns of a run table, in the order a run writes them."""

_BY_NAME = {c.name: c for c in RUN_COLUMNS}


def _text(values: pd.Series, missing: Any) -> pd.Series:
    obj = values.astype(object)
    return obj.where(obj.notna(), missing).map(lambda v: v if v is missing else str(v))


def conform(df: pd.DataFrame) -> pd.DataFrame:
    """The table with every declared column in its declared dtype (other columns unchanged)."""
    out = df.copy()
    for name in out.columns:
        col = _BY_NAME.get(name)
        if col is None:
            continue
        if col.dtype == "str":
            out[name] = _text(out[name], col.missing)
        elif col.dtype == "float64":
            out[name] = pd.to_numeric(out[name]).astype("float64")
        else:
            out[name] = out[name].astype(col.dtype)  # type: ignore[call-overload]
    return out


def read_csv_table(path: Any) -> pd.DataFrame:
    """A run table written as CSV, read back with the declared dtypes (only an empty field is missing)."""
    text = {c.name: object for c in RUN_COLUMNS if c.dtype == "str"}
    return conform(pd.read_csv(path, dtype=text, keep_default_na=False, na_values=[""]))
