"""Fidelity on the evaluation seeds: the study's claims on simulated studies never used to tune.

Seeds 800-804 were fixed before the tenth issue-13 pass and run once, in the eleventh, after its
model (command_weight 0.8, speed_delay_slowing 0.15) was frozen (docs/dev/simulator-seeds.md;
``benchmarks/sim_fidelity.py --seeds 800 801 802 803 804`` prints the table docs/simulator.md
quotes). Of the 60 claims, 45 held on all five; those must hold on each seed checked here (800
and 801), and no seed may fail more than 8 (the most any of the five failed: 8, 5, 6, 5, 7).
The bounds were read off that one run, so this is a guard against a change that loses claims,
not a second estimate. Each seed is a whole study simulated and analyzed by the real pipeline.
"""

from __future__ import annotations

import pytest

from trialstats.protocol import bundled_protocol_path, load_protocol

pytestmark = pytest.mark.slow

#: claims that did not hold on all five evaluation seeds (holds on how many of the 5)
NOT_EVERY_SEED = {
    "DC SE grows": 4, "ePTGC overall > PTGC 200": 4, "ePTGC overall > PTGC 800": 4,
    "D2C method p_gg < .05": 4, "D2C method:delay_ms p_gg < .05": 0,
    "RM-ANOVA keeps all 9 participants": 1, "Delay within ePTGC SE p_gg < .05": 4,
    "Table V PTGC 400 within 15 (30)": 4, "Table V PTGC 600 within 15 (49)": 1,
    "Table V PTGC 800 within 15 (41)": 4, "Table V PTGC 1000 within 15 (27)": 4,
    "Table V ePTGC 400 within 15 (60)": 3, "Table V ePTGC 600 within 15 (71)": 3,
    "Table V ePTGC 800 within 15 (61)": 2, "Table V ePTGC 1000 within 15 (41)": 2,
}


@pytest.fixture(scope="module", params=[800, 801])
def seed_checks(request, tmp_path_factory, fidelity) -> tuple[int, list[tuple[str, bool, bool]]]:
    proto = load_protocol(bundled_protocol_path())
    folder = tmp_path_factory.mktemp(f"seed{request.param}") / "logs"
    table, res = fidelity.study(proto, request.param, folder)
    return request.param, fidelity.checks(table, res)


def test_the_script_counts_the_60_claims_the_docs_report(seed_checks, fidelity) -> None:
    _, checks = seed_checks
    assert [name for name, _, _ in checks] == fidelity.claim_names()
    assert len(checks) == 60 and set(NOT_EVERY_SEED) <= {name for name, _, _ in checks}


def test_claims_that_held_on_every_evaluation_seed_hold(seed_checks) -> None:
    seed, checks = seed_checks
    failed = [name for name, holds, _ in checks if not holds and name not in NOT_EVERY_SEED]
    assert failed == [], (seed, failed)


def test_at_most_8_of_60_claims_fail_on_any_seed(seed_checks) -> None:
    seed, checks = seed_checks
    failed = [name for name, holds, _ in checks if not holds]
    assert len(failed) <= 8, (seed, failed)
