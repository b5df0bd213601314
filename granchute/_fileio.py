"""Atomic file writing, shared by every writer in granchute.

A file appears under its final name only once it is complete: it is written to a temporary
name in the same folder, flushed, fsynced and renamed over the target (``os.replace``).
An interrupted write leaves at most a ``.<name>.*.tmp`` file, never a partial target.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

__all__ = ["atomic_path", "atomic_write_text", "json_safe", "load_toml"]


@contextlib.contextmanager
def atomic_path(path: str | Path, *, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds.

    Parameters
    ----------
    path : str or Path
        Final file name.
    suffix : str, optional
        Suffix of the temporary file (some writers insist on one, e.g. ``.npz``); defaults to
        the final name's suffix.
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp_suffix = suffix if suffix is not None else final.suffix + ".tmp"
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=tmp_suffix, dir=final.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual permissions
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def json_safe(obj: Any) -> Any:
    """Replace NaN and infinities by None, recursively, and numpy values by Python ones.

    Every JSON granchute writes goes through this, so that no NaN or Infinity token is ever emitted.
    """
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, str):
        return json_safe(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def load_toml(path: str | Path, *, what: str) -> dict[str, Any]:
    """Read a TOML file (a scene, a campaign, a material), with errors that name the file.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What the file is, for the messages (``"scene"``, ``"campaign"``).

    Raises
    ------
    granchute.errors.SceneError
        For a missing file or invalid TOML.
    """
    import tomllib

    from granchute.errors import SceneError

    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise SceneError(f"{what} file {path} does not exist") from exc
    except IsADirectoryError as exc:
        raise SceneError(f"{what} file {path} is a folder; give the {what} TOML file") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path} is not valid TOML: {exc}; fix or re-save it as UTF-8 text") from exc


def dump_toml(doc: Mapping[str, Any]) -> str:
    """TOML text of nested tables (tomli-w), leaving out None values: TOML has no null.

    ``tomllib.loads(dump_toml(doc))`` gives ``doc`` back without its None values.
    """
    import tomli_w

    def drop_none(obj: Any) -> Any:
        if isinstance(obj, Mapping):
            return {k: drop_none(v) for k, v in obj.items() if v is not None}
        if isinstance(obj, list | tuple):
            return [drop_none(v) for v in obj]
        return obj

    return tomli_w.dumps(drop_none(doc))
