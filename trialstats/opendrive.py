"""OpenDRIVE (``.xodr``) maps: the centre of a lane along a path of roads, as route points.

Pure functions in three layers:

- :func:`parse_xodr` / :func:`read_xodr`: the XML -> plain records (:class:`OpenDriveMap` with
  its :class:`Road` s: planView :class:`Geometry`, ``laneOffset`` and lane-width polynomials,
  lane sections, road and lane links, junction connections);
- :func:`sample_geometry` / :func:`reference_line`: a planView geometry (line, arc, spiral,
  poly3, paramPoly3) at local arc lengths -> ``x, y, heading``;
- :func:`lane_borders` / :func:`lane_centre` / :func:`lane_route`: the lane's centre along a
  path ``[(road, lane, s_range), ...]``, checked for connectivity, as one polyline plus the road
  width the off-road rule uses.

Conventions of OpenDRIVE 1.4-1.8 (ASAM): ``s`` runs along the road's reference line, ``t`` to
its left; lanes with negative ids lie right of the reference line and (right-hand traffic) are
driven towards increasing ``s``, lanes with positive ids lie left and are driven against ``s``.
The lane's centre is halfway between its inner and outer borders:
``t = laneOffset(s) -/+ (widths of the lanes between it and the centre lane) -/+ width / 2``.

The map is read in its own plane frame (the planView's ``x, y``). ``<geoReference>`` and the
header's ``<offset>`` only relate that frame to geographic coordinates and are not applied (the
logs must be in the map frame); elevation, superelevation and lateral shape are 3-D and ignored.

Written here rather than taken from a library (the clothoids do use ``scipy.special.fresnel``):
``pyopendrive`` needs Python 3.12; ``pyxodr`` (and its fork ``pyxodr-omega-prime``) returns lane
lines only as points at a fixed resolution, built point by point (within 6 mm of the exact lane
centre on the junction map of ``tests/test_opendrive.py``), with lxml, shapely and matplotlib
as dependencies and no element or line in its errors; CARLA's reader (``carla.Map``) is a 34 MB
simulator client computing in float32. The checks here need the geometry evaluated exactly at
any ``s`` (1e-9 m) and errors that name the element and its line.

>>> text = '''<OpenDRIVE><header/>
... <road id="1" length="100" junction="-1"><planView>
...   <geometry s="0" x="0" y="0" hdg="0" length="100"><line/></geometry></planView>
...  <lanes><laneSection s="0"><center><lane id="0" type="none"/></center>
...   <right><lane id="-1" type="driving"><width sOffset="0" a="3.5" b="0" c="0" d="0"/>
...   </lane></right></laneSection></lanes></road></OpenDRIVE>'''
>>> odr = parse_xodr(text, "map.xodr")
>>> x, y, h, s = lane_centre(odr.roads["1"], -1, np.array([0.0, 50.0]))
>>> [float(v) for v in x], [float(v) for v in y]
([0.0, 50.0], [-1.75, -1.75])
"""

from __future__ import annotations

import itertools
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from xml.parsers import expat

import numpy as np
from scipy.special import fresnel

from trialstats.errors import UsageError
from trialstats.protocol import LanePathEntry

#: lane types a car may drive on: the road for the off-road rule is the band of contiguous
#: lanes of these types around the driven lane
DRIVABLE = frozenset({"driving", "entry", "exit", "onramp", "offramp", "connectingramp",
                      "bidirectional"})
GEOMETRY_KINDS = ("line", "arc", "spiral", "poly3", "paramPoly3")
#: consecutive roads of a path must meet within this distance (m) at their lane centres, and
#: a road's planView geometries must cover its s range within it
JOIN_TOL_M = 0.01
#: longest path sampled (m): 4 million points at 0.25 m; more is a broken or hostile map
MAX_PATH_M = 1.0e6
#: a spiral whose curvature is almost constant is summed numerically: the unit-clothoid form
#: subtracts two Fresnel values far out on the spiral, which loses digits when
#: |curvStart| / sqrt(pi |curvature rate|) is large
_FRESNEL_MAX_Z = 50.0
# Gauss-Legendre nodes and weights on [0, 1] for the arc-length and near-arc sums
_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)
_GL_X, _GL_W = 0.5 * (_GL_X + 1.0), 0.5 * _GL_W


# -- records ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Geometry:
    """One ``<geometry>`` of a planView: its start, heading, length and kind parameters."""

    s: float
    x: float
    y: float
    hdg: float
    length: float
    kind: str  # one of GEOMETRY_KINDS
    params: tuple[tuple[str, float | str], ...] = ()
    line: int = 0

    def param(self, name: str) -> float:
        return float(dict(self.params)[name])


@dataclass(frozen=True)
class Cubic:
    """``a + b ds + c ds^2 + d ds^3`` with ``ds`` from ``start`` (laneOffset, lane width)."""

    start: float
    a: float
    b: float
    c: float
    d: float


@dataclass(frozen=True)
class Lane:
    id: int
    type: str
    widths: tuple[Cubic, ...]  # start = sOffset from the lane section's s
    predecessor: int | None = None
    successor: int | None = None
    line: int = 0


@dataclass(frozen=True)
class LaneSection:
    s: float
    lanes: dict[int, Lane]
    line: int = 0


@dataclass(frozen=True)
class Link:
    """A road's predecessor or successor: a road (with the contact point) or a junction."""

    element_type: str  # "road" | "junction"
    element_id: str
    contact_point: str | None  # "start" | "end" for a road


@dataclass(frozen=True)
class Road:
    id: str
    length: float
    junction: str
    geometry: tuple[Geometry, ...]
    lane_offsets: tuple[Cubic, ...]
    sections: tuple[LaneSection, ...]
    predecessor: Link | None = None
    successor: Link | None = None
    line: int = 0


@dataclass(frozen=True)
class Connection:
    id: str
    incoming: str
    connecting: str
    contact_point: str
    lane_links: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class OpenDriveMap:
    where: str
    roads: dict[str, Road]
    junctions: dict[str, tuple[Connection, ...]]


