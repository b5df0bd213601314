"""Behaviour unchanged: the main job and ``analyze`` give the committed golden numbers to 1e-12.

The golden documents were written by ``tests/golden/make_golden.py`` before the package was
reorganised; any change of a number is deliberate and regenerates them (with a CHANGELOG entry).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.golden.golden import analyze_document, assert_same, campaign_document  # noqa: E402

GOLDEN = ROOT / "tests" / "golden"


def test_analyze_json_matches_the_golden_document(tmp_path):
    assert_same(analyze_document(tmp_path), json.loads((GOLDEN / "analyze.json").read_text()))


@pytest.mark.slow
def test_main_job_campaign_json_matches_the_golden_document(tmp_path):
    pytest.importorskip("numba", reason="the golden campaign ran the numba stepper; install granchute[fast]")
    assert_same(campaign_document(tmp_path), json.loads((GOLDEN / "campaign.json").read_text()))
