"""The whole statistical analysis of a metrics table: :func:`run_analysis` -> AnalysisResult.

Per metric: aggregation per subject x cell (listwise complete), transform decision, RM-ANOVA,
assumption checks, pairwise simple effects and simple-effect F tests, descriptives; across
metrics: the normalized scores of Eq. 9-10. The baseline rows (e.g. DC at 0 ms) stay out of the
ANOVA; they give r_0 of the scores and a row of the descriptives.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from trialstats.errors import UsageError
from trialstats.options import AnalysisOptions
from trialstats.protocol import Factor, MetricSpec
from trialstats.stats.aggregate import (
    Aggregated,
    aggregate_cells,
    check_columns,
    describe_cell,
)
from trialstats.stats.anova import STATISTICS, anova_frame
from trialstats.stats.assumptions import (
    apply_transform,
    assumption_checks,
    choose_transform,
)
from trialstats.stats.pairwise import (
    PAIRWISE_COLUMNS,
    SIMPLE_COLUMNS,
    pairwise_tests,
    simple_effects,
)
from trialstats.stats.scores import normalized_scores

DESCRIPTIVE_STATS = ["n_subjects", "n_trials", "mean", "sd", "sem", "ci_low", "ci_high"]


@dataclass
class AnalysisResult:
    """Every table of the analysis; a plain data object (see ``docs/statistics.md``).

    - ``anova``: metric, transform, source, SS, df1, df2, MS, F, p, eps_gg, p_gg, eps_hf, p_hf,
      W_mauchly, chi2_mauchly, p_mauchly, eta2_p, eta2_g.
    - ``pairwise``: metric, transform, family, fixed_factor, fixed_level, factor, A, B, n,
      mean_A, mean_B, mean_diff (A - B), ci_low, ci_high (95%), t, df, p, p_adj, p_adjust,
      dz, significant (p_adj < alpha). Analyzed (transformed) scale.
    - ``simple_effects``: metric, transform, factor, fixed_factor, fixed_level and the ANOVA
      statistics of the one-way RM-ANOVA of ``factor`` at that level.
    - ``assumptions``: metric, transform, test, effect, statistic, p, decision.
    - ``transforms``: metric, requested, chosen, test, statistic, p, reason.
    - ``descriptives``: metric, transform, scale (raw | analyzed), baseline, the factors,
      n_subjects, n_trials, mean, sd, sem, ci_low, ci_high (t-based 95%) over subject means.
    - ``scores``: the method and delay factors, P_<m>, gate_<m>, signed_<m>, P_overall
      (empty when there is no method, delay or baseline).
    - ``cell_counts``: metric, subject, baseline, the factors, n_trials, complete.
    - ``removed``: metric, subject, reason.
    """

    anova: pd.DataFrame
    pairwise: pd.DataFrame
    simple_effects: pd.DataFrame
    assumptions: pd.DataFrame
    transforms: pd.DataFrame
    descriptives: pd.DataFrame
    scores: pd.DataFrame
    cell_counts: pd.DataFrame
    removed: pd.DataFrame

    def to_frames(self) -> dict[str, pd.DataFrame]:
        """The tables by name, in a fixed order (e.g. to write one CSV each)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _factor_name(f: str | Factor | None) -> str | None:
    return f.name if isinstance(f, Factor) else f


def _level_mask(values: pd.Series, level: Any) -> np.ndarray:
    """Rows equal to ``level``, also when the CSV made numbers of strings or vice versa."""
    mask = (values == level).to_numpy(dtype=bool)
    if not mask.any():
        mask = (values.astype(str) == str(level)).to_numpy(dtype=bool)
    return mask


def _describe(x: np.ndarray) -> dict[str, float]:
    n = int(np.sum(~np.isnan(x)))
    x = x[~np.isnan(x)]
    mean = float(x.mean()) if n else np.nan
    sd = float(x.std(ddof=1)) if n > 1 else np.nan
    sem = sd / np.sqrt(n) if n > 1 else np.nan
    half = float(stats.t.ppf(0.975, n - 1)) * sem if n > 1 else np.nan
    return {"n_subjects": n, "mean": mean, "sd": sd, "sem": sem, "ci_low": mean - half,
            "ci_high": mean + half}


def _with(frame: pd.DataFrame, **front: Any) -> pd.DataFrame:
    """``frame`` with constant columns put in front."""
    out = frame.copy()
    for i, (k, v) in enumerate(front.items()):
        out.insert(i, k, v)
    return out


