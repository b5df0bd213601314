"""The documentation in docs/ builds without a warning (Sphinx, warnings as errors)."""

import subprocess
import sys
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAGES = ("index", "physics", "rheology", "solver", "signal", "cycles", "formats", "cli", "performance", "api")


def test_pages_exist():
    missing = [p for p in PAGES if not (DOCS / f"{p}.md").exists()]
    assert not missing, f"docs/ lacks {missing}: docstrings cite these pages"


@pytest.mark.slow
def test_docs_build_without_warnings(tmp_path):
    for module in ("sphinx", "myst_parser", "numpydoc"):
        pytest.importorskip(module, reason=f"{module} is not installed: pip install 'granchute[docs]'")
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
           "-d", str(tmp_path / "doctrees"), str(DOCS), str(tmp_path / "html")]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-5000:]
    assert (tmp_path / "html" / "api.html").exists()
