"""OpenDRIVE maps for the tests, written as text by the tests themselves.

Chained geometries start where the previous one ends; those end points are computed here by
numerical integration of the heading (``scipy.integrate.quad``) and by direct polynomial
evaluation, never by ``trialstats.opendrive``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from scipy.integrate import quad
from scipy.optimize import brentq

QUAD = {"epsabs": 1e-13, "epsrel": 1e-13, "limit": 200}


def spiral_end(x: float, y: float, h: float, k0: float, k1: float,
               length: float) -> tuple[float, float, float]:
    """End of a clothoid (curvature k0 -> k1, linear in s) by quadrature of the heading."""
    rate = (k1 - k0) / length

    def heading(u: float) -> float:
        return h + k0 * u + 0.5 * rate * u * u

    # in pieces of at most 5 m, so each quad sees little turning
    n = max(1, math.ceil(length / 5.0))
    cuts = [length * i / n for i in range(n + 1)]
    dx = sum(quad(lambda u: math.cos(heading(u)), a, b, **QUAD)[0]
             for a, b in itertools.pairwise(cuts))
    dy = sum(quad(lambda u: math.sin(heading(u)), a, b, **QUAD)[0]
             for a, b in itertools.pairwise(cuts))
    return x + dx, y + dy, heading(length)


def poly3_length(b: float, c: float, d: float, u_end: float) -> float:
    return quad(lambda u: math.sqrt(1 + (b + 2 * c * u + 3 * d * u * u) ** 2), 0.0, u_end,
                **QUAD)[0]


def poly3_u_at(b: float, c: float, d: float, ds: float) -> float:
    """The local u where the arc length along v(u) reaches ds (bisection on quad)."""
    return param_at(lambda u: math.sqrt(1 + (b + 2 * c * u + 3 * d * u * u) ** 2), ds,
                    2 * ds + 1.0)


def param_at(speed: Callable[[float], float], ds: float, p_max: float) -> float:
    """The parameter where the arc length of a curve with |dP/dp| = speed(p) reaches ds."""
    if ds == 0:
        return 0.0
    return brentq(lambda p: quad(speed, 0.0, p, **QUAD)[0] - ds, 0.0, p_max, xtol=1e-15)


def rot(h: float, u: float, v: float) -> tuple[float, float]:
    return math.cos(h) * u - math.sin(h) * v, math.sin(h) * u + math.cos(h) * v


@dataclass
class RoadMaker:
    """A road's planView built piece by piece from a start pose."""

    id: int
    x: float
    y: float
    h: float
    junction: int = -1
    geoms: list[str] = field(default_factory=list)
    s: float = 0.0
    lanes_xml: str = ""
    link_xml: str = ""

    def _add(self, length: float, inner: str, end: tuple[float, float, float]) -> RoadMaker:
        self.geoms.append(f'<geometry s="{self.s!r}" x="{self.x!r}" y="{self.y!r}" '
                          f'hdg="{self.h!r}" length="{length!r}">{inner}</geometry>')
        self.s += length
        self.x, self.y, self.h = end
        return self

    def line(self, length: float) -> RoadMaker:
        end = (self.x + length * math.cos(self.h), self.y + length * math.sin(self.h), self.h)
        return self._add(length, "<line/>", end)

    def arc(self, length: float, k: float) -> RoadMaker:
        cx, cy = self.x - math.sin(self.h) / k, self.y + math.cos(self.h) / k
        h1 = self.h + k * length
        end = (cx + math.sin(h1) / k, cy - math.cos(h1) / k, h1)
        return self._add(length, f'<arc curvature="{k!r}"/>', end)

    def spiral(self, length: float, k0: float, k1: float) -> RoadMaker:
        end = spiral_end(self.x, self.y, self.h, k0, k1, length)
        return self._add(length, f'<spiral curvStart="{k0!r}" curvEnd="{k1!r}"/>', end)

    def poly3(self, u_end: float, a: float, b: float, c: float, d: float) -> RoadMaker:
        length = poly3_length(b, c, d, u_end)
        v = a + b * u_end + c * u_end ** 2 + d * u_end ** 3
        du, dv = rot(self.h, u_end, v)
        h1 = self.h + math.atan(b + 2 * c * u_end + 3 * d * u_end ** 2)
        return self._add(length, f'<poly3 a="{a!r}" b="{b!r}" c="{c!r}" d="{d!r}"/>',
                         (self.x + du, self.y + dv, h1))

    def param_poly3(self, length: float | None, u: tuple[float, ...], v: tuple[float, ...],
                    p_range: str) -> RoadMaker:
        """``pRange="arcLength"``: the given length, ending where the arc length along the
        curve reaches it; ``"normalized"``: ``p`` in [0, 1], the length its arc length."""
        def speed(p: float) -> float:
            return math.hypot(u[1] + 2 * u[2] * p + 3 * u[3] * p * p,
                              v[1] + 2 * v[2] * p + 3 * v[3] * p * p)

        if p_range == "normalized":
            p = 1.0
            length = quad(speed, 0.0, 1.0, **QUAD)[0]
        else:
            assert length is not None
            p = param_at(speed, length, 2 * length)
        uu = u[0] + u[1] * p + u[2] * p ** 2 + u[3] * p ** 3
        vv = v[0] + v[1] * p + v[2] * p ** 2 + v[3] * p ** 3
        du, dv = rot(self.h, uu, vv)
        h1 = self.h + math.atan2(v[1] + 2 * v[2] * p + 3 * v[3] * p * p,
                                 u[1] + 2 * u[2] * p + 3 * u[3] * p * p)
        attrs = " ".join(f'{n}U="{c!r}"' for n, c in zip("abcd", u, strict=True))
        attrs += " " + " ".join(f'{n}V="{c!r}"' for n, c in zip("abcd", v, strict=True))
        return self._add(length, f'<paramPoly3 {attrs} pRange="{p_range}"/>',
                         (self.x + du, self.y + dv, h1))

    def xml(self) -> str:
        return (f'<road name="r{self.id}" length="{self.s!r}" id="{self.id}" '
                f'junction="{self.junction}"><link>{self.link_xml}</link>'
                f'<planView>{"".join(self.geoms)}</planView>'
                f'<elevationProfile/><lateralProfile/><lanes>{self.lanes_xml}</lanes></road>')


