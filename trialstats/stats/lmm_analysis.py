"""The mixed model of every metric of an analysis, beside the RM-ANOVA (``analyze``).

:func:`run_lmm_analysis` runs after :func:`trialstats.stats.run_analysis` on the same valid
trials (baseline rows left out, as in the ANOVA) with the transform the ANOVA chose per metric,
applied per trial. A structure that cannot be estimated falls back to ``(1 | subject)``, and a
metric that cannot be modelled at all gets an error text instead of rows; both are said.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from trialstats.errors import InputError
from trialstats.stats.lmm import LMMResult, lmm, lmm_frames

AGREEMENT_COLUMNS = ["metric", "source", "p_rm_anova", "p_lmm", "ddf", "significant_rm_anova",
                     "significant_lmm", "agree"]


@dataclass
class LMMAnalysis:
    """The mixed-model tables of every metric and what was fitted.

    ``anova`` (lmm.csv), ``emmeans`` (lmm_emmeans.csv), ``pairwise`` (lmm_pairwise.csv);
    ``fits``: metric -> {requested, formula, notes, error, n_trials, n_subjects, variances};
    ``agreement``: per metric and effect, the RM-ANOVA's Greenhouse-Geisser p and the mixed
    model's p (at ``ddf``) and whether they agree on significance at alpha.
    """

    anova: pd.DataFrame
    emmeans: pd.DataFrame
    pairwise: pd.DataFrame
    fits: dict[str, dict[str, Any]]
    agreement: pd.DataFrame
    random: str
    random_slopes: tuple[str, ...]
    ddf: str
    results: dict[str, LMMResult] = field(default_factory=dict, repr=False)


def _fit_one(data: pd.DataFrame, metric: str, tr: str, *, subject: str, within: list[str],
             levels: dict[str, list[Any]], random: str, slopes: Sequence[str],
             p_adjust: str, alpha: float, compare: str | None) -> tuple[LMMResult | None, str]:
    kw: dict[str, Any] = dict(dv=metric, within=within, subject=subject,
                              ddf=["satterthwaite", "kenward-roger"], transform=tr,
                              p_adjust=p_adjust, alpha=alpha, compare=compare, levels=levels)
    try:
        return lmm(data, random=random, random_slopes=slopes, **kw), ""
    except InputError as exc:
        first = str(exc)
    if random != "intercept" or slopes:
        try:
            res = lmm(data, random="intercept", **kw)
            asked = f"random = '{random}'" + (f" with slopes of {', '.join(slopes)}"
                                               if slopes else "")
            res.notes.insert(0, f"{asked} could not be fitted ({first}); {res.formula} was "
                             "fitted instead")
            return res, ""
        except InputError as exc:
            first = str(exc)
    return None, first


def run_lmm_analysis(
    table: pd.DataFrame,
    analysis: Any,
    *,
    subject: str,
    within: Sequence[str],
    metrics: Sequence[str],
    baseline: Mapping[str, Any] | None = None,
    levels: Mapping[str, Sequence[Any]] | None = None,
    random: str = "intercept",
    random_slopes: Sequence[str] = (),
    ddf: str = "satterthwaite",
    alpha: float = 0.05,
    p_adjust: str = "holm",
    method: str | None = None,
) -> LMMAnalysis:
    """Fit the mixed model of every metric on the valid trials ``table`` (baseline rows are
    dropped here) with the transforms of ``analysis`` (an ``AnalysisResult``)."""
    within = list(within)
    from trialstats.stats.analysis import _level_mask

    is_base = np.zeros(len(table), dtype=bool)
    if baseline is not None:
        is_base = np.logical_and.reduce([_level_mask(table[f], baseline[f]) for f in within])
    data = table[~is_base]
    chosen = dict(zip(analysis.transforms["metric"], analysis.transforms["chosen"], strict=True))
    results: dict[tuple[str, str], LMMResult] = {}
    fits: dict[str, dict[str, Any]] = {}
    lv = {f: list(v) for f, v in levels.items()} if levels else None
    for m in metrics:
        tr = chosen.get(m, "none")
        res, error = _fit_one(data, m, tr, subject=subject, within=within, levels=lv or {},
                              random=random, slopes=random_slopes, p_adjust=p_adjust,
                              alpha=alpha, compare=method)
        if res is None:
            fits[m] = {"transform": tr, "requested": None, "formula": None, "notes": [],
                       "error": error, "n_trials": 0, "n_subjects": 0, "variances": []}
            continue
        results[(m, tr)] = res
        fits[m] = {"transform": tr, "requested": res.requested, "formula": res.formula,
                   "notes": list(res.notes), "error": None, "n_trials": res.n_trials,
                   "n_subjects": res.n_subjects,
                   "variances": res.variances.to_dict("records")}
    frames = lmm_frames(results)
    agreement = _agreement(analysis.anova, frames["lmm"], ddf, alpha)
    return LMMAnalysis(frames["lmm"], frames["lmm_emmeans"], frames["lmm_pairwise"], fits,
                       agreement, random, tuple(random_slopes), ddf,
                       {m: r for (m, _), r in results.items()})


def _agreement(anova: pd.DataFrame, lmm_anova: pd.DataFrame, ddf: str,
               alpha: float) -> pd.DataFrame:
    rows = []
    sel = lmm_anova[lmm_anova["ddf"] == ddf] if len(lmm_anova) else lmm_anova
    for r in sel.itertuples(index=False):
        hit = anova[(anova["metric"] == r.metric) & (anova["source"] == r.source)]
        if not len(hit):
            continue
        p_a = float(hit["p_gg"].iloc[0])
        sa, sl = bool(p_a < alpha), bool(r.p < alpha)
        rows.append({"metric": r.metric, "source": r.source, "p_rm_anova": p_a,
                     "p_lmm": float(r.p), "ddf": ddf, "significant_rm_anova": sa,
                     "significant_lmm": sl, "agree": sa == sl})
    return pd.DataFrame(rows, columns=AGREEMENT_COLUMNS)


def scores_from_lmm(analysis: Any, lmm_res: LMMAnalysis, *, method: str, delay: str,
                    reference: Any, metrics: Mapping[str, Any]) -> Any:
    """``analysis`` with its normalized scores gated by the mixed model's contrasts (method
    level vs the reference at each delay, adjusted, at the report's df method) instead of the
    paired t-tests; the raw-scale means r_c, r_d and r_0 are the same."""
    from trialstats.stats.scores import normalized_scores

    desc = analysis.descriptives
    raw = desc[(desc["scale"] == "raw") & ~desc["baseline"].astype(bool)]
    cell_means = raw[["metric", method, delay, "mean"]]
    base = desc[(desc["scale"] == "raw") & desc["baseline"].astype(bool)]
    baseline_means = dict(zip(base["metric"], base["mean"], strict=True))
    pw = lmm_res.pairwise
    pw = pw[(pw["ddf"] == lmm_res.ddf) & (pw["factor"] == method)
            & (pw["fixed_factor"] == delay)]
    rows = []
    for r in pw.itertuples(index=False):
        if reference not in (r.A, r.B):
            continue
        c, sign = (r.B, -1.0) if r.A == reference else (r.A, 1.0)
        rows.append({"metric": r.metric, method: c, delay: r.fixed_level,
                     "mean_diff": sign * r.estimate, "significant": r.significant})
    comp = pd.DataFrame(rows, columns=["metric", method, delay, "mean_diff", "significant"])
    scores = normalized_scores(cell_means, baseline_means, comp, method=method, delay=delay,
                               reference=reference, metrics=metrics)
    return dataclasses.replace(analysis, scores=scores)