# -- parsing ---------------------------------------------------------------------------------
def _parse_tree(text: str, where: str) -> tuple[ET.Element, dict[int, int]]:
    """The XML as an ElementTree plus each element's line (by ``id``), with expat's errors
    turned into a one-line usage error (ElementTree alone does not keep line numbers)."""
    lines: dict[int, int] = {}
    builder = ET.TreeBuilder()
    parser = expat.ParserCreate()

    def start(tag: str, attrib: dict[str, str]) -> None:
        elem = builder.start(tag, attrib)
        lines[id(elem)] = parser.CurrentLineNumber

    parser.StartElementHandler = start
    parser.EndElementHandler = builder.end
    parser.CharacterDataHandler = builder.data
    try:
        parser.Parse(text, True)
        root = builder.close()
    except expat.ExpatError as exc:
        raise UsageError(f"{where}: line {exc.lineno}: not well-formed XML "
                         f"({expat.ErrorString(exc.code)})") from None
    except AssertionError:  # TreeBuilder.close on an empty document
        raise UsageError(f"{where}: not an OpenDRIVE file (no XML elements)") from None
    return root, lines


class _Reader:
    def __init__(self, where: str, lines: dict[int, int]) -> None:
        self.where, self.lines = where, lines

    def at(self, elem: ET.Element) -> str:
        return f"{self.where}: line {self.lines.get(id(elem), '?')}: <{elem.tag}>"

    def error(self, elem: ET.Element, what: str) -> UsageError:
        return UsageError(f"{self.at(elem)}: {what}")

    def num(self, elem: ET.Element, key: str, default: float | None = None) -> float:
        raw = elem.get(key)
        if raw is None:
            if default is None:
                raise self.error(elem, f"missing attribute '{key}'")
            return default
        try:
            value = float(raw)
        except ValueError:
            raise self.error(elem, f"attribute '{key}' = {raw!r}: expected a number") from None
        if not math.isfinite(value):
            raise self.error(elem, f"attribute '{key}' = {raw!r}: expected a finite number")
        return value

    def integer(self, elem: ET.Element, key: str) -> int:
        raw = elem.get(key)
        try:
            return int(str(raw).strip())
        except ValueError:
            raise self.error(elem, f"attribute '{key}' = {raw!r}: expected an integer") from None

    def text(self, elem: ET.Element, key: str) -> str:
        raw = elem.get(key)
        if raw is None or not raw.strip():
            raise self.error(elem, f"missing attribute '{key}'")
        return raw.strip()

    def cubic(self, elem: ET.Element, start_key: str) -> Cubic:
        return Cubic(self.num(elem, start_key), *(self.num(elem, k) for k in "abcd"))


def _parse_geometry(rd: _Reader, g: ET.Element) -> Geometry:
    kids = list(g)
    if len(kids) != 1:
        raise rd.error(g, f"expected exactly one of {', '.join(GEOMETRY_KINDS)} inside")
    kid = kids[0]
    if kid.tag not in GEOMETRY_KINDS:
        raise rd.error(kid, f"unsupported geometry (supported: {', '.join(GEOMETRY_KINDS)})")
    length = rd.num(g, "length")
    if length <= 0:
        raise rd.error(g, f"attribute 'length' = {length:g}: expected > 0")
    params: list[tuple[str, float | str]] = []
    if kid.tag == "arc":
        params = [("curvature", rd.num(kid, "curvature"))]
    elif kid.tag == "spiral":
        params = [("curvStart", rd.num(kid, "curvStart")), ("curvEnd", rd.num(kid, "curvEnd"))]
    elif kid.tag == "poly3":
        params = [(k, rd.num(kid, k)) for k in "abcd"]
    elif kid.tag == "paramPoly3":
        params = [(k, rd.num(kid, k)) for k in
                  ("aU", "bU", "cU", "dU", "aV", "bV", "cV", "dV")]
        prange = kid.get("pRange", "normalized")
        if prange not in ("arcLength", "normalized"):
            raise rd.error(kid, f"pRange = {prange!r}: expected 'arcLength' or 'normalized'")
        params.append(("pRange", prange))
    return Geometry(rd.num(g, "s"), rd.num(g, "x"), rd.num(g, "y"), rd.num(g, "hdg"), length,
                    kid.tag, tuple(params), rd.lines.get(id(g), 0))


def _parse_link(rd: _Reader, elem: ET.Element | None) -> Link | None:
    if elem is None:
        return None
    kind = rd.text(elem, "elementType")
    if kind not in ("road", "junction"):
        raise rd.error(elem, f"elementType = {kind!r}: expected 'road' or 'junction'")
    cp = elem.get("contactPoint")
    if kind == "road" and cp not in ("start", "end"):
        raise rd.error(elem, f"contactPoint = {cp!r}: expected 'start' or 'end'")
    return Link(kind, rd.text(elem, "elementId"), cp)


def _parse_lane(rd: _Reader, lane: ET.Element) -> Lane:
    lid = rd.integer(lane, "id")
    border = lane.find("border")
    if border is not None:
        raise rd.error(border, "lane borders are not supported (give the lane <width> records)")
    widths = sorted((rd.cubic(w, "sOffset") for w in lane.findall("width")),
                    key=lambda c: c.start)
    if lid != 0 and not widths:
        raise rd.error(lane, f"lane {lid} has no <width> record")
    link = lane.find("link")
    pred = succ = None
    if link is not None:
        p, q = link.find("predecessor"), link.find("successor")
        pred = rd.integer(p, "id") if p is not None else None
        succ = rd.integer(q, "id") if q is not None else None
    return Lane(lid, (lane.get("type") or "none").strip(), tuple(widths), pred, succ,
                rd.lines.get(id(lane), 0))