def width(s_offset: float, a: float, b: float = 0.0, c: float = 0.0, d: float = 0.0) -> str:
    return f'<width sOffset="{s_offset!r}" a="{a!r}" b="{b!r}" c="{c!r}" d="{d!r}"/>'


def lane(lid: int, widths: str, kind: str = "driving", pred: int | None = None,
         succ: int | None = None) -> str:
    link = ""
    if pred is not None:
        link += f'<predecessor id="{pred}"/>'
    if succ is not None:
        link += f'<successor id="{succ}"/>'
    return f'<lane id="{lid}" type="{kind}" level="false"><link>{link}</link>{widths}</lane>'


def section(s: float, left: str = "", right: str = "") -> str:
    out = f'<laneSection s="{s!r}">'
    if left:
        out += f"<left>{left}</left>"
    out += '<center><lane id="0" type="none" level="false"/></center>'
    if right:
        out += f"<right>{right}</right>"
    return out + "</laneSection>"


def lane_offset(s: float, a: float, b: float = 0.0, c: float = 0.0, d: float = 0.0) -> str:
    return f'<laneOffset s="{s!r}" a="{a!r}" b="{b!r}" c="{c!r}" d="{d!r}"/>'


def document(*parts: str, header: str = "") -> str:
    return ('<?xml version="1.0" standalone="yes"?>\n<OpenDRIVE>\n'
            '<header revMajor="1" revMinor="4" name="test" version="1" north="0" south="0" '
            f'east="0" west="0">{header}</header>\n' + "\n".join(parts) + "\n</OpenDRIVE>\n")


