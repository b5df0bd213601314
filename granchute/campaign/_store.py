"""The resumable store of a campaign: OUTDIR/campaign.json and one file per finished run.

OUTDIR/campaign.json holds the campaign and its fingerprint; OUTDIR/runs/run-NNNNN.{parquet,csv}
one small table per finished run, written atomically as each completes (Parquet when pyarrow is
installed, CSV otherwise; both hold the columns of :data:`granchute.campaign._schema.RUN_COLUMNS`
in their declared dtypes).

**Identity.** The fingerprint is the SHA-256 of the canonical campaign (``base`` and ``sweep`` as
JSON with sorted keys) and of granchute's version (a release may change the numbers). Every run
file carries it with its run index: Parquet in its key-value metadata (``granchute.campaign``,
``granchute.run``, ``granchute.version``), CSV in a first comment line
``# granchute campaign=<fingerprint> run=<index> version=<version>``. ``--resume`` takes only the run
files of the campaign given: a file of another campaign, a run index outside the campaign, a
name granchute does not write in ``runs/``, or an empty or corrupt file is refused by name, with
the way out (a corrupt file is deleted and its run computed again). A missing campaign.json is
rebuilt only when every run file carries the given campaign's fingerprint.

**One writer.** OUTDIR is taken with OUTDIR/.granchute.lock, created with ``O_EXCL`` and holding
the pid, host and process start time of its owner; a second campaign into the same folder is
refused with the owner's pid and host. A lock left by a dead process on this host is taken over
with a warning. A start that fails before the first run (an unreachable scheduler, a refused
folder) leaves the folder as it was: the folders it made are removed again.

**Nothing granchute did not write is overwritten.** A fresh campaign is refused in a folder holding
campaign.json, runs/, flows.csv, thresholds.csv or result.json; other files there are kept as they
are. On resume, flows.csv, thresholds.csv and result.json are replaced only when their SHA-256 is
one campaign.json records as written by this campaign; any other file of those names is refused.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import socket
import time
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from granchute._fileio import atomic_path, atomic_write_text
from granchute.campaign._schema import conform, read_csv_table
from granchute.errors import CampaignError, GranchuteWarning, OptionError

if TYPE_CHECKING:
    from granchute.campaign._sweep import Campaign

__all__ = ["LOCK_NAME", "OUTPUT_NAMES", "STORE_FORMATS", "OutdirLock", "RunStore", "default_format",
           "fingerprint", "open_store"]

STORE_FORMATS = ("parquet", "csv")
"""File formats of the per-run tables."""
OUTPUT_NAMES = ("flows.csv", "thresholds.csv", "result.json")
"""The result files a campaign writes in OUTDIR besides campaign.json and runs/."""
LOCK_NAME = ".granchute.lock"
"""The lock file of a campaign writing into OUTDIR."""
_RUN_NAME = re.compile(r"run-(\d{5,})\.(parquet|csv)")
_CSV_TAG = re.compile(r"# granchute campaign=(\w+) run=(\d+) version=(\S+)")


def default_format() -> str:
    """``"parquet"`` when pyarrow can be imported, else ``"csv"``."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return "csv"
    return "parquet"


def numbers_version() -> str:
    """The granchute version that the fingerprint includes (any release may change the numbers)."""
    import granchute

    return granchute.__version__


def fingerprint(campaign: Campaign) -> str:
    """The campaign's identity: SHA-256 (first 16 hex digits) of its canonical JSON and granchute's version."""
    doc = {"campaign": campaign.to_dict(), "granchute": numbers_version()}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


