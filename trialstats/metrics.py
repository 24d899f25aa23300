"""Per-trial metrics as pure functions on arrays (paper Section IV-C), and ``trial_metrics``.

All functions take the samples of one trial: ``t`` (s), ``x``, ``y`` (m), ``steer`` (deg) and the
projection ``s``, ``e`` (m) of the path onto the route (``Route.project_path``).
Between samples every signal is taken as linear in time, so a metric does not depend on the
sampling rate beyond that interpolation, and irregular sampling does not bias it.

The *finish* is the moment the trial crosses the finish line: on a closed loop where ``s`` first
reaches the route length ``L``, interpolated between the two samples around it; on an open route
where the path crosses the normal to the route at ``s = L`` (:func:`route_finish_time`). A trial
that never gets there is unfinished: its D2C, TCT, SE and average speed are NaN (so is a trial
whose first sample is already past the finish).

The study's metrics are also registered measures (:mod:`trialstats.measures`), with the other
driving-performance measures a protocol's ``[metrics]`` can name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from trialstats.measures.core import episodes_beyond
from trialstats.protocol import Protocol, Validity
from trialstats.route import Route
from trialstats.validity import exclusion_message, exclusion_reasons

if TYPE_CHECKING:
    import pandas as pd

METRIC_COLUMNS = ("D2C", "TCT", "SE", "avg_speed_kmh", "max_offroad_s", "rollover")


def finish_time(t: np.ndarray, s: np.ndarray, length: float) -> float:
    """Time at which ``s`` first reaches ``length`` (linear between samples), or NaN.

    NaN too when the first sample is already at or past ``length``: nothing was driven.

    >>> finish_time(np.array([0.0, 1.0, 2.0]), np.array([0.0, 4.0, 12.0]), 8.0)
    1.5
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(s, dtype=float)
    reached = np.flatnonzero(s >= length)
    if reached.size == 0:
        return float("nan")
    k = int(reached[0])
    if k == 0:
        return float("nan")
    frac = (length - s[k - 1]) / (s[k] - s[k - 1])
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def cut_at(t: np.ndarray, t_end: float, *values: np.ndarray) -> tuple[np.ndarray, ...]:
    """The samples with ``t < t_end`` plus one interpolated at ``t_end``: ``(t, *values)``.

    With ``t_end`` NaN (an unfinished trial) or past the last sample, the arrays are returned
    whole.

    >>> cut_at(np.array([0.0, 1.0, 2.0]), 1.5, np.array([0.0, 10.0, 30.0]))
    (array([0. , 1. , 1.5]), array([ 0., 10., 20.]))
    """
    t = np.asarray(t, dtype=float)
    if not np.isfinite(t_end) or t_end >= t[-1]:
        return (t, *(np.asarray(v, dtype=float) for v in values))
    k = int(np.searchsorted(t, t_end, side="left"))  # t[k-1] < t_end <= t[k]
    out_t = np.append(t[:k], t_end)
    return (out_t, *(np.append(np.asarray(v, float)[:k], np.interp(t_end, t, v))
                     for v in values))


def abs_trapezoid(y: np.ndarray, x: np.ndarray) -> float:
    """Integral of ``|y| dx`` for ``y`` linear between samples, exact where ``y`` changes sign.

    A plain trapezoid of ``|y|`` overestimates an interval where ``y`` crosses zero; there the
    interval is split at the crossing, giving ``dx * (a^2 + b^2) / (2 (|a| + |b|))``.

    >>> float(abs_trapezoid(np.array([1.0, -1.0]), np.array([0.0, 2.0])))
    1.0
    """
    y = np.asarray(y, dtype=float)
    dx = np.diff(np.asarray(x, dtype=float))
    ay = np.abs(y)
    total = float(np.dot(dx, ay[:-1] + ay[1:])) * 0.5
    # correct the few intervals where y changes sign (cheaper than a split everywhere)
    k = np.flatnonzero(y[:-1] * y[1:] < 0)
    if k.size:
        a, b = ay[k], ay[k + 1]
        total -= float(np.sum(0.5 * dx[k] * ((a + b) - (a * a + b * b) / (a + b))))
    return total


