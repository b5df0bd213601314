"""Sphinx configuration of granchute's documentation (built with ``sphinx-build -W docs docs/_build/html``)."""

from __future__ import annotations

import importlib.util
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MPLBACKEND", "Agg")  # autodoc imports granchute.plots; no window, ever

import granchute  # noqa: E402

project = "granchute"
author = "the granchute developers"
copyright = "2026, the granchute developers"
release = version = granchute.__version__

extensions = [
    "myst_parser",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
]
source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the numpydoc Parameters sections carry the types and units
autosummary_generate = False  # summary tables only; no stub files written into the source tree

numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set[str] = set()
numpydoc_xref_param_type = False

nitpicky = False
html_theme = "alabaster"
html_title = f"granchute {release}"
html_static_path: list[str] = []

# Modules that exist only after a later step: their API section is dropped until they import.
_OPTIONAL_MODULES = ("granchute.calibration",)
_BLOCK = re.compile(r"<!-- module: (?P<name>[\w.]+) -->.*?<!-- /module -->", re.S)


def _drop_missing_modules(app, docname, source):
    if docname != "api":
        return

    def keep(m: re.Match[str]) -> str:
        name = m.group("name")
        if name in _OPTIONAL_MODULES and importlib.util.find_spec(name) is None:
            return ""
        return m.group(0)

    source[0] = _BLOCK.sub(keep, source[0])


def _escape_bars(line: str) -> str:
    """Escape ``|`` outside inline literals: in granchute's plain-text formulas |x| is an absolute value."""
    parts = line.split("``")
    for i in range(0, len(parts), 2):  # even parts lie outside ``inline literals``
        parts[i] = re.sub(r"(?<!\\)\|", r"\\|", parts[i])
    return "``".join(parts)


def _plain_text_bars(app, what, name, obj, options, lines):  # noqa: PLR0917 - Sphinx's event signature
    """granchute's docstrings use no reST substitutions; a bar is a bar (|u|, |residual|), not |subst|.

    Lines of literal blocks (an indented block after a paragraph ending in ``::``) are left alone.
    """
    literal_indent: int | None = None
    for i, line in enumerate(lines):
        indent = len(line) - len(line.lstrip())
        if literal_indent is not None:
            if not line.strip() or indent > literal_indent:
                continue
            literal_indent = None
        if line.rstrip().endswith("::"):
            literal_indent = indent
        lines[i] = _escape_bars(line)


def setup(app):
    app.connect("source-read", _drop_missing_modules)
    app.connect("autodoc-process-docstring", _plain_text_bars, priority=400)
