"""The resumable store of a campaign: OUTDIR/campaign.json and one file per finished run.

OUTDIR/campaign.json holds the campaign; OUTDIR/runs/run-NNNNN.{parquet,csv} one small table per
finished run, written atomically as each completes (Parquet when pyarrow is installed, CSV
otherwise; both hold the columns of :data:`granchute.campaign._schema.RUN_COLUMNS` in their
declared dtypes). An OUTDIR that already holds results is refused unless resuming.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from granchute._fileio import atomic_path, atomic_write_text
from granchute.campaign._schema import conform, read_csv_table
from granchute.errors import CampaignError, OptionError

if TYPE_CHECKING:
    from granchute.campaign._sweep import Campaign

__all__ = ["STORE_FORMATS", "RunStore", "default_format", "prepare_outdir"]

STORE_FORMATS = ("parquet", "csv")
"""File formats of the per-run tables."""


def default_format() -> str:
    """``"parquet"`` when pyarrow can be imported, else ``"csv"``."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return "csv"
    return "parquet"


class RunStore:
    """Per-run result files under OUTDIR/runs, written atomically.

    Parameters
    ----------
    outdir : Path
        The campaign's result folder.
    fmt : {"parquet", "csv"}, optional
        Format of the files written; default :func:`default_format`. Both formats are read.
    """

    def __init__(self, outdir: Path, *, fmt: str | None = None) -> None:
        fmt = default_format() if fmt is None else fmt
        if fmt not in STORE_FORMATS:
            raise OptionError(f"fmt={fmt!r} is not a run-store format: use one of {list(STORE_FORMATS)}")
        self.outdir = outdir
        self.dir = outdir / "runs"
        self.fmt = fmt

    def path(self, index: int) -> Path:
        """File of run ``index``."""
        return self.dir / f"run-{index:05d}.{self.fmt}"

    def done(self) -> dict[int, pd.DataFrame]:
        """Finished runs found on disk (either format), in their declared dtypes."""
        out: dict[int, pd.DataFrame] = {}
        if not self.dir.is_dir():
            return out
        for p in sorted(self.dir.glob("run-*.*")):
            if p.name.startswith("."):
                continue
            idx = int(p.stem.split("-")[1])
            out[idx] = conform(pd.read_parquet(p)) if p.suffix == ".parquet" else read_csv_table(p)
        return out

    def write(self, index: int, df: pd.DataFrame) -> Path:
        """Write one run's table atomically."""
        path = self.path(index)
        with atomic_path(path) as tmp:
            if self.fmt == "parquet":
                df.to_parquet(tmp, index=False)
            else:
                df.to_csv(tmp, index=False)
        return path


def prepare_outdir(outdir: Path, campaign: Campaign, resume: bool) -> None:
    """Create OUTDIR with its campaign.json; refuse one holding results unless resuming the same campaign."""
    spec_path = outdir / "campaign.json"
    has_results = spec_path.exists() or (outdir / "runs").is_dir()
    if has_results and not resume:
        raise CampaignError(
            f"{outdir} already holds campaign results; nothing is overwritten: give --resume to continue "
            f"that campaign, or choose another -o OUTDIR"
        )
    if resume and spec_path.exists():
        stored = json.loads(spec_path.read_text())
        if stored != json.loads(json.dumps(campaign.to_dict())):
            raise CampaignError(
                f"{outdir} holds a different campaign than the one given; --resume needs the same CAMPAIGN.toml "
                f"(or use another -o OUTDIR)"
            )
    outdir.mkdir(parents=True, exist_ok=True)
    if not spec_path.exists():
        atomic_write_text(spec_path, json.dumps(campaign.to_dict(), indent=2))