def d2c(t: np.ndarray, s: np.ndarray, e: np.ndarray, length: float) -> float:
    """Deviation to centreline: ``integral |e| ds`` from the first sample to the finish (m^2).

    ``s`` is the arc length of the projected samples, so the area is measured along the
    centreline; a stretch driven backwards (``ds < 0``) counts negatively, as in any integral
    over ``s``. NaN for an unfinished trial.

    >>> L = 100.0
    >>> t = np.linspace(0, 10, 11); s = np.linspace(0, L, 11); e = np.full(11, 0.5)
    >>> d2c(t, s, e, L)
    50.0
    """
    t_end = finish_time(t, s, length)
    if not np.isfinite(t_end):
        return float("nan")
    _, s_c, e_c = cut_at(t, t_end, s, e)
    s_c = s_c.copy()  # cut_at may return the caller's array
    s_c[-1] = length  # exactly, not up to rounding of the interpolation
    return abs_trapezoid(e_c, s_c)


def tct(t: np.ndarray, s: np.ndarray, length: float) -> float:
    """Task completion time: from the first sample to the finish (s); NaN if unfinished.

    >>> tct(np.array([10.0, 11.0, 12.0]), np.array([0.0, 6.0, 10.0]), 8.0)
    1.5
    """
    return finish_time(t, s, length) - float(np.asarray(t)[0])


def steering_effort(t: np.ndarray, steer: np.ndarray, t_end: float) -> float:
    """SE: the time-weighted mean of ``|steer|`` from the first sample to ``t_end`` (deg).

    Trapezoids in time (split where the steering angle changes sign), so a stretch sampled
    densely weighs no more than its duration. NaN when ``t_end`` is NaN (unfinished).

    >>> steering_effort(np.array([0.0, 1.0, 3.0]), np.array([10.0, 10.0, 10.0]), 3.0)
    10.0
    """
    if not np.isfinite(t_end):
        return float("nan")
    t_c, steer_c = cut_at(t, t_end, steer)
    duration = t_c[-1] - t_c[0]
    if duration <= 0:
        return float("nan")
    return float(abs_trapezoid(steer_c, t_c) / duration)


def path_length(x: np.ndarray, y: np.ndarray) -> float:
    """Length of the polyline through the samples (m).

    >>> path_length(np.array([0.0, 3.0, 3.0]), np.array([0.0, 0.0, 4.0]))
    7.0
    """
    return float(np.sum(np.hypot(np.diff(x), np.diff(y))))


def avg_speed_kmh(t: np.ndarray, x: np.ndarray, y: np.ndarray, t_end: float) -> float:
    """Path length driven from the first sample to ``t_end``, divided by that time, in km/h.

    >>> avg_speed_kmh(np.array([0.0, 10.0]), np.array([0.0, 50.0]), np.array([0.0, 0.0]), 10.0)
    18.0
    """
    if not np.isfinite(t_end):
        return float("nan")
    t_c, x_c, y_c = cut_at(t, t_end, x, y)
    duration = t_c[-1] - t_c[0]
    if duration <= 0:
        return float("nan")
    return float(path_length(x_c, y_c) / duration * 3.6)


def max_offroad_s(t: np.ndarray, e: np.ndarray, width_m: float,
                  t_end: float = float("nan")) -> float:
    """Longest continuous time with ``|e| > width_m / 2`` up to ``t_end`` (whole log if NaN).

    Each episode starts and ends where ``|e|`` crosses the road edge, interpolated between
    samples, so the result does not step with the sampling interval. 0.0 if never off road.

    >>> t = np.array([0.0, 1.0, 2.0, 3.0, 4.0]); e = np.array([2.5, 4.5, 4.5, 2.5, 0.0])
    >>> max_offroad_s(t, e, 7.0)
    2.0
    """
    t_c, e_c = cut_at(t, t_end, e)
    start, end = episodes_beyond(t_c, e_c, width_m / 2.0)
    return float(np.max(end - start)) if start.size else 0.0


