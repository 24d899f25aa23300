"""Normalized scores of the study (paper Eq. 9-10, Table V), with a significance gate.

For a method c and a delay d, with r_c, r_d and r_0 the raw-scale means of c at d, of the
reference method at d, and of the baseline (zero-delay) condition:

* ``P = |r_c - r_d| / |r_d - r_0|`` (Eq. 9): the share of the delay's degradation undone;
* ``signed = (r_d - r_c) / (r_d - r_0)``: the same with its sign, negative when c made it worse;
* ``gate`` = the metric's weight when c differs significantly from the reference at d (after
  adjustment) AND in the better direction, else 0. Eq. 9's absolute value would otherwise let a
  significantly *worse* method score as if it had improved (Eq. 9 of Zhang et al., "A Delay
  Compensation Framework Based on Eye-Movement for Teleoperated Ground Vehicles", Section IV,
  takes ``|r_c - r_d|`` and so cannot tell better from worse);
* ``P_overall = sum over metrics of gate * P`` (Eq. 10).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from trialstats.protocol import MetricSpec


def score(r_c: Any, r_d: Any, r_0: Any) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 9 and its signed version: (P, signed); NaN where r_d == r_0.

    >>> P, signed = score(r_c=12.0, r_d=20.0, r_0=10.0)
    >>> float(P), float(signed)
    (0.8, 0.8)
    >>> P, signed = score(r_c=24.0, r_d=20.0, r_0=10.0)   # worse than the reference
    >>> float(P), float(signed)
    (0.4, -0.4)
    """
    r_c, r_d, r_0 = (np.asarray(x, dtype=float) for x in (r_c, r_d, r_0))
    span = r_d - r_0
    with np.errstate(divide="ignore", invalid="ignore"):
        P = np.where(span != 0, np.abs(r_c - r_d) / np.abs(span), np.nan)
        signed = np.where(span != 0, (r_d - r_c) / span, np.nan)
    return P, signed


def overall(P: Mapping[str, Any], gate: Mapping[str, Any]) -> np.ndarray:
    """Eq. 10: sum of gate * P over the metrics; a gated-out metric adds 0 even if P is NaN.

    >>> float(overall({"D2C": 0.82, "TCT": 0.98, "SE": 0.0}, {"D2C": 1/3, "TCT": 1/3, "SE": 0}))
    0.6
    """
    total: Any = 0.0
    for m in P:
        g = np.asarray(gate[m], dtype=float)
        total = total + np.where(g == 0, 0.0, g * np.asarray(P[m], dtype=float))
    return np.asarray(total, dtype=float)


def normalized_scores(
    cell_means: pd.DataFrame,
    baseline_means: Mapping[str, float],
    comparisons: pd.DataFrame,
    *,
    method: str,
    delay: str,
    reference: Any,
    metrics: Mapping[str, MetricSpec],
) -> pd.DataFrame:
    """Scores of every non-reference method level at every delay level.

    ``cell_means``: columns metric, ``method``, ``delay``, mean (raw scale, over the subjects'
    cell means). ``baseline_means``: metric -> r_0. ``comparisons``: columns metric, ``method``,
    ``delay``, ``mean_diff`` (method minus reference, on the analyzed scale) and
    ``significant`` (after adjustment). Returns columns ``method``, ``delay``, then per metric
    ``P_<m>``, ``gate_<m>``, ``signed_<m>``, and ``P_overall``.

    >>> from trialstats.protocol import MetricSpec
    >>> means = pd.DataFrame({"metric": "TCT", "m": ["DC", "E"], "d": 400, "mean": [80.0, 62.0]})
    >>> comp = pd.DataFrame({"metric": ["TCT"], "m": ["E"], "d": [400], "mean_diff": [-18.0],
    ...                      "significant": [True]})
    >>> out = normalized_scores(means, {"TCT": 60.0}, comp, method="m", delay="d",
    ...                         reference="DC", metrics={"TCT": MetricSpec("TCT", weight=1.0)})
    >>> out.round(2).to_dict("records")
    [{'m': 'E', 'd': 400, 'P_TCT': 0.9, 'gate_TCT': 1.0, 'signed_TCT': 0.9, 'P_overall': 0.9}]
    """
    means = cell_means.set_index(["metric", method, delay])["mean"]
    comp = comparisons.set_index(["metric", method, delay])
    levels_m = list(dict.fromkeys(cell_means[method]))
    levels_d = list(dict.fromkeys(cell_means[delay]))
    rows = []
    for c in levels_m:
        if c == reference:
            continue
        for d in levels_d:
            row: dict[str, Any] = {method: c, delay: d}
            P_all, gates = {}, {}
            for m, spec in metrics.items():
                P, signed = score(means.get((m, c, d), np.nan), means.get((m, reference, d),
                                  np.nan), baseline_means.get(m, np.nan))
                key = (m, c, d)
                significant = bool(comp.loc[key, "significant"]) if key in comp.index else False
                diff = float(comp.loc[key, "mean_diff"]) if key in comp.index else np.nan
                better = diff < 0 if spec.direction == "lower" else diff > 0
                gate = spec.weight if significant and better else 0.0
                row.update({f"P_{m}": float(P), f"gate_{m}": float(gate),
                            f"signed_{m}": float(signed)})
                P_all[m], gates[m] = P, gate
            row["P_overall"] = float(overall(P_all, gates))
            rows.append(row)
    cols = [method, delay, *(f"{k}_{m}" for m in metrics for k in ("P", "gate", "signed")),
            "P_overall"]
    return pd.DataFrame(rows, columns=cols)
