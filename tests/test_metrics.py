"""Per-trial metrics against closed-form answers."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from logmaker import lap_log, offset_points

from trialstats.metrics import (
    abs_trapezoid,
    avg_speed_kmh,
    d2c,
    finish_time,
    max_offroad_s,
    rolled_over,
    steering_effort,
    tct,
    trial_metrics,
)
from trialstats.protocol import Validity, bundled_protocol_path, load_protocol, parse_protocol
from trialstats.route import Route

STUDY = load_protocol(bundled_protocol_path())
ROUTE = Route.from_protocol(STUDY)


def study_variant(start=(0.0, 0.0), heading=0.0, mirror=False) -> Route:
    """The study route moved, rotated and optionally mirrored (every turn the other way)."""
    segs = []
    for seg in STUDY.route.segments:
        if "straight" in seg:
            segs.append(f"{{ straight = {seg['straight']} }}")
        else:
            angle = -seg["angle_deg"] if mirror else seg["angle_deg"]
            segs.append(f"{{ arc_radius = {seg['arc_radius']}, angle_deg = {angle} }}")
    text = ('name = "v"\n[design]\nsubject = "p"\nrepetition = "r"\n'
            'factors = [{ name = "m", levels = ["a", "b"] }]\n'
            f'[route]\nwidth_m = 7.0\nstart = [{start[0]}, {start[1]}]\n'
            f'heading_deg = {heading}\nsegments = [{", ".join(segs)}]\n')
    return Route.from_protocol(parse_protocol(text))


def test_abs_trapezoid_splits_at_a_sign_change() -> None:
    # |y| for y from 2 to -1 over [0, 3]: triangles 2*2/2 + 1*1/2 = 2.5 (plain trapezoid: 4.5)
    assert abs_trapezoid(np.array([2.0, -1.0]), np.array([0.0, 3.0])) == pytest.approx(2.5)
    assert abs_trapezoid(np.array([0.0, 0.0]), np.array([0.0, 1.0])) == 0.0


def test_constant_offset_gives_e_times_length() -> None:
    for e in (0.0, 1.0, -2.5):
        log = lap_log(ROUTE, offset=e)
        m = trial_metrics(log, ROUTE, STUDY)
        # D2C is measured along the centreline, so no curve correction enters: exactly |e| L
        assert m["D2C"] == pytest.approx(abs(e) * ROUTE.length, rel=1e-4, abs=1e-6)


def test_sinusoidal_offset_crossing_the_centreline() -> None:
    amp, wavelength = 1.5, 37.0
    k = 2 * math.pi / wavelength
    log = lap_log(ROUTE, speed_mps=8.0, rate_hz=50.0, offset=lambda s: amp * np.sin(k * s))
    length = ROUTE.length
    half = math.pi / k  # |sin| repeats every half wavelength, each worth 2 amp / k
    n_half = math.floor(length / half)
    rest = length - n_half * half
    expected = n_half * 2 * amp / k + amp / k * (1 - math.cos(k * rest))
    m = trial_metrics(log, ROUTE, STUDY)
    assert m["D2C"] == pytest.approx(expected, rel=2e-3)


def test_d2c_on_arrays_closed_form() -> None:
    # e = s/10 - 1 on s in [0, 30]: |e| is two triangles, 1*10/2 + 2*20/2 = 25
    s = np.linspace(0, 30, 7)
    t = np.arange(7.0)
    assert d2c(t, s, s / 10 - 1, 30.0) == pytest.approx(25.0)
    # finish between samples: integrate to s = 25 only -> 5 + 1.5*15/2 = 16.25
    assert d2c(t, s, s / 10 - 1, 25.0) == pytest.approx(16.25)
    assert math.isnan(d2c(t, s, s / 10 - 1, 31.0))


@pytest.mark.parametrize("rate_hz", [7.0, 20.0, 33.3])
def test_tct_interpolates_the_finish(rate_hz: float) -> None:
    v = 9.0
    log = lap_log(ROUTE, speed_mps=v, rate_hz=rate_hz, t0=3.0)
    m = trial_metrics(log, ROUTE, STUDY)
    assert m["TCT"] == pytest.approx(ROUTE.length / v, abs=2e-3)
    assert m["avg_speed_kmh"] == pytest.approx(v * 3.6, rel=1e-3)


def test_finish_time_and_tct_on_arrays() -> None:
    t = np.array([5.0, 6.0, 7.0, 8.0])
    s = np.array([0.0, 40.0, 90.0, 130.0])
    assert finish_time(t, s, 100.0) == pytest.approx(7.25)
    assert tct(t, s, 100.0) == pytest.approx(2.25)
    assert math.isnan(tct(t, s, 200.0))
    assert math.isnan(tct(t, s + 100.0, 100.0))  # starts past the finish: nothing driven


def test_se_under_irregular_sampling() -> None:
    # steer = 20 (t - 4): |steer| time-averaged over [0, 10] = 20 * (16 + 36) / 2 / 10 = 52
    rng = np.random.default_rng(3)
    dense = rng.uniform(3, 5, 400)  # oversample the stretch where |steer| is small
    sparse = np.concatenate([rng.uniform(0, 3, 3), rng.uniform(5, 10, 4)])
    t = np.unique(np.concatenate([[0.0], dense, sparse, [10.0]]))
    steer = 20 * (t - 4)
    assert steering_effort(t, steer, 10.0) == pytest.approx(52.0, rel=1e-12)
    # a plain sample mean would be far off: the check means something
    assert abs(np.mean(np.abs(steer)) - 52.0) > 20
    # cut at a finish between samples: [0, 8] -> 20 * (16 + 16) / 2 / 8 = 40
    assert steering_effort(t, steer, 8.0) == pytest.approx(40.0, rel=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.01, 2.0), min_size=2, max_size=30),
       st.lists(st.floats(-400.0, 400.0), min_size=31, max_size=31),
       st.integers(1, 5))
def test_se_does_not_change_when_samples_are_added_on_the_line(dts, steers, extra) -> None:
    t = np.concatenate([[0.0], np.cumsum(dts)])
    steer = np.array(steers[:len(t)])
    base = steering_effort(t, steer, t[-1])
    # insert points on the linear interpolant inside every interval
    frac = np.arange(1, extra + 1) / (extra + 1)
    t_more = np.sort(np.concatenate([t, (t[:-1, None] + np.diff(t)[:, None] * frac).ravel()]))
    steer_more = np.interp(t_more, t, steer)
    assert steering_effort(t_more, steer_more, t[-1]) == pytest.approx(base, rel=1e-9,
                                                                       abs=1e-9)


@settings(max_examples=15, deadline=None)
@given(st.floats(-1000, 1000), st.floats(-1000, 1000), st.floats(-180, 180),
       st.booleans())
def test_d2c_invariant_under_rigid_motion_and_mirroring(dx, dy, heading, mirror) -> None:
    moved = study_variant((dx, dy), heading, mirror)
    # off the polyline's vertices, where the test's own offset direction would be ambiguous
    s = np.arange(0.0, ROUTE.length + 5.0, 0.5) + 0.123
    e = 2.0 * np.sin(s / 15.0) + 0.5
    x0, y0 = offset_points(ROUTE, s, e)
    # the same path relative to the moved route: mirroring flips left and right
    x1, y1 = offset_points(moved, s, -e if mirror else e)
    t = s / 10.0
    log0 = pd.DataFrame({"t": t, "x": x0, "y": y0, "steer": 0.0})
    log1 = pd.DataFrame({"t": t, "x": x1, "y": y1, "steer": 0.0})
    m0 = trial_metrics(log0, ROUTE, STUDY)
    m1 = trial_metrics(log1, moved, STUDY)
    assert m1["D2C"] == pytest.approx(m0["D2C"], rel=1e-6)
    assert m1["TCT"] == pytest.approx(m0["TCT"], rel=1e-9)
    assert m1["avg_speed_kmh"] == pytest.approx(m0["avg_speed_kmh"], rel=1e-9)


def test_avg_speed_uses_the_path_driven() -> None:
    # 3-4-5 triangle legs: 7 m driven in 1 s while the straight-line distance is 5 m
    t = np.array([0.0, 0.5, 1.0])
    x = np.array([0.0, 3.0, 3.0])
    y = np.array([0.0, 0.0, 4.0])
    assert avg_speed_kmh(t, x, y, 1.0) == pytest.approx(7 * 3.6)
    assert avg_speed_kmh(t, x, y, 0.75) == pytest.approx(5 / 0.75 * 3.6)
    assert math.isnan(avg_speed_kmh(t, x, y, float("nan")))


def tent(t: np.ndarray, centre: float, duration: float, edge: float = 3.5) -> np.ndarray:
    """|e| above ``edge`` exactly for ``|t - centre| < duration / 2``, linear on each side."""
    return np.maximum(edge + 1.0 - np.abs(t - centre) * 2.0 / duration, 0.0)


@pytest.mark.parametrize("duration", [4.9, 5.1, 1.0, 12.0])
@pytest.mark.parametrize("rate_hz", [20.0, 3.0])
def test_max_offroad_episode_length(duration: float, rate_hz: float) -> None:
    t = np.arange(0.0, 40.0, 1.0 / rate_hz)
    e = tent(t, 17.3, duration)
    assert max_offroad_s(t, e, 7.0) == pytest.approx(duration, abs=1e-9)
    assert max_offroad_s(t, -e, 7.0) == pytest.approx(duration, abs=1e-9)


def test_two_separate_offroad_episodes_are_not_added() -> None:
    t = np.arange(0.0, 40.0, 0.05)
    e = tent(t, 10.0, 3.0) + tent(t, 25.0, 3.0)
    assert max_offroad_s(t, e, 7.0) == pytest.approx(3.0, abs=1e-9)
    # episodes at the very start and end of the log are bounded by the log
    assert max_offroad_s(t, tent(t, 0.0, 4.0), 7.0) == pytest.approx(2.0, abs=1e-9)
    assert max_offroad_s(t, tent(t, t[-1], 4.0), 7.0) == pytest.approx(2.0, abs=1e-9)
    assert max_offroad_s(t, np.full(len(t), 4.0), 7.0) == pytest.approx(t[-1])
    assert max_offroad_s(t, np.zeros(len(t)), 7.0) == 0.0


def test_offroad_counts_only_until_the_finish() -> None:
    t = np.arange(0.0, 20.0, 0.1)
    e = tent(t, 12.0, 4.0)  # off road from 10 s to 14 s
    assert max_offroad_s(t, e, 7.0, t_end=12.0) == pytest.approx(2.0, abs=1e-9)
    assert max_offroad_s(t, e, 7.0, t_end=12.03) == pytest.approx(2.03, abs=1e-9)


def lap_with_offroad(duration: float, speed: float = 10.0):
    log = lap_log(ROUTE, speed_mps=speed, rate_hz=20.0)
    t = log["t"].to_numpy()
    e = tent(t, 4.0, duration)  # on the first straight (0-80 m), where e is exact
    x, y = offset_points(ROUTE, t * speed, e)
    return log.assign(x=x, y=y)


@pytest.mark.parametrize(("duration", "valid"), [(4.9, True), (5.1, False)])
def test_offroad_validity_boundary_on_a_lap(duration: float, valid: bool) -> None:
    m = trial_metrics(lap_with_offroad(duration), ROUTE, STUDY)
    assert m["max_offroad_s"] == pytest.approx(duration, abs=1e-6)
    assert m["valid"] is valid
    assert m["exclusion"] == ("" if valid else "offroad")


@pytest.mark.parametrize(("kmh", "valid"), [(17.9, False), (18.1, True)])
def test_speed_validity_boundary_on_a_lap(kmh: float, valid: bool) -> None:
    log = lap_log(ROUTE, speed_mps=kmh / 3.6, rate_hz=20.0)
    m = trial_metrics(log, ROUTE, STUDY)
    assert m["avg_speed_kmh"] == pytest.approx(kmh, abs=0.02)
    assert m["valid"] is valid
    assert m["exclusion"] == ("" if valid else "slow")


def test_unfinished_trial() -> None:
    log = lap_log(ROUTE, extra_s=-30.0)  # stops 30 m before the finish
    m = trial_metrics(log, ROUTE, STUDY)
    for key in ("D2C", "TCT", "SE", "avg_speed_kmh"):
        assert math.isnan(m[key])
    assert m["max_offroad_s"] == 0.0
    assert m["exclusion"] == "unfinished"
    assert not m["valid"]


def test_rollover_flag_and_roll_threshold() -> None:
    log = lap_log(ROUTE)
    flags = np.zeros(len(log))
    flags[100] = 1
    m = trial_metrics(log.assign(rollover=flags), ROUTE, STUDY)
    assert m["rollover"] is True
    assert m["exclusion"] == "rollover"
    # a rollover after the finish does not count
    flags = np.zeros(len(log))
    flags[-1] = 1
    assert trial_metrics(log.assign(rollover=flags), ROUTE, STUDY)["rollover"] is False
    # the roll angle counts only with a threshold
    roll = np.zeros(len(log))
    roll[50] = 75.0
    assert trial_metrics(log.assign(roll=roll), ROUTE, STUDY)["rollover"] is False
    strict = Validity(rollover_roll_deg=60.0)
    m = trial_metrics(log.assign(roll=roll), ROUTE, strict)
    assert m["rollover"] is True and m["exclusion"] == "rollover"
    # with rollover = false in the protocol it is reported but does not exclude
    m = trial_metrics(log.assign(roll=roll), ROUTE, Validity(rollover=False,
                                                             rollover_roll_deg=60.0))
    assert m["rollover"] is True and m["valid"]
    assert rolled_over() is False
    assert rolled_over(np.array([0.0, np.nan])) is False


def test_several_reasons_are_joined_in_order() -> None:
    log = lap_with_offroad(8.0, speed=4.0)
    flags = np.zeros(len(log))
    flags[10] = 1
    m = trial_metrics(log.assign(rollover=flags), ROUTE, STUDY)
    assert m["exclusion"] == "offroad;rollover;slow"
    assert "8 s" in m["message"] and "km/h" in m["message"]


def test_offroad_on_both_sides_within_one_interval() -> None:
    # e goes from +1 to -1 between two samples: the path crosses the road, so the two
    # off-road stretches (edge at 0.75) are separate episodes of 0.375 s each
    t = np.array([0.0, 1.0, 2.0, 3.0])
    e = np.array([0.0, 1.0, -1.0, 0.0])
    assert max_offroad_s(t, e, 1.5) == pytest.approx(0.375)


def test_worked_example_of_the_docs() -> None:
    """docs/log-format.md: a 20 m straight, five samples, every metric by hand."""
    proto = parse_protocol(
        'name = "example"\n[design]\nsubject = "participant"\nrepetition = "repetition"\n'
        'factors = [{ name = "method", levels = ["DC", "PTGC"] }]\n'
        '[route]\nwidth_m = 1.5\nsegments = [{ straight = 20.0 }]\n')
    route = Route.from_protocol(proto)
    log = pd.DataFrame({"t": [0.0, 1.0, 2.0, 3.0, 4.0], "x": [0.0, 5.0, 10.0, 15.0, 22.0],
                        "y": [0.0, 1.0, -1.0, 0.0, 0.0], "steer": [0.0, 10.0, -10.0, 0.0, 0.0]})
    m = trial_metrics(log, route, proto)
    # the finish s = 20 lies 5/7 of the way from t = 3 (s = 15) to t = 4 (s = 22): past the
    # route's end the last segment continues straight, so s is not clamped at L
    assert m["TCT"] == pytest.approx(3 + 5 / 7)
    # three triangles of 5 m x 1 m / 2 (the middle one split at the centreline), then e = 0
    assert m["D2C"] == pytest.approx(7.5)
    # |steer| makes three triangles of 1 s x 10 deg / 2 = 15 deg s, over 3.714 s
    assert m["SE"] == pytest.approx(15 / (3 + 5 / 7))
    path = 2 * math.sqrt(26) + math.sqrt(29) + 5
    assert m["avg_speed_kmh"] == pytest.approx(path / (3 + 5 / 7) * 3.6)
    assert m["max_offroad_s"] == pytest.approx(0.375)
    assert m["valid"] and m["rollover"] is False


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=2, max_size=12),
       st.lists(st.floats(0.1, 3.0), min_size=11, max_size=11))
def test_abs_trapezoid_matches_a_dense_integral(ys, dxs) -> None:
    y = np.array(ys)
    x = np.concatenate([[0.0], np.cumsum(dxs[:len(y) - 1])])
    dense = np.linspace(x[0], x[-1], 200_001)
    expected = np.trapezoid(np.abs(np.interp(dense, x, y)), dense)
    assert abs_trapezoid(y, x) == pytest.approx(expected, rel=1e-6, abs=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-8.0, 8.0), min_size=2, max_size=15),
       st.lists(st.floats(0.05, 2.0), min_size=14, max_size=14))
def test_max_offroad_matches_a_dense_resampling(es, dts) -> None:
    e = np.array(es)
    t = np.concatenate([[0.0], np.cumsum(dts[:len(e) - 1])])
    step = 1e-4
    dense_t = np.arange(t[0], t[-1] + step / 2, step)
    off = np.abs(np.interp(dense_t, t, e)) > 3.5
    # the longest run of off-road dense samples, as a duration
    edges = np.flatnonzero(np.diff(np.concatenate([[0], off.astype(np.int8), [0]])))
    runs = edges[1::2] - edges[::2]
    expected = (runs.max() - 1) * step if runs.size else 0.0
    assert max_offroad_s(t, e, 7.0) == pytest.approx(expected, abs=3 * step)

