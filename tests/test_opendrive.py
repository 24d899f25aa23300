"""OpenDRIVE routes: planView geometry against closed forms and numerical integration, lane
offsets against hand-computed values, a junction map against CARLA's own map reader, and the
errors of bad maps and paths.

The maps are written by the tests (``tests/xodrmaker.py``); the known answers come from closed
forms, ``scipy.integrate.quad`` and ``carla.Map`` (optional extra ``carla``), never from
``trialstats.opendrive``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import xodrmaker as X
from scipy.integrate import quad
from scipy.special import fresnel

from trialstats.errors import UsageError
from trialstats.opendrive import (
    Geometry,
    lane_borders,
    lane_centre,
    lane_curvature,
    lane_route,
    parse_xodr,
    reference_line,
    sample_geometry,
)
from trialstats.protocol import LanePathEntry

TOL = 1e-9


def geom(kind: str, length: float, x: float = 3.0, y: float = -2.0, hdg: float = 0.7,
         **params: float | str) -> Geometry:
    return Geometry(0.0, x, y, hdg, length, kind, tuple(params.items()))


def polyline_length(g: Geometry) -> float:
    """Arc length of a geometry from chord sums at two resolutions, Richardson-extrapolated
    (the chord sum's error is proportional to the step squared)."""
    def chords(n: int) -> float:
        x, y, _ = sample_geometry(g, np.linspace(0.0, g.length, n + 1))
        return float(np.hypot(np.diff(x), np.diff(y)).sum())

    return (4.0 * chords(40000) - chords(20000)) / 3.0


# -- planView geometry -------------------------------------------------------------------------
def test_line_end_point_and_length() -> None:
    g = geom("line", 42.5)
    x, y, h = sample_geometry(g, np.array([0.0, 42.5]))
    assert x[-1] == pytest.approx(3.0 + 42.5 * math.cos(0.7), abs=TOL)
    assert y[-1] == pytest.approx(-2.0 + 42.5 * math.sin(0.7), abs=TOL)
    assert h[-1] == 0.7
    assert polyline_length(g) == pytest.approx(42.5, abs=TOL)


@pytest.mark.parametrize("k", [0.05, -0.2, 1e-4])
def test_arc_end_point_and_length(k: float) -> None:
    g = geom("arc", 30.0, curvature=k)
    x, y, h = sample_geometry(g, np.array([30.0]))
    # the arc's centre lies 1/k to the left of the start heading
    cx, cy = 3.0 - math.sin(0.7) / k, -2.0 + math.cos(0.7) / k
    h_end = 0.7 + 30.0 * k
    assert x[0] == pytest.approx(cx + math.sin(h_end) / k, abs=TOL)
    assert y[0] == pytest.approx(cy - math.cos(h_end) / k, abs=TOL)
    assert h[0] == pytest.approx(h_end, abs=1e-12)
    assert polyline_length(g) == pytest.approx(30.0, abs=TOL)


SPIRALS = [(0.0, 0.04, 50.0), (0.0, -0.1, 20.0), (0.02, -0.01, 40.0), (-0.05, -0.01, 35.0),
           (0.03, 0.0, 25.0),
           # Fresnel form just inside its range (|curvStart| / sqrt(pi rate) = 49.5 < 50)
           (0.1, 0.1 + 80 * 1.3e-6, 80.0),
           # almost an arc: summed numerically, where the Fresnel difference loses digits
           (0.1, 0.100001, 80.0), (0.02, 0.02 + 1e-9, 60.0)]


@pytest.mark.parametrize(("k0", "k1", "length"), SPIRALS)
def test_spiral_against_quadrature_of_the_heading(k0: float, k1: float, length: float) -> None:
    g = geom("spiral", length, curvStart=k0, curvEnd=k1)
    ds = np.array([0.0, 0.3 * length, 0.71 * length, length])
    x, y, h = sample_geometry(g, ds)
    for i, d in enumerate(ds):
        ex, ey, eh = X.spiral_end(3.0, -2.0, 0.7, k0, k1, length) if d == length else \
            X.spiral_end(3.0, -2.0, 0.7, k0, k0 + (k1 - k0) * d / length, d) if d else \
            (3.0, -2.0, 0.7)
        assert x[i] == pytest.approx(ex, abs=TOL)
        assert y[i] == pytest.approx(ey, abs=TOL)
        assert h[i] == pytest.approx(eh, abs=1e-12)
    assert h[-1] == pytest.approx(0.7 + 0.5 * (k0 + k1) * length, abs=1e-12)
    assert polyline_length(g) == pytest.approx(length, abs=TOL)


def test_spiral_from_zero_curvature_is_the_fresnel_closed_form() -> None:
    # x = sqrt(pi/c) C(L sqrt(c/pi)), y = sqrt(pi/c) S(L sqrt(c/pi)) in the start frame
    length, k1 = 60.0, 0.05
    c = k1 / length
    ssin, ccos = fresnel(length * math.sqrt(c / math.pi))
    u, v = math.sqrt(math.pi / c) * ccos, math.sqrt(math.pi / c) * ssin
    x, y, _ = sample_geometry(geom("spiral", length, hdg=0.0, curvStart=0.0, curvEnd=k1),
                              np.array([length]))
    assert x[0] == pytest.approx(3.0 + u, abs=TOL)
    assert y[0] == pytest.approx(-2.0 + v, abs=TOL)


def test_poly3_by_arc_length_against_direct_evaluation() -> None:
    a, b, c, d = 0.4, 0.1, 0.003, -4e-5
    length = X.poly3_length(b, c, d, 40.0)
    g = geom("poly3", length, a=a, b=b, c=c, d=d)
    ds = np.array([0.0, 7.5, 21.0, length])
    x, y, h = sample_geometry(g, ds)
    for i, s in enumerate(ds):
        u = X.poly3_u_at(b, c, d, float(s))
        du, dv = X.rot(0.7, u, a + b * u + c * u * u + d * u ** 3)
        assert x[i] == pytest.approx(3.0 + du, abs=TOL)
        assert y[i] == pytest.approx(-2.0 + dv, abs=TOL)
        assert h[i] == pytest.approx(0.7 + math.atan(b + 2 * c * u + 3 * d * u * u), abs=1e-12)


@pytest.mark.parametrize("p_range", ["arcLength", "normalized"])
def test_param_poly3_against_direct_evaluation(p_range: str) -> None:
    if p_range == "arcLength":
        u, v, length = (0.5, 1.0, 0.002, -1e-5), (0.1, 0.05, 0.004, -6e-5), 30.0
    else:
        u, v = (0.0, 25.0, -3.0, 0.5), (0.0, 1.0, 4.0, -2.0)
        length = quad(lambda p: math.hypot(25 - 6 * p + 1.5 * p * p, 1 + 8 * p - 6 * p * p),
                      0, 1, **X.QUAD)[0]
    g = geom("paramPoly3", length, aU=u[0], bU=u[1], cU=u[2], dU=u[3], aV=v[0], bV=v[1],
             cV=v[2], dV=v[3], pRange=p_range)

    def speed(p: float) -> float:
        return math.hypot(u[1] + 2 * u[2] * p + 3 * u[3] * p * p,
                          v[1] + 2 * v[2] * p + 3 * v[3] * p * p)

    ds = np.array([0.0, 4.0, 0.6 * length, length])
    x, y, h = sample_geometry(g, ds)
    for i, s in enumerate(ds):
        p = X.param_at(speed, float(s), 3.0 * length)
        pu = u[0] + u[1] * p + u[2] * p * p + u[3] * p ** 3
        pv = v[0] + v[1] * p + v[2] * p * p + v[3] * p ** 3
        du, dv = X.rot(0.7, pu, pv)
        assert x[i] == pytest.approx(3.0 + du, abs=TOL)
        assert y[i] == pytest.approx(-2.0 + dv, abs=TOL)
        hh = math.atan2(v[1] + 2 * v[2] * p + 3 * v[3] * p * p,
                        u[1] + 2 * u[2] * p + 3 * u[3] * p * p)
        assert h[i] == pytest.approx(0.7 + hh, abs=1e-12)
    if p_range == "normalized":  # the whole curve is p in [0, 1]
        du, dv = X.rot(0.7, sum(u), sum(v))
        assert (x[-1], y[-1]) == pytest.approx((3.0 + du, -2.0 + dv), abs=TOL)


# -- lanes -------------------------------------------------------------------------------------
def straight_road(lanes: str, offsets: str = "", length: float = 100.0) -> str:
    r = X.RoadMaker(7, 0.0, 0.0, 0.0).line(length)
    r.lanes_xml = offsets + lanes
    return X.document(r.xml())


def test_lane_offsets_by_hand() -> None:
    text = straight_road(
        X.section(0.0, X.lane(1, X.width(0.0, 3.0)) + X.lane(2, X.width(0.0, 2.0, 0.01)),
                  X.lane(-1, X.width(0.0, 3.5, 0.0, 0.001)) + X.lane(-2, X.width(0.0, 2.5)
                                                                   + X.width(10.0, 3.0, -0.02)))
        + X.section(50.0, X.lane(1, X.width(0.0, 3.0)),
                    X.lane(-1, X.width(5.0, 3.0, 0.1)) + X.lane(-2, X.width(0.0, 2.0))),
        X.lane_offset(0.0, 0.5, 0.01) + X.lane_offset(40.0, 0.9, 0.0, -0.001))
    road = parse_xodr(text).roads["7"]
    s = np.array([30.0, 45.0, 60.0])
    # by hand: laneOffset 0.5 + 0.01 s before s = 40, then 0.9 - 0.001 (s - 40)^2
    off = np.array([0.8, 0.9 - 0.025, 0.9 - 0.4])
    w_m1 = np.array([3.5 + 0.001 * 900, 3.5 + 0.001 * 2025, 3.0 + 0.1 * 5.0])
    w_m2 = np.array([3.0 - 0.02 * 20, 3.0 - 0.02 * 35, 2.0])
    _, _, _, t = lane_centre(road, -2, s)
    assert t == pytest.approx(off - w_m1 - w_m2 / 2, abs=1e-12)
    _, _, _, t = lane_centre(road, -1, s)
    assert t == pytest.approx(off - w_m1 / 2, abs=1e-12)
    # lane 2 exists in the first section only; lane 1 is 3 m wide
    _, _, _, t = lane_centre(road, 2, s[:2])
    assert t == pytest.approx(off[:2] + 3.0 + (2.0 + 0.01 * s[:2]) / 2, abs=1e-12)
    inner, outer = lane_borders(road, 1, s)
    assert inner == pytest.approx(off, abs=1e-12)
    assert outer == pytest.approx(off + 3.0, abs=1e-12)
    x, y, _, _ = lane_centre(road, -1, s)  # the road runs along +x, so y is t
    assert x == pytest.approx(s) and y == pytest.approx(off - w_m1 / 2, abs=1e-12)
    with pytest.raises(UsageError, match=r"lane 2 does not exist in the laneSection at s = 50"):
        lane_centre(road, 2, s)


def test_left_lane_runs_against_s_and_width_is_the_drivable_band() -> None:
    text = straight_road(X.section(0.0, X.lane(1, X.width(0.0, 3.0))
                                   + X.lane(2, X.width(0.0, 1.5), "shoulder"),
                                   X.lane(-1, X.width(0.0, 3.5)) + X.lane(-2, X.width(0.0, 3.5))))
    odr = parse_xodr(text)
    left = lane_route(odr, [LanePathEntry("7", 1)])
    assert left.xy[0] == pytest.approx([100.0, 1.5]) and left.xy[-1] == pytest.approx([0, 1.5])
    assert np.hypot(*np.diff(left.xy, axis=0).T).max() <= 0.25 + 1e-12
    # lane 1 (3 m) is driven with two 3.5 m lanes on its right and a shoulder on its left:
    # the nearer edge of the drivable band is its own left border, 1.5 m away
    assert left.width_m == pytest.approx(3.0)
    right = lane_route(odr, [LanePathEntry("7", -1, (20.0, 70.0))])
    assert right.xy[0] == pytest.approx([20.0, -1.75]) and right.xy[-1] == pytest.approx(
        [70.0, -1.75])
    # lane -1's centre is 1.75 + 3.5 = 5.25 m from lane -2's outer edge and 1.75 + 3 m from
    # lane 1's outer edge (the shoulder beyond it is not drivable): the nearer is 4.75 m
    assert right.width_m == pytest.approx(9.5)
    inner_right = lane_route(odr, [LanePathEntry("7", -2)])
    assert inner_right.width_m == pytest.approx(3.5)


# -- a junction map against CARLA --------------------------------------------------------------
PATH_RIGHT = [LanePathEntry("1", -1), LanePathEntry("10", -1), LanePathEntry("2", -1)]
PATH_LEFT = [LanePathEntry("2", 1), LanePathEntry("10", 1), LanePathEntry("1", 1)]


def test_junction_map_against_carla() -> None:
    carla = pytest.importorskip("carla", reason="the optional extra 'carla' is not installed")
    text = X.junction_map()
    cmap = carla.Map("junction", text)  # offline: no simulator needed to read a map
    odr = parse_xodr(text, "junction.xodr")
    worst = 0.0
    for rid, lanes in (("1", (-2, -1, 1)), ("10", (-1, 1)), ("2", (-1, 1))):
        road = odr.roads[rid]
        s = np.linspace(0.0, road.length, 241)[:-1]
        for ln in lanes:
            x, y, _, _ = lane_centre(road, ln, s)
            for i, si in enumerate(s):
                loc = cmap.get_waypoint_xodr(int(rid), ln, float(si)).transform.location
                # CARLA's world is left-handed: its y is the map's -y
                worst = max(worst, math.hypot(loc.x - x[i], -loc.y - y[i]))
    assert worst < 1e-3
    # the route through the junction, both ways, starts and ends where CARLA puts the lanes
    for path in (PATH_RIGHT, PATH_LEFT):
        xy = lane_route(odr, path).xy
        first, last = path[0], path[-1]
        # (CARLA finds no waypoint at exactly s = length; 10 um before it is 10 um away)
        s_first = 0.0 if first.lane < 0 else odr.roads[first.road].length - 1e-5
        s_last = odr.roads[last.road].length - 1e-5 if last.lane < 0 else 0.0
        for point, entry, s in ((xy[0], first, s_first), (xy[-1], last, s_last)):
            loc = cmap.get_waypoint_xodr(int(entry.road), entry.lane, s).transform.location
            assert math.hypot(loc.x - point[0], -loc.y - point[1]) < 1e-3


def test_junction_route_is_continuous_and_dense() -> None:
    odr = parse_xodr(X.junction_map(), "junction.xodr")
    for path in (PATH_RIGHT, PATH_LEFT):
        route = lane_route(odr, path)
        steps = np.hypot(*np.diff(route.xy, axis=0).T)
        assert steps.max() <= 0.25 + 1e-12 and steps.min() > 1e-3
        total = sum(odr.roads[e.road].length for e in path)
        # the lane centre is near the reference line: its length is within a few % of it
        assert abs(steps.sum() - total) < 0.05 * total
    # road 1's lane -1 is 3.25 m wide at its start, the narrowest point of the drivable band
    # (lane -2 is a shoulder); its left side is the two lanes 1 and -1
    assert lane_route(odr, PATH_RIGHT).width_m == pytest.approx(3.25, abs=1e-9)


# -- bad maps and paths ------------------------------------------------------------------------
def test_path_errors_name_the_map_and_the_entry() -> None:
    odr = parse_xodr(X.junction_map(), "junction.xodr")
    cases = [
        ([LanePathEntry("9", -1)], r"junction\.xodr: route\.path\[0\] \(road 9, lane -1\): no "
         r"road with id 9 in the map \(roads: 1, 2, 10\)"),
        ([LanePathEntry("1", -3)], r"junction\.xodr: line \d+: route\.path\[0\] \(road 1, lane "
         r"-3\): lane -3 does not exist in road 1's laneSection at s = 0"),
        ([LanePathEntry("1", -1), LanePathEntry("2", -1)],
         r"route\.path\[1\] \(road 2, lane -1\) does not follow route\.path\[0\] \(road 1, "
         r"lane -1\): road 1's successor is junction 100, which has no connection from road 1 "
         r"to road 2"),
        ([LanePathEntry("1", -2), LanePathEntry("10", -1)],
         r"junction 100 connects road 1 to road 10 .* not lane -2 -> lane -1"),
        ([LanePathEntry("1", -1), LanePathEntry("10", 1)], r"not lane -1 -> lane 1"),
        ([LanePathEntry("10", -1), LanePathEntry("1", -1)],
         r"road 10's successor is road 2 at its start, not road 1 at its start"),
        ([LanePathEntry("1", -1, (0.0, 50.0)), LanePathEntry("10", -1)],
         r"route\.path\[0\] \(road 1, lane -1\): s = \[0, 50\] leaves a gap"),
        ([LanePathEntry("1", -1, (0.0, 500.0))], r"s = \[0, 500\] is not a range"),
    ]
    for path, message in cases:
        with pytest.raises(UsageError, match=message):
            lane_route(odr, path)


def test_lane_link_is_checked_between_roads() -> None:
    a = X.RoadMaker(1, 0.0, 0.0, 0.0).line(20.0)
    b = X.RoadMaker(2, 20.0, 0.0, 0.0).line(20.0)
    a.lanes_xml = X.section(0.0, "", X.lane(-1, X.width(0.0, 3.0), succ=-2)
                            + X.lane(-2, X.width(0.0, 3.0), succ=-1))
    b.lanes_xml = X.section(0.0, "", X.lane(-1, X.width(0.0, 3.0)) + X.lane(-2, X.width(0, 3.0)))
    a.link_xml = '<successor elementType="road" elementId="2" contactPoint="start"/>'
    odr = parse_xodr(X.document(a.xml(), b.xml()), "m.xodr")
    with pytest.raises(UsageError, match=r"lane -1's successor is lane -2, not lane -1"):
        lane_route(odr, [LanePathEntry("1", -1), LanePathEntry("2", -1)])
    # the lane changes lanes where the map says (a 3 m jump is a geometry that does not meet)
    with pytest.raises(UsageError, match=r"starts 3 m from where .* does not meet"):
        lane_route(odr, [LanePathEntry("1", -1), LanePathEntry("2", -2)])


@pytest.mark.parametrize(("text", "message"), [
    ("<OpenDRIVE><road id='1' length='10'>", r"m\.xodr: line 1: not well-formed XML"),
    ("", r"m\.xodr: line 1: not well-formed XML \(no element found\)"),
    ("<map/>", r"m\.xodr: line 1: <map>: not an OpenDRIVE file"),
    ("<OpenDRIVE>\n<road id='1' length='10'><planView>\n<geometry s='0' x='0' y='0' hdg='0' "
     "length='10'><clothoid/></geometry></planView></road></OpenDRIVE>",
     r"m\.xodr: line 3: <clothoid>: unsupported geometry \(supported: line, arc, spiral, poly3, "
     r"paramPoly3\)"),
    ("<OpenDRIVE><road id='1' length='10'><planView><geometry s='0' x='0' y='zero' hdg='0' "
     "length='10'><line/></geometry></planView></road></OpenDRIVE>",
     r"<geometry>: attribute 'y' = 'zero': expected a number"),
    ("<OpenDRIVE><road id='1' length='10'><planView><geometry s='0' x='0' y='0' hdg='0' "
     "length='10'><line/></geometry></planView><lanes><laneSection s='0'><right>\n"
     "<lane id='-1' type='driving'><border sOffset='0' a='1' b='0' c='0' d='0'/></lane>"
     "</right></laneSection></lanes></road></OpenDRIVE>",
     r"line 2: <border>: lane borders are not supported"),
    ("<OpenDRIVE><road id='1' length='10'><planView><geometry s='0' x='0' y='0' hdg='0' "
     "length='10'><arc/></geometry></planView></road></OpenDRIVE>",
     r"<arc>: missing attribute 'curvature'"),
])
def test_bad_maps_are_one_line_usage_errors(text: str, message: str) -> None:
    with pytest.raises(UsageError, match=message) as info:
        parse_xodr(text, "m.xodr")
    assert "\n" not in str(info.value)


def test_planview_must_cover_the_road() -> None:
    r = X.RoadMaker(1, 0.0, 0.0, 0.0).line(10.0).line(10.0)
    r.lanes_xml = X.section(0.0, "", X.lane(-1, X.width(0.0, 3.0)))
    text = r.xml()
    with pytest.raises(UsageError, match=r"m\.xodr: line \d+: <road>: road 1: its planView ends "
                       r"at s = 20, short of the road's length 25"):
        parse_xodr(X.document(text.replace('length="20.0"', 'length="25.0"', 1)), "m.xodr")
    with pytest.raises(UsageError, match=r"<geometry>: road 1: starts at s = 12, but the "
                       r"previous geometry's end is at s = 10"):
        parse_xodr(X.document(text.replace('s="10.0"', 's="12.0"')), "m.xodr")


def test_lane_beyond_the_curve_radius_is_refused() -> None:
    r = X.RoadMaker(1, 0.0, 0.0, 0.0).arc(10.0, 0.5)  # radius 2 m, turning left
    r.lanes_xml = X.section(0.0, X.lane(1, X.width(0.0, 3.5)), X.lane(-1, X.width(0.0, 3.5)))
    odr = parse_xodr(X.document(r.xml()), "m.xodr")
    assert lane_route(odr, [LanePathEntry("1", -1)]).width_m == pytest.approx(3.5)
    # lane 1 lies inside the turn: 1.75 m from a 2 m radius is still a curve (radius 0.25 m),
    # a 4.5 m lane's centre at 2.25 m is past the centre of the turn
    assert lane_route(odr, [LanePathEntry("1", 1)]).xy.shape[0] > 2
    r.lanes_xml = X.section(0.0, X.lane(1, X.width(0.0, 4.5)), "")
    with pytest.raises(UsageError, match=r"m\.xodr: road 1: lane 1's centre lies 2.25 m from "
                       r"the reference line at s = 0, beyond the curve's radius 2 m"):
        lane_route(parse_xodr(X.document(r.xml()), "m.xodr"), [LanePathEntry("1", 1)])


def test_docstring_examples_of_opendrive() -> None:
    import doctest

    import trialstats.opendrive

    result = doctest.testmod(trialstats.opendrive, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_georeference_is_not_applied() -> None:
    # the header's geoReference (a PROJ string) relates the map frame to the globe; the route
    # stays in the map frame, which is the one simulators log in
    r = X.RoadMaker(1, 10.0, 20.0, 0.0).line(10.0)
    r.lanes_xml = X.section(0.0, "", X.lane(-1, X.width(0.0, 4.0)))
    text = X.document(r.xml(), header="<geoReference><![CDATA[+proj=utm +zone=32 +ellps=WGS84"
                      "]]></geoReference>")
    x, y, _ = reference_line(parse_xodr(text).roads["1"], np.array([0.0]))
    assert (x[0], y[0]) == (10.0, 20.0)


def test_lane_curvature_against_finite_differences() -> None:
    """The lane centre's curvature against (x'y'' - y'x'') / |P'|^3 by central differences of
    its points, on every road and lane of the junction map (spirals, poly3, paramPoly3,
    laneOffset and widening lanes), away from the joins of geometries and records."""
    odr = parse_xodr(X.junction_map())
    h = 1e-3
    for rid, lanes in (("1", (-2, -1, 1)), ("10", (-1, 1)), ("2", (-1, 1))):
        road = odr.roads[rid]
        joins = np.array([g.s for g in road.geometry] + [60.0, 80.0, road.length])
        s = np.linspace(0.5, road.length - 0.5, 157)
        s = s[np.min(np.abs(s[:, None] - joins[None, :]), axis=1) > 0.1]
        for ln in lanes:
            pts = [lane_centre(road, ln, s + k * h)[:2] for k in (-1, 0, 1)]
            (xm, ym), (x0, y0), (xp, yp) = pts
            dx, dy = (xp - xm) / (2 * h), (yp - ym) / (2 * h)
            ddx, ddy = (xp - 2 * x0 + xm) / h ** 2, (yp - 2 * y0 + ym) / h ** 2
            expected = (dx * ddy - dy * ddx) / (dx * dx + dy * dy) ** 1.5
            assert lane_curvature(road, ln, s) == pytest.approx(expected, abs=2e-6)


def test_junction_map_reference_lines_by_ode_integration() -> None:
    """Roads 1 and 10 integrated as one ODE x' = cos h, y' = sin h, h' = k(s) from road 1's
    start (scipy's solve_ivp at tight tolerances, curvature written out here): every point of
    their reference lines, and lane -1's centre at hand-computed offsets, to 1e-7 m."""
    from scipy.integrate import solve_ivp

    # road 1: line 30, spiral 0 -> 0.02 over 20, arc 0.02 over 25, spiral 0.02 -> -0.01 over
    # 20; then road 10: arc -0.03 over 18 (tests/xodrmaker.py junction_map)
    def k(s: float) -> float:
        if s < 30:
            return 0.0
        if s < 50:
            return 0.02 * (s - 30) / 20
        if s < 75:
            return 0.02
        if s < 95:
            return 0.02 - 0.03 * (s - 75) / 20
        return -0.03

    s = np.linspace(0.0, 113.0, 227)
    sol = solve_ivp(lambda u, z: [math.cos(z[2]), math.sin(z[2]), k(u)], (0.0, 113.0),
                    [5.0, -3.0, 0.1], t_eval=s, rtol=1e-12, atol=1e-12, max_step=0.5,
                    method="DOP853")
    odr = parse_xodr(X.junction_map())
    r1, r10 = odr.roads["1"], odr.roads["10"]
    on1 = s <= r1.length
    x1, y1, h1 = reference_line(r1, s[on1])
    x10, y10, h10 = reference_line(r10, s[~on1] - r1.length)
    x, y = np.concatenate([x1, x10]), np.concatenate([y1, y10])
    assert np.hypot(x - sol.y[0], y - sol.y[1]).max() < 1e-7
    assert np.concatenate([h1, h10]) == pytest.approx(sol.y[2], abs=1e-9)
    # lane -1 on road 1: laneOffset 0.2 + 0.001 s; width 3.25 + 0.01 s, then 3.85 from s = 60,
    # plus 0.0005 ds^2 - 1e-5 ds^3 from s = 80
    s1 = s[on1]
    ds = np.clip(s1 - 80.0, 0.0, None)
    w = np.where(s1 < 60, 3.25 + 0.01 * s1, 3.85 + 0.0005 * ds ** 2 - 1e-5 * ds ** 3)
    t = 0.2 + 0.001 * s1 - w / 2
    cx, cy, _, _ = lane_centre(r1, -1, s1)
    ex = sol.y[0][on1] - t * np.sin(sol.y[2][on1])
    ey = sol.y[1][on1] + t * np.cos(sol.y[2][on1])
    assert np.hypot(cx - ex, cy - ey).max() < 1e-7


def test_a_lane_renumbered_between_sections_is_followed_by_its_links() -> None:
    # from s = 40 a turn pocket opens next to the centre on each side (0 -> 3 m over 20 m):
    # the through lane (3.5 m) is -1 before it and -2 after it; lane 1 (4 m) becomes lane 2
    def pocket() -> str:
        return X.width(0.0, 0.0, 0.0, 3 * 3.0 / 20 ** 2, -2 * 3.0 / 20 ** 3) + X.width(20.0, 3.0)

    r = X.RoadMaker(1, 0.0, 0.0, 0.0).line(100.0)
    r.lanes_xml = (
        X.section(0.0, X.lane(1, X.width(0.0, 4.0), succ=2),
                  X.lane(-1, X.width(0.0, 3.5), succ=-2))
        + X.section(40.0, X.lane(1, pocket()) + X.lane(2, X.width(0.0, 4.0), pred=1),
                    X.lane(-1, pocket()) + X.lane(-2, X.width(0.0, 3.5), pred=-1)))
    odr = parse_xodr(X.document(r.xml()), "m.xodr")
    def pocket_width(s: np.ndarray) -> np.ndarray:
        d = np.clip(s - 40.0, 0.0, 20.0)
        return 3 * 3.0 / 20 ** 2 * d ** 2 - 2 * 3.0 / 20 ** 3 * d ** 3

    # the road runs along +x from the origin, so a vertex's x is its s and its y is t: by
    # hand, -3.5 / 2 before the pocket and -(pocket width) - 3.5 / 2 from s = 40 on
    right = lane_route(odr, [LanePathEntry("1", -1)]).xy
    assert right[:, 1] == pytest.approx(-pocket_width(right[:, 0]) - 1.75, abs=1e-12)
    assert right[0] == pytest.approx([0.0, -1.75]) and right[-1] == pytest.approx([100, -4.75])
    assert pocket_width(np.array([50.0]))[0] == 1.5  # (3 * 3 * 0.25 - 2 * 3 * 0.125)
    # the left lane is given by its id where it enters the road (at s = 100): lane 2, then
    # lane 1 before s = 40: pocket width + 4 / 2
    left = lane_route(odr, [LanePathEntry("1", 2)]).xy
    assert left[:, 1] == pytest.approx(pocket_width(left[:, 0]) + 2.0, abs=1e-12)
    assert left[0] == pytest.approx([100.0, 5.0]) and left[-1] == pytest.approx([0.0, 2.0])
    # a through lane whose link names a lane the next section does not have
    bad = X.RoadMaker(1, 0.0, 0.0, 0.0).line(100.0)
    bad.lanes_xml = r.lanes_xml.replace('<successor id="-2"/>', '<successor id="-3"/>')
    with pytest.raises(UsageError, match=r"lane -3 does not exist in road 1's laneSection at "
                       r"s = 40, where lane -1 of the laneSection at s = 0 leads"):
        lane_route(parse_xodr(X.document(bad.xml()), "m.xodr"), [LanePathEntry("1", -1)])
    # a lane the map links nowhere while it links the others on: it ends there
    bad.lanes_xml = r.lanes_xml.replace('<successor id="-2"/>', '')
    with pytest.raises(UsageError, match=r"route\.path\[0\] \(road 1, lane -1\): lane -1 of "
                       r"road 1 ends at s = 40 \(no successor in its lane section"):
        lane_route(parse_xodr(X.document(bad.xml()), "m.xodr"), [LanePathEntry("1", -1)])
    # the pocket at full width from its start: the through lane's centre jumps 3 m
    bad.lanes_xml = r.lanes_xml.replace(pocket(), X.width(0.0, 3.0))
    with pytest.raises(UsageError, match=r"road 1: the centre of lane -1, continued by lane "
                       r"-2, jumps 3 m at s = 40: a lane section or width record starts there"):
        lane_route(parse_xodr(X.document(bad.xml()), "m.xodr"), [LanePathEntry("1", -1)])
