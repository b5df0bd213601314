"""Write the golden outputs that ``tests/test_golden.py`` compares against.

Usage::

    python tests/golden/make_golden.py

Runs the README's main job (``campaign --json`` on ``data_synth/campaigns/beads-29deg.toml``) and
``analyze --json`` on three data_synth recordings, and stores both documents, normalised (paths
reduced to file names), in ``tests/golden/``. Regenerate only on a deliberate change of numbers,
and say so in CHANGELOG.md.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.golden.golden import analyze_document, campaign_document  # noqa: E402


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        (HERE / "analyze.json").write_text(json.dumps(analyze_document(Path(tmp)), indent=1) + "\n")
        (HERE / "campaign.json").write_text(json.dumps(campaign_document(Path(tmp)), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