def _parse_road(rd: _Reader, road: ET.Element) -> Road:
    rid = rd.text(road, "id")
    length = rd.num(road, "length")
    plan = road.find("planView")
    if plan is None or not plan.findall("geometry"):
        raise rd.error(road, f"road {rid} has no <planView> geometry")
    if length <= 0:
        raise rd.error(road, f"road {rid}: attribute 'length' = {length:g}: expected > 0")
    geometry = tuple(sorted((_parse_geometry(rd, g) for g in plan.findall("geometry")),
                            key=lambda g: g.s))
    # the geometries must tile [0, length]: a gap would be extrapolated from the geometry
    # before it, silently
    ends = [0.0, *(g.s + g.length for g in geometry)]
    for g, prev_end in zip(geometry, ends[:-1], strict=True):
        if abs(g.s - prev_end) > JOIN_TOL_M:
            where = "the road's start" if prev_end == 0.0 else "the previous geometry's end"
            raise UsageError(f"{rd.where}: line {g.line}: <geometry>: road {rid}: starts at "
                             f"s = {g.s:g}, but {where} is at s = {prev_end:g}")
    if ends[-1] < length - JOIN_TOL_M:
        raise rd.error(road, f"road {rid}: its planView ends at s = {ends[-1]:g}, short of the "
                       f"road's length {length:g}")
    lanes = road.find("lanes")
    if lanes is None or not lanes.findall("laneSection"):
        raise rd.error(road, f"road {rid} has no <lanes> with a <laneSection>")
    offsets = tuple(sorted((rd.cubic(o, "s") for o in lanes.findall("laneOffset")),
                           key=lambda c: c.start))
    sections = []
    for sec in lanes.findall("laneSection"):
        by_id: dict[int, Lane] = {}
        for side in ("left", "center", "right"):
            for group in sec.findall(side):
                for lane in group.findall("lane"):
                    parsed = _parse_lane(rd, lane)
                    if parsed.id in by_id:
                        raise rd.error(lane, f"lane {parsed.id} appears twice in this section")
                    by_id[parsed.id] = parsed
        sections.append(LaneSection(rd.num(sec, "s"), by_id, rd.lines.get(id(sec), 0)))
    sections.sort(key=lambda s: s.s)
    link = road.find("link")
    pred = _parse_link(rd, link.find("predecessor")) if link is not None else None
    succ = _parse_link(rd, link.find("successor")) if link is not None else None
    return Road(rid, length, (road.get("junction") or "-1").strip(), geometry, offsets,
                tuple(sections), pred, succ, rd.lines.get(id(road), 0))


def parse_xodr(text: str, where: str = "<xodr>") -> OpenDriveMap:
    """Parse OpenDRIVE XML ``text``; ``where`` names it in errors (with the element's line)."""
    root, lines = _parse_tree(text, where)
    rd = _Reader(where, lines)
    if root.tag != "OpenDRIVE":
        raise rd.error(root, "not an OpenDRIVE file (the root element is not <OpenDRIVE>)")
    roads: dict[str, Road] = {}
    for road in root.findall("road"):
        parsed = _parse_road(rd, road)
        if parsed.id in roads:
            raise rd.error(road, f"road id {parsed.id} appears twice")
        roads[parsed.id] = parsed
    junctions: dict[str, tuple[Connection, ...]] = {}
    for j in root.findall("junction"):
        conns = []
        for c in j.findall("connection"):
            # OpenDRIVE 1.7's direct junctions name a linkedRoad instead of a connectingRoad
            target = c.get("connectingRoad") or c.get("linkedRoad")
            if target is None:
                raise rd.error(c, "missing attribute 'connectingRoad'")
            cp = c.get("contactPoint")
            if cp not in ("start", "end"):
                raise rd.error(c, f"contactPoint = {cp!r}: expected 'start' or 'end'")
            links = tuple((rd.integer(ll, "from"), rd.integer(ll, "to"))
                          for ll in c.findall("laneLink"))
            conns.append(Connection(c.get("id", ""), rd.text(c, "incomingRoad"), target.strip(),
                                    cp, links))
        junctions[rd.text(j, "id")] = tuple(conns)
    return OpenDriveMap(where, roads, junctions)


def read_xodr(path: str | Path) -> OpenDriveMap:
    """Read and parse an ``.xodr`` file (errors name the file)."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read OpenDRIVE map: {exc}") from None
    return parse_xodr(text, str(path))


# -- planView geometry -----------------------------------------------------------------------
def _rotate(h: float, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(h), math.sin(h)
    return c * u - s * v, s * u + c * v


def _integrate_heading(ds: np.ndarray, heading: Callable[[np.ndarray], np.ndarray]
                       ) -> tuple[np.ndarray, np.ndarray]:
    """``integral_0^ds (cos h(u), sin h(u)) du`` at sorted ``ds``, summed interval by interval
    with 16-point Gauss-Legendre (exact to rounding for the smooth headings of a geometry)."""
    order = np.argsort(ds)
    grid = np.concatenate([[0.0], ds[order]])
    # split long intervals so that each spans little heading change
    lo, hi = grid[:-1], grid[1:]
    n_sub = np.maximum(1, np.ceil((hi - lo) / 0.5)).astype(int)
    xs, ys = np.zeros(len(lo)), np.zeros(len(lo))
    for k in np.unique(n_sub):
        sel = n_sub == k
        a, b = lo[sel], hi[sel]
        edges = a[:, None] + (b - a)[:, None] * np.arange(k + 1)[None, :] / k
        u = edges[:, :-1, None] + (edges[:, 1:, None] - edges[:, :-1, None]) * _GL_X
        w = (edges[:, 1:, None] - edges[:, :-1, None]) * _GL_W
        h = heading(u)
        xs[sel] = (w * np.cos(h)).sum(axis=(1, 2))
        ys[sel] = (w * np.sin(h)).sum(axis=(1, 2))
    out_x, out_y = np.empty_like(ds), np.empty_like(ds)
    out_x[order], out_y[order] = np.cumsum(xs), np.cumsum(ys)
    return out_x, out_y


def _spiral_local(ds: np.ndarray, k0: float, k1: float,
                  length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A clothoid from heading 0 at the origin, curvature ``k0 -> k1`` over ``length``."""
    rate = (k1 - k0) / length
    heading = k0 * ds + 0.5 * rate * ds ** 2
    if rate == 0.0:
        if k0 == 0.0:
            return ds.copy(), np.zeros_like(ds), heading
        return np.sin(k0 * ds) / k0, (1.0 - np.cos(k0 * ds)) / k0, heading
    t0 = k0 / rate  # where the spiral's curvature c * t is k0, on the unit clothoid's scale
    scale = math.sqrt(math.pi / abs(rate))
    if abs(t0) / scale > _FRESNEL_MAX_Z:
        x, y = _integrate_heading(ds, lambda u: k0 * u + 0.5 * rate * u * u)
        return x, y, heading
    # the clothoid x(t) = integral_0^t cos(rate tau^2 / 2) dtau, y likewise with sin, is the
    # Fresnel pair scaled by sqrt(pi / |rate|) (sin mirrored for a negative rate); the segment
    # is its piece from t0 = k0 / rate, moved to the origin and turned so it starts at heading 0
    sgn = math.copysign(1.0, rate)
    s_a, c_a = fresnel((t0 + ds) / scale)
    s_0, c_0 = fresnel(t0 / scale)
    dx, dy = scale * (c_a - c_0), sgn * scale * (s_a - s_0)
    x, y = _rotate(-0.5 * rate * t0 * t0, dx, dy)
    return x, y, heading


