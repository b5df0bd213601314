"""The Examples sections of the theory and the materials run as written (doctest)."""

import doctest
import importlib

import pytest


@pytest.mark.parametrize("module", ["granchute.theory", "granchute.materials"])
def test_examples_run_as_written(module):
    mod = importlib.import_module(module)
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {module} failed"


def test_theory_has_examples():
    finder = doctest.DocTestFinder()
    tests = [t for t in finder.find(importlib.import_module("granchute.theory")) if t.examples]
    assert len(tests) >= 3, [t.name for t in tests]
