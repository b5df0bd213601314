"""The golden documents: the main job's campaign and ``analyze`` on three data_synth recordings."""

from __future__ import annotations

import contextlib
import io
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGN = ROOT / "data_synth" / "campaigns" / "beads-29deg.toml"
TIMING_KEYS = ("elapsed", "wall", "time_s", "seconds")


def normalise(obj: Any) -> Any:
    """Paths to file names, timing fields dropped, so that two runs compare number by number."""
    if isinstance(obj, dict):
        return {k: normalise(v) for k, v in obj.items() if not any(t in k for t in TIMING_KEYS) and k != "outdir"}
    if isinstance(obj, list):
        return [normalise(v) for v in obj]
    if isinstance(obj, str) and ("/" in obj or "\\" in obj):
        return " ".join(Path(w).name if ("/" in w) else w for w in obj.split(" "))
    return obj


def _cli_json(argv: list[str]) -> Any:
    from granchute.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        status = main(argv)
    if status != 0:
        raise RuntimeError(f"granchute {' '.join(argv)} exited {status}")
    return json.loads(out.getvalue())


def analyze_document(tmp: Path) -> Any:
    """``analyze --json`` on beads (npz), sand (npz) and sand (csv), 5 s each."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from data_synth.make_samples import make_samples

    paths = make_samples(tmp, duration_s=5.0, fmt="npz")
    paths += [p for p in make_samples(tmp, duration_s=5.0, fmt="csv") if p.name.startswith("sand")]
    return normalise(_cli_json(["analyze", *map(str, paths), "--json"]))


def campaign_document(tmp: Path) -> Any:
    """The README's main job: ``campaign --json`` and its per-flow cutoffs (``flows.csv``)."""
    import pandas as pd

    doc = _cli_json(["campaign", str(CAMPAIGN), "-o", str(tmp / "campaign"), "--json"])
    flows = pd.read_csv(tmp / "campaign" / "flows.csv")
    doc["flows"] = [{k: (None if v != v else v) for k, v in row.items()} for row in flows.to_dict(orient="records")]
    return normalise(doc)


def assert_same(got: Any, want: Any, *, rtol: float = 1e-12, where: str = "") -> None:
    """Equal structure, equal strings, numbers equal to ``rtol`` (relative, absolute below 1e-300)."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and got.keys() == want.keys(), f"{where}: keys {sorted(got)} != {sorted(want)}"
        for k in want:
            assert_same(got[k], want[k], rtol=rtol, where=f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{where}: length {len(got)} != {len(want)}"
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_same(g, w, rtol=rtol, where=f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(want, bool):
        assert isinstance(got, (int, float)), f"{where}: {got!r} != {want!r}"
        assert abs(got - want) <= rtol * max(abs(want), 1e-300), f"{where}: {got!r} != {want!r}"
    else:
        assert got == want, f"{where}: {got!r} != {want!r}"