class RunStore:
    """Per-run result files under OUTDIR/runs, written atomically and tagged with the campaign.

    Parameters
    ----------
    outdir : Path
        The campaign's result folder.
    fmt : {"parquet", "csv"}, optional
        Format of the files written; default :func:`default_format`. Both formats are read.
    campaign_fingerprint : str, optional
        The campaign's :func:`fingerprint`, written into every run file and required of every file
        read; None writes no tag and reads any run file (``granchute report``).
    """

    def __init__(self, outdir: Path, *, fmt: str | None = None, campaign_fingerprint: str | None = None) -> None:
        fmt = default_format() if fmt is None else fmt
        if fmt not in STORE_FORMATS:
            raise OptionError(f"fmt={fmt!r} is not a run-store format: use one of {list(STORE_FORMATS)}")
        self.outdir = Path(outdir)
        self.dir = self.outdir / "runs"
        self.fmt = fmt
        self.fingerprint = campaign_fingerprint

    def path(self, index: int) -> Path:
        """File of run ``index``."""
        return self.dir / f"run-{index:05d}.{self.fmt}"

    def done(self, indices: Iterable[int] | None = None) -> dict[int, pd.DataFrame]:
        """Finished runs found on disk (either format), in their declared dtypes.

        Parameters
        ----------
        indices : iterable of int, optional
            The campaign's run indices; a run file outside them is refused.

        Raises
        ------
        CampaignError
            For a file in ``runs/`` granchute does not write, a run outside ``indices``, a run
            written twice, an empty or corrupt file, or one of another campaign (when the store
            has a fingerprint); the message names the file and the way out.
        """
        if not self.dir.exists():
            return {}
        if not self.dir.is_dir():
            raise CampaignError(f"{self.dir} is not a folder of run files granchute writes; move it away, or give "
                                f"another -o OUTDIR")
        allowed = None if indices is None else set(indices)
        seen: dict[int, Path] = {}
        for p in sorted(self.dir.iterdir()):  # every name checked before any file is read
            if p.name.startswith("."):  # an interrupted atomic write's temporary file
                continue
            m = _RUN_NAME.fullmatch(p.name)
            if m is None or not p.is_file():
                raise CampaignError(f"{p} is not a run file granchute writes; move it out of {self.dir}")
            idx = int(m.group(1))
            if allowed is not None and idx not in allowed:
                span = f"{min(allowed)}-{max(allowed)}" if allowed else "none"
                raise CampaignError(f"{p} is run {idx}, outside this campaign's runs ({span}): it belongs to "
                                    f"another campaign; move it away or give another -o OUTDIR")
            if idx in seen:
                raise CampaignError(f"run {idx} is stored twice ({seen[idx].name} and {p.name}) in {self.dir}; "
                                    f"delete one (--resume computes a deleted run again)")
            seen[idx] = p
        return {idx: self._read(p, idx) for idx, p in sorted(seen.items())}

    def _read(self, p: Path, idx: int) -> pd.DataFrame:
        """One run file, its tag checked against the store's fingerprint and the file's index."""
        way_out = "delete it: --resume computes that run again"
        try:
            if p.stat().st_size == 0:
                raise ValueError("the file is empty")
            if p.suffix == ".parquet":
                import pyarrow.parquet as pq

                table = pq.read_table(p)
                meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
                tag = (meta.get("granchute.campaign"), meta.get("granchute.run"))
                df = conform(table.to_pandas())
            else:
                with open(p, encoding="utf-8", newline="") as fh:
                    first = fh.readline()
                    m = _CSV_TAG.fullmatch(first.rstrip("\r\n"))
                    if m is None:
                        fh.seek(0)
                    tag = (m.group(1), m.group(2)) if m else (None, None)
                    df = read_csv_table(fh)
        except ImportError as exc:
            raise CampaignError(f"{p} is a Parquet run file and pyarrow is not installed; "
                                f"pip install pyarrow, or {way_out}") from exc
        except Exception as exc:  # any reader's failure on a damaged file
            raise CampaignError(f"{p} is not a readable run file ({_first_line(exc)}); {way_out}") from exc
        if self.fingerprint is not None:
            if tag[0] is None:
                raise CampaignError(f"{p} carries no campaign fingerprint (not written by this granchute); "
                                    f"give another -o OUTDIR, or {way_out}")
            if tag[0] != self.fingerprint:
                raise CampaignError(f"{p} belongs to another campaign (fingerprint {tag[0]}, this campaign's is "
                                    f"{self.fingerprint}); give that campaign's CAMPAIGN.toml, or another -o OUTDIR")
        runs = set(df["run"].tolist()) if "run" in df.columns else set()
        if (tag[1] is not None and tag[1] != str(idx)) or (runs and runs != {idx}):
            raise CampaignError(f"{p} holds run {tag[1] or sorted(runs)}, not run {idx} (a renamed file?); {way_out}")
        return df

    def write(self, index: int, df: pd.DataFrame) -> Path:
        """Write one run's table atomically, tagged with the campaign's fingerprint and the run index."""
        path = self.path(index)
        with atomic_path(path) as tmp:
            if self.fmt == "parquet":
                import pyarrow as pa
                import pyarrow.parquet as pq

                table = pa.Table.from_pandas(df, preserve_index=False)
                if self.fingerprint is not None:
                    meta = dict(table.schema.metadata or {})
                    meta.update({b"granchute.campaign": self.fingerprint.encode(),
                                 b"granchute.run": str(index).encode(),
                                 b"granchute.version": numbers_version().encode()})
                    table = table.replace_schema_metadata(meta)
                pq.write_table(table, tmp)
            else:
                with open(tmp, "w", encoding="utf-8", newline="") as fh:
                    if self.fingerprint is not None:
                        fh.write(f"# granchute campaign={self.fingerprint} run={index} version={numbers_version()}\n")
                    df.to_csv(fh, index=False)
        return path