def _validate(data: Any, subject: str, within: list[str], metrics: Mapping[str, MetricSpec],
              baseline: Mapping[str, Any] | None, method: str | None,
              delay: str | None) -> None:
    if not isinstance(data, pd.DataFrame):
        raise UsageError(f"data: expected a pandas DataFrame, got {type(data).__name__}")
    if not 1 <= len(within) <= 3:
        raise UsageError(f"within: expected one to three factors, got {within}")
    if not metrics:
        raise UsageError("metrics: expected at least one metric")
    if baseline is not None and set(baseline) != set(within):
        raise UsageError(f"baseline: expected a level for each factor {within}, got {baseline}")
    for name, f in (("method", method), ("delay", delay)):
        if f is not None and f not in within:
            raise UsageError(f"{name}: expected one of the factors {within}, got {f!r}")
    check_columns(data, [subject, *within, *metrics])


def _baseline_rows(base: pd.DataFrame, m: str, subject: str, kept: list[Any],
                   aggregate: str) -> tuple[np.ndarray, np.ndarray]:
    """Per kept subject: the aggregated baseline value (NaN if none) and its row count."""
    vals = pd.to_numeric(base[m], errors="coerce")
    g = vals.groupby(base[subject].to_numpy()).agg([aggregate, "count"])
    g = g.reindex(kept)
    return g[aggregate].to_numpy(dtype=float), g["count"].fillna(0).to_numpy(dtype=int)


def _comparisons_with_reference(pw: pd.DataFrame, method: str, delay: str,
                                reference: Any) -> pd.DataFrame:
    """Pairwise rows of method level vs reference at each delay, as (c, d, c - ref)."""
    sel = pw[(pw["factor"] == method) & (pw["fixed_factor"] == delay)
             & ((pw["A"] == reference) | (pw["B"] == reference))]
    rows = []
    for r in sel.itertuples(index=False):
        c, sign = (r.B, -1.0) if r.A == reference else (r.A, 1.0)
        rows.append({"metric": r.metric, method: c, delay: r.fixed_level,
                     "mean_diff": sign * r.mean_diff, "significant": r.significant})
    return pd.DataFrame(rows, columns=["metric", method, delay, "mean_diff", "significant"])


@dataclass(frozen=True)
class _Context:
    """What every metric's analysis shares: the design and the settings."""

    subject: str
    within: list[str]
    #: level order fixed by protocol Factors (factor name -> levels), else the table's
    design_levels: dict[str, list[Any]]
    baseline: Mapping[str, Any] | None
    options: AnalysisOptions


@dataclass
class _MetricResult:
    """One metric's share of every table, plus its cell means and baseline mean for the
    scores."""

    tables: dict[str, pd.DataFrame]
    cell_means: list[dict[str, Any]]
    baseline_mean: float | None


#: the tables of an AnalysisResult that are built per metric and stacked
_PER_METRIC = ("anova", "pairwise", "simple_effects", "assumptions", "transforms",
               "descriptives", "cell_counts", "removed")


