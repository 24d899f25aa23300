"""Guided control on instrumented trials: what the vehicle-side tracking does, and the
predictor's error against the path actually driven (issue 13; docs/simulator.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route
from trialstats.sim import runner
from trialstats.sim.config import SimConfig
from trialstats.sim.design import schedule
from trialstats.sim.guidance import state_message
from trialstats.sim.probe import PAPER_TABLE_II, PredictionProbe


def _pushed(trial, push_at_s: float, push_m: float, seconds: float) -> np.ndarray:
    """The lateral gap (m) between a trial pushed ``push_m`` sideways at ``push_at_s`` and the
    same trial unpushed, every 0.1 s for ``seconds`` after the push (same seed, same noise)."""
    proto = load_protocol(bundled_protocol_path())
    cfg, route = SimConfig.from_protocol(proto), Route.from_protocol(proto)
    tracks = []
    for push in (0.0, push_m):
        batch = runner._Batch(proto, [trial], cfg, route, None)
        k0 = round(push_at_s / cfg.dt_s)
        ys = []
        for step in range(k0 + round(seconds / cfg.dt_s) + 1):
            if step == k0:
                # a sideways push of the vehicle (a gust, a rut): along the road's normal
                c = np.cos(batch.car.psi)
                batch.car.x = batch.car.x - np.sin(batch.car.psi) * push
                batch.car.y = batch.car.y + c * push
            assert batch.step(step, None)
            if step >= k0 and (step - k0) % 10 == 0:
                ys.append((batch.car.x[0], batch.car.y[0], batch.car.psi[0]))
        tracks.append(np.array(ys))
    base, pushed = tracks
    # the gap across the unpushed vehicle's heading
    dx, dy = pushed[:, 0] - base[:, 0], pushed[:, 1] - base[:, 1]
    return -dx * np.sin(base[:, 2]) + dy * np.cos(base[:, 2])


@pytest.fixture(scope="module")
def trial_1000ms():
    proto = load_protocol(bundled_protocol_path())
    return next(t for t in schedule(proto, 1, 1, seed=0) if t.delay_ms == 1000)


def test_vehicle_side_tracking_removes_lateral_error_that_dc_leaves_to_the_operator(
        trial_1000ms) -> None:
    # 0.5 m push on the first straight (t = 3 s) at 1000 ms. Under DC nothing can react for a
    # whole round trip: the push reaches the operator's screen after 0.5 s and the answer the
    # vehicle after another 0.5 s, so the gap stays 0.5 m (the commands in flight are the
    # unpushed run's). Under PTGC and ePTGC the vehicle tracks the world-frame path it holds,
    # on its real error: it starts returning at once, with no new command (Stanley's distance
    # term alone closes e' = -k v / (k_soft + v) e, about 1.3 / s here, behind the actuator's
    # lag: well over 40 % of the push gone in 0.9 s)
    gaps = {m: _pushed(dataclasses.replace(trial_1000ms, method=m), 3.0, 0.5, 0.9)
            for m in ("DC", "PTGC", "ePTGC")}
    np.testing.assert_allclose(gaps["DC"], 0.5, atol=0.02)
    for method in ("PTGC", "ePTGC"):
        assert gaps[method][-1] < 0.3, (method, gaps[method].round(3))
        assert np.all(np.diff(gaps[method][1:]) < 0.01), (method, gaps[method].round(3))


@pytest.fixture(scope="module")
def prediction_errors():
    # every guided condition of 3 participants (30 trials, seed 0: a calibration seed)
    proto = load_protocol(bundled_protocol_path())
    trials = [t for t in schedule(proto, 3, 1, seed=0) if t.method != "DC"]
    probe = PredictionProbe(every=5)
    runner.simulate_batch(proto, trials, probe=probe)
    return probe.errors().set_index(["method", "horizon_s"])


#: the cells of Table II the simulated predictors do not reach within 25 % (seed 0): ePTGC's
#: 3-s FDE is about 1.5 times the paper's (as PTGC's: the speed the operators will drive is
#: what both predict worst, and the gaze does not tell it), PTGC's 2-s FDE 0.75 times the
#: paper's, just outside (the lane prior keeps PTGC's path nearer where the vehicle goes);
#: strict, so a model that reaches them must say so here
MISSED = {("FDE", 3, "ePTGC"), ("FDE", 2, "PTGC")}


def _cells() -> list:
    return [pytest.param(m, h, x, marks=pytest.mark.xfail(strict=True, reason="not reached"))
            if (x, h, m) in MISSED else (m, h, x)
            for m in ("PTGC", "ePTGC") for h in (1, 2, 3) for x in ("FDE", "ADE")]


@pytest.mark.slow
@pytest.mark.parametrize(("method", "horizon", "metric"), _cells())
def test_predictor_error_is_the_papers_table_ii_within_25_percent(prediction_errors, method,
                                                                  horizon, metric) -> None:
    # measured against the path the vehicle then drove (benchmarks/bench_sim_prediction.py
    # prints the table, on the same 30 trials); the paper: C-model for PTGC, E+C-model for ePTGC
    paper = PAPER_TABLE_II[method][horizon][0 if metric == "FDE" else 1]
    got = prediction_errors.loc[(method, horizon), metric]
    assert got == pytest.approx(paper, rel=0.25), (method, horizon, metric, got, paper)


@pytest.mark.slow
def test_predictor_errors_grow_with_the_horizon(prediction_errors) -> None:
    # the shape of Table II: FDE > ADE at every horizon, both growing with the horizon
    for method in ("PTGC", "ePTGC"):
        e = prediction_errors.loc[method]
        assert (e["FDE"] > e["ADE"]).all()
        assert e["FDE"].is_monotonic_increasing and e["ADE"].is_monotonic_increasing


@pytest.mark.parametrize("age", [0.01, 0.05, 0.1])
def test_state_message_is_the_state_age_seconds_before_the_frame_with_its_yaw_rate(age) -> None:
    # a vehicle on a circle (radius 25 m, 8 m/s, so 0.32 rad/s), seen at four 0.1 s ticks: the
    # newest message is the state ``age`` before the newest tick's frame (closed form), and
    # its yaw rate is the circle's
    radius, v = 25.0, 8.0
    rate = v / radius
    t = np.arange(4) * 0.1
    st = np.stack([radius * np.sin(rate * t), radius * (1 - np.cos(rate * t)), rate * t,
                   np.full(4, v)], axis=-1)[None]
    x, y, psi, speed, yaw = state_message(st, np.array([age]), 0.1)
    t_msg = t[-1] - age
    assert psi[0] == pytest.approx(rate * t_msg, abs=1e-12)
    assert yaw[0] == pytest.approx(rate, rel=1e-9)
    # the chord between ticks stands for the arc: within v^2 dt^2 / (8 R) of it
    assert np.hypot(x[0] - radius * np.sin(rate * t_msg),
                    y[0] - radius * (1 - np.cos(rate * t_msg))) < v * v * 0.01 / (8 * radius)
    assert speed[0] == v


@pytest.mark.slow
def test_predictor_error_is_there_from_the_start_of_the_horizon(prediction_errors) -> None:
    # the paper's Table II has ADE / FDE of 0.75 (C-model) and 0.82 (E+C-model) at 1 s: an
    # error present from the first predicted point, not one growing from zero (a linear growth
    # from zero gives 0.55 on points 0.1-1 s). The state messages' age produces it here
    for method in ("PTGC", "ePTGC"):
        e = prediction_errors.loc[(method, 1)]
        assert e["ADE"] / e["FDE"] > 0.7, (method, e["ADE"], e["FDE"])


def test_eptgc_lane_mode_follows_the_lane_through_a_curve() -> None:
    # the lane-following mode in the 45 m curve, from 0.6 m left of the centreline with a path
    # of the commands that veers off (a heading error the road's curvature alone would keep):
    # measured by the route's own projection (trialstats.route, not the simulator's road
    # table), each point lies at the start's offset times 1 / (1 + (tau / prior_offset_s)^2)
    from trialstats.sim.guidance import follow_lane
    from trialstats.sim.road import RoadTable
    proto = load_protocol(bundled_protocol_path())
    route = Route.from_protocol(proto)
    road = RoadTable(route)
    cfg = SimConfig(command_weight=0.0, prior_offset_s=2.0)
    curve = route.curves[1]
    s = curve.start_s + np.arange(31) * 0.8  # 3 s at 8 m/s
    taus = np.arange(31) * 0.1
    xy = route.point_at(s)
    normal = np.stack([-np.sin(route.heading_at(s)), np.cos(route.heading_at(s))], axis=-1)
    veer = 0.6 + 0.5 * taus  # the commands' path drifts outward
    xs, ys = (xy + normal * veer[:, None]).T
    bx, by = follow_lane(road, xs[None], ys[None], s[None], np.ones((1, 31), bool), taus, cfg)
    _, off = route.project_near(bx[0], by[0], s - 2.0, s + 2.0)
    np.testing.assert_allclose(np.abs(off), 0.6 / (1 + (taus / 2.0) ** 2), atol=0.02)
    # prior_offset_s 0 is no lane prior (docs/simulator.md): the start's offset is kept along
    # the lane
    cfg0 = SimConfig(command_weight=0.0, prior_offset_s=0.0)
    bx, by = follow_lane(road, xs[None], ys[None], s[None], np.ones((1, 31), bool), taus, cfg0)
    _, off = route.project_near(bx[0], by[0], s - 2.0, s + 2.0)
    np.testing.assert_allclose(np.abs(off), 0.6, atol=0.02)


def test_the_lane_mode_engages_only_for_a_turn_the_visible_road_makes() -> None:
    from trialstats.sim.gaze import LEFT, RIGHT, STRAIGHT
    from trialstats.sim.guidance import road_turns_as_intended
    nan = np.nan
    k_road = np.array([[0.0, 0.02, 0.02, nan],    # a left curve in view
                       [0.0, 0.0, nan, nan],      # straight as far as the window shows
                       [0.0, -0.02, nan, nan],    # a right curve in view
                       [nan, nan, nan, nan]])     # nothing visible
    intent = np.array([LEFT, LEFT, LEFT, RIGHT])
    assert road_turns_as_intended(intent, k_road).tolist() == [True, False, False, False]
    assert road_turns_as_intended(np.array([RIGHT] * 4), k_road).tolist() == [
        False, False, True, False]
    assert not road_turns_as_intended(np.array([STRAIGHT]), np.array([[0.001, 0.0015]]))[0]
