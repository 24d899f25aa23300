"""Shared test helpers."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def benchmark_script(name: str) -> ModuleType:
    """``benchmarks/<name>.py`` as a module: tests use the scripts' own functions, so that what
    a test asserts and what the script prints (and the docs quote) cannot drift apart."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def fidelity() -> ModuleType:
    """``benchmarks/sim_fidelity.py``: simulate and analyze one study, and its fidelity checks."""
    return benchmark_script("sim_fidelity")


@pytest.fixture(scope="session")
def intention() -> ModuleType:
    """``benchmarks/bench_sim_intention.py``: the classifier's classes against the truth."""
    return benchmark_script("bench_sim_intention")
