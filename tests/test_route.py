"""Route geometry: the study loop's closure and lengths, and the projection of paths to (s, e).

Known answers come from closed-form geometry written out here (straight lines and circular arcs),
not from the route module.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trialstats.errors import UsageError
from trialstats.protocol import RouteSpec, bundled_protocol_path, load_protocol, parse_protocol
from trialstats.route import MAX_STEP_M, Route

STUDY = load_protocol(bundled_protocol_path())


@pytest.fixture(scope="module")
def study_route() -> Route:
    return Route.from_protocol(STUDY)


def exact_points(spec: RouteSpec, s: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Points at arc length ``s`` and left offset ``e`` on the *exact* straights and arcs."""
    out = np.empty((len(s), 2))
    x, y = spec.start
    h = math.radians(spec.heading_deg)
    s0 = 0.0
    for seg in spec.segments:
        if "straight" in seg:
            length = seg["straight"]
        else:
            length = seg["arc_radius"] * abs(math.radians(seg["angle_deg"]))
        sel = (s >= s0) & (s <= s0 + length)
        u = s[sel] - s0
        if "straight" in seg:
            px, py = x + u * math.cos(h), y + u * math.sin(h)
            hh = np.full(u.shape, h)
            x, y = x + length * math.cos(h), y + length * math.sin(h)
        else:
            r = seg["arc_radius"]
            sign = math.copysign(1.0, seg["angle_deg"])
            cx, cy = x - sign * r * math.sin(h), y + sign * r * math.cos(h)
            hh = h + sign * u / r
            px, py = cx + sign * r * np.sin(hh), cy - sign * r * np.cos(hh)
            h_end = h + math.radians(seg["angle_deg"])
            x, y = cx + sign * r * math.sin(h_end), cy - sign * r * math.cos(h_end)
            h = h_end
        out[sel, 0] = px - np.sin(hh) * e[sel]
        out[sel, 1] = py + np.cos(hh) * e[sel]
        s0 += length
    return out


def test_study_route_closes_with_documented_lengths(study_route: Route) -> None:
    segs = STUDY.route.segments
    straights = [s["straight"] for s in segs if "straight" in s]
    arcs = [s for s in segs if "arc_radius" in s]
    assert sum(straights) == pytest.approx(442.0)
    assert [a["arc_radius"] for a in arcs] == [11, 45, 12, 10, 18, 19]
    assert all(abs(a["angle_deg"]) == 90 for a in arcs)
    assert [a["angle_deg"] > 0 for a in arcs] == [True, True, False, True, True, True]
    assert sum(a["angle_deg"] for a in arcs) == 360  # heading restored
    arc_len = sum(a["arc_radius"] for a in arcs) * math.pi / 2
    assert arc_len == pytest.approx(180.64, abs=0.01)
    # the polyline's chords are shorter than the arcs by under 2 mm in all
    assert study_route.length == pytest.approx(442.0 + arc_len, abs=2e-3)
    assert 622.0 <= study_route.length < 623.0  # "a loop of 622 m"
    # closure from the exact geometry (independent of Route): the end is the start
    end = exact_points(STUDY.route, np.array([442.0 + arc_len]), np.zeros(1))[0]
    assert math.hypot(*end) < 0.01
    assert study_route.closed
    assert np.hypot(*(study_route.xy[-1] - study_route.xy[0])) < 0.01
    # the third turn is the right turn and it begins just after 250-255 m (paper Fig. 10)
    third = study_route.curves[2]
    assert third.direction == "right"
    assert 255.0 < third.start_s < 270.0
    assert [c.radius for c in study_route.curves] == [11, 45, 12, 10, 18, 19]


def test_dense_polyline_spacing(study_route: Route) -> None:
    steps = np.diff(study_route.s)
    assert steps.max() <= MAX_STEP_M + 1e-9
    # vertices lie on the exact centreline (their s, measured along chords, lags the arc length
    # by under 2 mm over the lap)
    exact = exact_points(STUDY.route, study_route.s, np.zeros(len(study_route.s)))
    assert np.abs(exact - study_route.xy).max() < 2e-3


@settings(max_examples=60, deadline=None)
@given(st.floats(0.5, 622.0), st.floats(-3.4, 3.4))
def test_projection_on_straights_and_arcs(study_route: Route, s: float, e: float) -> None:
    p = exact_points(STUDY.route, np.array([s]), np.array([e]))
    # project a short path ending at the point so the tracking window is around it
    s_path = np.array([max(s - 1.0, 0.0), s])
    pts = exact_points(STUDY.route, s_path, np.array([e, e]))
    got_s, got_e = study_route.project_path(pts[:, 0], pts[:, 1])
    assert np.allclose(pts[-1], p[0])
    # chords of at most 0.25 m on radii >= 10 m: sagitta < 1 mm, s error ~ e * chord angle
    assert got_e[-1] == pytest.approx(e, abs=2e-3)
    # the first sample of a path is taken nearest the start line (-L/2 <= s < L/2)
    lap = round((s - got_s[-1]) / study_route.length)
    assert got_s[-1] + lap * study_route.length == pytest.approx(s, abs=0.01 + 0.03 * abs(e))