def rolled_over(rollover: np.ndarray | None = None, roll: np.ndarray | None = None,
                roll_limit_deg: float | None = None) -> bool:
    """True if any ``rollover`` flag is 1, or any ``|roll|`` exceeds ``roll_limit_deg``.

    Missing values count as no rollover; without either column the answer is False.

    >>> rolled_over(np.array([0, 0, 1])), rolled_over(roll=np.array([5.0, 61.0]),
    ...                                               roll_limit_deg=60.0)
    (True, True)
    """
    if rollover is not None and bool(np.any(np.asarray(rollover) == 1)):
        return True
    if roll is not None and roll_limit_deg is not None:
        return bool(np.any(np.abs(np.asarray(roll, dtype=float)) > roll_limit_deg))
    return False


def trial_metrics(log: pd.DataFrame, route: Route,
                  protocol_or_validity: Protocol | Validity | None = None) -> dict[str, Any]:
    """All metrics of one validated trial log (see :func:`trialstats.logs.read_log`).

    Returns ``D2C``, ``TCT``, ``SE``, ``avg_speed_kmh`` (NaN if unfinished), ``max_offroad_s``
    and ``rollover`` (all up to the finish, or over the whole log if unfinished), plus
    ``valid``, ``exclusion`` (reasons joined by ``;``, empty if valid) and ``message``
    from the validity rules (the protocol's ``[validity]``; the defaults if None).

    >>> import pandas as pd
    >>> from trialstats.protocol import load_protocol, bundled_protocol_path
    >>> proto = load_protocol(bundled_protocol_path())
    >>> route = Route.from_protocol(proto)
    >>> s = np.linspace(0.0, route.length, 2001)
    >>> xy = route.point_at(s)
    >>> log = pd.DataFrame({"t": s / 10.0, "x": xy[:, 0], "y": xy[:, 1], "steer": 0.0})
    >>> m = trial_metrics(log, route, proto)
    >>> round(m["TCT"], 3), round(m["avg_speed_kmh"], 1), m["valid"]
    (62.264, 36.0, True)
    """
    validity = (protocol_or_validity.validity if isinstance(protocol_or_validity, Protocol)
                else protocol_or_validity or Validity())
    t = log["t"].to_numpy(dtype=float)
    x = log["x"].to_numpy(dtype=float)
    y = log["y"].to_numpy(dtype=float)
    s, e = route.project_path(x, y)
    return metrics_from_projection(t, x, y, s, e, log["steer"].to_numpy(dtype=float), route,
                                   validity,
                                   rollover=_column(log, "rollover"), roll=_column(log, "roll"))


def _column(log: pd.DataFrame, name: str) -> np.ndarray | None:
    return log[name].to_numpy(dtype=float) if name in log.columns else None


