"""Import direction of DESIGN.md: the analysis side never imports the simulator, and import has no side effects."""

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "granchute"
ANALYSIS = ("recording", "calibration", "signal", "dispersion", "threshold", "fft")
SIMULATOR = ("chute", "scene", "optics")

# A uses B (DESIGN.md, "The chain"); private helpers (_fileio) and errors are allowed everywhere. The
# analysis side may read a named material's L_a from the materials table (not the simulator).
ALLOWED = {
    "materials": set(),
    "theory": {"materials"},
    "recording": set(),
    "calibration": set(),
    "optics": {"recording", "materials", "calibration"},
    "chute": {"theory", "materials", "chute"},
    "scene": {"chute", "optics", "materials", "theory", "recording"},
    "signal": {"recording", "fft"},
    "fft": set(),
    "dispersion": {"signal", "recording", "materials"},
    "threshold": {"dispersion", "signal", "recording"},
    "campaign": {"scene", "dispersion", "threshold", "signal", "recording", "theory", "materials", "chute"},
    "plots": {"theory", "dispersion", "threshold", "signal", "recording", "campaign", "materials"},
    "planner": {"campaign", "threshold", "theory", "materials", "scene"},
    "report": {"plots", "campaign", "dispersion", "threshold", "signal", "recording", "theory", "materials"},
}
FREE = {"errors", "_fileio", "_numerics", "__init__", "__main__", "cli", "_cli_analyze"}


def _module_files():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG)
        yield rel.parts[0].removesuffix(".py"), path


def _granchute_imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("granchute"):
            parts = node.module.split(".")
            if len(parts) == 1:
                yield from (a.name for a in node.names)
            else:
                yield parts[1]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("granchute."):
                    yield a.name.split(".")[1]


def test_static_imports_follow_the_chain():
    bad = []
    for top, path in _module_files():
        if top in FREE:
            continue
        allowed = ALLOWED.get(top)
        assert allowed is not None, f"{path}: module {top!r} is not in the import map of this test; add it"
        for dep in _granchute_imports(path):
            if dep not in FREE and dep not in allowed and dep != top:
                bad.append(f"{path.relative_to(PKG.parent)} imports granchute.{dep}")
    assert not bad, bad


@pytest.mark.parametrize("module", ANALYSIS)
def test_analysis_modules_never_load_the_simulator(module):
    if not (PKG / f"{module}.py").exists() and not (PKG / module).is_dir():
        pytest.skip(f"granchute.{module} is not built yet")
    code = (f"import sys, granchute.{module}; "
            f"bad = [m for m in sys.modules if m.split('.')[:2] in "
            f"[['granchute', s] for s in {SIMULATOR!r}]]; print(bad); sys.exit(1 if bad else 0)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr


def test_import_has_no_side_effects(tmp_path):
    modules = sorted({f"granchute.{p.relative_to(PKG).with_suffix('').as_posix().replace('/', '.')}"
                      for p in PKG.rglob("*.py") if p.name not in ("__init__.py", "__main__.py")}
                     | {"granchute", "granchute.chute", "granchute.recording"})
    code = ("import importlib, logging, os, sys; "
            f"[importlib.import_module(m) for m in {modules!r}]; "
            "assert not logging.getLogger().handlers, 'logging configured at import'")
    env = {**os.environ, "HOME": str(tmp_path), "XDG_CACHE_HOME": str(tmp_path / "cache")}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                       env=env)
    assert p.returncode == 0, p.stderr
    assert list(tmp_path.iterdir()) == []  # no file written, no FFTW wisdom cached, at import