# ============================================================================ the lock
def _proc_start(pid: int) -> str | None:
    """The start time of process ``pid`` (clock ticks since boot, Linux), None where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]


def _alive(pid: int, start: str | None) -> bool:
    """Whether process ``pid`` runs (and is the same process, when its start time is known)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    now = _proc_start(pid)
    return start is None or now is None or now == start


class OutdirLock:
    """OUTDIR/.granchute.lock, taken with ``O_EXCL`` for the life of a campaign (a context manager).

    Entering creates OUTDIR (and its missing parents) and the lock; leaving removes the lock, and
    the folders entering made if they are empty again (a failed start leaves no trace).

    Raises
    ------
    CampaignError
        When another live process holds the lock (named by pid and host), or the lock is unreadable.
    """

    def __init__(self, outdir: Path) -> None:
        self.outdir = Path(outdir)
        self.path = self.outdir / LOCK_NAME
        self._made: list[Path] = []
        self._held = False

    def __enter__(self) -> OutdirLock:
        d = self.outdir.absolute()
        while not d.exists():
            self._made.append(d)
            d = d.parent
        try:
            self.outdir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CampaignError(f"cannot create -o {self.outdir} ({_first_line(exc)}); choose another -o OUTDIR") \
                from exc
        if not self.outdir.is_dir():
            raise CampaignError(f"-o {self.outdir} is not a folder; choose another -o OUTDIR")
        try:
            self._take()
        except BaseException:
            self._cleanup()
            raise
        return self

    def _take(self) -> None:
        me = {"pid": os.getpid(), "host": socket.gethostname(), "start": _proc_start(os.getpid()),
              "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                self._check_owner()
                continue
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(json.dumps(me))
            self._held = True
            return
        raise CampaignError(f"cannot take the lock {self.path}; if no campaign writes into {self.outdir}, delete it")

    def _check_owner(self) -> None:
        """Refuse a live owner; remove a dead one's lock (on this host) with a warning."""
        info: dict[str, Any] = {}
        for _ in range(20):  # the owner may be writing its line right now
            try:
                info = json.loads(self.path.read_text(encoding="utf-8"))
                break
            except FileNotFoundError:
                return
            except (OSError, ValueError):
                time.sleep(0.05)
        way = f"if no campaign writes into {self.outdir}, delete {self.path}"
        if not isinstance(info, dict) or not isinstance(info.get("pid"), int):
            raise CampaignError(f"{self.outdir} is locked by {self.path}, which is not a lock granchute writes; {way}")
        pid, host = info["pid"], info.get("host")
        if host == socket.gethostname() and not _alive(pid, info.get("start")):
            warnings.warn(f"{self.outdir}: taking over the lock of granchute pid {pid} on {host}, which is no "
                          f"longer running (since {info.get('since')})", GranchuteWarning, stacklevel=4)
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
            return
        raise CampaignError(f"{self.outdir} is in use by granchute pid {pid} on {host} (since {info.get('since')}); "
                            f"wait for it to finish, or {way}")

    def __exit__(self, *exc: object) -> None:
        self._cleanup()

    def _cleanup(self) -> None:
        if self._held:
            with contextlib.suppress(OSError, ValueError):
                if json.loads(self.path.read_text(encoding="utf-8")).get("pid") == os.getpid():
                    self.path.unlink()
            self._held = False
        for d in self._made:  # innermost first
            with contextlib.suppress(OSError):
                d.rmdir()
        self._made = []


# ============================================================================ opening a campaign's folder
def _read_spec(spec_path: Path) -> dict[str, Any]:
    try:
        stored = json.loads(spec_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CampaignError(f"{spec_path} is not a campaign file granchute wrote ({_first_line(exc)}); move it "
                            f"away (--resume rebuilds it from the run files) or give another -o OUTDIR") from exc
    if not isinstance(stored, dict) or "base" not in stored:
        raise CampaignError(f"{spec_path} is not a campaign file granchute wrote; move it away (--resume rebuilds "
                            f"it from the run files) or give another -o OUTDIR")
    return stored


def _check_spec(stored: dict[str, Any], campaign: Campaign, fp: str, outdir: Path) -> None:
    if stored.get("fingerprint") == fp:
        return
    same = {"base": stored.get("base"), "sweep": stored.get("sweep")} == json.loads(json.dumps(campaign.to_dict()))
    if same:
        raise CampaignError(f"{outdir} holds this campaign as computed by granchute "
                            f"{stored.get('granchute_version', 'before 0.1.0')}, whose numbers may differ; resume "
                            f"it with that version, or give another -o OUTDIR")
    raise CampaignError(f"{outdir} holds a different campaign than the one given; --resume needs the same "
                        f"CAMPAIGN.toml (or use another -o OUTDIR)")


def _check_outputs(outdir: Path, stored: dict[str, Any] | None) -> None:
    """Refuse result files of OUTDIR that this campaign did not write (by their recorded SHA-256)."""
    ours = (stored or {}).get("outputs") or {}
    for name in OUTPUT_NAMES:
        p = outdir / name
        if p.exists() and (not p.is_file() or _sha256(p) not in ours.get(name, [])):
            raise CampaignError(f"{p} was not written by this campaign and is never overwritten; move it away, "
                                f"or give another -o OUTDIR")


def open_store(outdir: Path, campaign: Campaign, indices: Iterable[int], *,
               resume: bool) -> tuple[RunStore, dict[int, pd.DataFrame]]:
    """Check OUTDIR against the campaign, write campaign.json if missing; the store and its finished runs.

    Call it holding :class:`OutdirLock`. Nothing is written before every check has passed.

    Raises
    ------
    CampaignError
        For an OUTDIR holding results when not resuming, another campaign, result files this
        campaign did not write, or run files that do not belong (:meth:`RunStore.done`).
    """
    fp = fingerprint(campaign)
    spec_path = outdir / "campaign.json"
    has_results = spec_path.exists() or (outdir / "runs").exists()
    if has_results and not resume:
        raise CampaignError(f"{outdir} already holds campaign results; nothing is overwritten: give --resume to "
                            f"continue that campaign, or choose another -o OUTDIR")
    stored = _read_spec(spec_path) if spec_path.exists() else None
    if stored is not None:
        _check_spec(stored, campaign, fp, outdir)
    store = RunStore(outdir, campaign_fingerprint=fp)
    results = store.done(indices) if resume else {}
    _check_outputs(outdir, stored)
    if stored is None:  # new, or rebuilt from run files that all carry this campaign's fingerprint
        write_spec(outdir, campaign, outputs={})
    return store, results


def write_spec(outdir: Path, campaign: Campaign, *, outputs: dict[str, list[str]]) -> None:
    """OUTDIR/campaign.json: the campaign, its fingerprint, and the SHA-256 of the result files it wrote."""
    doc = {**campaign.to_dict(), "fingerprint": fingerprint(campaign), "granchute_version": numbers_version(),
           "outputs": outputs}
    atomic_write_text(outdir / "campaign.json", json.dumps(doc, indent=2))


def write_outputs(outdir: Path, campaign: Campaign, texts: dict[str, str]) -> None:
    """Write the result files atomically, their SHA-256 recorded in campaign.json first.

    The previous hash of each file is kept beside the new one, so that a campaign killed between
    the two writes still recognises its own files on resume.
    """
    spec_path = outdir / "campaign.json"
    old = (_read_spec(spec_path).get("outputs") or {}) if spec_path.exists() else {}
    outputs = {}
    for name, text in texts.items():
        new = hashlib.sha256(text.encode("utf-8")).hexdigest()
        p = outdir / name
        prev = [_sha256(p)] if p.is_file() and _sha256(p) in old.get(name, []) else []
        outputs[name] = sorted({new, *prev})
    write_spec(outdir, campaign, outputs=outputs)
    for name, text in texts.items():
        atomic_write_text(outdir / name, text)