def _param_at_arc_length(ds: np.ndarray, speed: Callable[[np.ndarray], np.ndarray],
                         p_per_m: float) -> np.ndarray:
    """The curve parameter ``p`` at which the arc length from ``p = 0`` is ``ds``, for a curve
    whose ``|dP/dp|`` is ``speed(p)`` (> 0).

    A table of the arc length at panel edges about 1 m of curve apart (16-point Gauss-Legendre
    per panel: the integrand is smooth, so each panel is exact to rounding), then Newton's
    method inside each sample's panel, integrating only from the panel's start. ``p_per_m``
    (the parameter per metre, roughly) sizes the panels.
    """
    ds = np.asarray(ds, dtype=float)
    if ds.size == 0:
        return ds.copy()
    target = float(ds.max())

    def panels(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        nodes = a[..., None] + (b - a)[..., None] * _GL_X
        return (b - a) * (speed(nodes) * _GL_W).sum(axis=-1)

    p_end = max(target * p_per_m, 1e-12)
    while True:  # grow the table until it reaches the farthest sample
        edges = np.linspace(0.0, p_end, max(8, math.ceil(target) + 1) + 1)
        cum = np.concatenate([[0.0], np.cumsum(panels(edges[:-1], edges[1:]))])
        if cum[-1] >= target:
            break
        p_end *= 1.5 * target / max(cum[-1], 1e-12)
    i = np.clip(np.searchsorted(cum, ds, side="right") - 1, 0, len(edges) - 2)
    a = edges[i]
    rest = ds - cum[i]
    # start from the linear interpolation inside the panel
    p = a + (edges[i + 1] - a) * rest / (cum[i + 1] - cum[i])
    for _ in range(30):
        step = (panels(a, p) - rest) / speed(p)
        p = p - step
        if np.all(np.abs(step) <= 1e-14 * np.maximum(1.0, np.abs(p))):
            break
    return p


def sample_geometry(geom: Geometry, ds: np.ndarray | float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x, y, heading`` at local arc lengths ``ds`` (0 ... length) along one geometry.

    ``s`` along a reference line is arc length, so poly3 and paramPoly3 are sampled by true
    arc length: the parameter (``u``; ``p`` in ``[0, length]`` for ``pRange="arcLength"`` or
    ``[0, 1]`` for ``"normalized"``) is the one whose arc length from the start is ``ds``
    (as CARLA evaluates them). For a paramPoly3 with ``pRange="arcLength"`` written as the
    standard intends, ``p`` then equals ``ds``.

    >>> g = Geometry(0.0, 1.0, 2.0, math.pi / 2, 10.0, "arc", (("curvature", -0.1),))
    >>> x, y, h = sample_geometry(g, np.array([10 * math.pi / 2]))
    >>> round(float(x[0]), 12), round(float(y[0]), 12), round(float(h[0]), 12)
    (11.0, 12.0, 0.0)
    """
    ds = np.atleast_1d(np.asarray(ds, dtype=float))
    kind = geom.kind
    if kind == "line":
        u, v, h = ds, np.zeros_like(ds), np.zeros_like(ds)
    elif kind == "arc":
        k = geom.param("curvature")
        u, v, h = _spiral_local(ds, k, k, geom.length)
    elif kind == "spiral":
        u, v, h = _spiral_local(ds, geom.param("curvStart"), geom.param("curvEnd"), geom.length)
    elif kind == "poly3":
        a, b, c, d = (geom.param(k) for k in "abcd")
        u = _param_at_arc_length(
            ds, lambda q: np.sqrt(1.0 + (b + q * (2.0 * c + 3.0 * d * q)) ** 2),
            1.0 / math.sqrt(1.0 + b * b))
        v = a + u * (b + u * (c + u * d))
        h = np.arctan(b + u * (2.0 * c + 3.0 * d * u))
    elif kind == "paramPoly3":
        au, bu, cu, du, av, bv, cv, dv = (geom.param(k) for k in
                                          ("aU", "bU", "cU", "dU", "aV", "bV", "cV", "dV"))
        normalized = dict(geom.params)["pRange"] == "normalized"
        p = _param_at_arc_length(
            ds, lambda q: np.hypot(bu + q * (2.0 * cu + 3.0 * du * q),
                                   bv + q * (2.0 * cv + 3.0 * dv * q)),
            1.0 / geom.length if normalized else 1.0)
        u = au + p * (bu + p * (cu + p * du))
        v = av + p * (bv + p * (cv + p * dv))
        h = np.arctan2(bv + p * (2.0 * cv + 3.0 * dv * p), bu + p * (2.0 * cu + 3.0 * du * p))
    else:  # parse_xodr admits only GEOMETRY_KINDS
        raise ValueError(f"unknown geometry kind {kind!r}")
    x, y = _rotate(geom.hdg, u, v)
    return geom.x + x, geom.y + y, geom.hdg + h


def reference_line(road: Road, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x, y, heading`` of a road's reference line at road coordinates ``s``."""
    s = np.asarray(s, dtype=float)
    starts = np.array([g.s for g in road.geometry])
    which = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(starts) - 1)
    x, y, h = np.empty_like(s), np.empty_like(s), np.empty_like(s)
    for i in np.unique(which):
        sel = which == i
        g = road.geometry[i]
        x[sel], y[sel], h[sel] = sample_geometry(g, s[sel] - g.s)
    return x, y, h


def _cubic_at(records: Sequence[Cubic], s: np.ndarray, origin: float = 0.0,
              deriv: int = 0) -> np.ndarray:
    """Piecewise cubic (or its first or second derivative): at each ``s`` the record with the
    largest start <= ``s - origin`` (0 before the first record)."""
    out = np.zeros_like(s)
    if not records:
        return out
    local = s - origin
    starts = np.array([r.start for r in records])
    which = np.searchsorted(starts, local, side="right") - 1
    for i in np.unique(which):
        if i < 0:
            continue
        r = records[i]
        sel = which == i
        d = local[sel] - r.start
        if deriv == 0:
            out[sel] = r.a + d * (r.b + d * (r.c + d * r.d))
        elif deriv == 1:
            out[sel] = r.b + d * (2.0 * r.c + 3.0 * d * r.d)
        else:
            out[sel] = 2.0 * r.c + 6.0 * d * r.d
    return out


def _geometry_curvature(geom: Geometry, ds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Curvature (1/m, left positive) of one geometry at local arc lengths ``ds`` and its
    derivative along the arc length."""
    kind = geom.kind
    if kind == "line":
        return np.zeros_like(ds), np.zeros_like(ds)
    if kind == "arc":
        return np.full_like(ds, geom.param("curvature")), np.zeros_like(ds)
    if kind == "spiral":
        k0, k1 = geom.param("curvStart"), geom.param("curvEnd")
        rate = (k1 - k0) / geom.length
        return k0 + rate * ds, np.full_like(ds, rate)
    if kind == "poly3":
        _a, b, c, d = (geom.param(k) for k in "abcd")
        u = _param_at_arc_length(
            ds, lambda q: np.sqrt(1.0 + (b + q * (2.0 * c + 3.0 * d * q)) ** 2),
            1.0 / math.sqrt(1.0 + b * b))
        d1, d2, d3 = b + u * (2.0 * c + 3.0 * d * u), 2.0 * c + 6.0 * d * u, 6.0 * d
        q = 1.0 + d1 * d1
        k = d2 / q ** 1.5
        dk_du = d3 / q ** 1.5 - 3.0 * d1 * d2 * d2 / q ** 2.5
        return k, dk_du / np.sqrt(q)
    _au, bu, cu, du, _av, bv, cv, dv = (geom.param(k) for k in
                                      ("aU", "bU", "cU", "dU", "aV", "bV", "cV", "dV"))
    normalized = dict(geom.params)["pRange"] == "normalized"
    p = _param_at_arc_length(
        ds, lambda q: np.hypot(bu + q * (2.0 * cu + 3.0 * du * q),
                               bv + q * (2.0 * cv + 3.0 * dv * q)),
        1.0 / geom.length if normalized else 1.0)
    u1, u2, u3 = bu + p * (2.0 * cu + 3.0 * du * p), 2.0 * cu + 6.0 * du * p, 6.0 * du
    v1, v2, v3 = bv + p * (2.0 * cv + 3.0 * dv * p), 2.0 * cv + 6.0 * dv * p, 6.0 * dv
    cross, q = u1 * v2 - v1 * u2, u1 * u1 + v1 * v1
    k = cross / q ** 1.5
    dk_dp = (u1 * v3 - v1 * u3) / q ** 1.5 - 3.0 * cross * (u1 * u2 + v1 * v2) / q ** 2.5
    return k, dk_dp / np.sqrt(q)


def reference_curvature(road: Road, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Curvature of a road's reference line at ``s`` (1/m, left positive) and its ``d/ds``."""
    s = np.asarray(s, dtype=float)
    starts = np.array([g.s for g in road.geometry])
    which = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(starts) - 1)
    k, dk = np.empty_like(s), np.empty_like(s)
    for i in np.unique(which):
        sel = which == i
        g = road.geometry[i]
        k[sel], dk[sel] = _geometry_curvature(g, s[sel] - g.s)
    return k, dk


def lane_offset(road: Road, s: np.ndarray) -> np.ndarray:
    """The ``laneOffset`` (m, to the left of the reference line) at road coordinates ``s``."""
    return _cubic_at(road.lane_offsets, np.asarray(s, dtype=float))


def _section_index(road: Road, s: np.ndarray) -> np.ndarray:
    starts = np.array([sec.s for sec in road.sections])
    return np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(starts) - 1)


