"""Fidelity beyond seed 0: the study's claims on simulated studies the calibration never saw.

``tests/test_sim_fidelity.py`` checks one study (seed 0, the committed ``sample_logs/``), as the
paper had one, and seed 0 is one of the seeds (0-4) the third calibration pass chose its
parameters on. Here, seeds 5-8, run only after that choice, are checked with the checks of
``benchmarks/sim_fidelity.py`` (the script that prints them per seed; docs/simulator.md,
"Seeds"): the claims that held on all of seeds 0-9 must hold on each, and no seed may fail more
than 3 of the 33 checks. Each seed is a whole study simulated and analyzed by the real pipeline
(about 8 s).
"""

from __future__ import annotations

import pytest

from trialstats.protocol import bundled_protocol_path, load_protocol

pytestmark = pytest.mark.slow

#: checks that did not hold on every one of seeds 0-9 (docs/simulator.md, "Seeds"): the share
#: of valid trials (on none), the interactions, Control for D2C (9 of 10) and ePTGC below PTGC
#: in SE at 1000 ms (9 of 10)
NOT_EVERY_SEED = ("85-98 % valid", "method:delay_ms", "D2C method p", "ePTGC < PTGC SE 1000")


@pytest.fixture(scope="module", params=[5, 6, 7, 8])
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


def test_at_most_three_of_33_checks_fail_on_any_seed(seed_checks) -> None:
    # seeds 5-8 fail 1, 2, 3, 2 (docs/simulator.md); a change that loses claims shows here
    seed, checks = seed_checks
    failed = [name for name, holds, counted in checks if counted and not holds]
    assert len(failed) <= 3, (seed, failed)
