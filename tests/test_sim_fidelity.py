"""Fidelity: simulate the study's whole design and analyze it with the real pipeline (seed 0).

The simulator talks to the toolkit only through its files: ``simulate_to_dir`` writes the 432
trials, ``trialstats.table.metrics_table`` reads them back and ``pipeline.protocol_analysis``
runs the study's analysis (log(D2C), as the study's Table IV). Each test is one claim of issue
13's "What it must show" (``benchmarks/sim_fidelity.py``'s checks, which print the same claims
per seed). The simulator's effects come from its mechanisms (no parameter is per method or per
delay), so a claim they do not produce on seed 0 is marked here as a strict expected failure
rather than written in. Seed 0 is a calibration seed (docs/dev/simulator-seeds.md), so passing
here is in-sample; ``tests/test_sim_fidelity_seeds.py`` checks the evaluation seeds.
"""

from __future__ import annotations

import pytest
from conftest import benchmark_script

from trialstats.protocol import bundled_protocol_path, load_protocol

pytestmark = pytest.mark.slow

#: claims seed 0 does not meet with the frozen parameters (strict: a change that meets one
#: must remove it here; one that loses another fails)
FAILS_ON_SEED_0 = {
    "D2C method:delay_ms p_gg < .05", "Table V ePTGC 600 within 15 (71)",
    "Table V ePTGC 1000 within 15 (41)", "RM-ANOVA keeps all 9 participants",
}


@pytest.fixture(scope="module")
def simulated(tmp_path_factory, fidelity):
    proto = load_protocol(bundled_protocol_path())
    table, res = fidelity.study(proto, 0, tmp_path_factory.mktemp("fidelity") / "logs")
    return table, res, {name: holds for name, holds, _ in fidelity.checks(table, res)}


def test_every_file_is_accounted_for(simulated) -> None:
    table, _, _ = simulated
    assert len(table) == 432


def test_the_claims_are_the_scripts_claims(simulated, fidelity) -> None:
    assert list(simulated[2]) == fidelity.claim_names()


def _claims() -> list:
    names = benchmark_script("sim_fidelity").claim_names()
    return [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason="not met on seed 0"))
            if n in FAILS_ON_SEED_0 else n for n in names]


@pytest.mark.parametrize("claim", _claims())
def test_claim(simulated, claim) -> None:
    assert simulated[2][claim], claim
