"""Execute the tutorials and write each paired ``.ipynb`` with its outputs, so a reader on the web sees the figures.

The tutorials are written as jupytext percent files (``notebooks/NN_name.py``); the ``.ipynb`` next to
each is generated from it by this script and never edited by hand::

    python notebooks/execute.py            # every notebook
    python notebooks/execute.py 04         # the notebooks whose name starts with 04

Each notebook runs in a fresh ``python3`` kernel started from a temporary directory, with the user's
matplotlib backend (``MPLBACKEND`` is removed, as in a fresh Jupyter session). ``tests/test_notebooks.py``
runs the same function and checks that the committed ``.ipynb`` holds the ``.py`` file's cells.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
TIMEOUT_S = 300


def notebook_sources() -> list[Path]:
    """The tutorials' percent files, in order (``NN_*.py``)."""
    return sorted(HERE.glob("[0-9][0-9]_*.py"))


def execute_notebook(path: Path) -> tuple[Any, float]:
    """Run the percent file ``path`` top to bottom in a fresh kernel; returns the executed notebook and seconds.

    The caller decides the environment: ``MPLBACKEND`` should not be set (see ``main``).
    """
    import jupytext
    import nbclient

    nb = jupytext.read(path)
    with tempfile.TemporaryDirectory(prefix="granchute-nb-") as cwd:
        client = nbclient.NotebookClient(nb, timeout=TIMEOUT_S, kernel_name="python3", record_timing=False,
                                         resources={"metadata": {"path": cwd}})
        start = time.perf_counter()
        client.execute()
        elapsed = time.perf_counter() - start
    return nb, elapsed


def write_ipynb(nb: Any, path: Path) -> Path:
    """Write ``nb`` as the ``.ipynb`` paired with ``path``, atomically."""
    import jupytext

    from granchute._fileio import atomic_write_text

    target = path.with_suffix(".ipynb")
    atomic_write_text(target, jupytext.writes(nb, fmt="ipynb"))
    return target


def main(argv: list[str]) -> int:
    os.environ.pop("MPLBACKEND", None)
    paths = [p for p in notebook_sources() if not argv or any(p.name.startswith(a) for a in argv)]
    if not paths:
        print(f"execute.py: no notebook matches {argv}", file=sys.stderr)
        return 1
    for path in paths:
        nb, elapsed = execute_notebook(path)
        target = write_ipynb(nb, path)
        print(f"{target.name}: executed in {elapsed:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
