"""Plausibility of a trial's samples: the validity filter's stage against logger glitches.

A log can be well-formed and still absurd: one sample at x = 9999 (a logger glitch), coordinates
in the wrong unit or scaled by 1e298, a path far away from the protocol's route. Its metrics
would be finite-looking nonsense (a D2C ten times too large, TCT near 0 s) or not finite at all.
A trial is ``implausible`` when a sample's implied speed (the straight-line distance from the
previous sample over the time between them) exceeds ``validity.max_speed_kmh``, when a sample
lies farther than ``validity.max_offset_m`` from the route's centreline, or when a metric of an
otherwise valid trial is not a finite number. The message names the first offending row.

These checks work on the trial's arrays and its projection onto the route, apart from the
metric functions (every measure gets the same guard).

>>> import numpy as np
>>> from trialstats.protocol import Validity
>>> t = np.array([0.0, 0.1, 0.2, 0.3]); x = np.array([0.0, 1.0, 9999.0, 3.0])
>>> first_implausible_sample(t, x, np.zeros(4), np.zeros(4), Validity())  # doctest: +ELLIPSIS
(2, 'a jump of 1e+04 m in 0.1 s (3.6e+05 km/h; validity.max_speed_kmh = 250)')
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from trialstats.protocol import Validity

REASON = "implausible"


def first_implausible_sample(t: np.ndarray, x: np.ndarray, y: np.ndarray, e: np.ndarray,
                             validity: Validity) -> tuple[int, str] | None:
    """The first sample (0-based index) whose implied speed or distance from the route is
    beyond the protocol's limits, and why; None when every sample is plausible.

    A non-finite speed or offset (overflowing coordinates) counts as beyond the limit.
    """
    t, x, y, e = (np.asarray(a, dtype=float) for a in (t, x, y, e))
    with np.errstate(all="ignore"):  # overflowing coordinates give inf: implausible
        step = np.hypot(np.diff(x), np.diff(y))
        dt = np.diff(t)
        kmh = step / dt * 3.6
        too_fast = ~(kmh <= validity.max_speed_kmh)  # NaN and inf too
        too_far = ~(np.abs(e) <= validity.max_offset_m)
    i_fast = int(np.argmax(too_fast)) + 1 if too_fast.any() else None
    i_far = int(np.argmax(too_far)) if too_far.any() else None
    if i_far is not None and (i_fast is None or i_far < i_fast):
        return i_far, (f"{_g(abs(e[i_far]))} m from the route (validity.max_offset_m = "
                       f"{validity.max_offset_m:g})")
    if i_fast is not None:
        k = i_fast - 1
        return i_fast, (f"a jump of {_g(step[k])} m in {_g(dt[k])} s ({_g(kmh[k])} km/h; "
                        f"validity.max_speed_kmh = {validity.max_speed_kmh:g})")
    return None


def non_finite_metric(metrics: Mapping[str, Any], names: Iterable[str]) -> str | None:
    """The first of ``names`` whose value in ``metrics`` is not a finite number, as a message
    (``"D2C = inf, expected a finite number"``); None if all are finite.

    >>> non_finite_metric({"D2C": float("inf"), "TCT": 60.0}, ["TCT", "D2C"])
    'D2C = inf, expected a finite number'
    """
    for name in names:
        value = metrics.get(name)
        try:
            v = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            v = math.nan
        if not math.isfinite(v):
            return f"{name} = {v:g}, expected a finite number"
    return None


def mark_implausible(row: dict[str, Any], why: str) -> None:
    """Exclude a trial's row as ``implausible`` (after any other reasons it has)."""
    reasons = [r for r in str(row.get("exclusion") or "").split(";") if r]
    message = str(row.get("message") or "")
    if REASON not in reasons:
        reasons.append(REASON)
    row["valid"] = False
    row["exclusion"] = ";".join(reasons)
    row["message"] = "; ".join(p for p in (message, f"{REASON}: {why}") if p)


def implausible_part(message: str) -> str | None:
    """The ``implausible: ...`` part of an exclusion message (it is always the last part)."""
    at = message.find(f"{REASON}: ")
    return message[at:] if at >= 0 else None


def check_trial(row: dict[str, Any], t: np.ndarray, x: np.ndarray, y: np.ndarray,
                e: np.ndarray, validity: Validity, metric_names: Iterable[str],
                where: Callable[[int], str]) -> None:
    """Mark ``row`` (a trial's metrics) implausible when its samples or metrics are;
    ``where(i)`` names sample ``i`` (``"line 42"`` of a CSV, ``"row 40"`` of a Parquet file)."""
    first = first_implausible_sample(t, x, y, e, validity)
    if first is not None:
        mark_implausible(row, f"{where(first[0])}: {first[1]}")
    elif row.get("valid"):
        # the metrics of a trial that is still valid must be numbers the statistics can use
        bad = non_finite_metric(row, metric_names)
        if bad is not None:
            mark_implausible(row, bad)


def _g(v: float) -> str:
    return f"{v:.3g}"
