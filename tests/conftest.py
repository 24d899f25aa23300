"""Shared test helpers."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest


@pytest.fixture(scope="session")
def fidelity() -> ModuleType:
    """``benchmarks/sim_fidelity.py``: simulate and analyze one study, and its fidelity checks.

    The fidelity tests use the script's own ``study`` and ``checks``, so that what the tests
    assert and what the script prints per seed (docs/simulator.md) cannot drift apart.
    """
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "sim_fidelity.py"
    spec = importlib.util.spec_from_file_location("sim_fidelity", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