def test_projection_on_a_straight_is_exact() -> None:
    proto = parse_protocol(
        'name = "line"\n[design]\nsubject = "p"\nrepetition = "r"\n'
        'factors = [{ name = "m", levels = ["a", "b"] }]\n'
        '[route]\nwidth_m = 4.0\nstart = [10.0, -5.0]\nheading_deg = 30.0\n'
        'segments = [{ straight = 100.0 }]\n')
    route = Route.from_protocol(proto)
    assert not route.closed
    s = np.linspace(0, 100, 41)
    e = np.linspace(-3, 3, 41)
    pts = exact_points(proto.route, s, e)
    got_s, got_e = route.project_path(pts[:, 0], pts[:, 1])
    assert np.allclose(got_s, s, atol=1e-9)
    assert np.allclose(got_e, e, atol=1e-9)


def hairpin_protocol(gap: float) -> RouteSpec:
    """Out 100 m, a U-turn of radius gap/2, back 100 m: the two straights are ``gap`` apart."""
    text = ('name = "hairpin"\n[design]\nsubject = "p"\nrepetition = "r"\n'
            'factors = [{ name = "m", levels = ["a", "b"] }]\n'
            f'[route]\nwidth_m = 3.0\nsegments = [{{ straight = 100.0 }}, '
            f'{{ arc_radius = {gap / 2}, angle_deg = 180.0 }}, {{ straight = 100.0 }}]\n')
    return parse_protocol(text).route


def test_tracking_is_not_captured_by_a_nearby_part_of_the_route() -> None:
    spec = hairpin_protocol(gap=8.0)
    route = Route.from_spec(spec)
    # drive out along the first straight 5 m to its left: nearer the return leg (3 m) than
    # the own centreline, which a global nearest-point projection would pick
    s_true = np.linspace(0.0, 90.0, 181)
    e_true = np.where((s_true > 20) & (s_true < 60), 5.0, 0.0)
    pts = exact_points(spec, s_true, e_true)
    s, e = route.project_path(pts[:, 0], pts[:, 1])
    assert np.allclose(s, s_true, atol=1e-6)
    assert np.allclose(e, e_true, atol=1e-6)


def test_closed_loop_start_finish_does_not_capture(study_route: Route) -> None:
    length = study_route.length
    s_true = np.concatenate([np.linspace(-2.0, 50.0, 60), np.linspace(length - 50, length + 30,
                                                                         90)])
    # drive the whole lap in between (sampled every 0.5 m) so the tracking can follow
    s_true = np.unique(np.concatenate([s_true, np.arange(50.0, length - 50, 0.5)]))
    pts = exact_points(STUDY.route, np.mod(s_true, length), np.full(len(s_true), 1.0))
    s, e = study_route.project_path(pts[:, 0], pts[:, 1])
    assert np.all(np.diff(s) > 0)
    assert np.allclose(s, s_true, atol=0.05)
    assert s[-1] > length  # unwrapped past the finish, not back to 0
    assert np.allclose(e, 1.0, atol=2e-3)


def test_queries_along_s(study_route: Route) -> None:
    assert np.allclose(study_route.point_at(0.0), [0.0, 0.0])
    assert np.allclose(study_route.point_at(40.0), [40.0, 0.0])
    assert float(study_route.heading_at(40.0)) == pytest.approx(0.0)
    first = study_route.curves[0]
    mid = (first.start_s + first.end_s) / 2
    assert float(study_route.curvature_at(mid)) == pytest.approx(1 / 11)
    assert float(study_route.curvature_at(40.0)) == 0.0
    # closed: s wraps around
    assert np.allclose(study_route.point_at(study_route.length + 40.0), [40.0, 0.0])


