"""Fidelity beyond seed 0: the study's claims on simulated studies the calibration never saw.

``tests/test_sim_fidelity.py`` checks one study (seed 0, the committed ``sample_logs/``), as the
paper had one, and seed 0 is one of the seeds (0-4) the calibration passes chose their
parameters on. Here, seeds 15-18 are checked with the checks of ``benchmarks/sim_fidelity.py``
(the script that prints them per seed; docs/simulator.md, "Seeds"). Those seeds were run once,
after the fourth pass's choice, which looked at seeds 0-9. The claims that held on all of the
15 seeds 0-9 and 15-19 must hold on each, and no seed may fail more than 4 of the 33 checks
(the most any of the 15 failed). The bounds were read off these runs, so this is a guard
against a change that loses claims, not a second estimate. Each seed is a whole study
simulated and analyzed by the real pipeline (about 8 s).
"""

from __future__ import annotations

import pytest

from trialstats.protocol import bundled_protocol_path, load_protocol

pytestmark = pytest.mark.slow

#: checks that did not hold on every one of seeds 0-9 and 15-19 (docs/simulator.md, "Seeds"):
#: DC's growth in D2C and SE with every delay step (13 and 14 of 15), ePTGC below PTGC in SE at
#: 1000 ms (14), the interactions and Control for D2C
NOT_EVERY_SEED = ("DC D2C grows", "DC SE grows", "ePTGC < PTGC SE 1000", "method:delay_ms",
                  "D2C method p")


@pytest.fixture(scope="module", params=[15, 16, 17, 18])
def seed_checks(request, tmp_path_factory, fidelity) -> tuple[int, list[tuple[str, bool, bool]]]:
    proto = load_protocol(bundled_protocol_path())
    folder = tmp_path_factory.mktemp(f"seed{request.param}") / "logs"
    table, res = fidelity.study(proto, request.param, folder)
    return request.param, fidelity.checks(table, res)


def test_the_script_counts_the_33_checks_the_docs_report(seed_checks) -> None:
    _, checks = seed_checks
    assert sum(counted for _, _, counted in checks) == 33


def test_direction_claims_hold_on_every_seed(seed_checks) -> None:
    seed, checks = seed_checks
    failed = [name for name, holds, counted in checks
              if counted and not holds and not any(k in name for k in NOT_EVERY_SEED)]
    assert failed == [], (seed, failed)


def test_at_most_four_of_33_checks_fail_on_any_seed(seed_checks) -> None:
    # seeds 15-18 fail 4, 1, 0, 2 (docs/simulator.md); a change that loses claims shows here
    seed, checks = seed_checks
    failed = [name for name, holds, counted in checks if counted and not holds]
    assert len(failed) <= 4, (seed, failed)
