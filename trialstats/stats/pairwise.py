"""Simple effects: paired t-tests of level pairs of one factor at each level of the others, and
the one-way RM-ANOVA of that factor at each level of the others.

One adjustment family = all pairs of one factor's levels at one fixed combination of the other
factors' levels (e.g. the three method pairs at 400 ms), as in emmeans' ``pairs(..., by=)`` and
JASP's simple effects. With one factor, the family is all its pairs.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats
from statsmodels.stats.multitest import multipletests

from trialstats.options import P_ADJUST, check_option
from trialstats.stats.aggregate import describe_cell
from trialstats.stats.anova import STATISTICS, rm_anova_batch

PAIRWISE_COLUMNS = ["family", "fixed_factor", "fixed_level", "factor", "A", "B", "n", "mean_A",
                    "mean_B", "mean_diff", "ci_low", "ci_high", "t", "df", "p", "p_adj",
                    "p_adjust", "dz", "significant"]
SIMPLE_COLUMNS = ["factor", "fixed_factor", "fixed_level", *STATISTICS]


def adjust_p(p: np.ndarray, method: str) -> np.ndarray:
    """Adjusted p-values of one family via statsmodels' ``multipletests`` ('none': unchanged).

    >>> adjust_p(np.array([0.01, 0.04, 0.03]), "holm").round(2).tolist()
    [0.03, 0.06, 0.06]
    """
    check_option("p_adjust", method, P_ADJUST)
    p = np.asarray(p, dtype=float)
    if method == "none" or p.size == 0:
        return p.copy()
    out = np.full(p.shape, np.nan)
    ok = ~np.isnan(p)  # multipletests does not accept NaN; a NaN test stays NaN, out of family
    if ok.any() and method == "holm":
        # Holm's step-down, as multipletests computes it; not called there because its holm
        # branch runs gc.collect(), ~0.1 s per family in a process holding many objects
        q = p[ok]
        order = np.argsort(q, kind="stable")
        adj = np.minimum(np.maximum.accumulate(q[order] * np.arange(len(q), 0, -1)), 1.0)
        res = np.empty_like(q)
        res[order] = adj
        out[ok] = res
    elif ok.any():
        out[ok] = multipletests(p[ok], method=method)[1]
    return out


def _fixed_parts(within: Sequence[str], levels: dict[str, list[Any]], i: int):
    """(names of the other factors, list of their level combinations) for factor ``i``."""
    others = [f for j, f in enumerate(within) if j != i]
    combos = list(itertools.product(*(levels[f] for f in others)))
    return others, combos


def _moved(Y: np.ndarray, i: int) -> np.ndarray:
    """Y (n, k1, ...) with factor i last and the others flattened: (n, n_combos, k_i)."""
    Z = np.moveaxis(Y, i + 1, -1)
    return Z.reshape(Z.shape[0], -1, Z.shape[-1])


def _fixed_values(others: list[str], combo: tuple[Any, ...]) -> tuple[Any, Any, str]:
    if not others:
        return None, None, ""
    if len(others) == 1:
        return others[0], combo[0], describe_cell(others, combo)
    return ", ".join(others), ", ".join(map(str, combo)), describe_cell(others, combo)


def pairwise_tests(
    Y: np.ndarray, *, within: Sequence[str], levels: dict[str, list[Any]],
    alpha: float = 0.05, p_adjust: str = "holm",
) -> pd.DataFrame:
    """Paired t-tests of every level pair of each factor at each combination of the others.

    ``Y`` (n, k1, ...) are the analyzed subject x cell values, ``levels`` the level order.
    ``mean_diff`` = mean(A - B) with its 95% CI; ``dz`` = mean_diff / sd(A - B) (Cohen's dz);
    ``p_adj`` is adjusted with ``p_adjust`` within the ``family``; ``significant`` is
    ``p_adj < alpha``.

    >>> Y = np.array([[1.0, 2.0, 4.0], [2.0, 2.5, 5.0], [0.5, 2.0, 3.5], [1.5, 3.5, 4.0]])
    >>> out = pairwise_tests(Y, within=["f"], levels={"f": ["a", "b", "c"]})
    >>> out[["A", "B", "mean_diff"]].to_dict("list")
    {'A': ['a', 'a', 'b'], 'B': ['b', 'c', 'c'], 'mean_diff': [-1.25, -2.875, -1.625]}
    """
    within = list(within)
    rows = []
    n = Y.shape[0]
    for i, factor in enumerate(within):
        others, combos = _fixed_parts(within, levels, i)
        Z = _moved(Y, i)
        for c, combo in enumerate(combos):
            fixed_factor, fixed_level, label = _fixed_values(others, combo)
            family = factor + (f" | {label}" if label else "")
            fam_rows = []
            for a, b in itertools.combinations(range(len(levels[factor])), 2):
                xa, xb = Z[:, c, a], Z[:, c, b]
                d = xa - xb
                with warnings.catch_warnings(), np.errstate(all="ignore"):
                    warnings.simplefilter("ignore")
                    res = stats.ttest_rel(xa, xb)
                    ci = res.confidence_interval(0.95)
                    sd = d.std(ddof=1)
                    dz = d.mean() / sd if sd > 0 else np.nan
                fam_rows.append({
                    "family": family, "fixed_factor": fixed_factor, "fixed_level": fixed_level,
                    "factor": factor, "A": levels[factor][a], "B": levels[factor][b], "n": n,
                    "mean_A": float(xa.mean()), "mean_B": float(xb.mean()),
                    "mean_diff": float(d.mean()), "ci_low": float(ci.low),
                    "ci_high": float(ci.high), "t": float(res.statistic), "df": n - 1,
                    "p": float(res.pvalue), "dz": float(dz),
                })
            p_adj = adjust_p(np.array([r["p"] for r in fam_rows]), p_adjust)
            for r, pa in zip(fam_rows, p_adj, strict=True):
                r.update(p_adj=float(pa), p_adjust=p_adjust, significant=bool(pa < alpha))
            rows.extend(fam_rows)
    return pd.DataFrame(rows, columns=PAIRWISE_COLUMNS)


def simple_effects(
    Y: np.ndarray, within: Sequence[str], levels: dict[str, list[Any]],
) -> pd.DataFrame:
    """One-way RM-ANOVA (with GG/HF and Mauchly) of each factor at each combination of the
    others; empty for a one-factor design (the ANOVA itself is that test).

    >>> rng = np.random.default_rng(0)
    >>> out = simple_effects(rng.normal(size=(6, 2, 3)), ["m", "d"], {"m": [1, 2], "d": [1, 2, 3]})
    >>> out[["factor", "fixed_factor", "fixed_level", "df1", "df2"]].values.tolist()[:3]
    [['m', 'd', 1, 1.0, 5.0], ['m', 'd', 2, 1.0, 5.0], ['m', 'd', 3, 1.0, 5.0]]
    """
    within = list(within)
    rows = []
    if len(within) < 2:
        return pd.DataFrame(columns=SIMPLE_COLUMNS)
    for i, factor in enumerate(within):
        others, combos = _fixed_parts(within, levels, i)
        Z = np.moveaxis(_moved(Y, i), 1, 0)  # (n_combos, n, k_i): one dataset per combination
        res = rm_anova_batch(Z, within=[factor])[factor]
        for c, combo in enumerate(combos):
            fixed_factor, fixed_level, _ = _fixed_values(others, combo)
            rows.append({"factor": factor, "fixed_factor": fixed_factor,
                         "fixed_level": fixed_level,
                         **{k: float(res[k][c]) for k in STATISTICS}})
    return pd.DataFrame(rows, columns=SIMPLE_COLUMNS)