def run_analysis(
    data: pd.DataFrame,
    *,
    subject: str,
    within: Sequence[str | Factor],
    metrics: Mapping[str, MetricSpec],
    baseline: Mapping[str, Any] | None = None,
    method: str | Factor | None = None,
    delay: str | Factor | None = None,
    reference: Any = None,
    options: AnalysisOptions | None = None,
) -> AnalysisResult:
    """Analyze a tidy metrics table (valid trials only, baseline rows included).

    ``within`` are factor names (levels: those present in the table) or protocol ``Factor``
    objects (levels: the factor's, so a level without rows is reported as missing cells, not
    dropped). ``baseline`` ({factor: level}) identifies the rows outside the factorial;
    ``method`` is the factor with a reference level (a name with ``reference=``, or a protocol
    ``Factor``) and ``delay`` the other factor of the normalized scores; without method, delay
    and baseline there are no scores. ``options`` (:class:`~trialstats.options.AnalysisOptions`:
    alpha, p adjustment, aggregate, the homogeneity test that decides a metric's ``auto``
    transform) defaults to the protocol's defaults; ``Protocol.analysis.options`` gives a
    protocol's.

    >>> rng = np.random.default_rng(1)
    >>> rows = [{"subject": s, "method": m, "delay": d, "TCT": 60 + 5 * d + rng.normal()}
    ...         for s in range(6) for m in ("DC", "E") for d in (1, 2, 3)]
    >>> rows += [{"subject": s, "method": "DC", "delay": 0, "TCT": 60 + rng.normal()}
    ...          for s in range(6)]
    >>> res = run_analysis(pd.DataFrame(rows), subject="subject", within=["method", "delay"],
    ...                    metrics={"TCT": MetricSpec("TCT")}, baseline={"method": "DC",
    ...                    "delay": 0}, method="method", delay="delay", reference="DC",
    ...                    options=AnalysisOptions(p_adjust="bonferroni"))
    >>> res.anova["source"].tolist(), res.scores.shape, res.pairwise["p_adjust"].iloc[0]
    (['method', 'delay', 'method:delay'], (3, 6), 'bonferroni')
    """
    options = options if options is not None else AnalysisOptions()
    if not isinstance(options, AnalysisOptions):
        raise UsageError(f"options: expected an AnalysisOptions, got {type(options).__name__}")
    # protocol Factors fix the design's levels: a level without any row then shows up as
    # missing cells (subjects removed, or an error) instead of silently leaving the design
    design_levels = {f.name: list(f.levels) for f in within if isinstance(f, Factor)}
    names = [f.name if isinstance(f, Factor) else f for f in within]
    if isinstance(method, Factor) and reference is None:
        reference = method.reference
    method, delay = _factor_name(method), _factor_name(delay)
    _validate(data, subject, names, metrics, baseline, method, delay)
    want_scores = method is not None and delay is not None and baseline is not None
    if want_scores:
        assert method is not None and delay is not None  # want_scores says so
        if sorted(names) != sorted([method, delay]):
            raise UsageError(f"scores need a two-factor design of {method} and {delay}, "
                             f"got the factors {names}")
        if reference is None:
            raise UsageError(f"scores need the reference level of '{method}' (reference=)")
    ctx = _Context(subject, names, design_levels, baseline, options)
    is_base = np.zeros(len(data), dtype=bool)
    if baseline is not None:
        is_base = np.logical_and.reduce([_level_mask(data[f], baseline[f]) for f in names])
    factorial, base = data[~is_base], data[is_base]

    per_metric = {m: _analyze_metric(data, factorial, base, m, spec, ctx)
                  for m, spec in metrics.items()}
    result = _stack(per_metric.values(), ctx)
    if want_scores:
        assert method is not None and delay is not None
        cell_means = [row for r in per_metric.values() for row in r.cell_means]
        baseline_means = {m: r.baseline_mean for m, r in per_metric.items()
                          if r.baseline_mean is not None}
        result.scores = normalized_scores(
            pd.DataFrame(cell_means), baseline_means,
            _comparisons_with_reference(result.pairwise, method, delay, reference),
            method=method, delay=delay, reference=reference,
            # a measure without a better direction (e.g. mean lateral position) has no score
            metrics={m: spec for m, spec in metrics.items() if spec.direction is not None})
    return result


def _analyze_metric(data: pd.DataFrame, factorial: pd.DataFrame, base: pd.DataFrame, m: str,
                    spec: MetricSpec, ctx: _Context) -> _MetricResult:
    """One metric: aggregation, transform decision, ANOVA, assumptions, pairwise and simple
    effects, descriptives, and its baseline (for the descriptives and the scores)."""
    within, opt = ctx.within, ctx.options
    agg = aggregate_cells(factorial, dv=m, subject=ctx.subject, within=within,
                          aggregate=opt.aggregate, levels=ctx.design_levels)
    raw_rows = pd.to_numeric(data[m], errors="coerce").to_numpy(dtype=float)
    decision = choose_transform(agg.Y, spec.transform, opt.alpha, m, raw_rows,
                                homogeneity=opt.homogeneity)
    tr = decision["chosen"]
    Yt = apply_transform(agg.Y, tr)
    anova = anova_frame(Yt, within)
    tables = {
        "transforms": pd.DataFrame([decision]),
        "anova": _with(anova, metric=m, transform=tr),
        "assumptions": _with(assumption_checks(Yt, within, agg.levels, anova, opt.alpha),
                             metric=m, transform=tr),
        "pairwise": _with(pairwise_tests(Yt, within=within, levels=agg.levels, alpha=opt.alpha,
                                         p_adjust=opt.p_adjust), metric=m, transform=tr),
        "simple_effects": _with(simple_effects(Yt, within, agg.levels), metric=m,
                                transform=tr),
    }
    desc, cell_means = _cell_descriptives(agg, Yt, within, m)
    base_counts = pd.DataFrame(columns=[ctx.subject, *within, "n_trials", "complete"])
    removed, baseline_mean = agg.removed, None
    if ctx.baseline is not None:
        b_desc, baseline_mean, extra, base_counts = _baseline_part(base, agg, m, tr, ctx)
        desc += b_desc
        removed = pd.concat([agg.removed, pd.DataFrame(extra, columns=["subject", "reason"])])
    tables["removed"] = _with(removed, metric=m)
    tables["descriptives"] = _with(pd.DataFrame(desc), metric=m, transform=tr)
    cc = pd.concat([_with(agg.cell_counts, baseline=False),
                    _with(base_counts, baseline=True)], ignore_index=True)
    tables["cell_counts"] = _with(cc[["baseline", ctx.subject, *within, "n_trials",
                                      "complete"]], metric=m)
    return _MetricResult(tables, cell_means, baseline_mean)


