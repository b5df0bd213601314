"""The tutorials in notebooks/ run in a fresh kernel, show each figure once, and are committed with their outputs.

Each notebook is executed as a new Jupyter user would run it: a fresh ``python3`` kernel and no
``MPLBACKEND`` forced. A cell that makes figures (calls ``plots.plot_*`` or makes a pyplot figure) must
hold exactly one ``image/png`` output per figure it makes, and every other cell none.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
# one figure per call of a granchute plotting function or of a pyplot figure constructor
FIGURE_CALL = re.compile(r"\bplots\.plot_\w+\(|\bplt\.(?:subplots|figure|subplot_mosaic)\(")
TIME_BUDGET_S = 60.0


def _executor():
    spec = importlib.util.spec_from_file_location("notebook_execute", ROOT / "notebooks" / "execute.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _code_cells(nb):
    return [c for c in nb.cells if c.cell_type == "code"]


def _pngs(cell) -> int:
    return sum("image/png" in o.get("data", {}) for o in cell.get("outputs", []))


def _figure_problems(nb) -> list[str]:
    problems = []
    for i, cell in enumerate(_code_cells(nb)):
        source = "\n".join(line for line in cell.source.splitlines() if not line.lstrip().startswith("#"))
        expected, got = len(FIGURE_CALL.findall(source)), _pngs(cell)
        if got != expected:
            problems.append(f"code cell {i} ({cell.source.splitlines()[0][:50]!r}...): "
                            f"{got} image/png outputs, {expected} expected")
    return problems


def test_figure_rule_can_fail():
    """The per-cell rule flags a figure shown twice, a figure not shown, and an image from a cell that makes none."""
    nbformat = pytest.importorskip("nbformat")
    png = nbformat.v4.new_output("display_data", data={"image/png": "", "text/plain": "<Figure>"})
    cells = [nbformat.v4.new_code_cell("plots.plot_dispersion(df)", outputs=[png, png]),
             nbformat.v4.new_code_cell("fig = plots.plot_sigma_max(F, s)", outputs=[]),
             nbformat.v4.new_code_cell("print(1)", outputs=[png]),
             nbformat.v4.new_code_cell("# plots.plot_sigma_max(F, s) is a comment\nfig, ax = plt.subplots()",
                                       outputs=[png])]
    problems = _figure_problems(nbformat.v4.new_notebook(cells=cells))
    assert [p.split(" (")[0] for p in problems] == ["code cell 0", "code cell 1", "code cell 2"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_and_shows_each_figure_once(path, monkeypatch):
    pytest.importorskip("jupytext")
    pytest.importorskip("nbclient")
    monkeypatch.delenv("MPLBACKEND", raising=False)   # a fresh Jupyter session: the kernel picks its backend
    nb, elapsed = _executor().execute_notebook(path)
    errors = [o for c in _code_cells(nb) for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors, errors[0].get("evalue")
    assert not _figure_problems(nb), _figure_problems(nb)
    assert sum(_pngs(c) for c in _code_cells(nb)) > 0, "a tutorial without a figure"
    assert elapsed < TIME_BUDGET_S, f"{path.name} took {elapsed:.0f} s (budget {TIME_BUDGET_S:g} s)"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_ipynb_is_the_executed_py(path):
    """The .ipynb holds the .py file's cells (no drift) and the outputs of a run (python notebooks/execute.py)."""
    jupytext = pytest.importorskip("jupytext")
    nbformat = pytest.importorskip("nbformat")
    ipynb = path.with_suffix(".ipynb")
    assert ipynb.exists(), f"{path.name} has no paired .ipynb: run python notebooks/execute.py"
    committed = nbformat.read(ipynb, as_version=4)
    source = jupytext.read(path)
    cells = [(c.cell_type, c.source) for c in committed.cells]
    assert cells == [(c.cell_type, c.source) for c in source.cells], \
        f"{ipynb.name} differs from {path.name}: run python notebooks/execute.py {path.name[:2]}"
    code = _code_cells(committed)
    assert all(c.get("execution_count") for c in code), f"{ipynb.name} has unexecuted cells"
    assert not [o for c in code for o in c.outputs if o.get("output_type") == "error"]
    assert not _figure_problems(committed), _figure_problems(committed)