def test_centerline_csv(tmp_path) -> None:
    theta = np.linspace(0, np.pi / 2, 50)
    csv = tmp_path / "quarter.csv"
    csv.write_text("x,y\n" + "".join(f"{float(20 * np.sin(a))!r},{float(20 - 20 * np.cos(a))!r}\n"
                                     for a in theta))
    (tmp_path / "p.toml").write_text(
        'name = "csv"\n[design]\nsubject = "p"\nrepetition = "r"\n'
        'factors = [{ name = "m", levels = ["a", "b"] }]\n'
        '[route]\nwidth_m = 3.0\ncenterline_csv = "quarter.csv"\n')
    route = Route.from_protocol(load_protocol(tmp_path / "p.toml"))
    assert not route.closed
    assert route.length == pytest.approx(20 * np.pi / 2, rel=1e-3)
    assert np.diff(route.s).max() <= MAX_STEP_M + 1e-9
    assert len(route.curves) == 1 and route.curves[0].direction == "left"
    s, e = route.project_path(np.array([0.0, 10.0]), np.array([0.5, 0.5]))
    # the CSV's first chord turns by 0.016 rad already: s of the foot is 0.5 * 0.016 m
    assert e[0] == pytest.approx(0.5, abs=1e-3) and s[0] == pytest.approx(0.0, abs=0.01)


def test_bad_centerline_csv(tmp_path) -> None:
    (tmp_path / "c.csv").write_text("a,b\n1,2\n3,4\n")
    (tmp_path / "p.toml").write_text(
        'name = "csv"\n[design]\nsubject = "p"\nrepetition = "r"\n'
        'factors = [{ name = "m", levels = ["a", "b"] }]\n'
        '[route]\nwidth_m = 3.0\ncenterline_csv = "c.csv"\n')
    with pytest.raises(UsageError, match=r"c\.csv.*column 'x'"):
        Route.from_protocol(load_protocol(tmp_path / "p.toml"))


def test_open_route_extends_beyond_its_ends() -> None:
    proto = parse_protocol(
        'name = "line"\n[design]\nsubject = "p"\nrepetition = "r"\n'
        'factors = [{ name = "m", levels = ["a", "b"] }]\n'
        '[route]\nwidth_m = 4.0\nsegments = [{ straight = 20.0 }, '
        '{ arc_radius = 10.0, angle_deg = 90.0 }]\n')
    route = Route.from_protocol(proto)
    # before the start along -x, past the end (heading north from (30, 10)) along +y
    x = np.array([-3.0, 0.0, 10.0, 29.0, 30.5, 30.5])
    y = np.array([1.0, 1.0, -1.0, 9.0, 12.0, 18.0])
    s, e = route.project_path(x, y)
    end = 20.0 + 10.0 * math.pi / 2
    # the extension continues the last chord, which is 0.0125 rad off north: centimetres
    assert s[0] == pytest.approx(-3.0) and e[0] == pytest.approx(1.0)
    assert s[-2] == pytest.approx(end + 2.0, abs=0.02) and e[-2] == pytest.approx(-0.5, abs=0.03)
    assert s[-1] == pytest.approx(end + 8.0, abs=0.02)
    s_near, e_near = route.project_near(np.array([30.5]), np.array([18.0]),
                                        np.array([end - 5]), np.array([end + 20]))
    assert s_near[0] == pytest.approx(s[-1], abs=1e-9)
    assert e_near[0] == pytest.approx(e[-1], abs=1e-9)


@settings(max_examples=10, deadline=None)
@given(st.lists(st.integers(0, 300), min_size=1, max_size=6), st.integers(0, 2**31))
def test_project_paths_equals_project_path_one_by_one(study_route: Route, sizes, seed) -> None:
    rng = np.random.default_rng(seed)
    paths = []
    for n in sizes:
        s0 = rng.uniform(-5, study_route.length)
        s = s0 + np.cumsum(rng.uniform(0.0, 1.5, n))
        e = rng.normal(0, 2.0, n)
        pts = exact_points(STUDY.route, np.mod(s, study_route.length), e)
        paths.append((pts[:, 0], pts[:, 1]))
    together = study_route.project_paths(paths)
    for (x, y), (s, e) in zip(paths, together, strict=True):
        s1, e1 = study_route.project_path(x, y)
        assert np.array_equal(s, s1) and np.array_equal(e, e1)


def test_a_closed_route_that_does_not_close_is_refused(tmp_path) -> None:
    (tmp_path / "p.toml").write_text(
        'name = "gap"\n[design]\nsubject = "p"\nrepetition = "r"\n'
        'factors = [{ name = "m", levels = ["a", "b"] }]\n'
        '[route]\nwidth_m = 3.0\nclosed = true\nsegments = [{ straight = 50.0 }, '
        '{ arc_radius = 10.0, angle_deg = 180.0 }, { straight = 40.0 }, '
        '{ arc_radius = 10.0, angle_deg = 180.0 }]\n')
    with pytest.raises(UsageError) as exc:
        Route.from_protocol(load_protocol(tmp_path / "p.toml"))
    msg = str(exc.value)
    assert msg.startswith(str(tmp_path / "p.toml")) and "end 10 m from the start" in msg
    assert "\n" not in msg