def _cell_descriptives(agg: Aggregated, Yt: np.ndarray, within: list[str],
                       m: str) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Descriptives of every factorial cell on both scales, and the raw cell means."""
    kept_counts = agg.cell_counts[agg.cell_counts["complete"]]
    desc, cell_means = [], []
    flat_raw = agg.Y.reshape(len(agg.subjects), -1)
    flat_t = Yt.reshape(len(agg.subjects), -1)
    for j, cell in enumerate(agg.cells):
        sel = np.logical_and.reduce([(kept_counts[f] == v).to_numpy()
                                     for f, v in zip(within, cell, strict=True)])
        n_trials = int(kept_counts["n_trials"].to_numpy()[sel].sum())
        key = dict(zip(within, cell, strict=True))
        for scale, col in (("raw", flat_raw[:, j]), ("analyzed", flat_t[:, j])):
            desc.append({"scale": scale, "baseline": False, **key, "n_trials": n_trials,
                         **_describe(col)})
        cell_means.append({"metric": m, **key, "mean": float(flat_raw[:, j].mean())})
    return desc, cell_means


def _baseline_part(base: pd.DataFrame, agg: Aggregated, m: str, tr: str, ctx: _Context,
                   ) -> tuple[list[dict[str, Any]], float, list[dict[str, Any]], pd.DataFrame]:
    """The baseline of one metric: its descriptives, its mean (r_0 of the scores), the
    subjects it leaves out of the baseline mean or that have only baseline rows, and its
    cell counts."""
    assert ctx.baseline is not None
    subject, within = ctx.subject, ctx.within
    seen = set(agg.subjects) | set(agg.removed["subject"])
    b_vals, b_n = _baseline_rows(base, m, subject, agg.subjects, ctx.options.aggregate)
    key = {f: ctx.baseline[f] for f in within}
    b_t = apply_transform(b_vals, tr)  # positivity was checked on every row
    desc = [{"scale": scale, "baseline": True, **key, "n_trials": int(b_n.sum()),
             **_describe(col)} for scale, col in (("raw", b_vals), ("analyzed", b_t))]
    baseline_mean = float(np.nanmean(b_vals)) if np.any(b_n > 0) else np.nan
    extra = []
    for s, n in zip(agg.subjects, b_n, strict=True):
        if n == 0:
            extra.append({"subject": s, "reason": f"{m}: no baseline row "
                          f"({describe_cell(within, list(key.values()))}); kept in "
                          "the ANOVA, left out of the baseline mean"})
    for s in pd.unique(base[subject].dropna()):
        if s not in seen:
            extra.append({"subject": s, "reason": f"{m}: baseline rows only, no cell "
                          "of the design"})
    b_all = pd.to_numeric(base[m], errors="coerce").groupby(base[subject].to_numpy()).count()
    base_counts = pd.DataFrame({subject: b_all.index, **{f: key[f] for f in within},
                                "n_trials": b_all.to_numpy(dtype=int)})
    base_counts["complete"] = base_counts[subject].isin(agg.subjects)
    return desc, baseline_mean, extra, base_counts


def _stack(results: Iterable[_MetricResult], ctx: _Context) -> AnalysisResult:
    """The per-metric tables stacked into one AnalysisResult (scores empty)."""
    out: dict[str, list[pd.DataFrame]] = {k: [] for k in _PER_METRIC}
    for r in results:
        for k in _PER_METRIC:
            out[k].append(r.tables[k])
    subject, within = ctx.subject, ctx.within

    def cat(name: str, columns: list[str]) -> pd.DataFrame:
        parts = [p for p in out[name] if len(p)]
        return (pd.concat(parts, ignore_index=True)[columns] if parts
                else pd.DataFrame(columns=columns))

    return AnalysisResult(
        anova=cat("anova", ["metric", "transform", "source", *STATISTICS]),
        pairwise=cat("pairwise", ["metric", "transform", *PAIRWISE_COLUMNS]),
        simple_effects=cat("simple_effects", ["metric", "transform", *SIMPLE_COLUMNS]),
        assumptions=cat("assumptions", ["metric", "transform", "test", "effect", "statistic",
                                        "p", "decision"]),
        transforms=cat("transforms", ["metric", "requested", "chosen", "test", "statistic",
                                      "p", "reason"]),
        descriptives=cat("descriptives", ["metric", "transform", "scale", "baseline", *within,
                                          *DESCRIPTIVE_STATS]),
        scores=pd.DataFrame(),
        cell_counts=cat("cell_counts", ["metric", "baseline", subject, *within, "n_trials",
                                        "complete"]),
        removed=cat("removed", ["metric", "subject", "reason"]),
    )
