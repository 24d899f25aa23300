"""The guided path's first round trip taken from the paths already sent (a Smith predictor).

The vehicle tracks each path from its point a round trip ahead until the next path arrives a
tick later, so over a new path's first round trip it drives earlier paths. These tests check
the bookkeeping against that definition, that the choice leaves DC alone, and, on simulated
trials, the effect it was built for: the guided vehicle no longer turns in at a curve's start
at a long delay.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route
from trialstats.sim.config import SimConfig
from trialstats.sim.design import schedule
from trialstats.sim.guidance import in_flight_curvature, in_flight_steps
from trialstats.sim.runner import simulate_batch

TICK = 0.1
TAUS = np.arange(31) * 0.1  # the default horizon (3 s) at the default spacing


def test_a_constant_command_history_changes_nothing() -> None:
    # every path sent had the curvature the new one has: the in-flight part is the same
    kappa = np.full((2, len(TAUS)), 0.02)
    sent = np.full((2, len(TAUS)), 0.02)
    out, sent2 = in_flight_curvature(kappa, sent, *in_flight_steps(TAUS, np.array([0.4, 1.0]),
                                                                   TICK), 1.0)
    assert np.array_equal(out, kappa) and np.array_equal(sent2, sent)


def test_each_point_takes_what_the_vehicle_will_be_driving_then() -> None:
    # the oracle is the truncation rule itself, on time stamps: station tick k (time 0.1 k)
    # sends path k, seen from the pose of 0.1 k - d_down, whose point tau' ahead has the
    # curvature c_k(tau') = 0.001 k + 0.01 tau'; it arrives at 0.1 k + d_up, and from then on
    # (until the next one) the vehicle at time T drives it at tau' = T - (0.1 k - d_down). The
    # new path's point tau is the vehicle at T = 0.1 K - d_down + tau: for tau below the round
    # trip, what the latest path arrived by T says there; from the round trip on, its own
    d_up, d_down = np.array([0.1, 0.3, 0.5]), np.array([0.1, 0.3, 0.5])
    trips = d_up + d_down
    sent = np.zeros((3, len(TAUS)))

    def path(k: int) -> np.ndarray:
        return np.tile(0.001 * k + 0.01 * TAUS, (3, 1))

    ticks = 25
    steps = in_flight_steps(TAUS, trips, TICK)
    for k in range(ticks + 1):
        out, sent = in_flight_curvature(path(k), sent, *steps, 1.0)
    for row in range(3):
        for i, tau in enumerate(TAUS):
            T = TICK * ticks - d_down[row] + tau
            if T >= TICK * ticks + d_up[row] - 1e-9:  # the new path has arrived by then
                want = path(ticks)[row, i]
            else:
                j = int(np.floor((T - d_up[row]) / TICK + 1e-9))  # the latest arrived by T
                at = T - (TICK * j - d_down[row])  # its point driven at T
                want = 0.001 * j + 0.01 * at
            assert out[row, i] == pytest.approx(want, abs=1e-12), (trips[row], tau)


def test_before_the_first_path_the_wheels_are_straight_and_a_share_blends() -> None:
    kappa = np.full((1, len(TAUS)), 0.05)
    empty = np.zeros((1, len(TAUS)))
    steps = in_flight_steps(TAUS, np.array([0.4]), TICK)
    full, _ = in_flight_curvature(kappa, empty, *steps, 1.0)
    half, _ = in_flight_curvature(kappa, empty, *steps, 0.5)
    none, _ = in_flight_curvature(kappa, empty, *steps, 0.0)
    assert full[0, :4].tolist() == [0.0] * 4 and np.all(full[0, 4:] == 0.05)
    assert half[0, :4] == pytest.approx([0.025] * 4) and np.all(half[0, 4:] == 0.05)
    assert np.array_equal(none, kappa)


def test_the_share_is_checked() -> None:
    from trialstats.errors import UsageError

    with pytest.raises(UsageError, match="in_flight_share"):
        SimConfig.from_mapping({"in_flight_share": 1.5})


@pytest.fixture(scope="module")
def long_delay_trials() -> tuple[Route, list, list]:
    # two participants' DC and PTGC trials at 1000 ms, simulated with and without the
    # in-flight paths
    proto = load_protocol(bundled_protocol_path())
    trials = [t for t in schedule(proto, participants=2, repetitions=3, seed=5)
              if t.delay_ms == 1000 and t.method in ("DC", "PTGC")]
    route = Route.from_protocol(proto)
    cfg = SimConfig.from_protocol(proto)
    on = simulate_batch(proto, trials, cfg, route)
    off = simulate_batch(proto, trials, dataclasses.replace(cfg, in_flight_share=0.0), route)
    return route, on, off


def test_dc_does_not_depend_on_it(long_delay_trials: tuple[Route, list, list]) -> None:
    _, on, off = long_delay_trials
    for a, b in zip(on, off, strict=True):
        same = all(np.array_equal(a.log[c], b.log[c]) for c in a.log)
        assert same == (a.trial.method == "DC"), a.trial


def test_the_guided_vehicle_no_longer_turns_in_at_a_curve_start(
        long_delay_trials: tuple[Route, list, list]) -> None:
    # the mean offset towards the inside of the curve over its first 10 m, PTGC at 1000 ms:
    # with the latest commands applied from the seen pose on, the path turns in a round trip
    # early (docs/dev/simulator-calibration.md, ninth pass: about 0.5 m inside); with the
    # paths in flight it is nearer the centreline
    route, on, off = long_delay_trials

    def inside_at_entries(results: list) -> float:
        vals = []
        for res in results:
            if res.trial.method != "PTGC":
                continue
            s, e = route.project_path(res.log["x"], res.log["y"])
            for curve in route.curves:
                rel = s - curve.start_s
                sel = (rel >= 0.0) & (rel < 10.0)
                if sel.any():
                    vals.append(np.sign(curve.angle_deg) * e[sel].mean())
        return float(np.mean(vals))

    with_sent, latest = inside_at_entries(on), inside_at_entries(off)
    assert latest > 0.25
    assert with_sent < latest - 0.2
