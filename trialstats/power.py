"""Power of a within-subject study against the number of participants.

The truth of each metric is a :class:`~trialstats.synth.tidy.MetricTruth` on its analysis scale
(cell means and the covariance of subject x cell means), read from an effects file
(:func:`load_effects`) or fitted to a pilot metrics table (:func:`fit_pilot`). For each number of
participants, :func:`power_curve` simulates ``sims`` studies (:func:`~trialstats.synth.
simulate_batch`), runs the batched RM-ANOVA and the key pairwise comparisons, and counts
rejections. :func:`analytic_power` gives the exact noncentral-F power when sphericity holds.
Everything is described in ``docs/power.md``.

>>> from trialstats.synth import WithinDesign, cell_means, compound_symmetry
>>> d = WithinDesign.from_levels({"method": ["DC", "ePTGC"], "delay_ms": [200, 400, 600]})
>>> mu = cell_means(d, 0.0, main={"method": [0.5, -0.5]})
>>> round(analytic_power(d, mu, compound_symmetry(6, 1.0, 1.0), n=10, source="method"), 3)
0.93
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from scipy import stats

from trialstats.errors import UsageError
from trialstats.options import P_ADJUST, check_option
from trialstats.synth.model import Level, WithinDesign, simulate_batch
from trialstats.synth.tidy import MetricTruth

if TYPE_CHECKING:
    pass

#: studies simulated per call of rm_anova_batch (bounds memory: 5000 x 24 x 15 floats = 14 MB)
CHUNK = 5000


# -- analytic power ------------------------------------------------------------------------
def noncentrality(design: WithinDesign, means: np.ndarray, cov: np.ndarray, n: int,
                  source: str) -> float:
    """Noncentrality ``lambda = n * |C mu|^2 / sigma^2`` of an effect's F test.

    ``C`` is the effect's orthonormal contrast matrix (df1 x cells), ``sigma^2`` the error
    variance of its contrast scores, ``trace(C Sigma C') / df1``. With sphericity
    (``C Sigma C' = sigma^2 I``), ``SS_effect / sigma^2`` is noncentral chi-square
    (df1, lambda) and ``SS_error / sigma^2`` central chi-square (df1 (n - 1)), so F is exactly
    noncentral F(df1, df1 (n - 1), lambda). For a two-factor design with main effects
    ``alpha_i`` of A (a levels) and b levels of B this is the textbook ``n b sum(alpha_i^2) /
    sigma^2``.
    """
    c = design.contrast(source)
    mu = np.asarray(means, dtype=float).ravel()
    sigma2 = float(np.trace(c @ cov @ c.T)) / c.shape[0]
    return float(n * np.sum((c @ mu) ** 2) / sigma2)


def analytic_power(design: WithinDesign, means: np.ndarray, cov: np.ndarray, n: int,
                   source: str, alpha: float = 0.05) -> float:
    """Power of the uncorrected RM-ANOVA F test of ``source`` with ``n`` subjects.

    Exact when sphericity holds for the effect (e.g. compound symmetry), see
    :func:`noncentrality`.
    """
    df1 = design.df1(source)
    df2 = df1 * (n - 1)
    lam = noncentrality(design, means, cov, n, source)
    return float(stats.ncf.sf(stats.f.isf(alpha, df1, df2), df1, df2, lam))


# -- batched tests ---------------------------------------------------------------------------
def paired_t_pvalues(diff: np.ndarray) -> np.ndarray:
    """Two-sided p of the paired t test on differences ``diff`` (subjects on the last axis).

    Vectorized over all leading axes: scipy.stats.ttest_rel loops in Python over thousands of
    simulated studies x comparisons; this is the same formula (checked against it in the
    tests) as a few array operations.
    """
    n = diff.shape[-1]
    mean = diff.mean(axis=-1)
    sd = diff.std(axis=-1, ddof=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = mean / (sd / np.sqrt(n))
    return 2.0 * stats.t.sf(np.abs(t), n - 1)


def holm_adjust(p: np.ndarray) -> np.ndarray:
    """Holm step-down adjusted p values along the last axis (one family per row).

    statsmodels' multipletests does one family per call; this is its formula vectorized over
    many simulated studies (checked against it in the tests).
    """
    return adjust_batch(p, "holm")


def adjust_batch(p: np.ndarray, method: str = "holm") -> np.ndarray:
    """Adjusted p values along the last axis for ``holm``, ``bonferroni``, ``sidak``,
    ``fdr_bh`` or ``none`` -- statsmodels' multipletests formulas, vectorized over families
    (one call per simulated study would dominate the run time)."""
    check_option("p_adjust", method, P_ADJUST)
    p = np.asarray(p, dtype=float)
    m = p.shape[-1]
    if method == "none":
        return p.copy()
    if method == "bonferroni":
        return np.minimum(p * m, 1.0)
    if method == "sidak":
        with np.errstate(divide="ignore"):  # p = 1 gives log1p(-1) = -inf, hence 1
            return -np.expm1(m * np.log1p(-p))  # 1 - (1 - p)^m without cancellation
    order = np.argsort(p, axis=-1, kind="stable")
    sorted_p = np.take_along_axis(p, order, axis=-1)
    rank = np.arange(1, m + 1)
    if method == "holm":
        adj = np.maximum.accumulate(sorted_p * (m - rank + 1), axis=-1)
    else:  # Benjamini-Hochberg step-up: cumulative minimum from the largest p down
        adj = np.minimum.accumulate((sorted_p * m / rank)[..., ::-1], axis=-1)[..., ::-1]
    adj = np.minimum(adj, 1.0)
    out = np.empty_like(adj)
    np.put_along_axis(out, order, adj, axis=-1)
    return out


@dataclass(frozen=True)
class Comparison:
    """A paired comparison of two levels of ``factor`` at one level of ``at_factor``."""

    factor: str
    a: Level
    b: Level
    at_factor: str
    at: Level

    @property
    def label(self) -> str:
        return f"{self.a} vs {self.b} @ {self.at_factor}={self.at}"


def method_pairs(design: WithinDesign, method: str, other: str) -> list[list[Comparison]]:
    """The pairwise families: at each level of ``other``, all pairs of ``method`` levels.

    One Holm family per level of ``other`` (as in the study's Figs. 5-7: the stars at one delay
    compare the methods at that delay).
    """
    levels = design.levels[design.names.index(method)]
    families = []
    for at in design.levels[design.names.index(other)]:
        families.append([Comparison(method, levels[j], levels[i], other, at)
                         for i in range(len(levels)) for j in range(i + 1, len(levels))])
    return families


def _cell_index(design: WithinDesign, comp: Comparison, level: Level) -> tuple[int, ...]:
    idx = [0] * len(design.names)
    idx[design.names.index(comp.factor)] = design.levels[design.names.index(comp.factor)].index(
        level)
    idx[design.names.index(comp.at_factor)] = design.levels[
        design.names.index(comp.at_factor)].index(comp.at)
    return tuple(idx)


def pairwise_adjusted_pvalues(Y: np.ndarray, design: WithinDesign,
                              families: Sequence[Sequence[Comparison]],
                              p_adjust: str = "holm") -> list[np.ndarray]:
    """Adjusted paired-t p values per family: arrays of shape ``(B, len(family))``."""
    if not families:
        return []
    if len(design.names) != 2:
        raise UsageError("pairwise comparisons need a two-factor design")
    def cell(c: Comparison, level: Level) -> np.ndarray:  # (B, n): every study, every subject
        index: tuple[Any, ...] = (slice(None), slice(None), *_cell_index(design, c, level))
        return Y[index]

    out = []
    for fam in families:
        diffs = np.stack([cell(c, c.a) - cell(c, c.b) for c in fam], axis=1)  # (B, m, n)
        out.append(adjust_batch(paired_t_pvalues(diffs), p_adjust))
    return out


# -- simulation --------------------------------------------------------------------------------
def power_curve(design: WithinDesign, truths: dict[str, MetricTruth], *,
                n_subjects: Sequence[int], sims: int = 2000, seed: int = 0,
                alpha: float = 0.05, method: str | None = None, reference: Level | None = None,
                delay: str | None = None, p_adjust: str = "holm") -> pd.DataFrame:
    """Estimated power per metric, effect and number of participants.

    ANOVA effects: ``power`` is the share of simulated studies with Greenhouse-Geisser corrected
    p < alpha (the safe test when sphericity is unknown), ``power_uncorrected`` that of the
    uncorrected F, for each number of subjects in ``n_subjects``. Pairwise: with ``method``,
    ``reference`` and ``delay`` (the other factor) given, the power of each level of
    ``method`` vs ``reference`` at each level of ``delay`` (paired t, adjusted
    by ``p_adjust`` over all method pairs at that level, the analysis' family). ``mc_se`` is
    the Monte Carlo standard error.
    Columns: ``metric, effect, kind, participants, sims, power, mc_se, power_uncorrected``.
    Seeded per (seed, metric, participants): the same call gives the same table.
    """
    from trialstats._progress import progress

    families = []
    # the comparisons are simple effects of a two-factor design (as in trialstats.stats)
    if method is not None and delay is not None and len(design.names) == 2:
        families = method_pairs(design, method, delay)
    rows = []
    jobs = [(mi, metric, truth, n) for mi, (metric, truth) in enumerate(truths.items())
            for n in n_subjects]
    for mi, metric, truth, n in progress(jobs, total=len(jobs), description="power"):
        rng = np.random.default_rng([seed, mi, n])
        hits = _rejections(design, truth, n, sims, rng, alpha, families, reference, p_adjust)
        for (kind, effect), (k_gg, k_unc) in hits.items():
            pw = k_gg / sims
            rows.append({"metric": metric, "effect": effect, "kind": kind,
                         "participants": n, "sims": sims, "power": pw,
                         "mc_se": float(np.sqrt(pw * (1 - pw) / sims)),
                         "power_uncorrected": k_unc / sims})
    return pd.DataFrame(rows)


def _rejections(design: WithinDesign, truth: MetricTruth, n: int, sims: int,
                rng: np.random.Generator, alpha: float, families: list[list[Comparison]],
                reference: Level | None, p_adjust: str) -> dict[tuple[str, str], list[float]]:
    """Rejection counts of one (metric, n) point: (kind, effect) -> [count, count uncorrected]."""
    from trialstats.stats import rm_anova_batch

    hits: dict[tuple[str, str], list[float]] = {}
    for start in range(0, sims, CHUNK):
        Y = simulate_batch(truth.means, truth.cov, n, min(CHUNK, sims - start), rng)
        res = rm_anova_batch(Y, within=list(design.names))
        for source in design.sources:
            h = hits.setdefault(("anova", source), [0.0, 0.0])
            h[0] += float(np.sum(res[source]["p_gg"] < alpha))
            h[1] += float(np.sum(res[source]["p"] < alpha))
        adjusted = pairwise_adjusted_pvalues(Y, design, families, p_adjust)
        for fam, padj in zip(families, adjusted, strict=True):
            for j, comp in enumerate(fam):
                if reference is not None and reference not in (comp.a, comp.b):
                    continue
                h = hits.setdefault(("pairwise", comp.label), [0.0, np.nan])
                h[0] += float(np.sum(padj[:, j] < alpha))
    return hits


def smallest_n(curve: pd.DataFrame, target: float = 0.8) -> pd.DataFrame:
    """Per metric and effect, the smallest number of participants with power >= ``target``
    (``<NA>`` when no evaluated count reaches it)."""
    out = []
    for (metric, effect), g in curve.groupby(["metric", "effect"], sort=False):
        ok = g.loc[g["power"] >= target, "participants"]
        out.append({"metric": metric, "effect": effect, "kind": g["kind"].iloc[0],
                    "n_needed": int(ok.min()) if len(ok) else pd.NA,
                    "max_participants": int(g["participants"].max())})
    return pd.DataFrame(out).astype({"n_needed": "Int64"})
