"""The validity filter (paper Section IV-B): which trials are excluded, and why.

A trial is excluded when the vehicle was off the road for ``max_offroad_s`` seconds or longer in
one go (``offroad``), rolled over (``rollover``, if the protocol counts it), averaged under
``min_avg_speed_kmh`` (``slow``), never reached the finish (``unfinished``) or has samples or
metrics no vehicle could produce (``implausible``, :mod:`trialstats.plausibility`: it needs the
samples, so it is decided when the logs are read). Several reasons are joined by ``;`` in that
order. A file that cannot be analyzed at all gets ``error``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from trialstats.options import EXCLUSION_REASONS
from trialstats.protocol import Validity

if TYPE_CHECKING:
    import pandas as pd

#: every reason a trial's metrics can give, in the order they are listed (``missing`` is the
#: metrics-CSV reader's)
REASONS = tuple(r for r in EXCLUSION_REASONS if r != "missing")


def _number(value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return math.nan
    return v


def _missing(value: Any) -> bool:
    # None, NaN or pandas' NA, without importing pandas (the table's workers do not need it)
    if value is None or type(value).__name__ == "NAType":
        return True
    return isinstance(value, float) and math.isnan(value)


def _flag(value: Any) -> bool:
    """A rollover flag as a bool; text from a CSV read as strings means what it says."""
    if _missing(value):
        return False
    if isinstance(value, str):  # bool("False") would be True
        return value.strip().lower() in ("true", "1", "1.0", "yes")
    return bool(value)


def exclusion_reasons(metrics: Mapping[str, Any], validity: Validity | None = None) -> list[str]:
    """The reasons to exclude a trial, from its metrics (keys as in :func:`trial_metrics`).

    Boundaries: off road for exactly ``max_offroad_s`` excludes; exactly ``min_avg_speed_kmh``
    does not.

    >>> exclusion_reasons({"TCT": 40.0, "avg_speed_kmh": 17.9, "max_offroad_s": 5.1,
    ...                    "rollover": False})
    ['offroad', 'slow']
    >>> exclusion_reasons({"TCT": float("nan"), "avg_speed_kmh": float("nan"),
    ...                    "max_offroad_s": 0.0, "rollover": True})
    ['rollover', 'unfinished']
    """
    validity = validity or Validity()
    reasons = []
    if _number(metrics.get("max_offroad_s")) >= validity.max_offroad_s:
        reasons.append("offroad")
    if validity.rollover and _flag(metrics.get("rollover")):
        reasons.append("rollover")
    finished = math.isfinite(_number(metrics.get("TCT")))
    if finished and _number(metrics.get("avg_speed_kmh")) < validity.min_avg_speed_kmh:
        reasons.append("slow")
    if not finished:
        reasons.append("unfinished")
    return reasons


def exclusion_message(metrics: Mapping[str, Any], reasons: list[str],
                      validity: Validity | None = None) -> str:
    """A short human-readable explanation of ``reasons`` (empty for a valid trial).

    >>> exclusion_message({"max_offroad_s": 6.25}, ["offroad"])
    'off the road for 6.25 s in one go (limit 5 s)'
    """
    validity = validity or Validity()
    parts = []
    for reason in reasons:
        if reason == "offroad":
            parts.append(f"off the road for {_number(metrics.get('max_offroad_s')):.3g} s in one "
                         f"go (limit {validity.max_offroad_s:g} s)")
        elif reason == "rollover":
            parts.append("the vehicle rolled over")
        elif reason == "slow":
            parts.append(f"average speed {_number(metrics.get('avg_speed_kmh')):.3g} km/h "
                         f"(minimum {validity.min_avg_speed_kmh:g} km/h)")
        elif reason == "unfinished":
            parts.append("never reached the finish (s did not reach the route length)")
    return "; ".join(parts)


def apply_validity(table: pd.DataFrame, validity: Validity | None = None) -> pd.DataFrame:
    """Recompute ``valid``, ``exclusion`` and ``message`` of a metrics table under ``validity``.

    Rows marked ``error`` stay as they are; an ``implausible`` row stays implausible (the
    samples that made it so are not in the table). Useful to try other thresholds on a table
    already written by ``trialstats metrics`` without reading the logs again.

    >>> import pandas as pd
    >>> t = pd.DataFrame({"TCT": [60.0, 70.0], "avg_speed_kmh": [37.0, 19.0],
    ...                   "max_offroad_s": [0.0, 0.0], "rollover": [False, False]})
    >>> apply_validity(t, Validity(min_avg_speed_kmh=20.0))["exclusion"].tolist()
    ['', 'slow']
    """
    import pandas as pd

    from trialstats.plausibility import REASON, implausible_part

    out = table.copy()
    valid, exclusion, message = [], [], []
    for row in out.to_dict("records"):
        if str(row.get("exclusion", "")).split(";")[0] == "error":
            valid.append(False)
            exclusion.append("error")
            message.append(row.get("message", ""))
            continue
        reasons = exclusion_reasons(row, validity)
        text = exclusion_message(row, reasons, validity)
        was = implausible_part(str(row.get("message") or "")) if REASON in str(
            row.get("exclusion") or "").split(";") else None
        if was is not None:
            reasons.append(REASON)
            text = "; ".join(p for p in (text, was) if p)
        valid.append(not reasons)
        exclusion.append(";".join(reasons))
        message.append(text)
    out["valid"] = pd.Series(valid, index=out.index, dtype=bool)
    out["exclusion"] = pd.Series(exclusion, index=out.index, dtype="str")
    out["message"] = pd.Series(message, index=out.index, dtype="str")
    return out
