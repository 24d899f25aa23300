"""Unit tests of the simulator's mechanisms, each against a closed form or an independent oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trialstats.errors import UsageError
from trialstats.protocol import RouteSpec, bundled_protocol_path, load_protocol
from trialstats.route import Route
from trialstats.sim.config import SimConfig
from trialstats.sim.gaze import GazeBatch, gaze_targets, project_to_screen, screen_to_ground
from trialstats.sim.guidance import (
    StanleyTracker,
    integrate_path,
    shape_by_context,
    steer_to_curvature,
)
from trialstats.sim.network import FifoLink
from trialstats.sim.operator import (
    OperatorBatch,
    draw_participant,
    stays_on_road,
    trial_parameters,
)
from trialstats.sim.road import RoadTable
from trialstats.sim.vehicle import VehicleBatch


@pytest.fixture(scope="module")
def route() -> Route:
    return Route.from_protocol(load_protocol(bundled_protocol_path()))


def _drive(cfg: SimConfig, sw: float, v: float, steps: int) -> tuple[VehicleBatch, np.ndarray]:
    car = VehicleBatch(cfg, 1, np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, v))
    xy = []
    for _ in range(steps):
        car.step(np.full(1, sw), np.zeros(1), np.zeros(1), np.ones(1, bool))
        xy.append((car.x[0], car.y[0]))
    return car, np.array(xy)


def _fitted_radius(pts: np.ndarray) -> float:
    # algebraic circle fit: x^2 + y^2 = 2 a x + 2 b y + c
    A = np.column_stack([2 * pts[:, 0], 2 * pts[:, 1], np.ones(len(pts))])
    a, b, c = np.linalg.lstsq(A, (pts ** 2).sum(axis=1), rcond=None)[0]
    return math.sqrt(c + a * a + b * b)


def test_kinematic_bicycle_drives_the_closed_form_circle() -> None:
    # no drag, no rolling resistance: constant speed; without understeer or yaw lag the CG
    # circles with R = l_r / sin(beta)
    cfg = SimConfig.from_mapping({"drag_coeff": 0.0, "rolling_decel": 0.0,
                                  "actuator_rate_deg_s": 1e6, "understeer_gradient": 0.0,
                                  "yaw_lag_s": 0.0})
    sw = 90.0
    _, xy = _drive(cfg, sw, v=5.0, steps=3000)
    delta = math.radians(sw / cfg.steering_ratio)
    beta = math.atan(cfg.cg_to_rear_m / cfg.wheelbase_m * math.tan(delta))
    radius = cfg.cg_to_rear_m / math.sin(beta)
    assert _fitted_radius(xy[1000:]) == pytest.approx(radius, rel=2e-3)  # actuator settled


@pytest.mark.parametrize("v", [5.0, 12.0])
def test_understeer_widens_the_circle_by_the_gradient(v) -> None:
    # steady state: yaw rate v cos(beta) tan(delta) / (L + K v^2), the CG moving at v, so the
    # radius is (L + K v^2) / (cos(beta) tan(delta)) (Gillespie 1992, the understeer gradient)
    cfg = SimConfig.from_mapping({"drag_coeff": 0.0, "rolling_decel": 0.0,
                                  "actuator_rate_deg_s": 1e6})
    sw = 60.0
    _, xy = _drive(cfg, sw, v=v, steps=3000)
    delta = math.radians(sw / cfg.steering_ratio)
    beta = math.atan(cfg.cg_to_rear_m / cfg.wheelbase_m * math.tan(delta))
    radius = ((cfg.wheelbase_m + cfg.understeer_gradient * v * v)
              / (math.cos(beta) * math.tan(delta)))
    assert _fitted_radius(xy[1000:]) == pytest.approx(radius, rel=2e-3)
    kinematic = cfg.wheelbase_m / (math.cos(beta) * math.tan(delta))
    assert radius > kinematic * (1.0 + 0.5 * cfg.understeer_gradient * v * v / cfg.wheelbase_m)


def test_yaw_rate_is_a_first_order_lag_of_the_steady_one() -> None:
    # an actuator that follows at once, constant speed: after yaw_lag_s the yaw rate has
    # covered 1 - 1/e of the way to its steady value
    cfg = SimConfig.from_mapping({"drag_coeff": 0.0, "rolling_decel": 0.0,
                                  "actuator_rate_deg_s": 1e6, "actuator_tau_s": 1e-9})
    v, sw = 8.0, 45.0
    car, _ = _drive(cfg, sw, v=v, steps=round(cfg.yaw_lag_s / cfg.dt_s))
    delta = math.radians(sw / cfg.steering_ratio)
    beta = math.atan(cfg.cg_to_rear_m / cfg.wheelbase_m * math.tan(delta))
    steady = v * math.cos(beta) * math.tan(delta) / (cfg.wheelbase_m
                                                    + cfg.understeer_gradient * v * v)
    assert car.yaw_rate[0] == pytest.approx(steady * (1.0 - math.exp(-1.0)), rel=1e-9)


def test_actuator_is_a_first_order_lag() -> None:
    cfg = SimConfig.from_mapping({"actuator_rate_deg_s": 1e6})
    car = VehicleBatch(cfg, 1, np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
    steps = round(cfg.actuator_tau_s / cfg.dt_s)
    for _ in range(steps):
        car.step(np.full(1, 100.0), np.zeros(1), np.zeros(1), np.ones(1, bool))
    assert car.sw[0] == pytest.approx(100.0 * (1 - math.exp(-1)), rel=1e-9)


def test_tyres_limit_lateral_acceleration_and_roll_follows_it() -> None:
    cfg = SimConfig.from_mapping({"drag_coeff": 0.0, "rolling_decel": 0.0,
                                  "rollover_roll_deg": 50.0})
    car, _ = _drive(cfg, 400.0, v=15.0, steps=1500)
    assert abs(car.ay[0]) == pytest.approx(cfg.friction_acc, rel=1e-9)
    # steady state of the damped roll oscillator: gain x lateral acceleration
    assert car.roll[0] == pytest.approx(cfg.roll_gain_deg * car.ay[0], rel=1e-3)


def test_rollover_when_roll_exceeds_threshold() -> None:
    cfg = SimConfig.from_mapping({"rollover_roll_deg": 2.0})
    car, _ = _drive(cfg, 200.0, v=10.0, steps=300)
    assert car.rolled[0]


def test_fifo_constant_delay_delivers_each_packet_after_the_delay() -> None:
    link = FifoLink(n=2, capacity=16, fields={"k": ()})
    delay = np.array([0.3, 0.5])
    got = {0: [], 1: []}
    for step in range(60):
        t = step * 0.01
        if step % 10 == 0:
            link.send(t, delay, np.zeros(2), np.zeros(2, bool), k=np.full(2, step // 10))
        if link.receive(t).any():
            for i in (0, 1):
                got[i].append((round(t, 2), int(link.latest("k")[i])))
    # packet k (sent at 0.1 k) is the newest at 0.1 k + delay
    assert (0.3, 0) in got[0] and (0.4, 1) in got[0] and (0.5, 2) in got[0]
    assert (0.5, 0) in got[1] and all(k <= 0 for t, k in got[1] if t < 0.6)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.0, 0.3), min_size=5, max_size=30),
       st.lists(st.booleans(), min_size=30, max_size=30))
def test_fifo_with_jitter_and_loss_keeps_order(jitters: list[float], lost: list[bool]) -> None:
    link = FifoLink(n=1, capacity=64, fields={"k": ()})
    received = []
    for k, jit in enumerate(jitters):
        link.send(0.1 * k, np.array([0.2]), np.array([jit]), np.array([lost[k]]),
                  k=np.array([float(k)]))
        for sub in range(10):
            if link.receive(0.1 * k + 0.01 * sub).any():
                received.append(int(link.latest("k")[0]))
    link.receive(1e9)
    if link.has_packet[0]:
        received.append(int(link.latest("k")[0]))
    assert received == sorted(received)  # a late packet never overtakes
    assert not any(lost[k] for k in received)  # lost packets never arrive


def test_road_table_projection_matches_the_analysis_route(route: Route) -> None:
    road = RoadTable(route)
    rng = np.random.default_rng(3)
    s_true = rng.uniform(0, route.length, 400)
    xy = route.point_at(s_true)
    h = route.heading_at(s_true)
    e_true = rng.uniform(-3.0, 3.0, 400)
    x = xy[:, 0] - np.sin(h) * e_true
    y = xy[:, 1] + np.cos(h) * e_true
    s_ref, e_ref = route.project_near(x, y, s_true - 5.0, s_true + 5.0)
    s, e = road.project(x, y, s_true + rng.uniform(-1.0, 1.0, 400), iterations=4)
    # away from the corners of the inside of curves, the nearest point is unique
    ok = np.abs(s_ref - s_true) < 1.0
    assert ok.mean() > 0.9
    np.testing.assert_allclose(s[ok], s_ref[ok], atol=0.02)
    np.testing.assert_allclose(e[ok], e_ref[ok], atol=0.01)


def test_screen_projection_round_trip() -> None:
    cfg = SimConfig()
    X = np.array([5.0, 12.0, 30.0])
    Y = np.array([-2.0, 0.5, 3.0])
    gx, gy = project_to_screen(X, Y, cfg)
    X2, Y2 = screen_to_ground(gx, gy, cfg)
    np.testing.assert_allclose(X2, X, rtol=1e-9)
    np.testing.assert_allclose(Y2, Y, rtol=1e-9)


def test_tangent_point_bearing_on_a_circular_curve(route: Route) -> None:
    # in the 45 m curve, on the centreline: the tangent point of the inner edge lies at
    # cos(theta) = r_inner / r (Land and Lee 1994)
    cfg = SimConfig()
    road = RoadTable(route)
    curve = route.curves[1]
    s = np.array([0.5 * (curve.start_s + curve.end_s)])
    xy = route.point_at(s)
    psi = np.array([float(route.heading_at(s)[0])])
    (gx, _), on_tp = gaze_targets(road, xy[:, 0], xy[:, 1], psi, np.array([8.0]), s,
                                  np.array([1.5]), cfg)
    assert on_tp[0]
    bearing = math.degrees(math.atan((0.5 - gx[0]) * 2 * math.tan(math.radians(60.0))))
    expected = math.degrees(math.acos((curve.radius - route.width_m / 2) / curve.radius))
    assert bearing == pytest.approx(expected, abs=1.0)


def test_aoi_is_the_mean_and_sd_of_the_valid_samples() -> None:
    cfg = SimConfig.from_mapping({"glance_prob": 0.0, "blink_prob": 0.0, "dropout_prob": 0.0})
    eyes = GazeBatch(cfg, 1, np.array([0.01]))
    rng = np.random.default_rng(0)
    samples_x = []
    for _ in range(3):  # 27 samples = the 0.3 s AOI window
        normals = rng.standard_normal((1, 32))
        gx, _ = eyes.tick((np.array([0.4]), np.array([0.6])), np.array([True]), normals[:, 3:21],
                          np.full((1, 25), 0.5))
        samples_x.append(gx[0])
    allx = np.concatenate(samples_x)
    assert eyes.aoi[0, 0] == pytest.approx(allx.mean())
    assert eyes.aoi[0, 2] == pytest.approx(allx.std())


def test_path_integration_follows_the_circle() -> None:
    # on a circle of radius R the chord after arc length s is 2 R sin(s / 2R)
    kappa = np.full((1, 500), 0.1)
    xs, ys = integrate_path(np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, 10.0), kappa,
                            0.01)
    s = np.arange(500) * 0.1
    np.testing.assert_allclose(np.hypot(xs[0], ys[0]), 20.0 * np.sin(s / 20.0), atol=1e-4)


def test_front_axle_curvature_matches_the_simulated_vehicle() -> None:
    # the predictors' curvature of a steering angle is the one the front axle of the kinematic
    # bicycle drives (the vehicle's understeer and yaw lag are not in the predictors' model)
    cfg = SimConfig.from_mapping({"drag_coeff": 0.0, "rolling_decel": 0.0,
                                  "actuator_rate_deg_s": 1e6, "understeer_gradient": 0.0,
                                  "yaw_lag_s": 0.0})
    car = VehicleBatch(cfg, 1, np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, 5.0))
    pts = []
    for i in range(3000):
        car.step(np.full(1, 150.0), np.zeros(1), np.zeros(1), np.ones(1, bool))
        if i >= 1000:
            pts.append(car.front_axle())
    pts = np.array(pts)[:, :, 0]
    A = np.column_stack([2 * pts[:, 0], 2 * pts[:, 1], np.ones(len(pts))])
    a, b, c = np.linalg.lstsq(A, (pts ** 2).sum(axis=1), rcond=None)[0]
    radius = math.sqrt(c + a * a + b * b)
    assert steer_to_curvature(np.array([150.0]), cfg)[0] == pytest.approx(1 / radius, rel=2e-3)


def _circle_path(radius: float, ds: float, m: int, phase: float = 0.0) -> np.ndarray:
    """Points every ``ds`` along a left circle of ``radius`` about (0, radius), from angle 0."""
    a = phase + np.arange(m) * ds / radius
    return np.stack([radius * np.sin(a), radius * (1.0 - np.cos(a))], axis=-1)[None]


@pytest.mark.parametrize("along", [0.05, 0.5, 0.95])
def test_stanley_on_a_circle_steers_the_circle_anywhere_along_a_segment(along: float) -> None:
    # a front axle on the circle, moving along its tangent: Stanley's heading and distance
    # terms vanish and the command is the circle's road-wheel angle asin(L / R), whichever
    # part of a 1.3-m chord the axle is on (the chord's own heading is off by half its turn)
    cfg = SimConfig()
    radius, ds = 20.0, 1.3
    tracker = StanleyTracker(cfg, 1, 30)
    tracker.load(np.arange(1), _circle_path(radius, ds, 30), np.zeros(1, dtype=np.int64))
    a = 5 * ds / radius + along * ds / radius  # on segment 5 (arc and chord nearly coincide)
    tracker.j[:] = 5
    px, py = radius * np.sin(a), radius * (1.0 - np.cos(a))
    sw = tracker.steer(np.array([px]), np.array([py]), np.array([a]), np.array([10.0]))
    expected = math.degrees(math.asin(cfg.wheelbase_m / radius)) * cfg.steering_ratio
    assert sw[0] == pytest.approx(expected, rel=0.02)


def test_truncation_starts_tracking_at_the_segment_of_now_and_keeps_the_path_in_place() -> None:
    # a world-frame path loaded with its first 4 segments past: tracking starts one segment
    # before them (the vehicle may lag), and the path is not moved onto the vehicle, so a
    # front axle 0.5 m to the right of it is steered left (towards the path), by Stanley's
    # distance term atan(k e / (k_soft + v)) on a straight path
    cfg = SimConfig()
    path = np.stack([np.arange(30) * 1.0, np.zeros(30)], axis=-1)[None]
    tracker = StanleyTracker(cfg, 1, 30)
    tracker.load(np.arange(1), path, np.array([4]))
    assert tracker.j[0] == 3
    sw = tracker.steer(np.array([4.5]), np.array([-0.5]), np.zeros(1), np.array([10.0]))
    expected = math.degrees(math.atan2(cfg.stanley_k * 0.5, cfg.stanley_soft + 10.0))
    assert sw[0] == pytest.approx(expected * cfg.steering_ratio, rel=1e-6)
    assert tracker.ax[0, 0] == 0.0 and tracker.ay[0, 0] == 0.0  # where it was predicted


def test_lane_prior_keeps_the_start_and_trusts_the_drift_less_further_ahead(route: Route) -> None:
    # on the route's first straight, a path 1.5 m left of the centreline with a 0.5 m drift
    # further left: each point keeps 1 / (1 + (tau / T_o)^2) of the start's 1.5 m and
    # 1 / (1 + (tau / T_d)^2) of the drift (the forms of docs/simulator.md, written out here)
    road = RoadTable(route)
    s = np.linspace(5.0, 25.0, 11)[None]
    x, y = road.point(s)
    _, _, c, sn, _ = road.frame(s)
    drift = np.linspace(0.0, 0.5, 11)
    e = 1.5 + drift[None]
    taus = np.linspace(0.0, 2.0, 11)
    from trialstats.sim.runner import _bound_visible
    pose = {"x": x[:, 0], "y": y[:, 0], "psi": np.zeros(1)}
    cfg = SimConfig(prior_offset_s=1.5, prior_drift_s=0.8, lidar_window_m=100.0)  # all seen
    bx, by, _ = _bound_visible(road, x - sn * e, y + c * e, s, pose, cfg, taus)
    _, e_after = road.project(bx, by, s)
    expected = 1.5 / (1 + (taus / 1.5) ** 2) + drift / (1 + (taus / 0.8) ** 2)
    np.testing.assert_allclose(e_after[0], expected, atol=1e-6)
    # both horizons 0: no prior
    bx, by, _ = _bound_visible(road, x - sn * e, y + c * e, s, pose,
                               SimConfig(prior_offset_s=0.0, prior_drift_s=0.0,
                                         lidar_window_m=100.0), taus)
    np.testing.assert_allclose(road.project(bx, by, s)[1][0], e[0], atol=1e-6)


def test_guided_operator_relaxes_compensatory_steering_only_inside_the_band(route: Route) -> None:
    # the same view and noise at a 0.8 s delay on the first straight: a supervising operator
    # (path shown, inside the band) turns the wheel by the far-point terms plus the near-point
    # terms x 1 / (1 + (perceived delay / prior_drift_s)^2) (the share of the commands' drift
    # the vehicle follows); once the path departs, in full
    inside = {"shown": np.ones(1, bool), "departs": np.zeros(1, bool)}
    turns = {}
    for case, cfg, display in (
            ("DC", SimConfig(), None),
            ("inside", SimConfig(), inside),
            ("departs", SimConfig(), {"shown": np.ones(1, bool), "departs": np.ones(1, bool)}),
            # the drift trusted for no time at all: none of the near-point terms kept
            ("far only", SimConfig(prior_drift_s=1e-9), inside),
            # a predictor whose horizons count from where the commands act: at share 1 the
            # vehicle follows all of a correction, so the operator keeps it all
            ("delay-aware", SimConfig(predictor_delay_share=1.0), inside)):
        op, seen = _operator(cfg, route, delay_s=0.8)
        seen["y"] = seen["y"] + 0.8  # off the centreline: the near point asks for a correction
        op.theta_near[:], op.theta_far[:] = 0.0, 0.0
        steer, _, _ = op.tick(seen, np.zeros((1, 3)), display=display)
        turns[case] = float(steer[0])
        perceived = float(op.p["perceived_delay"][0])
    kept = 1.0 / (1.0 + (perceived / SimConfig().prior_drift_s) ** 2)
    assert 0.2 < kept < 0.9
    assert turns["departs"] == pytest.approx(turns["DC"])
    assert turns["delay-aware"] == pytest.approx(turns["DC"])
    assert turns["inside"] == pytest.approx(turns["far only"]
                                            + kept * (turns["DC"] - turns["far only"]))
    assert abs(turns["far only"]) < abs(turns["inside"]) < abs(turns["DC"])


def test_guided_operator_keeps_compensatory_steering_where_the_road_curves(route: Route) -> None:
    # where the vehicle will be when the command takes effect is in a curve, where the lane
    # prior does not act: the supervising operator steers as under DC
    inside = {"shown": np.ones(1, bool), "departs": np.zeros(1, bool)}
    turns = {}
    for case, display in (("DC", None), ("inside", inside)):
        op, seen = _operator(SimConfig(), route, delay_s=0.8)
        x0, y0 = route.point_at(85.0)  # in the 11 m curve (80-97 m)
        seen.update(x=np.array([x0]), y=np.array([y0 + 0.8]),
                    psi=np.array([route.heading_at(85.0)]), v=np.array([5.0]))
        op.s_seen[:] = 84.5
        op.theta_near[:], op.theta_far[:] = 0.0, 0.0
        steer, _, _ = op.tick(seen, np.zeros((1, 3)), display=display)
        turns[case] = float(steer[0])
    assert turns["inside"] == pytest.approx(turns["DC"])


def test_context_shapes_a_turn_the_commands_began_and_never_starts_one() -> None:
    cfg = SimConfig(context_curve_s=1.0, context_straight_s=2.0)
    taus = np.array([0.0, 1.0, 1.0, 2.0, 1.0])
    k_road = np.array([[0.1, 0.1, 0.0, 0.0, np.nan]])  # a left curve, straight, then unseen
    k = np.full((1, 5), 0.04)
    shaped = shape_by_context(k, k_road, taus, cfg)[0]
    # in the curve: towards the road's by (tau / T)^2 / (1 + (tau / T)^2): 0 at 0 s, 1/2 at 1 s
    assert shaped[0] == 0.04
    assert shaped[1] == pytest.approx(0.04 + 0.5 * (0.1 - 0.04))
    # on the straight, towards 0: 1/5 at 1 s and 1/2 at 2 s with T = 2 s; unseen: as sent
    np.testing.assert_allclose(shaped[2:], [0.04 * 0.8, 0.04 * 0.5, 0.04])
    # straight commands before the curve, commands against it, or commands of a radius over
    # 500 m: the context starts no turn
    for commands in (0.0, -0.05, 1 / 600):
        out = shape_by_context(np.full((1, 5), commands), k_road, taus, cfg)[0, :2]
        np.testing.assert_array_equal(out, [commands, commands])
    # mirrored (a right curve): the same, with the signs turned
    np.testing.assert_allclose(shape_by_context(-k, -k_road, taus, cfg)[0], -shaped)
    # no context at all (both horizons 0): the commands' path
    off = SimConfig(context_curve_s=0.0, context_straight_s=0.0)
    np.testing.assert_array_equal(shape_by_context(k, k_road, taus, off), k)
    # a gentle curve (1/400 m) is a curve, not a straight: straight commands stay straight
    assert np.all(shape_by_context(np.zeros((1, 3)), np.full((1, 3), 1 / 400), taus[:3],
                                   cfg) == 0.0)


def test_a_delay_aware_predictor_reads_the_context_from_where_the_commands_act() -> None:
    """predictor_delay_share: the horizons count from tau - share x round trip (prior.horizons),
    so with share 1 the commands' curvature is trusted in full up to the round trip and the
    road's pull at tau > D is the zero-delay one at tau - D (the closed form of
    context_taken)."""
    from trialstats.sim.prior import horizons

    cfg = SimConfig(context_curve_s=1.0)
    taus = np.array([0.0, 0.5, 1.0, 2.0])
    k_road = np.full((2, 4), 0.1)
    k = np.full((2, 4), 0.04)
    hz = horizons(taus, np.array([0.0, 1.0]), 1.0)
    shaped = shape_by_context(k, k_road, hz, cfg)
    # the first path (no delay) as with one row of horizons
    np.testing.assert_array_equal(shaped[0], shape_by_context(k[:1], k_road[:1], taus, cfg)[0])
    # the second: nothing of the road up to 1 s, then (q^2 / (1 + q^2)) with q = tau - 1 s
    np.testing.assert_array_equal(shaped[1, :3], [0.04, 0.04, 0.04])
    assert shaped[1, 3] == pytest.approx(0.04 + 0.5 * (0.1 - 0.04))
    # share 0 is the zero-delay predictor whatever the round trip
    np.testing.assert_array_equal(horizons(taus, np.array([0.4, 1.0]), 0.0),
                                  np.vstack([taus, taus]))


def test_the_guided_operator_softens_for_its_share_of_the_perceived_delay() -> None:
    # gain x 1 / (1 + softening x g x perceived delay) under guidance, g = guided_softening;
    # the same draws either way, so only the softening differs
    cfg = SimConfig(guided_softening=0.25)
    person = draw_participant(np.random.default_rng(3), cfg)
    dc = trial_parameters(np.random.default_rng(4), cfg, person, 0.8, 0.0)
    guided = trial_parameters(np.random.default_rng(4), cfg, person, 0.8, 0.0, guided=True)
    d, c = dc["perceived_delay"], person["softening"]
    assert guided["perceived_delay"] == d and 0.0 < c
    assert guided["gain"] / dc["gain"] == pytest.approx((1.0 + c * d) / (1.0 + c * 0.25 * d))
    # at the default (1) the guided operator softens as under DC
    same = trial_parameters(np.random.default_rng(4), SimConfig(), person, 0.8, 0.0, guided=True)
    assert same["gain"] == dc["gain"]


def _operator(cfg: SimConfig, route: Route,
              delay_s: float = 0.0) -> tuple[OperatorBatch, dict[str, np.ndarray]]:
    """One operator, and a view of the vehicle at 10 m/s on the first straight."""
    person = draw_participant(np.random.default_rng(3), cfg)
    q = trial_parameters(np.random.default_rng(4), cfg, person, delay_s, 0.0)
    op = OperatorBatch(cfg, RoadTable(route), {k: np.array([v]) for k, v in q.items()})
    x0, y0 = route.point_at(10.0)
    seen = {"x": np.array([x0]), "y": np.array([y0]), "psi": np.array([route.heading_at(10.0)]),
            "v": np.array([10.0]), "yaw_rate": np.zeros(1)}
    return op, seen


def _operator_throttle_brake(cfg: SimConfig, route: Route, effort: float) -> tuple[float, float]:
    """One operator tick after a spell of ``effort`` deg/s of steering."""
    op, seen = _operator(cfg, route)
    op.effort[:] = effort
    _, throttle, brake = op.tick(seen, np.zeros((1, 3)))
    return float(throttle[0]), float(brake[0])


def test_effort_is_the_leaky_mean_of_the_wheel_rate(route: Route) -> None:
    cfg = SimConfig()
    op, seen = _operator(cfg, route)
    op.effort[:] = 30.0
    noise = np.zeros((1, 3))
    noise[0, 2] = 2.0  # a motor-noise jolt: the wheel moves by 2 x motor noise x the person's
    before = op.steer.copy()
    op.tick(seen, noise)
    rate = abs(op.steer[0] - before[0]) / cfg.tick_s
    assert rate > 20.0  # the jolt counts: what the hands do
    a = cfg.tick_s / cfg.caution_tau_s
    assert op.effort[0] == pytest.approx((1 - a) * 30.0 + a * rate)


def test_operator_slows_down_when_steering_is_harder_than_usual(route: Route) -> None:
    cfg = SimConfig(effort_caution=0.01, effort_ref_deg_s=45.0)
    calm = _operator_throttle_brake(cfg, route, 0.0)
    strained = _operator_throttle_brake(cfg, route, 300.0)
    assert calm[0] > 0.5 and calm[1] == 0.0  # below the preferred speed: accelerates
    assert strained[0] == 0.0 and strained[1] > 0.0  # the strain lowers the speed chosen: brakes
    # below the usual rate nothing slows; without the homeostasis term nothing does either
    assert _operator_throttle_brake(cfg, route, 40.0) == calm
    off = SimConfig(effort_caution=0.0)
    assert _operator_throttle_brake(off, route, 0.0) == _operator_throttle_brake(off, route, 300.0)


def _pose_on_first_straight(route: Route, v: float) -> tuple[dict[str, np.ndarray], np.ndarray]:
    x0, y0 = route.point_at(10.0)  # the first curve starts at 80 m
    return ({"x": np.array([x0]), "y": np.array([y0]), "psi": np.array([route.heading_at(10.0)]),
             "v": np.array([v])}, np.array([10.0]))


def test_time_to_line_crossing_with_the_wheel_held_is_the_closed_form(route: Route) -> None:
    cfg = SimConfig()
    pose, s = _pose_on_first_straight(route, 10.0)
    wheel = 15.0  # 1 deg at the road wheels
    tan_d = math.tan(math.radians(wheel / cfg.steering_ratio))
    beta = math.atan(cfg.cg_to_rear_m / cfg.wheelbase_m * tan_d)
    # about 170 m: the understeer of 10 m/s widens the kinematic 160 m
    radius = (cfg.wheelbase_m + cfg.understeer_gradient * 100.0) / (math.cos(beta) * tan_d)
    # the centre of gravity starts at beta off the road's heading, on a circle of that radius:
    # its offset is R (cos(beta) - cos(beta + d / R)); the body leaves the 7 m road at 2.6 m
    edge = 0.5 * route.width_m - cfg.half_width_m
    reach = radius * (math.acos(math.cos(beta) - edge / radius) - beta)
    crossing = reach / 10.0
    road = RoadTable(route)

    def stays(horizon: float, acc: float = 0.0, w: float = wheel) -> bool:
        return bool(stays_on_road(road, cfg, pose, s, np.array([w]), np.array([acc]),
                                  np.array([horizon]))[0][0])

    assert stays(0.98 * crossing) and not stays(1.02 * crossing)
    assert not stays(1.02 * crossing, w=-wheel)  # the same to the right
    assert stays(6.0, w=0.0)  # straight along a straight
    # braking at 5 m/s^2 from 10 m/s stops the car after 10 m, before it crosses (28 m)
    assert stays(30.0, acc=-5.0)
    # accelerating, it covers the distance sooner: 10 t + 1.5 t^2 = reach
    t_acc = (-10.0 + math.sqrt(100.0 + 6.0 * reach)) / 3.0
    assert stays(0.98 * t_acc, acc=3.0) and not stays(1.02 * t_acc, acc=3.0)
    _, s_end, v_end = stays_on_road(road, cfg, pose, s, np.array([0.0]), np.array([3.0]),
                                    np.array([2.0]))
    assert s_end[0] == pytest.approx(10.0 + 20.0 + 6.0, abs=0.01)
    assert v_end[0] == pytest.approx(16.0)


def test_held_course_is_the_course_the_vehicle_drives() -> None:
    # the operator's idea of the held wheel's course against the vehicle model itself
    cfg = SimConfig(drag_coeff=0.0, rolling_decel=0.0)
    pose = {"x": np.zeros(1), "y": np.zeros(1), "psi": np.zeros(1), "v": np.full(1, 10.0)}
    for wheel in (30.0, 90.0):
        car = VehicleBatch(cfg, 1, np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, 10.0))
        car.sw[:] = wheel  # the actuator already there, and the yaw rate steady
        tan_d = math.tan(math.radians(wheel / cfg.steering_ratio))
        beta = math.atan(cfg.cg_to_rear_m / cfg.wheelbase_m * tan_d)
        car.yaw_rate[:] = 10.0 * math.cos(beta) * tan_d / (cfg.wheelbase_m
                                                           + cfg.understeer_gradient * 100.0)
        for _ in range(125):  # 1.25 s
            car.step(np.full(1, wheel), np.zeros(1), np.zeros(1), np.ones(1, bool))
        # a straight road along x through the origin (s = 50 m there), its edge exactly where
        # the car's body is after 1.25 s
        width = 2.0 * (abs(float(car.y[0])) + cfg.half_width_m)
        spec = RouteSpec(width_m=width, start=(-50.0, 0.0), segments=({"straight": 300.0},),
                         closed=False)
        road = RoadTable(Route.from_spec(spec))
        for horizon, inside in ((0.98 * 1.25, True), (1.02 * 1.25, False)):
            stays = stays_on_road(road, cfg, pose, np.array([50.0]), np.array([wheel]),
                                  np.zeros(1), np.array([horizon]))[0][0]
            assert bool(stays) is inside, (wheel, horizon, float(car.y[0]))


def test_operator_looks_away_only_if_it_could_still_brake_for_the_curve(route: Route) -> None:
    cfg = SimConfig()
    op, seen = _operator(cfg, route)  # 10 m/s at 10 m; the 11 m curve begins at 80 m
    op.s_seen[:] = 10.0
    op.steer[:] = 0.0
    rows = np.array([0])
    op.pedals = (np.zeros(1), np.zeros(1))
    assert op.may_look_away(rows, seen, np.array([1.0]))[0]
    # full throttle for 3 s: 19 m/s at 53.5 m, where braking comfortably for the curve
    # (26.5 m on, at 2 m/s^2, to sqrt(lat_acc x 11 m)) allows only about 12 m/s
    op.pedals = (np.ones(1), np.zeros(1))
    v_allow = math.sqrt(op.p["lat_acc"][0] * 11.0 + 2.0 * cfg.decel_comfort * 26.5)
    assert v_allow < 19.0
    assert not op.may_look_away(rows, seen, np.array([3.0]))[0]
    road = RoadTable(route)
    assert stays_on_road(road, cfg, {k: seen[k] for k in ("x", "y", "psi", "v")}, op.s_seen,
                         np.zeros(1), np.full(1, cfg.accel_max), np.array([3.0]))[0][0]


def test_operator_holds_wheel_pedals_and_impressions_while_not_looking(route: Route) -> None:
    cfg = SimConfig()
    op, seen = _operator(cfg, route)
    op.tick(seen, np.zeros((1, 3)))
    before = (op.steer.copy(), op.theta_near.copy(), op.worry.copy(), op.effort.copy(),
              op.pedals)
    seen2 = dict(seen, y=seen["y"] + 1.0)  # the scene moved: a looking operator would steer
    jolt = np.full((1, 3), 2.0)
    steer, throttle, brake = op.tick(seen2, jolt, hold=np.array([True]))
    assert steer[0] == before[0][0] and op.theta_near[0] == before[1][0]
    assert op.worry[0] == before[2][0] and op.effort[0] == before[3][0]
    assert (throttle[0], brake[0]) == (before[4][0][0], before[4][1][0])
    steer, *_ = op.tick(seen2, jolt, hold=np.array([False]))
    assert steer[0] != before[0][0]


def test_a_distraction_takes_the_eyes_off_the_screen_only_when_judged_safe() -> None:
    cfg = SimConfig.from_mapping({"glance_prob": 0.0, "blink_prob": 0.0, "dropout_prob": 0.0,
                                  "lapse_per_min": 6.0, "lapse_median_s": 1.0})
    # the stream: an urge at tick 0 (uniform 0), for the median time (normal 0): 1 s
    draws = np.zeros((1, 30, 2))
    draws[:, 1:, 0] = 1.0
    uniforms, normals = np.full((1, 25), 0.5), np.zeros((1, 18))
    target = (np.array([0.5]), np.array([0.6]))

    def run(safe: bool) -> tuple[list[bool], list[float]]:
        eyes = GazeBatch(cfg, 1, np.array([0.01]), draws)
        asked: list[float] = []

        def judge(rows: np.ndarray, seconds: np.ndarray) -> np.ndarray:
            asked.extend(seconds.tolist())
            return np.full(len(rows), safe)

        lost = []
        for _ in range(14):
            gx, _ = eyes.tick(target, np.array([False]), normals, uniforms, judge)
            lost.append(bool(np.isnan(gx).all()))
            assert eyes.distracted[0] == lost[-1]
        return lost, asked

    lost, asked = run(True)
    assert lost == [True] * 10 + [False] * 4
    # asked once, for the 10 ticks away, the operator's tick after them and the margin
    assert asked == [pytest.approx(1.1 + cfg.lapse_margin_s)]
    assert run(False)[0] == [False] * 14
    # no urge is acted on while looking at a tangent point
    eyes = GazeBatch(cfg, 1, np.array([0.01]), draws)
    eyes.tick(target, np.array([True]), normals, uniforms, lambda r, t: np.ones(1, bool))
    assert not eyes.distracted[0]


def test_simulator_table_keys_are_validated(tmp_path) -> None:
    path = tmp_path / "p.toml"
    path.write_text(bundled_protocol_path().read_text() + "\n[simulator]\nno_such_key = 1.0\n")
    proto = load_protocol(path)
    with pytest.raises(UsageError, match=r"p\.toml: unknown key 'simulator\.no_such_key'"):
        SimConfig.from_protocol(proto)
    with pytest.raises(UsageError, match=r"'simulator\.k_far': expected a number"):
        SimConfig.from_mapping({"k_far": "high"}, "x.toml")
    with pytest.raises(UsageError, match=r"'simulator\.loss'"):
        SimConfig.from_mapping({"loss": 0.95}, "x.toml")


@pytest.mark.parametrize(("values", "message"), [
    ({"accel_max": 1e300}, r"'simulator\.accel_max': expected at most 100 \(m/s\^2: 10 g\)"),
    ({"time_limit_s": 1e9}, r"'simulator\.time_limit_s': expected at most 3600"),
    ({"pred_dt_s": 1e-6}, r"expected at most 1000 predicted points per path, got 3000000"),
])
def test_simulator_values_no_experiment_has_are_refused(values, message) -> None:
    # they would overflow to inf or allocate the predicted paths and logs beyond any memory
    with pytest.raises(UsageError, match=message):
        SimConfig.from_mapping(values, "x.toml")
    SimConfig.from_mapping({"accel_max": 100.0, "pred_dt_s": 0.003})  # the bounds themselves


def test_a_diverging_simulation_is_one_line_naming_the_simulator_table(tmp_path, monkeypatch,
                                                                      capsys) -> None:
    from trialstats.cli import main
    from trialstats.sim import kernels, parallel

    def diverge(*args, **kwargs):
        raise FloatingPointError(kernels.NONFINITE_ARC)

    monkeypatch.setattr(parallel, "simulate_to_dir", diverge)
    assert main(["simulate", "--out", str(tmp_path / "logs")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "[simulator]" in err and "diverged" in err
    assert not (tmp_path / "logs").exists()


def test_lane_prior_acts_only_on_the_straight_the_lidar_shows(route: Route) -> None:
    # a straight path 1 m left of the centreline, drifting 0.02 m per point, from 40 m on the
    # first straight into the 11 m curve at 80 m: the points the window (about a pose at the
    # path's start) shows on the straight get the prior's offset; from the curve on (and
    # beyond the window) the points move by the same vector as the last such point, so the
    # prior bends nothing into the curve (nor after it, on the next straight)
    from trialstats.sim.runner import _bound_visible
    road = RoadTable(route)
    cfg = SimConfig(prior_offset_s=1.0, prior_drift_s=0.5, lidar_window_m=200.0)
    n = 31
    s = 40.0 + np.arange(n) * 2.0  # 40-100 m: the curve starts at 80 m
    x0, y0 = route.point_at(40.0)
    psi = float(route.heading_at(40.0))
    along = np.arange(n) * 2.0
    side = 1.0 + 0.02 * np.arange(n)
    xs = (x0 + along * np.cos(psi) - side * np.sin(psi))[None]
    ys = (y0 + along * np.sin(psi) + side * np.cos(psi))[None]
    taus = np.arange(n) * 0.1
    pose = {"x": np.array([x0]), "y": np.array([y0]), "psi": np.array([psi])}
    bx, by, _ = _bound_visible(road, xs, ys, s[None], pose, cfg, taus)
    # the points on the straight (the road's curvature below 1/500 m: the curve's transition
    # begins a few metres before 80 m); all are in this window
    straight = np.logical_and.accumulate(np.abs(road.curvature(s)) < 2e-3)
    last = int(np.flatnonzero(straight)[-1])
    assert 10 < last < n - 5
    # on the straight: the closed form of the prior
    drift = side - side[0]
    expected = side[0] / (1 + (taus / 1.0) ** 2) + drift / (1 + (taus / 0.5) ** 2)
    _, e_after = road.project(bx, by, s[None])
    np.testing.assert_allclose(e_after[0, straight], expected[straight], atol=1e-5)
    # past it: the last straight point's shift, a vector the same for every point (until the
    # straight path leaves the road in the curve, where the drivable-area bound takes over)
    lim = 0.5 * road.width_m - cfg.road_margin_m
    on_road = np.abs(e_after[0]) < lim - 1e-6
    held = np.arange(n) >= last
    assert (held & on_road).sum() >= 3 and (held & ~on_road).any()
    dx, dy = bx[0] - xs[0], by[0] - ys[0]
    np.testing.assert_allclose(dx[held & on_road], dx[last], atol=1e-9)
    np.testing.assert_allclose(dy[held & on_road], dy[last], atol=1e-9)
    # a window that shows only the first 16 m: the same from its edge on
    small = SimConfig(prior_offset_s=1.0, prior_drift_s=0.5, lidar_window_m=32.0)
    bx, by, _ = _bound_visible(road, xs, ys, s[None], pose, small, taus)
    edge = int(np.flatnonzero(along <= 16.0)[-1])
    np.testing.assert_allclose((bx - xs)[0, edge:], (bx - xs)[0, edge], atol=1e-9)
    np.testing.assert_allclose((by - ys)[0, edge:], (by - ys)[0, edge], atol=1e-9)
