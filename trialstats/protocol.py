"""Protocol files: the TOML description of a study (design, route, validity, metrics, analysis).

Users write protocols by hand, so every key is checked: an unknown key, a wrong type or a missing
required table is a :class:`~trialstats.errors.UsageError` naming the file and the key.
The format is documented in ``docs/protocol.md``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from trialstats.compute import Compute, parse_compute
from trialstats.errors import EXCERPT_CHARS, UsageError, excerpt
from trialstats.options import (  # re-exported: protocol.P_ADJUST etc. were their old home
    AGGREGATES,
    DEFAULT_VALIDITY,
    DIRECTIONS,
    HOMOGENEITY_TESTS,
    P_ADJUST,
    TRANSFORMS,
    Aggregate,
    AnalysisOptions,
    Direction,
    HomogeneityTest,
    PAdjust,
    Transform,
    check_option,
)
from trialstats.readers.spec import LogsSpec, parse_logs

Level = str | int | float

METRIC_NAMES = ("D2C", "TCT", "SE")


def level_text(value: object) -> str:
    """A factor level as written in the protocol: ``200`` rather than ``200.0``.

    (Levels read back from a table are often floats; the report and the figures label them.)

    >>> level_text(200.0), level_text(0.5), level_text("DC")
    ('200', '0.5', 'DC')
    """
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def all_numeric(values: Any) -> bool:
    """Every value a number (not a bool): such levels sort, and sit on a numeric axis, by size.

    >>> all_numeric([200, 400.0]), all_numeric([200, "fast"]), all_numeric([True])
    (True, False, False)
    """
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


@dataclass(frozen=True)
class Factor:
    """A within-subject factor: its name, levels in display order and optional reference level."""

    name: str
    levels: tuple[Level, ...]
    reference: Level | None = None


@dataclass(frozen=True)
class Design:
    subject: str
    repetition: str
    factors: tuple[Factor, ...]
    #: the condition outside the factorial (e.g. DC at 0 ms), factor name -> level, or None
    baseline: dict[str, Level] | None = None

    @property
    def factor_names(self) -> list[str]:
        return [f.name for f in self.factors]

    def factor(self, name: str) -> Factor:
        for f in self.factors:
            if f.name == name:
                return f
        raise KeyError(name)

    def allowed_levels(self, name: str) -> tuple[Level, ...]:
        """The factorial levels of ``name`` plus its baseline level, if any."""
        levels = self.factor(name).levels
        if self.baseline is not None and self.baseline[name] not in levels:
            levels = (*levels, self.baseline[name])
        return levels


@dataclass(frozen=True)
class LanePathEntry:
    """One entry of an OpenDRIVE route path: a lane of a road, optionally over ``s_range``
    (``(from, to)`` in the road's own ``s``, from < to, whatever the driving direction)."""

    road: str
    lane: int
    s_range: tuple[float, float] | None = None


@dataclass(frozen=True)
class RouteSpec:
    #: None only for an OpenDRIVE route, whose width comes from the map's lane widths
    width_m: float | None
    start: tuple[float, float] = (0.0, 0.0)
    heading_deg: float = 0.0
    #: each ``{"straight": L}`` or ``{"arc_radius": R, "angle_deg": A}`` (A > 0 turns left)
    segments: tuple[dict[str, float], ...] = ()
    #: absolute path of a CSV with columns x, y (instead of segments)
    centerline_csv: Path | None = None
    #: a closed loop: start and finish coincide
    closed: bool | None = None
    #: absolute path of an OpenDRIVE map (instead of segments), and the lanes driven in it
    xodr: Path | None = None
    lane_path: tuple[LanePathEntry, ...] = ()

    @property
    def input_files(self) -> tuple[Path, ...]:
        """The files the route is read from (a centreline CSV, an OpenDRIVE map): inputs of
        the protocol, never trials, even when they sit in the logs folder."""
        return tuple(p for p in (self.centerline_csv, self.xodr) if p is not None)


@dataclass(frozen=True)
class Validity:
    max_offroad_s: float = float(DEFAULT_VALIDITY["max_offroad_s"])
    min_avg_speed_kmh: float = float(DEFAULT_VALIDITY["min_avg_speed_kmh"])
    rollover: bool = bool(DEFAULT_VALIDITY["rollover"])
    #: |roll| above this (deg) counts as a rollover when the log has a ``roll`` column
    rollover_roll_deg: float | None = None
    #: a sample whose implied speed from the previous one exceeds this is ``implausible``
    max_speed_kmh: float = float(DEFAULT_VALIDITY["max_speed_kmh"])
    #: a sample farther than this from the route's centreline is ``implausible``
    max_offset_m: float = float(DEFAULT_VALIDITY["max_offset_m"])


@dataclass(frozen=True)
class MetricSpec:
    """One ``[metrics]`` entry: the output column ``name``, the measure it computes and how the
    statistics treat it (docs/protocol.md)."""

    name: str
    transform: Transform = "none"
    direction: Direction | None = "lower"  # which way is better; None: no score
    weight: float = 1.0 / 3.0  # sigma in Eq. 10
    #: the registered measure (``trialstats.measures.registry``); None: the same as ``name``
    metric: str | None = None
    #: the measure's parameters as given (defaults filled in by the measure plan)
    params: Mapping[str, Any] = field(default_factory=dict)
    #: the route region: a name of ``REGION_KINDS`` or ``(from_s, to_s)`` in metres
    roi: str | tuple[float, float] = "all"
    #: the length of a curve entry / exit window (m)
    roi_length_m: float | None = None

    @property
    def kind(self) -> str:
        return self.metric or self.name

    def columns(self) -> list[str]:
        """The table columns it writes: ``name``, then ``name_<what>`` per further result."""
        from trialstats.measures.registry import MEASURES

        m = MEASURES.get(self.kind)
        return [self.name, *(f"{self.name}_{x}" for x in (m.extra if m else ()))]


@dataclass(frozen=True)
class Analysis:
    alpha: float = 0.05
    p_adjust: PAdjust = "holm"
    aggregate: Aggregate = "mean"
    #: the factor whose levels are compared with its reference (e.g. method)
    method_factor: str | None = None
    #: the other factor of the normalized scores (e.g. delay)
    delay_factor: str | None = None
    #: the test that decides ``transform = "auto"``: Brown-Forsythe (median-centred, robust to
    #: skew) or Levene (mean-centred, what SPSS's GLM reports)
    homogeneity: HomogeneityTest = HOMOGENEITY_TESTS[0]
    #: which analyses ``analyze`` runs: the RM-ANOVA of cell means, the trial-level mixed
    #: model (``trialstats.stats.lmm``), or both side by side
    model: str = "rm_anova"
    #: the mixed model's random effects (intercept | rm_anova) and random slopes
    random: str = "intercept"
    random_slopes: tuple[str, ...] = ()
    #: the df method the report shows for the mixed model (both are written to lmm.csv)
    ddf: str = "satterthwaite"
    #: which pairwise comparisons gate the normalized scores: paired t-tests or the LMM's
    scores_from: str = "rm_anova"

    @property
    def options(self) -> AnalysisOptions:
        """The settings :func:`trialstats.run_analysis` takes (``options=``)."""
        return AnalysisOptions(self.alpha, self.p_adjust, self.aggregate, self.homogeneity)


@dataclass(frozen=True)
class Protocol:
    name: str
    design: Design
    route: RouteSpec
    validity: Validity = field(default_factory=Validity)
    metrics: dict[str, MetricSpec] = field(default_factory=dict)
    analysis: Analysis = field(default_factory=Analysis)
    #: the ``[simulator]`` table as written; validated by ``trialstats.sim``
    simulator: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    #: the ``[logs]`` table: manifest, foreign formats (trialstats/readers/spec.py)
    logs: LogsSpec = field(default_factory=LogsSpec)
    #: where the protocol was read from (None when built in code)
    path: Path | None = None
    #: the file's text, so it can be copied verbatim next to simulated logs
    source_text: str = ""
    #: the ``[compute]`` table: where the parallel work runs (``trialstats.compute``)
    compute: Compute = field(default_factory=Compute)

    def metric(self, name: str) -> MetricSpec:
        return self.metrics.get(name, MetricSpec(name))


def _err(where: str, key: str, expected: str) -> UsageError:
    return UsageError(f"{where}: key '{key}': expected {expected}")


def _check_keys(table: dict[str, Any], allowed: set[str], where: str, prefix: str) -> None:
    for key in table:
        if key not in allowed:
            known = ", ".join(sorted(allowed))
            raise UsageError(f"{where}: unknown key {excerpt(prefix + str(key))} (known: "
                             f"{known})")


def _number(value: Any, where: str, key: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _err(where, key, "a number")
    if positive and value <= 0:
        raise _err(where, key, "a number > 0")
    return float(value)


def _string(value: Any, where: str, key: str) -> str:
    if not isinstance(value, str) or not value:
        raise _err(where, key, "a non-empty string")
    return value


def _level(value: Any, where: str, key: str) -> Level:
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        raise _err(where, key, "a string or a number")
    if isinstance(value, float) and not math.isfinite(value):
        raise _err(where, key, "a finite number (not nan or inf)")
    if isinstance(value, str) and not value.strip():
        raise _err(where, key, "a non-empty string")
    return value


def _parse_design(raw: Any, where: str) -> Design:
    if not isinstance(raw, dict):
        raise UsageError(f"{where}: missing required table [design]")
    _check_keys(raw, {"subject", "repetition", "factors", "baseline"}, where, "design.")
    for key in ("subject", "repetition", "factors"):
        if key not in raw:
            raise UsageError(f"{where}: missing required key 'design.{key}'")
    subject = _string(raw["subject"], where, "design.subject")
    repetition = _string(raw["repetition"], where, "design.repetition")
    if not isinstance(raw["factors"], list) or not raw["factors"]:
        raise _err(where, "design.factors", "a non-empty list of {name, levels} tables")
    factors: list[Factor] = []
    for i, f in enumerate(raw["factors"]):
        key = f"design.factors[{i}]"
        if not isinstance(f, dict):
            raise _err(where, key, "a table {name = ..., levels = [...]}")
        _check_keys(f, {"name", "levels", "reference"}, where, f"{key}.")
        if "name" not in f or "levels" not in f:
            raise UsageError(f"{where}: '{key}' needs 'name' and 'levels'")
        name = _string(f["name"], where, f"{key}.name")
        levels = f["levels"]
        if not isinstance(levels, list) or len(levels) < 2:
            raise _err(where, f"{key}.levels", "a list of at least two levels")
        lv = tuple(_level(v, where, f"{key}.levels") for v in levels)
        if len(set(lv)) != len(lv):
            raise _err(where, f"{key}.levels", "distinct levels")
        ref = f.get("reference")
        if ref is not None and ref not in lv:
            raise _err(where, f"{key}.reference", f"one of the levels {list(lv)}")
        factors.append(Factor(name, lv, ref))
    names = [f.name for f in factors]
    if len(set(names)) != len(names):
        raise _err(where, "design.factors", "distinct factor names")
    if subject in names or repetition in names or subject == repetition:
        raise _err(where, "design", "subject, repetition and factor names all different")
    baseline = raw.get("baseline")
    if baseline is not None:
        if not isinstance(baseline, dict) or set(baseline) != set(names):
            raise _err(where, "design.baseline", f"a table with exactly the keys {names}")
        baseline = {k: _level(v, where, f"design.baseline.{k}") for k, v in baseline.items()}
        # a baseline that is a cell of the factorial would take that cell's trials out of the
        # ANOVA (the statistics separate baseline rows by this table) and empty the cell
        if all(baseline[f.name] in f.levels for f in factors):
            cell = ", ".join(f"{f.name} = {baseline[f.name]!r}" for f in factors)
            raise _err(where, "design.baseline", f"a condition outside the factorial (at least "
                       f"one level that is not among the factor's levels); {{{cell}}} is a "
                       f"cell of the design")
    return Design(subject, repetition, tuple(factors), baseline)


def _parse_route(raw: Any, where: str, base: Path) -> RouteSpec:
    if not isinstance(raw, dict):
        raise UsageError(f"{where}: missing required table [route]")
    allowed = {"width_m", "start", "heading_deg", "segments", "centerline_csv", "closed",
               "xodr", "path"}
    _check_keys(raw, allowed, where, "route.")
    if "xodr" in raw or "path" in raw:
        return _parse_xodr_route(raw, where, base)
    if "width_m" not in raw:
        raise UsageError(f"{where}: missing required key 'route.width_m'")
    width = _number(raw["width_m"], where, "route.width_m", positive=True)
    start = raw.get("start", [0.0, 0.0])
    if not isinstance(start, list) or len(start) != 2:
        raise _err(where, "route.start", "[x, y] in metres")
    start_xy = (_number(start[0], where, "route.start"), _number(start[1], where, "route.start"))
    heading = _number(raw.get("heading_deg", 0.0), where, "route.heading_deg")
    closed = raw.get("closed")
    if closed is not None and not isinstance(closed, bool):
        raise _err(where, "route.closed", "true or false")
    has_seg, has_csv = "segments" in raw, "centerline_csv" in raw
    if has_seg == has_csv:
        raise UsageError(f"{where}: [route] needs exactly one of 'segments', 'centerline_csv' "
                         "or 'xodr'")
    if has_csv:
        csv = base / _string(raw["centerline_csv"], where, "route.centerline_csv")
        if not csv.is_file():
            raise _err(where, "route.centerline_csv", f"an existing file (no {csv})")
        return RouteSpec(width, start_xy, heading, (), csv, closed)
    segs = raw["segments"]
    if not isinstance(segs, list) or not segs:
        raise _err(where, "route.segments", "a non-empty list of segment tables")
    parsed: list[dict[str, float]] = []
    for i, s in enumerate(segs):
        key = f"route.segments[{i}]"
        if not isinstance(s, dict):
            raise _err(where, key, "{ straight = L } or { arc_radius = R, angle_deg = A }")
        if set(s) == {"straight"}:
            parsed.append({"straight": _number(s["straight"], where, key, positive=True)})
        elif set(s) == {"arc_radius", "angle_deg"}:
            r = _number(s["arc_radius"], where, f"{key}.arc_radius", positive=True)
            a = _number(s["angle_deg"], where, f"{key}.angle_deg")
            if a == 0:
                raise _err(where, f"{key}.angle_deg", "a non-zero angle")
            parsed.append({"arc_radius": r, "angle_deg": a})
        else:
            raise _err(where, key, "{ straight = L } or { arc_radius = R, angle_deg = A }")
    return RouteSpec(width, start_xy, heading, tuple(parsed), None, closed)


def _parse_xodr_route(raw: dict[str, Any], where: str, base: Path) -> RouteSpec:
    """``[route] xodr = "map.xodr"`` with ``path = [{ road, lane, s }, ...]``; the map itself
    is read when the route is built (``trialstats.opendrive``)."""
    for key in ("segments", "centerline_csv", "start", "heading_deg"):
        if key in raw:
            raise UsageError(f"{where}: key 'route.{key}' cannot be combined with 'route.xodr' "
                             "(the map gives the route's geometry)")
    if "xodr" not in raw or "path" not in raw:
        raise UsageError(f"{where}: an OpenDRIVE route needs both 'route.xodr' and 'route.path'")
    xodr = base / _string(raw["xodr"], where, "route.xodr")
    if not xodr.is_file():
        raise _err(where, "route.xodr", f"an existing OpenDRIVE file (no {xodr})")
    width = None
    if "width_m" in raw:
        width = _number(raw["width_m"], where, "route.width_m", positive=True)
    closed = raw.get("closed")
    if closed is not None and not isinstance(closed, bool):
        raise _err(where, "route.closed", "true or false")
    entries = raw["path"]
    shape = "a non-empty list of { road = <id>, lane = <id> } tables (optional s = [from, to])"
    if not isinstance(entries, list) or not entries:
        raise _err(where, "route.path", shape)
    parsed: list[LanePathEntry] = []
    for i, e in enumerate(entries):
        key = f"route.path[{i}]"
        if not isinstance(e, dict) or "road" not in e or "lane" not in e:
            raise _err(where, key, "a table { road = <id>, lane = <id> } (optional s = [from, to])")
        _check_keys(e, {"road", "lane", "s"}, where, f"{key}.")
        road, lane = e["road"], e["lane"]
        # OpenDRIVE ids are integers in most maps; a string id is taken as written
        if isinstance(road, bool) or not isinstance(road, int | str) or road == "":
            raise _err(where, f"{key}.road", "an OpenDRIVE road id (an integer)")
        if isinstance(lane, bool) or not isinstance(lane, int) or lane == 0:
            raise _err(where, f"{key}.lane", "a non-zero integer lane id (< 0 right of the "
                       "reference line, > 0 left)")
        s_range = None
        if "s" in e:
            s = e["s"]
            if not isinstance(s, list) or len(s) != 2:
                raise _err(where, f"{key}.s", "[from, to] in the road's s (m)")
            lo, hi = (_number(v, where, f"{key}.s") for v in s)
            if not 0 <= lo < hi:
                raise _err(where, f"{key}.s", "[from, to] with 0 <= from < to")
            s_range = (lo, hi)
        parsed.append(LanePathEntry(str(road).strip(), lane, s_range))
    return RouteSpec(width, closed=closed, xodr=xodr, lane_path=tuple(parsed))


def _parse_validity(raw: Any, where: str) -> Validity:
    if raw is None:
        return Validity()
    if not isinstance(raw, dict):
        raise _err(where, "validity", "a table")
    _check_keys(raw, {*DEFAULT_VALIDITY, "rollover_roll_deg"}, where, "validity.")
    default = Validity()
    off = _number(raw.get("max_offroad_s", default.max_offroad_s), where,
                  "validity.max_offroad_s", positive=True)
    slow = _number(raw.get("min_avg_speed_kmh", default.min_avg_speed_kmh), where,
                   "validity.min_avg_speed_kmh")
    roll = raw.get("rollover", default.rollover)
    if not isinstance(roll, bool):
        raise _err(where, "validity.rollover", "true or false")
    roll_deg = raw.get("rollover_roll_deg")
    if roll_deg is not None:
        roll_deg = _number(roll_deg, where, "validity.rollover_roll_deg", positive=True)
    fast = _number(raw.get("max_speed_kmh", Validity.max_speed_kmh), where,
                   "validity.max_speed_kmh", positive=True)
    far = _number(raw.get("max_offset_m", Validity.max_offset_m), where,
                  "validity.max_offset_m", positive=True)
    return Validity(off, slow, roll, roll_deg, fast, far)


#: table columns a [metrics] entry cannot write (besides the design's keys)
FIXED_COLUMNS = ("file", "avg_speed_kmh", "max_offroad_s", "rollover", "valid", "exclusion",
                 "message")


def _parse_metrics(raw: Any, where: str, design: Design) -> dict[str, MetricSpec]:
    """``[metrics]``: the key is the output column, ``metric`` the registered measure (default:
    the key), the other keys its parameters, ``roi`` and the statistics' settings."""
    from trialstats.measures.regions import REGION_KINDS
    from trialstats.measures.registry import COMMON_KEYS, MEASURES, known_kinds

    if raw is None:
        return {name: MetricSpec(name) for name in METRIC_NAMES}
    if not isinstance(raw, dict):
        raise _err(where, "metrics", "a table")
    if not raw:
        raise _err(where, "metrics", f"at least one measure, e.g. {list(METRIC_NAMES)}")
    parsed: dict[str, tuple[dict[str, Any], Any]] = {}
    for name, spec in raw.items():
        key = f"metrics.{name}"
        if not isinstance(spec, dict):
            raise _err(where, key, "a table such as { transform = \"log\" }")
        kind = spec.get("metric", name)
        if not isinstance(kind, str) or kind not in MEASURES:
            what = (f"key '{key}.metric': unknown measure {kind!r}" if "metric" in spec else
                    f"'{key}': '{name}' is not a measure; name one with metric = \"<kind>\"")
            raise UsageError(f"{where}: {what} (known: {known_kinds()})")
        measure = MEASURES[kind]
        _check_keys(spec, {*COMMON_KEYS, *(p.name for p in measure.params)}, where, f"{key}.")
        parsed[name] = (spec, measure)
    # the default weights share 1 among the metrics that have a direction (that are scored)
    directions = {name: _direction(spec, measure, where, f"metrics.{name}")
                  for name, (spec, measure) in parsed.items()}
    n_scored = sum(d is not None for d in directions.values())
    default_weight = 1.0 / max(n_scored, 1)
    taken = {"file", design.subject, design.repetition, *design.factor_names, *FIXED_COLUMNS}
    specs: dict[str, MetricSpec] = {}
    for name, (spec, measure) in parsed.items():
        key = f"metrics.{name}"
        transform = check_option(f"{key}.transform", spec.get("transform", "none"), TRANSFORMS,
                                 where=where)
        weight = _number(spec.get("weight", default_weight), where, f"{key}.weight")
        if weight < 0:
            raise _err(where, f"{key}.weight", "a number >= 0")
        roi = _roi(spec.get("roi", "all"), where, f"{key}.roi", REGION_KINDS)
        roi_length = spec.get("roi_length_m")
        if roi_length is not None:
            if roi not in ("curve_entries", "curve_exits"):
                raise _err(where, f"{key}.roi_length_m", "only with roi = \"curve_entries\" "
                           "or \"curve_exits\"")
            roi_length = _number(roi_length, where, f"{key}.roi_length_m", positive=True)
        params = {p.name: _param(spec[p.name], p.kind, where, f"{key}.{p.name}", design)
                  for p in measure.params if p.name in spec}
        for p in measure.params:
            if p.name not in params and p.default is None and p.kind == "rect":
                raise UsageError(f"{where}: '{key}' needs '{p.name}' ({p.doc})")
        if measure.needs == "baseline" and "baseline" not in params and design.baseline is None:
            raise UsageError(f"{where}: '{key}' ({measure.kind}) needs a baseline condition: "
                             "give design.baseline or 'baseline = {factor = level, ...}'")
        out = MetricSpec(name, transform, directions[name], weight,
                         None if measure.kind == name else measure.kind, params, roi,
                         roi_length)
        for col in out.columns():
            if col in taken:
                raise _err(where, key, f"a column name not already used ('{col}' is taken)")
            taken.add(col)
        specs[name] = out
    # the study's metrics in their canonical order, then the others in the file's order
    order = [n for n in METRIC_NAMES if n in specs] + [n for n in specs if n not in METRIC_NAMES]
    return {n: specs[n] for n in order}


def _direction(spec: dict[str, Any], measure: Any, where: str, key: str) -> Direction | None:
    allowed: tuple[str, ...] = (*DIRECTIONS, "none")  # none: no better direction, no score
    direction = check_option(f"{key}.direction", spec.get("direction", measure.direction or "none"),
                             allowed, where=where)
    return None if direction == "none" else cast(Direction, direction)


def _roi(value: Any, where: str, key: str, kinds: tuple[str, ...]) -> str | tuple[float, float]:
    if isinstance(value, str):
        if value not in kinds:
            raise _err(where, key, f"one of {list(kinds)} or [from_s, to_s]")
        return value
    if isinstance(value, list) and len(value) == 2:
        lo, hi = (_number(v, where, key) for v in value)
        if not 0 <= lo < hi:
            raise _err(where, key, "[from_s, to_s] with 0 <= from_s < to_s (m along the route)")
        return (lo, hi)
    raise _err(where, key, f"one of {list(kinds)} or [from_s, to_s]")


def _param(value: Any, kind: str, where: str, key: str, design: Design) -> Any:
    if kind == "positive":
        return _number(value, where, key, positive=True)
    if kind == "nonneg":
        v = _number(value, where, key)
        if v < 0:
            raise _err(where, key, "a number >= 0")
        return v
    if kind == "point":
        if not isinstance(value, list) or len(value) != 2:
            raise _err(where, key, "[x, y] in screen units")
        return tuple(_number(v, where, key) for v in value)
    if kind == "rect":
        if not isinstance(value, list) or len(value) != 4:
            raise _err(where, key, "[x0, y0, x1, y1] in screen units")
        x0, y0, x1, y1 = (_number(v, where, key) for v in value)
        if not (x0 < x1 and y0 < y1):
            raise _err(where, key, "[x0, y0, x1, y1] with x0 < x1 and y0 < y1")
        return (x0, y0, x1, y1)
    if kind == "levels":
        names = design.factor_names
        if not isinstance(value, dict) or set(value) != set(names):
            raise _err(where, key, f"a table with exactly the keys {names}")
        out = {}
        for n in names:
            level = _level(value[n], where, f"{key}.{n}")
            if level not in design.allowed_levels(n):
                raise _err(where, f"{key}.{n}", f"one of {list(design.allowed_levels(n))}")
            out[n] = level
        return out
    raise AssertionError(kind)


def _parse_analysis(raw: Any, where: str, design: Design) -> Analysis:
    raw = {} if raw is None else raw
    if not isinstance(raw, dict):
        raise _err(where, "analysis", "a table")
    allowed = {"alpha", "p_adjust", "aggregate", "method_factor", "delay_factor", "homogeneity",
               "model", "random", "random_slopes", "ddf", "scores_from"}
    _check_keys(raw, allowed, where, "analysis.")
    alpha = _number(raw.get("alpha", 0.05), where, "analysis.alpha")
    if not 0 < alpha < 1:
        raise _err(where, "analysis.alpha", "a number between 0 and 1")
    default = Analysis()
    p_adjust = check_option("analysis.p_adjust", raw.get("p_adjust", default.p_adjust),
                            P_ADJUST, where=where)
    aggregate = check_option("analysis.aggregate", raw.get("aggregate", default.aggregate),
                             AGGREGATES, where=where)
    homogeneity = check_option("analysis.homogeneity",
                               raw.get("homogeneity", default.homogeneity), HOMOGENEITY_TESTS,
                               where=where)
    names = design.factor_names
    method = raw.get("method_factor")
    if method is None:
        with_ref = [f.name for f in design.factors if f.reference is not None]
        method = with_ref[0] if len(with_ref) == 1 else None
    elif method not in names:
        raise _err(where, "analysis.method_factor", f"one of the factors {names}")
    delay = raw.get("delay_factor")
    if delay is None:
        others = [n for n in names if n != method]
        delay = others[0] if method is not None and len(others) == 1 else None
    elif delay not in names or delay == method:
        raise _err(where, "analysis.delay_factor", f"a factor of {names} other than the method")
    if method is not None and design.factor(method).reference is None:
        raise _err(where, "analysis.method_factor", f"a factor with a 'reference' level ({method})")
    choices = {"model": ("rm_anova", "lmm", "both"), "random": ("intercept", "rm_anova"),
               "ddf": ("satterthwaite", "kenward-roger"), "scores_from": ("rm_anova", "lmm")}
    picked = {}
    for key, allowed_values in choices.items():
        value = raw.get(key, allowed_values[0])
        if value not in allowed_values:
            raise _err(where, f"analysis.{key}", f"one of {list(allowed_values)}")
        picked[key] = value
    slopes = raw.get("random_slopes", [])
    if not isinstance(slopes, list) or any(x not in names for x in slopes):
        raise _err(where, "analysis.random_slopes", f"a list of factors of {names}")
    if slopes and picked["random"] != "intercept":
        raise _err(where, "analysis.random_slopes", "empty with random = 'rm_anova' (the slope "
                   "would duplicate (1 | subject:factor))")
    if picked["scores_from"] == "lmm" and picked["model"] == "rm_anova":
        raise _err(where, "analysis.scores_from", "'rm_anova' when model = 'rm_anova' (no "
                   "mixed model is fitted)")
    return Analysis(alpha, p_adjust, aggregate, method, delay, homogeneity,
                    model=picked["model"], random=picked["random"],
                    random_slopes=tuple(slopes), ddf=picked["ddf"],
                    scores_from=picked["scores_from"])


def parse_protocol(text: str, where: str = "<protocol>", base: Path | None = None) -> Protocol:
    """Parse protocol TOML ``text``; ``where`` names it in errors, ``base`` resolves paths."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        first = (str(exc).strip().splitlines() or ["?"])[0][:EXCERPT_CHARS]
        raise UsageError(f"{where}: not valid TOML: {first}") from None
    allowed = {"name", "description", "design", "route", "validity", "metrics", "analysis",
               "simulator", "compute", "logs"}
    _check_keys(raw, allowed, where, "")
    name = _string(raw.get("name", Path(where).stem), where, "name")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise _err(where, "description", "a string")
    design = _parse_design(raw.get("design"), where)
    route = _parse_route(raw.get("route"), where, base or Path.cwd())
    simulator = raw.get("simulator", {})
    if not isinstance(simulator, dict):
        raise _err(where, "simulator", "a table")
    return Protocol(
        name=name,
        design=design,
        route=route,
        validity=_parse_validity(raw.get("validity"), where),
        metrics=_parse_metrics(raw.get("metrics"), where, design),
        analysis=_parse_analysis(raw.get("analysis"), where, design),
        simulator=simulator,
        description=description,
        logs=parse_logs(raw.get("logs"), where, base or Path.cwd()),
        path=None,
        source_text=text,
        compute=parse_compute(raw.get("compute"), where),
    )


def load_protocol(path: str | Path) -> Protocol:
    """Read and validate a protocol file.

    Raises :class:`~trialstats.errors.UsageError` with the file and key for any problem.

    >>> from trialstats.protocol import load_protocol, bundled_protocol_path
    >>> p = load_protocol(bundled_protocol_path())
    >>> p.design.factor_names
    ['method', 'delay_ms']
    """
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"{path}: no such protocol file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read protocol: {exc}") from None
    proto = parse_protocol(text, str(path), path.parent)
    return Protocol(**{**proto.__dict__, "path": path.resolve()})


def copy_route_files(protocol: Protocol, folder: str | Path) -> list[Path]:
    """Copy the route's files (map, centreline CSV) that lie in or below the protocol's folder
    into ``folder`` at the same relative path, so a folder written with a copy of the protocol
    (simulated or synthetic logs) can be analyzed on its own. Returns the copies.

    A file elsewhere (``"../maps/town.xodr"``) is not copied: the copied protocol then names a
    file that a later run reports as missing.
    """
    if protocol.path is None:
        return []
    base = protocol.path.parent.resolve()
    copies = []
    for src in protocol.route.input_files:
        try:
            rel = src.resolve().relative_to(base)
        except ValueError:
            continue
        dst = Path(folder) / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(src.read_bytes())
        copies.append(dst)
    return copies


def bundled_protocol_path() -> Path:
    """The study's protocol shipped inside the package (a copy of ``protocols/eptgc.toml``)."""
    return Path(__file__).parent / "data" / "eptgc.toml"
