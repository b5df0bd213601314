"""Measured cutoffs and dispersion rows for the rheology fit: the observation table and its readers.

An :class:`Observations` table holds one row per measured number: a cutoff frequency f_c of a flow,
or a growth rate sigma(f) or a phase velocity v_phi(f) of a flow at one frequency. A flow is given
by its angle and either its Froude number (``froude``, from the velocity law) or a measured base
state (``h_m`` with ``velocity_m_s``, Forterre & Pouliquen 2003 §5.3), with the errors of those
numbers where the data have them (docs/rheology.md, "Error model").

Two sources are read: a campaign OUTDIR (its per-flow cutoffs, OUTDIR/flows.csv, and its material,
OUTDIR/campaign.json) and a CSV table of a lab's own measurements. :func:`paper_29deg` holds the
paper's own numbers at 29 deg.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from granchute.errors import GranchuteError, PhysicsDomainError
from granchute.materials import GRAVITY_M_S2, Material, get_material

__all__ = [
    "CSV_COLUMNS",
    "KINDS",
    "PAPER_29DEG",
    "Observations",
    "observations_from_frame",
    "paper_29deg",
    "read_campaign_cutoffs",
    "read_cutoff_table",
    "read_sources",
]

Kind = Literal["cutoff", "sigma", "phase_velocity"]
KINDS: tuple[Kind, ...] = ("cutoff", "sigma", "phase_velocity")
"""What a row measures: f_c [Hz], sigma(f) [1/m] or v_phi(f) [m/s]."""

OBS_COLUMNS = ("kind", "theta_deg", "froude", "froude_err", "h_m", "h_err_m", "velocity_m_s",
               "velocity_err_m_s", "frequency_hz", "value", "err", "source")
"""Columns of :attr:`Observations.table` (SI; NaN where a row does not have the number)."""

CSV_COLUMNS = ("theta_deg", "froude", "froude_err", "h_mm", "h_err_mm", "velocity_m_s", "velocity_err_m_s",
               "cutoff_hz", "cutoff_err_hz", "frequency_hz", "sigma_per_m", "sigma_err_per_m",
               "phase_velocity_m_s", "phase_velocity_err_m_s")
"""Columns a cutoff CSV table may hold (docs/rheology.md, "Input table")."""

_MEASURED = (("cutoff", "cutoff_hz", "cutoff_err_hz", 1.0),
             ("sigma", "sigma_per_m", "sigma_err_per_m", 1.0),
             ("phase_velocity", "phase_velocity_m_s", "phase_velocity_err_m_s", 1.0))


@dataclass(frozen=True, eq=False)
class Observations:
    """Measured numbers for the rheology fit.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per measured number, with the columns of :data:`OBS_COLUMNS`: ``kind`` (one of
        :data:`KINDS`), ``theta_deg``, the flow (``froude`` or ``h_m`` with ``velocity_m_s``) and the
        errors of its numbers (0 where unknown), ``frequency_hz`` (sigma and v_phi rows), ``value`` and
        its 1-sigma ``err`` in SI (Hz, 1/m, m/s), and ``source`` (a file name).
    material : Material or None
        The material the source names (a campaign's), or None (a CSV table: the caller chooses).
    notes : tuple of str
        What the readers dropped or assumed (flows without a cutoff, ...).
    """

    table: pd.DataFrame
    material: Material | None = None
    notes: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.table.shape[0])

    @property
    def n_angles(self) -> int:
        """Number of distinct angles."""
        return int(self.table["theta_deg"].nunique())

    def to_frame(self) -> pd.DataFrame:
        """A copy of :attr:`table`."""
        return self.table.copy()

    def to_dict(self) -> list[dict[str, Any]]:
        """One dict per row (NaN as None)."""
        return [{str(k): (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}
                for row in self.table.to_dict(orient="records")]

    @classmethod
    def concat(cls, parts: Sequence[Observations]) -> Observations:
        """Join several sources; their materials must agree (or be absent)."""
        mats = {p.material for p in parts if p.material is not None}
        if len(mats) > 1:
            names = sorted(m.name for m in mats)
            raise PhysicsDomainError(f"the sources name different materials {names}: fit one material at a time, "
                                     f"or give --material to use one for all")
        table = pd.concat([p.table for p in parts], ignore_index=True)
        return cls(table=table, material=next(iter(mats), None), notes=tuple(n for p in parts for n in p.notes))


def _check_rows(table: pd.DataFrame, where: str) -> pd.DataFrame:
    """Validate an observation table: finite positive errors, angles, one flow description per row."""
    if table.empty:
        raise PhysicsDomainError(f"{where}: no measured cutoff, sigma or phase velocity: nothing to fit")
    bad_kind = sorted(set(table["kind"]) - set(KINDS))
    if bad_kind:
        raise PhysicsDomainError(f"{where}: kind {bad_kind} is not one of {list(KINDS)}")
    for col in ("theta_deg", "value"):
        v = table[col].to_numpy(float)
        if not np.all(np.isfinite(v)):
            i = int(np.flatnonzero(~np.isfinite(v))[0])
            raise PhysicsDomainError(f"{where}: row {i + 1} has {col}={v[i]!r}; give a finite number")
    err = table["err"].to_numpy(float)
    if not np.all(np.isfinite(err) & (err > 0)):
        i = int(np.flatnonzero(~(np.isfinite(err) & (err > 0)))[0])
        raise PhysicsDomainError(f"{where}: row {i + 1} ({table['kind'].iloc[i]}) has error {err[i]!r}; every "
                                 f"measured number needs its 1-sigma error > 0 (the fit weights by it)")
    has_f = np.isfinite(table["froude"].to_numpy(float))
    has_hu = np.isfinite(table["h_m"].to_numpy(float)) & np.isfinite(table["velocity_m_s"].to_numpy(float))
    if not np.all(has_f | has_hu):
        i = int(np.flatnonzero(~(has_f | has_hu))[0])
        raise PhysicsDomainError(f"{where}: row {i + 1} gives neither froude nor h_mm with velocity_m_s: "
                                 f"the flow of a cutoff must be known")
    needs_f = table["kind"].to_numpy() != "cutoff"
    fr = table["frequency_hz"].to_numpy(float)
    if np.any(needs_f & ~(np.isfinite(fr) & (fr > 0))):
        i = int(np.flatnonzero(needs_f & ~(np.isfinite(fr) & (fr > 0)))[0])
        raise PhysicsDomainError(f"{where}: row {i + 1} ({table['kind'].iloc[i]}) has frequency_hz={fr[i]!r}; "
                                 f"a sigma or phase-velocity row needs its frequency > 0")
    for col in ("froude_err", "h_err_m", "velocity_err_m_s"):
        e = table[col].to_numpy(float)
        if np.any(~np.isfinite(e) | (e < 0)):
            i = int(np.flatnonzero(~np.isfinite(e) | (e < 0))[0])
            raise PhysicsDomainError(f"{where}: row {i + 1} has {col}={e[i]!r}; an error is >= 0 (leave it empty "
                                     f"for 0)")
    return table.reset_index(drop=True)


def observations_from_frame(df: pd.DataFrame, *, source: str = "table",
                            material: Material | None = None) -> Observations:
    """Observations from a table with the columns of :data:`CSV_COLUMNS` (the CSV's units: mm for h).

    Each row is one flow; it gives a cutoff (``cutoff_hz``, ``cutoff_err_hz``) and/or, at
    ``frequency_hz``, a growth rate (``sigma_per_m``, ``sigma_err_per_m``) and/or a phase velocity
    (``phase_velocity_m_s``, ``phase_velocity_err_m_s``). Empty cells are absent numbers; absent
    errors of ``froude``, ``h_mm`` and ``velocity_m_s`` are 0.
    """
    unknown = sorted(set(df.columns) - set(CSV_COLUMNS))
    if unknown:
        raise PhysicsDomainError(f"{source}: unknown columns {unknown}; a cutoff table has {list(CSV_COLUMNS)}")
    if "theta_deg" not in df.columns:
        raise PhysicsDomainError(f"{source}: no theta_deg column; each row needs its angle")
    d = df.reindex(columns=list(CSV_COLUMNS))
    try:
        d = d.apply(pd.to_numeric, errors="raise")
    except (ValueError, TypeError) as exc:
        raise PhysicsDomainError(f"{source}: a cell is not a number ({exc}); use numbers and empty cells only") from exc
    rows: list[dict[str, Any]] = []
    for i, r in enumerate(d.itertuples(index=False)):
        rd = r._asdict()
        base = {"theta_deg": rd["theta_deg"], "froude": rd["froude"], "froude_err": _zero(rd["froude_err"]),
                "h_m": rd["h_mm"] * 1e-3, "h_err_m": _zero(rd["h_err_mm"]) * 1e-3,
                "velocity_m_s": rd["velocity_m_s"], "velocity_err_m_s": _zero(rd["velocity_err_m_s"]),
                "source": source}
        n_before = len(rows)
        for kind, vcol, ecol, _ in _MEASURED:
            if math.isfinite(rd[vcol]):
                if not math.isfinite(rd[ecol]):
                    raise PhysicsDomainError(f"{source}: row {i + 1} has {vcol}={rd[vcol]:g} but no {ecol}; give "
                                             f"the measurement's 1-sigma error")
                rows.append({**base, "kind": kind, "value": rd[vcol], "err": rd[ecol],
                             "frequency_hz": rd["frequency_hz"] if kind != "cutoff" else math.nan})
        if len(rows) == n_before:
            raise PhysicsDomainError(f"{source}: row {i + 1} has no cutoff_hz, sigma_per_m or phase_velocity_m_s")
    table = pd.DataFrame(rows, columns=list(OBS_COLUMNS))
    return Observations(table=_check_rows(table, source), material=material)


def _zero(v: float) -> float:
    return 0.0 if not math.isfinite(v) else float(v)


def read_cutoff_table(path: str | Path) -> Observations:
    """Read a CSV table of measured cutoffs (and optionally sigma, v_phi rows): :func:`observations_from_frame`."""
    p = Path(path)
    try:
        df = pd.read_csv(p, comment="#", skipinitialspace=True)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise PhysicsDomainError(f"{p}: not a readable CSV table ({' '.join(str(exc).split())})") from exc
    df.columns = [str(c).strip() for c in df.columns]
    return observations_from_frame(df, source=p.name)


def _campaign_material(outdir: Path) -> Material | None:
    spec = outdir / "campaign.json"
    if not spec.exists():
        return None
    try:
        doc = json.loads(spec.read_text())
        value = doc.get("base", {}).get("flow", {}).get("material", "glass-beads")
    except (OSError, ValueError, AttributeError) as exc:
        raise PhysicsDomainError(f"{spec}: not a campaign description ({exc})") from exc
    try:
        return get_material(value)
    except GranchuteError as exc:
        raise PhysicsDomainError(f"{spec}: its material is invalid: {exc}") from exc


def read_campaign_cutoffs(outdir: str | Path) -> Observations:
    """The per-flow cutoffs of a campaign OUTDIR (OUTDIR/flows.csv) and its material (OUTDIR/campaign.json).

    Each flow is taken as the measured base state (h, u) the campaign ran; flows whose cutoff could
    not be measured (``cutoff_reason`` set) are left out with a note.
    """
    out = Path(outdir)
    flows_path = out / "flows.csv"
    if not flows_path.exists():
        raise PhysicsDomainError(f"{out}: no flows.csv; run `granchute campaign ... -o {out}` to the end "
                                 f"(or --resume it) first")
    flows = pd.read_csv(flows_path)
    need = {"theta_deg", "froude", "h_m", "cutoff_frequency_hz", "cutoff_frequency_err_hz"}
    if not need <= set(flows.columns):
        raise PhysicsDomainError(f"{flows_path}: misses columns {sorted(need - set(flows.columns))}")
    fc = pd.to_numeric(flows["cutoff_frequency_hz"], errors="coerce").to_numpy(float)
    fe = pd.to_numeric(flows["cutoff_frequency_err_hz"], errors="coerce").to_numpy(float)
    ok = np.isfinite(fc) & np.isfinite(fe) & (fe > 0)
    notes = []
    if not np.all(ok):
        dropped = [f"theta_deg={t:g}, F={F:g}" for t, F in zip(flows["theta_deg"][~ok], flows["froude"][~ok],
                                                               strict=True)]
        notes.append(f"{out.name}: {len(dropped)} flow(s) without a measured cutoff left out ({'; '.join(dropped)})")
    f = flows[ok]
    th = f["theta_deg"].to_numpy(float)
    h = f["h_m"].to_numpy(float)
    u = f["froude"].to_numpy(float) * np.sqrt(GRAVITY_M_S2 * h * np.cos(np.radians(th)))
    n = th.size
    table = pd.DataFrame({"kind": ["cutoff"] * n, "theta_deg": th, "froude": np.full(n, np.nan),
                          "froude_err": np.zeros(n), "h_m": h, "h_err_m": np.zeros(n), "velocity_m_s": u,
                          "velocity_err_m_s": np.zeros(n), "frequency_hz": np.full(n, np.nan),
                          "value": fc[ok], "err": fe[ok], "source": [out.name] * n}, columns=list(OBS_COLUMNS))
    return Observations(table=_check_rows(table, str(flows_path)), material=_campaign_material(out),
                        notes=tuple(notes))


def read_sources(sources: Sequence[str | Path]) -> Observations:
    """Campaign OUTDIRs (folders) and CSV tables (files), joined."""
    if not sources:
        raise PhysicsDomainError("no source given: name a campaign OUTDIR or a CSV table of cutoffs")
    parts = []
    for s in sources:
        p = Path(s)
        if p.is_dir():
            parts.append(read_campaign_cutoffs(p))
        elif p.is_file():
            parts.append(read_cutoff_table(p))
        else:
            raise PhysicsDomainError(f"{p}: no such campaign OUTDIR or CSV table")
    return Observations.concat(parts)


# ====================================================================== the paper's own numbers
_EPS_DH_MM = 0.05  # precision of delta h (Forterre & Pouliquen 2003, §3.3)
_A1_MM = 0.25      # typical forced deformation (§3.2): amplitude at the first probe
_DX_CM = 60.0      # probe separation for sigma (§5.1)


def _sigma_err_per_cm(sigma_per_cm: float) -> float:
    """1-sigma error of sigma = ln(a2/a1)/dx from delta h to 0.05 mm at both probes."""
    a2 = _A1_MM * math.exp(sigma_per_cm * _DX_CM)
    return math.hypot(_EPS_DH_MM / _A1_MM, _EPS_DH_MM / a2) / _DX_CM


PAPER_29DEG: tuple[dict[str, float], ...] = (
    {"frequency_hz": math.nan, "cutoff_hz": 7.0, "cutoff_err_hz": 0.5},
    *({"frequency_hz": f, "sigma_per_m": 100 * s, "sigma_err_per_m": 100 * _sigma_err_per_cm(s)}
      for f, s in ((2.0, 0.0194), (5.0, 0.0110), (7.0, 0.0001), (12.0, -0.0389))),
    {"frequency_hz": 5.0, "phase_velocity_m_s": 0.45, "phase_velocity_err_m_s": 0.02},
)
"""Forterre & Pouliquen (2003) at theta = 29 deg, h = 5.3 mm, u = 21.7 cm/s (figure 13 caption; §5.1
gives u ~ 22 cm/s), glass beads.

- f_c = 7 Hz to about 0.5 Hz (§5.1, "determined with a precision of about 0.5 Hz");
- sigma = 0.0194, 0.0110, 0.0001, -0.0389 cm^-1 at 2, 5, 7, 12 Hz (figure 10 caption), each with the
  error of ln(a2/a1)/dx when delta h is known to 0.05 mm (§3.3) at two probes 60 cm apart (§5.1)
  and the first amplitude is the typical forced 0.25 mm (§3.2): 0.35, 0.38, 0.47, 3.4 m^-1;
- v_phi ~ 45 cm/s (§5.1), "almost independent of the frequency"; the paper gives no error: it is
  read as 45 +/- 2 cm/s (the last digit, rounded up: an assumption) at 5 Hz, the middle of the range.

The base state carries h to 0.05 mm (the precision of delta h, taken for h: an assumption) and u to
0.2 cm/s (u = Q/h with h to 1 %: an assumption).
"""

_PAPER_FLOW = {"theta_deg": 29.0, "h_mm": 5.3, "h_err_mm": 0.05, "velocity_m_s": 0.217, "velocity_err_m_s": 0.002}


def paper_29deg(*, kinds: Sequence[Kind] = KINDS) -> Observations:
    """The paper's own numbers at 29 deg (:data:`PAPER_29DEG`) as observations, glass beads.

    Parameters
    ----------
    kinds : sequence of {"cutoff", "sigma", "phase_velocity"}
        Which measured numbers to keep (all by default).
    """
    df = pd.DataFrame([{**_PAPER_FLOW, **row} for row in PAPER_29DEG])
    obs = observations_from_frame(df, source="Forterre & Pouliquen 2003, 29 deg", material=get_material("glass-beads"))
    bad = sorted(set(kinds) - set(KINDS))
    if bad:
        raise PhysicsDomainError(f"kinds {bad} are not among {list(KINDS)}")
    keep = obs.table[obs.table["kind"].isin(list(kinds))].reset_index(drop=True)
    return Observations(table=_check_rows(keep, "paper_29deg"), material=obs.material)
