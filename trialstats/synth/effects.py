"""The truth of a study from an effects file (SPEC.toml) or from a pilot metrics table.

Effects file (format in ``docs/power.md``; example ``protocols/eptgc_effects.toml``): one table
per metric, values on the metric's analysis scale::

    [metrics.TCT]
    grand_mean = 90.0                     # or: means = [[...], ...] over the factors' levels
    main.method = [4.0, 0.0, -4.0]
    interaction."method:delay_ms" = [[...], [...], [...]]
    subject_sd = 10.0                     # SD of the subjects' random intercepts
    residual_sd = 3.0                     # SD of subject x cell deviations
    trial_sd = 5.0                        # trial-to-trial SD, averaged over `repetitions`
    repetitions = 3
    ar1 = { factor = "delay_ms", rho = 0.5 }   # optional: autocorrelated residuals
    slopes = { factor = "delay_ms", sd = 0.01 } # optional: random slopes

A pilot (the output of ``trialstats metrics``) gives cell means and the covariance of its
subject x cell means after the protocol's transform: :func:`fit_pilot`.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trialstats.errors import InputError, UsageError
from trialstats.protocol import Protocol
from trialstats.synth.model import (
    WithinDesign,
    ar1_covariance,
    cell_means,
    compound_symmetry,
    random_slopes_covariance,
)
from trialstats.synth.tidy import MetricTruth

METRIC_KEYS = {"means", "grand_mean", "main", "interaction", "subject_sd", "residual_sd",
               "trial_sd", "repetitions", "ar1", "slopes"}


def _num(value: Any, where: str, key: str, lo: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise UsageError(f"{where}: key '{key}': expected a number")
    if lo is not None and value < lo:
        raise UsageError(f"{where}: key '{key}': expected a number >= {lo}")
    return float(value)


def _array(value: Any, shape: tuple[int, ...], where: str, key: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != shape or not np.all(np.isfinite(arr)):
        dims = " x ".join(str(k) for k in shape)
        raise UsageError(f"{where}: key '{key}': expected {dims} numbers (nested lists in "
                         "factor order)")
    return arr


def parse_metric_effects(raw: dict[str, Any], design: WithinDesign, where: str,
                         prefix: str) -> MetricTruth:
    """One ``[metrics.<name>]`` table -> :class:`MetricTruth` (see the module docstring)."""
    for key in raw:
        if key not in METRIC_KEYS:
            raise UsageError(f"{where}: unknown key '{prefix}{key}' "
                             f"(known: {', '.join(sorted(METRIC_KEYS))})")
    if ("means" in raw) == ("grand_mean" in raw):
        raise UsageError(f"{where}: '{prefix[:-1]}' needs exactly one of 'means' or 'grand_mean'")
    if "means" in raw:
        if "main" in raw or "interaction" in raw:
            raise UsageError(f"{where}: '{prefix}means' excludes 'main' and 'interaction'")
        mu = _array(raw["means"], design.shape, where, f"{prefix}means")
    else:
        main = raw.get("main", {})
        inter = raw.get("interaction", {})
        if not isinstance(main, dict) or not isinstance(inter, dict):
            raise UsageError(f"{where}: keys '{prefix}main' and '{prefix}interaction' must be "
                             "tables")
        main_arr = {}
        for name, dev in main.items():
            if name not in design.names:
                raise UsageError(f"{where}: key '{prefix}main.{name}': expected a factor of "
                                 f"{list(design.names)}")
            k = design.shape[design.names.index(name)]
            main_arr[name] = _array(dev, (k,), where, f"{prefix}main.{name}")
        inter_arr = {}
        for source, arr in inter.items():
            parts = source.split(":")
            if len(parts) < 2 or any(p not in design.names for p in parts):
                raise UsageError(f"{where}: key '{prefix}interaction.{source}': expected an "
                                 "interaction of the factors such as 'A:B'")
            shape = tuple(design.shape[design.names.index(p)] for p in parts)
            inter_arr[source] = _array(arr, shape, where, f"{prefix}interaction.{source}")
        mu = cell_means(design, _num(raw["grand_mean"], where, f"{prefix}grand_mean"),
                        main_arr, inter_arr)
    for key in ("subject_sd", "residual_sd"):
        if key not in raw:
            raise UsageError(f"{where}: missing required key '{prefix}{key}'")
    subject_sd = _num(raw["subject_sd"], where, f"{prefix}subject_sd", 0.0)
    residual_sd = _num(raw["residual_sd"], where, f"{prefix}residual_sd", 0.0)
    trial_sd = _num(raw.get("trial_sd", 0.0), where, f"{prefix}trial_sd", 0.0)
    reps = raw.get("repetitions", 1)
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise UsageError(f"{where}: key '{prefix}repetitions': expected an integer >= 1")
    # subject x cell means average `reps` trials: their residual variance shrinks accordingly
    resid = math.sqrt(residual_sd**2 + trial_sd**2 / reps)
    if resid == 0:
        raise UsageError(f"{where}: '{prefix}residual_sd' and '{prefix}trial_sd' are both 0")
    if "ar1" in raw:
        ar = raw["ar1"]
        if not isinstance(ar, dict) or set(ar) - {"factor", "rho"} or "rho" not in ar:
            raise UsageError(f"{where}: key '{prefix}ar1': expected {{ factor = ..., rho = ... }}")
        factor = ar.get("factor")
        if factor is not None and factor not in design.names:
            raise UsageError(f"{where}: key '{prefix}ar1.factor': expected one of "
                             f"{list(design.names)}")
        rho = _num(ar["rho"], where, f"{prefix}ar1.rho", -0.99)
        if rho > 0.99:
            raise UsageError(f"{where}: key '{prefix}ar1.rho': expected a number in [-0.99, 0.99]")
        cov = ar1_covariance(design, resid, rho, factor, subject_sd)
    else:
        cov = compound_symmetry(design.n_cells, subject_sd, resid)
    if "slopes" in raw:
        sl = raw["slopes"]
        if not isinstance(sl, dict) or set(sl) != {"factor", "sd"} or sl["factor"] not in \
                design.names:
            raise UsageError(f"{where}: key '{prefix}slopes': expected {{ factor = <one of "
                             f"{list(design.names)}>, sd = ... }}")
        cov = cov + random_slopes_covariance(design, sl["factor"],
                                             _num(sl["sd"], where, f"{prefix}slopes.sd", 0.0))
    return MetricTruth(mu, cov)


def load_effects(path: str | Path, protocol: Protocol) -> dict[str, MetricTruth]:
    """Read an effects file for ``protocol``'s design: metric name -> :class:`MetricTruth`.

    >>> from trialstats.protocol import load_protocol, bundled_protocol_path
    >>> p = load_protocol(bundled_protocol_path())
    >>> spec = Path(__file__).parents[2] / "protocols" / "eptgc_effects.toml"
    >>> sorted(load_effects(spec, p)) if spec.exists() else ['D2C', 'SE', 'TCT']
    ['D2C', 'SE', 'TCT']
    """
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise UsageError(f"{where}: no such effects file")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{where}: cannot read effects file: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{where}: not valid TOML: {exc}") from None
    for key in raw:
        if key not in ("metrics", "description"):
            raise UsageError(f"{where}: unknown key '{key}' (known: description, metrics)")
    metrics = raw.get("metrics")
    if not isinstance(metrics, dict) or not metrics:
        raise UsageError(f"{where}: missing required table [metrics.<name>]")
    design = WithinDesign.from_protocol(protocol)
    out = {}
    for name, table in metrics.items():
        if not isinstance(table, dict):
            raise UsageError(f"{where}: key 'metrics.{name}': expected a table")
        out[name] = parse_metric_effects(table, design, where, f"metrics.{name}.")
    return out


def _match_levels(values: pd.Series, levels: tuple) -> pd.Series:
    """Map a column read from CSV onto the protocol's levels (NaN where none matches).

    The sidecar reader's :func:`trialstats.logs.match_level` decides, so a pilot table matches
    levels exactly as ``trialstats metrics`` did (``"200"``, ``200`` and ``200.0`` are the level
    ``200``; ``1.0`` is the level ``1.0``).
    """
    from trialstats.logs import match_level

    lookup = {v: match_level(v.item() if isinstance(v, np.generic) else v, levels)
              for v in pd.unique(values.dropna())}
    return values.map(lookup)


def subject_cell_means(table: pd.DataFrame, protocol: Protocol, metric: str,
                       where: str = "<pilot>") -> tuple[pd.DataFrame, str]:
    """Valid factorial trials of ``metric`` averaged per subject x cell (protocol aggregate),
    complete subjects only, transformed as the protocol says: (subjects x cells frame, transform).

    Aggregation and listwise deletion are those of the analysis
    (:func:`trialstats.stats.aggregate_cells`), and so is the transform decision
    (:func:`trialstats.stats.choose_transform`; ``auto``: log when the protocol's homogeneity
    test rejects equal variances across cells at its alpha, as the study did for D2C), so power
    is planned on the scale the study will be analysed on.
    """
    from trialstats.stats.aggregate import aggregate_cells
    from trialstats.stats.assumptions import apply_transform, choose_transform

    design = protocol.design
    wd = WithinDesign.from_protocol(protocol)
    need = [design.subject, *wd.names, metric, "valid"]
    missing = [c for c in need if c not in table.columns]
    if missing:
        raise InputError(f"{where}: missing column(s) {missing}; expected the output of "
                         "'trialstats metrics'")
    df = table.loc[:, need].copy()
    valid = df["valid"].astype(str).str.strip().str.lower().isin(["true", "1"])
    df = df[valid]
    for name, levels in zip(wd.names, wd.levels, strict=True):
        df[name] = _match_levels(df[name], levels)
    df = df.dropna(subset=[design.subject, *wd.names])  # the baseline, non-factorial trials
    df[metric] = pd.to_numeric(df[metric], errors="coerce")
    agg = aggregate_cells(df, dv=metric, subject=design.subject, within=wd.names,
                          aggregate=protocol.analysis.aggregate,
                          levels=dict(zip(wd.names, map(list, wd.levels), strict=True)),
                          what=where)
    decision = choose_transform(agg.Y, protocol.metric(metric).transform,
                                protocol.analysis.alpha, metric, df[metric].to_numpy(), where,
                                homogeneity=protocol.analysis.homogeneity)
    transform = decision["chosen"]
    columns = (pd.MultiIndex.from_tuples(agg.cells) if len(wd.names) > 1
               else [c[0] for c in agg.cells])
    wide = pd.DataFrame(apply_transform(agg.Y, transform).reshape(len(agg.subjects), -1),
                        index=agg.subjects, columns=columns)
    return wide, transform


def fit_pilot(data: pd.DataFrame, *, protocol: Protocol, metrics: list[str] | None = None,
              where: str = "<pilot>") -> tuple[dict[str, MetricTruth], dict[str, dict]]:
    """Cell means and subject x cell covariance of a pilot, per metric (parametric bootstrap).

    Returns ``(truths, info)``; ``info[metric]`` has ``participants`` (complete subjects used),
    ``removed`` (the others: a cell without a valid trial) and ``transform``. With fewer
    subjects than cells the covariance is singular; the generator handles that
    (eigen-decomposition), but the simulated studies then vary only in the directions the
    pilot saw: a small pilot gives a rough curve.
    """
    wd = WithinDesign.from_protocol(protocol)
    truths, info = {}, {}
    for metric in metrics or [m for m in protocol.metrics if m in data.columns]:
        wide, transform = subject_cell_means(data, protocol, metric, where)
        y = wide.to_numpy(dtype=float)
        truths[metric] = MetricTruth(y.mean(axis=0).reshape(wd.shape),
                                     np.cov(y, rowvar=False, ddof=1))
        everyone = sorted(map(str, data[protocol.design.subject].dropna().unique()))
        removed = [p for p in everyone if p not in set(map(str, wide.index))]
        info[metric] = {"participants": len(wide), "transform": transform, "removed": removed}
    if not truths:
        raise InputError(f"{where}: none of the metrics {list(protocol.metrics)} is a column")
    return truths, info
