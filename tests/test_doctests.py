"""The docstring examples: pytest runs them (``--doctest-modules`` over ``trialstats/``, see
``[tool.pytest.ini_options]`` in pyproject.toml); this test only checks that the modules that
had examples still have some, so an example cannot silently disappear."""

from __future__ import annotations

import doctest
import importlib

import pytest

#: modules whose docstrings carry runnable examples
WITH_EXAMPLES = [
    "trialstats.cli", "trialstats.commands.power", "trialstats.figures.draw", "trialstats.logs",
    "trialstats.metrics", "trialstats.pipeline", "trialstats.power", "trialstats.protocol",
    "trialstats.report.accounting", "trialstats.report.format", "trialstats.options",
    "trialstats.errors", "trialstats.route", "trialstats.stats",
    "trialstats.stats.aggregate", "trialstats.stats.analysis", "trialstats.stats.anova",
    "trialstats.stats.pairwise", "trialstats.stats.scores", "trialstats.synth.effects",
    "trialstats.synth.logs", "trialstats.synth.model", "trialstats.synth.tidy",
    "trialstats.table", "trialstats.validity",
    *(f"trialstats.sim.{name}" for name in ("config", "design", "gaze", "guidance", "network",
                                            "operator", "parallel", "road", "runner",
                                            "vehicle", "writer")),
]


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_module_has_docstring_examples(name: str) -> None:
    tests = doctest.DocTestFinder().find(importlib.import_module(name))
    assert sum(len(t.examples) for t in tests) > 0, f"{name}: no docstring examples left"


def test_pytest_collects_the_package_doctests(pytestconfig: pytest.Config) -> None:
    # the examples run only if pytest is told to collect them from the package
    assert pytestconfig.getoption("doctestmodules")
    assert "trialstats" in pytestconfig.getini("testpaths")