def junction_map() -> str:
    """Three roads and a junction: road 1 (line, spiral from 0, arc, spiral with curvStart != 0;
    laneOffset and a widening right lane over two lane sections) -> connecting road 10 of
    junction 100 (an arc) -> road 2 (poly3, paramPoly3 by arcLength and normalized). Lanes 1
    (left) and -1 (right) run through, -2 is a shoulder on road 1."""
    r1 = (RoadMaker(1, 5.0, -3.0, 0.1).line(30.0).spiral(20.0, 0.0, 0.02).arc(25.0, 0.02)
          .spiral(20.0, 0.02, -0.01))
    off_end = 0.2 + 0.001 * r1.s
    r1.lanes_xml = (lane_offset(0.0, 0.2, 0.001)
                    + section(0.0, lane(1, width(0.0, 3.5), succ=1),
                              lane(-1, width(0.0, 3.25, 0.01), succ=-1)
                              + lane(-2, width(0.0, 2.0), "shoulder", succ=-2))
                    + section(60.0, lane(1, width(0.0, 3.5), pred=1),
                              lane(-1, width(0.0, 3.85) + width(20.0, 3.85, 0.0, 0.0005, -1e-5),
                                   pred=-1)
                              + lane(-2, width(0.0, 2.0), "shoulder", pred=-2)))
    r1.link_xml = '<successor elementType="junction" elementId="100"/>'
    w_end = 3.85 + 0.0005 * 15.0 ** 2 - 1e-5 * 15.0 ** 3  # lane -1 at s = 95 (ds = 15)
    r10 = RoadMaker(10, r1.x, r1.y, r1.h, junction=100).arc(18.0, -0.03)
    r10.lanes_xml = (lane_offset(0.0, off_end)
                     + section(0.0, lane(1, width(0.0, 3.5), pred=1, succ=1),
                               lane(-1, width(0.0, w_end), pred=-1, succ=-1)))
    r10.link_xml = ('<predecessor elementType="road" elementId="1" contactPoint="end"/>'
                    '<successor elementType="road" elementId="2" contactPoint="start"/>')
    r2 = (RoadMaker(2, r10.x, r10.y, r10.h).poly3(30.0, 0.0, 0.0, 0.002, -2e-5)
          .param_poly3(25.0, (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.004, -5e-5), "arcLength")
          .param_poly3(None, (0.0, 20.0, 0.0, 0.0), (0.0, 0.0, 2.0, -1.0), "normalized"))
    r2.lanes_xml = (lane_offset(0.0, off_end)
                    + section(0.0, lane(1, width(0.0, 3.5), pred=1),
                              lane(-1, width(0.0, w_end), pred=-1)))
    r2.link_xml = '<predecessor elementType="junction" elementId="100"/>'
    junction = ('<junction id="100" name="j">'
                '<connection id="0" incomingRoad="1" connectingRoad="10" contactPoint="start">'
                '<laneLink from="-1" to="-1"/></connection>'
                '<connection id="1" incomingRoad="2" connectingRoad="10" contactPoint="end">'
                '<laneLink from="1" to="1"/></connection></junction>')
    return document(r1.xml(), r10.xml(), r2.xml(), junction)


def loop_map(radius: float = 30.0, straight: float = 60.0) -> str:
    """A closed circuit of two roads (straight + half circle each), lane -1 driven round."""
    k = 1.0 / radius
    a = RoadMaker(1, 0.0, 0.0, 0.0).line(straight).arc(math.pi * radius, k)
    b = RoadMaker(2, a.x, a.y, a.h).line(straight).arc(math.pi * radius, k)
    for road, other in ((a, 2), (b, 1)):
        road.lanes_xml = section(0.0, lane(1, width(0.0, 3.5), pred=1, succ=1),
                                 lane(-1, width(0.0, 3.5), pred=-1, succ=-1))
        road.link_xml = (f'<predecessor elementType="road" elementId="{other}" '
                         'contactPoint="end"/>'
                         f'<successor elementType="road" elementId="{other}" '
                         'contactPoint="start"/>')
    return document(a.xml(), b.xml())