def lane_borders(road: Road, lane_id: int, s: np.ndarray, where: str = "<xodr>",
                 deriv: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Lateral positions ``t`` (m, left of the reference line) of a lane's inner and outer
    borders at road coordinates ``s``: ``laneOffset`` plus the widths of the lanes between it
    and the centre lane (each a cubic in ``ds`` from its ``sOffset`` within the section).
    ``deriv`` = 1 or 2: their first or second derivatives along ``s`` instead."""
    s = np.asarray(s, dtype=float)
    if lane_id == 0:
        raise UsageError(f"{where}: road {road.id}: lane 0 is the centre lane (no width); "
                         "choose a lane id < 0 (right) or > 0 (left)")
    inner = _cubic_at(road.lane_offsets, s, 0.0, deriv)
    outer = inner.copy()
    sign = 1.0 if lane_id > 0 else -1.0
    which = _section_index(road, s)
    for i in np.unique(which):
        sec = road.sections[i]
        sel = which == i
        t = inner[sel]
        for j in range(int(sign), lane_id + int(sign), int(sign)):
            lane = sec.lanes.get(j)
            if lane is None:
                raise UsageError(f"{where}: line {sec.line}: road {road.id}: lane {j} does not "
                                 f"exist in the laneSection at s = {sec.s:g} (lanes: "
                                 f"{sorted(k for k in sec.lanes if k)})")
            w = _cubic_at(lane.widths, s[sel], sec.s, deriv)
            if j == lane_id:
                inner[sel], outer[sel] = t, t + sign * w
            else:
                t = t + sign * w
    return inner, outer


def lane_centre(road: Road, lane_id: int, s: np.ndarray, where: str = "<xodr>"
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``x, y, heading`` of the reference line offset to the lane's centre, and that ``t``.

    The heading is the reference line's (the lane centre's own direction differs where the
    offset changes along ``s``).
    """
    s = np.asarray(s, dtype=float)
    inner, outer = lane_borders(road, lane_id, s, where)
    t = 0.5 * (inner + outer)
    x, y, h = reference_line(road, s)
    return x - t * np.sin(h), y + t * np.cos(h), h, t


def lane_curvature(road: Road, lane_id: int, s: np.ndarray,
                   where: str = "<xodr>") -> np.ndarray:
    """Curvature (1/m, left of increasing ``s`` positive) of the lane's centre at ``s``.

    For ``P(s) = R(s) + t(s) N(s)`` on a reference line of curvature ``k`` (``T' = k N``,
    ``N' = -k T``): ``P' = (1 - k t) T + t' N`` and
    ``P'' = -(k' t + 2 k t') T + ((1 - k t) k + t'') N``, so the curvature
    ``(P' x P'') / |P'|^3`` is
    ``((1 - k t)^2 k + (1 - k t) t'' + t' (k' t + 2 k t')) / ((1 - k t)^2 + t'^2)^(3/2)``
    (``k / (1 - k t)`` where the offset is constant).
    """
    s = np.asarray(s, dtype=float)
    k, dk = reference_curvature(road, s)
    t = 0.5 * np.add(*lane_borders(road, lane_id, s, where))
    t1 = 0.5 * np.add(*lane_borders(road, lane_id, s, where, 1))
    t2 = 0.5 * np.add(*lane_borders(road, lane_id, s, where, 2))
    a = 1.0 - k * t
    return (a * a * k + a * t2 + t1 * (dk * t + 2.0 * k * t1)) / (a * a + t1 * t1) ** 1.5


def _drivable(lane: Lane | None) -> bool:
    return lane is not None and lane.type.lower() in DRIVABLE


def road_edges(road: Road, lane_id: int, s: np.ndarray,
               where: str = "<xodr>") -> tuple[np.ndarray, np.ndarray]:
    """``t`` of the right and left edges of the drivable band around a lane: the contiguous
    lanes of a drivable type (``DRIVABLE``) on both sides of it, across the centre lane."""
    s = np.asarray(s, dtype=float)
    right, left = np.empty_like(s), np.empty_like(s)
    which = _section_index(road, s)
    for i in np.unique(which):
        sec = road.sections[i]
        sel = which == i
        ids = [k for k in sorted(sec.lanes) if k != 0]  # right (-n..-1) then left (1..n)
        pos = ids.index(lane_id) if lane_id in ids else None
        if pos is None:
            raise UsageError(f"{where}: line {sec.line}: road {road.id}: lane {lane_id} does not "
                             f"exist in the laneSection at s = {sec.s:g} (lanes: {ids})")
        lo = hi = pos
        while lo > 0 and _drivable(sec.lanes[ids[lo - 1]]):
            lo -= 1
        while hi < len(ids) - 1 and _drivable(sec.lanes[ids[hi + 1]]):
            hi += 1
        # the right edge is the right (outer for id < 0, inner for id > 0) border of ids[lo]
        b_in, b_out = lane_borders(road, ids[lo], s[sel], where)
        right[sel] = b_out if ids[lo] < 0 else b_in
        b_in, b_out = lane_borders(road, ids[hi], s[sel], where)
        left[sel] = b_out if ids[hi] > 0 else b_in
    return right, left


# -- a path of lanes -------------------------------------------------------------------------
def _describe(i: int, e: LanePathEntry) -> str:
    return f"route.path[{i}] (road {e.road}, lane {e.lane})"


def _check_entry(odr: OpenDriveMap, i: int,
                 e: LanePathEntry) -> tuple[Road, float, float, dict[int, int]]:
    road = odr.roads.get(e.road)
    if road is None:
        known = ", ".join(sorted(odr.roads, key=lambda r: (len(r), r))[:20])
        raise UsageError(f"{odr.where}: {_describe(i, e)}: no road with id {e.road} in the map "
                         f"(roads: {known}{', ...' if len(odr.roads) > 20 else ''})")
    if e.lane == 0:
        raise UsageError(f"{odr.where}: {_describe(i, e)}: lane 0 is the centre lane (no "
                         "width); choose a lane id < 0 (right) or > 0 (left)")
    s0, s1 = (0.0, road.length) if e.s_range is None else e.s_range
    if not (0.0 <= s0 < s1 <= road.length + 1e-9):
        raise UsageError(f"{odr.where}: {_describe(i, e)}: s = [{s0:g}, {s1:g}] is not a range "
                         f"0 <= from < to <= {road.length:g} (the road's length)")
    s1 = min(s1, road.length)
    return road, s0, s1, _lane_ids(odr, i, e, road, s0, s1)


def _lane_ids(odr: OpenDriveMap, i: int, e: LanePathEntry, road: Road, s0: float,
              s1: float) -> dict[int, int]:
    """The driven lane's id in each lane section the entry covers (section index -> id).

    ``e.lane`` is its id where the entry starts in driving order (the first section for a
    right lane, the last for a left one); from section to section the lane's link (successor
    along s, predecessor against it) gives the next id, or the same id when there is no link.
    """
    starts = np.array([sec.s for sec in road.sections])
    first = int(np.clip(np.searchsorted(starts, s0, side="right") - 1, 0, len(starts) - 1))
    last = int(np.clip(np.searchsorted(starts, s1, side="left") - 1, 0, len(starts) - 1))
    last = max(last, first)
    order = list(range(first, last + 1) if e.lane < 0 else range(last, first - 1, -1))
    ids: dict[int, int] = {}
    lane, prev, prev_k = e.lane, None, 0
    for n, k in enumerate(order):
        sec = road.sections[k]
        if lane not in sec.lanes:
            how = ("" if prev is None else f", where lane {prev} of the laneSection at s = "
                   f"{road.sections[prev_k].s:g} leads")
            raise UsageError(f"{odr.where}: line {sec.line}: {_describe(i, e)}: lane {lane} "
                             f"does not exist in road {e.road}'s laneSection at s = {sec.s:g}"
                             f"{how} (lanes: {sorted(j for j in sec.lanes if j)})")
        ids[k] = lane
        if n == len(order) - 1:
            break  # the last section's link names a lane of the next road
        found = sec.lanes[lane]
        link = found.successor if e.lane < 0 else found.predecessor
        if link is not None and (link > 0) != (lane > 0):
            raise UsageError(f"{odr.where}: line {found.line}: {_describe(i, e)}: lane {lane} "
                             f"of road {e.road} links to lane {link} on the other side of the "
                             "reference line (not supported: the direction of travel would "
                             "change within the road)")
        if link is None and any((ln.successor if e.lane < 0 else ln.predecessor) is not None
                                for ln in sec.lanes.values()):
            # the section links its lanes onwards but not this one: it ends here
            end = road.sections[k + 1].s if e.lane < 0 else sec.s
            raise UsageError(f"{odr.where}: line {found.line}: {_describe(i, e)}: lane {lane} "
                             f"of road {e.road} ends at s = {end:g} (no "
                             f"{'successor' if e.lane < 0 else 'predecessor'} in its lane "
                             "section, which links its other lanes on); choose a lane that "
                             "continues or cut the path with s")
        prev, prev_k = lane, k
        lane = link if link is not None else lane
    return ids


def _by_section(road: Road, ids: dict[int, int], s: np.ndarray,
                fn: Callable[..., tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
    """``fn(road, lane_id, s)`` evaluated with the lane's id in each sample's lane section."""
    which = _section_index(road, s)
    # samples just outside the entry's sections (the probe of a curvature) take the nearest
    which = np.clip(which, min(ids), max(ids))
    out: list[np.ndarray] | None = None
    for k in np.unique(which):
        sel = which == k
        res = fn(road, ids[int(k)], s[sel])
        if out is None:
            out = [np.empty(len(s)) for _ in res]
        for o, r in zip(out, res, strict=True):
            o[sel] = r
    assert out is not None
    return tuple(out)


def _exit_lane_link(road: Road, lane: int, at_end: bool) -> int | None:
    sec = road.sections[-1] if at_end else road.sections[0]
    found = sec.lanes.get(lane)
    if found is None:
        return None
    return found.successor if at_end else found.predecessor


def _connected(odr: OpenDriveMap, a: LanePathEntry, b: LanePathEntry) -> str | None:
    """None when lane ``b`` follows lane ``a`` in the map, else why not (``a.lane`` here is
    the id in the lane section it leaves the road from)."""
    ra, rb = odr.roads[a.road], odr.roads[b.road]
    a_exits_end = a.lane < 0  # right lanes run along s and leave the road at its end
    b_enters_start = b.lane < 0
    link = ra.successor if a_exits_end else ra.predecessor
    end_name = "successor" if a_exits_end else "predecessor"
    entry_cp = "start" if b_enters_start else "end"
    # through a junction: a connection from road a to road b with a laneLink a.lane -> b.lane
    if link is not None and link.element_type == "junction":
        conns = [c for c in odr.junctions.get(link.element_id, ())
                 if c.incoming == ra.id and c.connecting == rb.id]
        if not conns:
            return (f"road {ra.id}'s {end_name} is junction {link.element_id}, which has no "
                    f"connection from road {ra.id} to road {rb.id}")
        for c in conns:
            if c.contact_point == entry_cp and (a.lane, b.lane) in c.lane_links:
                return None
        links = sorted({ll for c in conns for ll in c.lane_links})
        return (f"junction {link.element_id} connects road {ra.id} to road {rb.id} "
                f"(contactPoint {conns[0].contact_point}) with laneLinks (from, to) {links}, "
                f"not lane {a.lane} -> lane {b.lane}")
    # road to road (also a junction's connecting road to the road it leads to): either road's
    # link may record it
    forward = (link is not None and link.element_type == "road" and link.element_id == rb.id
               and link.contact_point == entry_cp)
    back = rb.predecessor if b_enters_start else rb.successor
    backward = (back is not None and back.element_type == "road" and back.element_id == ra.id
                and back.contact_point == ("end" if a_exits_end else "start"))
    if not (forward or backward):
        what = ("none" if link is None else f"{link.element_type} {link.element_id}"
                + (f" at its {link.contact_point}" if link.contact_point else ""))
        return (f"road {ra.id}'s {end_name} is {what}, not road {rb.id} at its {entry_cp} "
                f"(where lane {b.lane} enters it)")
    lane_fwd = _exit_lane_link(ra, a.lane, a_exits_end)
    lane_back = _exit_lane_link(rb, b.lane, not b_enters_start)
    if lane_fwd == b.lane or lane_back == a.lane:
        return None
    return (f"road {ra.id} continues into road {rb.id}, but lane {a.lane}'s {end_name} is "
            f"{'none' if lane_fwd is None else f'lane {lane_fwd}'}, not lane {b.lane}")


def _road_samples(road: Road, ids: dict[int, int], s0: float, s1: float, max_step: float,
                  where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lane-centre points, their curvature, the half width of the drivable band and the road's
    s from s0 to s1 in driving order, at most ``max_step`` apart along the lane centre (the
    starts of geometries, lane sections and polynomial records are vertices)."""
    breaks = [g.s for g in road.geometry] + [sec.s for sec in road.sections]
    breaks += [o.start for o in road.lane_offsets]
    breaks += [sec.s + w.start for sec in road.sections for ln in sec.lanes.values()
               for w in ln.widths]
    inner = sorted({b for b in breaks if s0 < b < s1})
    knots = np.array([s0, *inner, s1])
    right_lane = next(iter(ids.values())) < 0

    def centre(s: np.ndarray) -> tuple[np.ndarray, ...]:
        return _by_section(road, ids, s, lambda r, ln, u: lane_centre(r, ln, u, where))

    probe = np.linspace(s0, s1, max(2, math.ceil((s1 - s0) / max_step) + 1))
    k, _ = reference_curvature(road, probe)
    _, _, _, t_probe = centre(probe)
    fold = np.flatnonzero(1.0 - k * t_probe <= 0.0)
    if fold.size:
        i = fold[0]
        lane = ids[int(_section_index(road, probe[i:i + 1])[0])]
        raise UsageError(f"{where}: road {road.id}: lane {lane}'s centre lies "
                         f"{abs(t_probe[i]):.3g} m from the reference line at s = "
                         f"{probe[i]:g}, beyond the curve's radius {1 / abs(k[i]):.3g} m "
                         "(the lane folds over itself)")
    # where a lane section or width record starts, the lane centre must not jump (a lane
    # inserted inside the driven one at full width, or records that do not meet)
    inner_knots = knots[1:-1]
    jump = 0.0
    if inner_knots.size:
        after = np.column_stack(centre(inner_knots)[:2])
        before = np.column_stack(centre(np.nextafter(inner_knots, -np.inf))[:2])
        gaps = np.hypot(*(after - before).T)
        worst = int(np.argmax(gaps))
        if gaps[worst] > JOIN_TOL_M:
            at = inner_knots[worst:worst + 1]
            lane = ids[int(np.clip(_section_index(road, at)[0], min(ids), max(ids)))]
            was = ids[int(np.clip(_section_index(road, np.nextafter(at, -np.inf))[0],
                                  min(ids), max(ids)))]
            which = f"lane {lane}" if lane == was else f"lane {was}, continued by lane {lane},"
            raise UsageError(f"{where}: road {road.id}: the centre of {which} jumps "
                             f"{gaps[worst]:.3g} m at s = {inner_knots[worst]:g}: a lane "
                             "section or width record starts there whose widths do not continue "
                             "the ones before it (or a lane that ends merges into its "
                             "neighbour); choose another lane or cut the path with s")
        jump = float(gaps.max())
    step = max_step
    for _ in range(8):
        pieces = [np.linspace(a, b, max(1, math.ceil((b - a) / step)) + 1)[:-1]
                  for a, b in itertools.pairwise(knots)]
        s = np.concatenate([*pieces, [s1]])
        x, y, _, t = centre(s)
        chord = float(np.hypot(np.diff(x), np.diff(y)).max()) if len(s) > 1 else 0.0
        if chord <= max_step * (1 + 1e-9) + jump:
            break
        # the lane centre runs faster than s outside a curve (by 1 + |t| * curvature)
        step *= max(0.5, 0.98 * max_step / chord)
    right, left = _by_section(road, ids, s, lambda r, ln, u: road_edges(r, ln, u, where))
    half = np.minimum(t - right, left - t)
    xy = np.column_stack([x, y])

    def curvature(s: np.ndarray) -> np.ndarray:
        return _by_section(road, ids, s, lambda r, ln, u: (lane_curvature(r, ln, u, where),))[0]

    if right_lane:
        return xy, curvature(s), half, s
    # driven against s: reversed, turning the other way; a vertex's curvature is that of the
    # stretch after it in driving order, i.e. just below its s
    kappa = -curvature(np.maximum(np.nextafter(s, -np.inf), 0.0))
    return xy[::-1], kappa[::-1], half[::-1], s[::-1]


@dataclass(frozen=True)
class LaneRoute:
    """The lane centre of a path, driving order, and the road width around it."""

    xy: np.ndarray
    #: twice the smallest distance from the lane centre to an edge of the drivable band (m)
    width_m: float
    #: curvature of the lane centre at each point (1/m, left of the driving direction
    #: positive), of the stretch that follows the point
    curvature: np.ndarray
    #: where the drivable band is narrowest ("route.path[i] (road r, lane l) at s = ..."),
    #: for an error when ``width_m`` is not positive and the protocol gives none
    narrowest: str = ""


def lane_route(odr: OpenDriveMap, path: Sequence[LanePathEntry],
               max_step: float = 0.25) -> LaneRoute:
    """The centre of the lanes of ``path`` in driving order, as one polyline.

    Consecutive entries must be linked in the map (road predecessor/successor with matching
    contact points and lane links, or a junction connection with a laneLink); an ``s`` range
    may shorten only the first entry's start and the last entry's end, since anything else
    leaves a gap.
    """
    if not path:
        raise UsageError(f"{odr.where}: route.path is empty")
    checked = [_check_entry(odr, i, e) for i, e in enumerate(path)]
    total = sum(s1 - s0 for _, s0, s1, _ in checked)
    if total > MAX_PATH_M:
        raise UsageError(f"{odr.where}: route.path is {total:.4g} m of road, more than the "
                         f"{MAX_PATH_M:g} m a route may have")
    for i in range(1, len(path)):
        ids = checked[i - 1][3]
        exit_lane = ids[max(ids) if path[i - 1].lane < 0 else min(ids)]
        leaving = LanePathEntry(path[i - 1].road, exit_lane, path[i - 1].s_range)
        why = _connected(odr, leaving, path[i])
        if why is not None:
            raise UsageError(f"{odr.where}: {_describe(i, path[i])} does not follow "
                             f"{_describe(i - 1, path[i - 1])}: {why}")
    for i, (e, (road, s0, s1, _)) in enumerate(zip(path, checked, strict=True)):
        start_cut = (s0 > 1e-9) if e.lane < 0 else (s1 < road.length - 1e-9)
        end_cut = (s1 < road.length - 1e-9) if e.lane < 0 else (s0 > 1e-9)
        if (start_cut and i > 0) or (end_cut and i < len(path) - 1):
            raise UsageError(f"{odr.where}: {_describe(i, e)}: s = [{s0:g}, {s1:g}] leaves a "
                             "gap to the neighbouring path entry (only the first entry's start "
                             "and the last entry's end may be cut)")
    pts: list[np.ndarray] = []
    halves: list[np.ndarray] = []
    kappas: list[np.ndarray] = []
    narrowest = (math.inf, "")
    for i, (e, (road, s0, s1, ids)) in enumerate(zip(path, checked, strict=True)):
        xy, kappa, half, s = _road_samples(road, ids, s0, s1, max_step, odr.where)
        j = int(np.argmin(half))
        if half[j] < narrowest[0]:
            narrowest = (float(half[j]), f"{_describe(i, e)} at s = {s[j]:.6g}")
        if pts:
            gap = float(np.hypot(*(xy[0] - pts[-1][-1])))
            if gap > JOIN_TOL_M:
                raise UsageError(
                    f"{odr.where}: {_describe(i, e)} starts {gap:.3g} m from where "
                    f"{_describe(i - 1, path[i - 1])} ends (lane centres at "
                    f"({pts[-1][-1][0]:.3f}, {pts[-1][-1][1]:.3f}) and ({xy[0][0]:.3f}, "
                    f"{xy[0][1]:.3f})): the roads are linked but their geometry does not meet")
            # the shared point once, with the curvature of the road that follows it
            kappas[-1] = np.append(kappas[-1][:-1], kappa[0])
            xy, half, kappa = xy[1:], half[1:], kappa[1:]
        pts.append(xy)
        halves.append(half)
        kappas.append(kappa)
    width = 2.0 * float(np.concatenate(halves).min())
    return LaneRoute(np.vstack(pts), width, np.concatenate(kappas), narrowest[1])