@dataclass(frozen=True)
class CutTrial:
    """A trial's arrays up to the finish (the whole log if unfinished), ``s[-1] = L`` exactly
    at a finish; ``rollover`` and ``roll`` hold the samples before the finish."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    s: np.ndarray
    e: np.ndarray
    steer: np.ndarray
    finished: bool
    rollover: np.ndarray | None = None
    roll: np.ndarray | None = None


def route_finish_time(t: np.ndarray, x: np.ndarray, y: np.ndarray, s: np.ndarray,
                      route: Route) -> float:
    """When the trial crosses the route's finish line, or NaN (see :func:`finish_time`).

    On a closed loop, :func:`finish_time` of the unwrapped ``s``. On an open route the finish
    line is the normal to the route at ``s = L`` (through its end point, across the exact final
    heading): the crossing is where the chord between the two samples around ``s = L`` meets
    that line, so it does not depend on how the samples before it project onto a curve.

    >>> from trialstats.protocol import RouteSpec
    >>> route = Route.from_spec(RouteSpec(4.0, segments=({"straight": 10.0},)))
    >>> x = np.array([0.0, 8.0, 12.0]); y = np.array([0.0, 1.0, 1.5])
    >>> route_finish_time(np.array([0.0, 1.0, 2.0]), x, y, x, route)
    1.5
    """
    length = route.length
    if route.closed:
        return finish_time(t, s, length)
    reached = np.flatnonzero(np.asarray(s) >= length)
    if reached.size == 0 or reached[0] == 0:
        return float("nan")
    k = int(reached[0])
    fx, fy = route.xy[-1]
    ux, uy = math.cos(route.finish_heading), math.sin(route.finish_heading)
    along0 = (x[k - 1] - fx) * ux + (y[k - 1] - fy) * uy
    along1 = (x[k] - fx) * ux + (y[k] - fy) * uy
    if along0 < 0 <= along1:
        frac = -along0 / (along1 - along0)
    else:  # the chord does not cross the line forwards (a sample far off the road): by s
        frac = (length - s[k - 1]) / (s[k] - s[k - 1])
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def cut_trial(t: np.ndarray, x: np.ndarray, y: np.ndarray, s: np.ndarray, e: np.ndarray,
              steer: np.ndarray, route: Route, rollover: np.ndarray | None = None,
              roll: np.ndarray | None = None) -> CutTrial:
    """Every series of a trial cut once at the finish (:func:`route_finish_time`)."""
    t_end = route_finish_time(t, x, y, s, route)
    finished = bool(np.isfinite(t_end))
    if finished:
        n_in = int(np.searchsorted(t, t_end, side="right"))
        rollover = None if rollover is None else rollover[:n_in]
        roll = None if roll is None else roll[:n_in]
        t, x, y, s, e, steer = cut_at(t, t_end, x, y, s, e, steer)
        s = s.copy()  # cut_at may return the caller's array
        s[-1] = route.length
    return CutTrial(t, x, y, s, e, steer, finished, rollover, roll)


def metrics_from_projection(t: np.ndarray, x: np.ndarray, y: np.ndarray, s: np.ndarray,
                            e: np.ndarray, steer: np.ndarray, route: Route, validity: Validity,
                            rollover: np.ndarray | None = None,
                            roll: np.ndarray | None = None) -> dict[str, Any]:
    """:func:`trial_metrics` on arrays, with the projection ``(s, e)`` already computed."""
    return base_metrics(cut_trial(t, x, y, s, e, steer, route, rollover, roll), route, validity)


def base_metrics(cut: CutTrial, route: Route, validity: Validity) -> dict[str, Any]:
    """The study's metrics and the validity of a trial cut at its finish (:func:`cut_trial`)."""
    t, x, y, s, e, steer, finished = cut.t, cut.x, cut.y, cut.s, cut.e, cut.steer, cut.finished
    duration = float(t[-1] - t[0])
    nan = float("nan")
    result: dict[str, Any] = {
        "D2C": abs_trapezoid(e, s) if finished else nan,
        "TCT": duration if finished else nan,
        "SE": abs_trapezoid(steer, t) / duration if finished and duration > 0 else nan,
        "avg_speed_kmh": (path_length(x, y) / duration * 3.6 if finished and duration > 0
                          else nan),
        "max_offroad_s": max_offroad_s(t, e, route.width_m),
        "rollover": rolled_over(cut.rollover, cut.roll, validity.rollover_roll_deg),
    }
    reasons = exclusion_reasons(result, validity)
    result["valid"] = not reasons
    result["exclusion"] = ";".join(reasons)
    result["message"] = exclusion_message(result, reasons, validity)
    return result
