"""Import direction of the chain, per module: the analysis side never imports the simulator, and
importing has no side effects.

Names are packages: ``granchute.signal.harmonics`` counts as ``signal``. "A uses B" is read down the
chain: A may use B and whatever B may use (the transitive closure of :data:`USES`).
"""

import ast
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "granchute"

USES = {
    "materials": set(),
    "theory": {"materials"},
    "rheology": {"theory", "materials"},
    "recording": set(),
    "calibration": {"recording"},
    "signal": {"recording"},
    "dispersion": {"signal"},
    "threshold": {"dispersion"},
    "optics": {"recording", "calibration"},
    "chute": {"theory", "materials"},
    "scene": {"chute", "optics", "materials"},
    "campaign": {"scene", "dispersion", "threshold"},
    "planner": {"theory", "materials", "scene", "campaign"},
    "plots": set(),  # result types only, under TYPE_CHECKING (see RESULT_TYPES)
    "report": {"plots", "campaign", "dispersion", "threshold", "signal", "recording", "theory", "materials"},
    "cli": set(),  # nothing at import time; each command imports what it needs inside its run function
}
"""A uses B (the chain). Every module may also use :data:`FREE`."""

FREE = {"errors", "_numerics", "_fileio", "_runtime", "fft"}
"""The domain exceptions and the private helpers, usable everywhere."""

SHARED = {"materials"}
"""The materials table, which both sides share: the analysis side may read a named material's L_a."""

RESULT_TYPES = {"theory", "recording", "calibration", "signal", "dispersion", "threshold", "campaign", "materials"}
"""Modules whose result types ``plots`` may name in annotations, under ``if TYPE_CHECKING:`` only."""

ANALYSIS = ("recording", "calibration", "signal", "dispersion", "threshold", "rheology")
SIMULATOR = ("chute", "scene", "optics")
ALIASES = {"__main__": "cli", "_theory_branches": "theory"}
"""Modules that belong to another one's job."""


def _closure(name):
    seen, todo = set(), list(USES.get(name, ()))
    while todo:
        dep = todo.pop()
        if dep not in seen:
            seen.add(dep)
            todo.extend(USES.get(dep, ()))
    return seen


def _allowed(name):
    return _closure(name) | FREE | SHARED | {name}


def _top(module):
    """``granchute.signal.harmonics`` -> ``signal``; ``granchute`` -> ``""``."""
    parts = module.split(".")
    if parts[0] != "granchute" or len(parts) == 1:
        return ""
    return ALIASES.get(parts[1], parts[1])


def _modules():
    """(top-level name, file) of every module of the package except ``granchute/__init__.py``."""
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG)
        if rel.parts == ("__init__.py",):
            continue
        yield ALIASES.get(rel.parts[0].removesuffix(".py"), rel.parts[0].removesuffix(".py")), path


def _top_names():
    return sorted({top for top, _ in _modules()})


class _Imports(ast.NodeVisitor):
    """granchute imports of one file: (top name, at module level?, under TYPE_CHECKING?)."""

    def __init__(self):
        self.found = []
        self._depth = 0
        self._typing = 0

    def _add(self, top):
        if top:
            self.found.append((top, self._depth == 0, self._typing > 0))

    def visit_FunctionDef(self, node):
        self._depth += 1
        self.generic_visit(node)
        self._depth -= 1

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_If(self, node):
        guard = (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING") or (
            isinstance(node.test, ast.Attribute) and node.test.attr == "TYPE_CHECKING")
        self._typing += guard
        for child in node.body:
            self.visit(child)
        self._typing -= guard
        for child in node.orelse:
            self.visit(child)

    def visit_Import(self, node):
        for alias in node.names:
            self._add(_top(alias.name))

    def visit_ImportFrom(self, node):
        if node.level or not node.module or not node.module.startswith("granchute"):
            return
        if node.module == "granchute":
            for alias in node.names:
                self._add(ALIASES.get(alias.name, alias.name))
        else:
            self._add(_top(node.module))


def _imports(path):
    v = _Imports()
    v.visit(ast.parse(path.read_text(encoding="utf-8")))
    return v.found


def test_every_module_is_in_the_map():
    unknown = [t for t in _top_names() if t not in USES and t not in FREE]
    assert not unknown, f"modules {unknown} are not in the import map of this test; add them to USES"


def test_static_imports_follow_the_chain():
    bad = []
    for top, path in _modules():
        if top in FREE:
            continue
        allowed = _allowed(top)
        for dep, module_level, typing_only in _imports(path):
            where = f"{path.relative_to(PKG.parent)} imports granchute.{dep}"
            if top == "cli":
                if module_level and not typing_only and dep not in FREE | {"cli"}:
                    bad.append(where + " at import time (import it inside the command's run function)")
            elif top == "plots" and typing_only:
                if dep not in RESULT_TYPES | allowed:
                    bad.append(where + " (plots may name result types only)")
            elif dep not in allowed:
                bad.append(where)
    assert not bad, bad


def test_the_analysis_side_never_names_the_simulator():
    bad = [f"{path.relative_to(PKG.parent)} imports granchute.{dep}"
           for top, path in _modules() if top in ANALYSIS
           for dep, _, _ in _imports(path) if dep in SIMULATOR]
    assert not bad, bad


def _loaded_after_import(module):
    code = (f"import sys, importlib; importlib.import_module({module!r}); "
            "print('\\n'.join(m for m in sys.modules if m.startswith('granchute.')))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return {_top(m) for m in p.stdout.split()}


@pytest.mark.parametrize("top", [t for t in _top_names() if t not in FREE])
def test_importing_a_module_loads_only_what_it_may_use(top):
    module = f"granchute.{top}"
    allowed = FREE | {top} if top in ("cli", "plots") else _allowed(top)
    extra = sorted(_loaded_after_import(module) - allowed)
    assert not extra, f"import {module} loads granchute.{extra}"


def test_the_map_keeps_the_analysis_side_off_the_simulator():
    bad = {m: sorted(_closure(m) & set(SIMULATOR)) for m in ANALYSIS if _closure(m) & set(SIMULATOR)}
    assert not bad, bad  # with the dynamic test above: no analysis module loads the simulator, transitively


OPTIONAL_MODULES = {"granchute.chute._numba": "numba"}
"""Modules that exist to use an optional extra (granchute[fast]), and the package each needs."""


def test_import_has_no_side_effects(tmp_path):
    modules = sorted({f"granchute.{p.relative_to(PKG).with_suffix('').as_posix().replace('/', '.')}"
                      for p in PKG.rglob("*.py") if p.name not in ("__init__.py", "__main__.py")}
                     | {"granchute", "granchute.chute", "granchute.recording"})
    # modules that are an optional extra's own code import only where the extra is installed
    modules = [m for m in modules if importlib.util.find_spec(OPTIONAL_MODULES.get(m, "numpy")) is not None]
    code = ("import importlib, logging, os, sys; "
            f"[importlib.import_module(m) for m in {modules!r}]; "
            "assert not logging.getLogger().handlers, 'logging configured at import'")
    env = {**os.environ, "HOME": str(tmp_path), "XDG_CACHE_HOME": str(tmp_path / "cache")}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                       env=env)
    assert p.returncode == 0, p.stderr
    assert list(tmp_path.iterdir()) == []  # no file written, no FFTW wisdom cached, at import
