"""Assumption checks of a repeated-measures ANOVA and the choice of a transform.

Normality: Shapiro-Wilk on the residuals of the additive subject + cell model, per cell and
pooled. Homogeneity of variance across cells: Levene (mean-centred) and Brown-Forsythe
(median-centred, robust to skew), both from :func:`scipy.stats.levene`. Sphericity comes with
the ANOVA (Mauchly). ``auto`` log-transforms when the chosen homogeneity test (Brown-Forsythe
unless told otherwise) rejects at alpha.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from trialstats.errors import InputError
from trialstats.options import HOMOGENEITY_TESTS, TRANSFORMS, check_option
from trialstats.stats.aggregate import describe_cell

#: which homogeneity test decides ``auto`` unless told otherwise (the protocol's default)
AUTO_TEST = HOMOGENEITY_TESTS[0]


def check_log_ok(values: np.ndarray | pd.Series, metric: str, what: str = "table") -> None:
    """InputError naming the metric and how many values are <= 0 when a log is impossible."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    bad = int(np.sum(v <= 0))
    if bad:
        raise InputError(f"{what}: {metric}: cannot log-transform: {bad} of {v.size} values "
                         f"are <= 0 (log needs every value > 0)")


def apply_transform(values: np.ndarray, transform: str) -> np.ndarray:
    """``none`` -> the values, ``log`` -> natural log (the caller checked positivity)."""
    if transform == "none":
        return np.asarray(values, dtype=float)
    if transform == "log":
        return np.log(np.asarray(values, dtype=float))
    check_option("transform", transform, ("none", "log"))  # auto is decided before this
    raise AssertionError("unreachable")  # pragma: no cover


def homogeneity(Y: np.ndarray) -> dict[str, tuple[float, float]]:
    """Levene and Brown-Forsythe tests across the cells of Y (n, k1, ...): name -> (W, p).

    The cells hold the same subjects, so the tests' independence assumption does not hold;
    they are the screening the study (and SPSS/JASP users) apply, recorded as such.
    """
    groups = list(Y.reshape(Y.shape[0], -1).T)
    out = {}
    for name, center in (("levene", "mean"), ("brown_forsythe", "median")):
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            res = stats.levene(*groups, center=center)
        out[name] = (float(res.statistic), float(res.pvalue))
    return out


#: :func:`homogeneity` under a name that choose_transform's ``homogeneity=`` argument (the
#: API's name for the test to use) does not shadow
_homogeneity_tests = homogeneity


def choose_transform(
    Y_raw: np.ndarray, requested: str, alpha: float, metric: str, raw_values: np.ndarray,
    what: str = "table", homogeneity: str = AUTO_TEST,
) -> dict[str, Any]:
    """Decide the transform of one metric; returns requested, chosen, test, statistic, p, reason.

    ``Y_raw`` are the subject x cell values on the raw scale, ``raw_values`` every row's value
    (checked for positivity when a log is asked for); ``homogeneity`` is the test that decides
    ``auto`` (``brown_forsythe`` or ``levene``).
    """
    check_option(f"{metric}: transform", requested, TRANSFORMS)
    test = check_option("homogeneity", homogeneity, HOMOGENEITY_TESTS)
    row: dict[str, Any] = {"metric": metric, "requested": requested, "chosen": requested,
                           "test": None, "statistic": np.nan, "p": np.nan, "reason": ""}
    if requested == "none":
        row["reason"] = "as requested"
        return row
    if requested == "log":
        check_log_ok(raw_values, metric, what)
        row["reason"] = "as requested"
        return row
    W, p = _homogeneity_tests(Y_raw)[test]
    row.update(test=test, statistic=W, p=p)
    by = "Levene" if test == "levene" else "Brown-Forsythe"
    if not p < alpha:
        row.update(chosen="none", reason=f"homogeneity not rejected by {by} (p = {p:.3g} >= "
                   f"{alpha})")
        return row
    v = np.asarray(raw_values, dtype=float)
    bad = int(np.sum(v[~np.isnan(v)] <= 0))
    if bad:
        row.update(chosen="none", reason=f"homogeneity rejected by {by} (p = {p:.3g} < "
                   f"{alpha}) but {bad} values are <= 0, so no log")
    else:
        row.update(chosen="log", reason=f"homogeneity rejected by {by} (p = {p:.3g} < "
                   f"{alpha})")
    return row


def residuals(Y: np.ndarray) -> np.ndarray:
    """Residuals of the additive model subject + cell: y - subject mean - cell mean + grand."""
    flat = Y.reshape(Y.shape[0], -1)
    return (flat - flat.mean(axis=1, keepdims=True) - flat.mean(axis=0, keepdims=True)
            + flat.mean())


def _shapiro(x: np.ndarray) -> tuple[float, float, str]:
    if x.size < 3:
        return np.nan, np.nan, "undefined: fewer than 3 values"
    if np.ptp(x) <= 1e-12 * max(1.0, float(np.max(np.abs(x)))):
        return np.nan, np.nan, "undefined: no variation"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = stats.shapiro(x)
    return float(res.statistic), float(res.pvalue), ""


def _decision(p: float, alpha: float, note: str, violated: str) -> str:
    if note:
        return note
    return violated if p < alpha else "ok"


def assumption_checks(
    Y: np.ndarray, within: Sequence[str], levels: dict[str, list[Any]],
    anova: pd.DataFrame | None = None, alpha: float = 0.05,
) -> pd.DataFrame:
    """Every check on the analyzed values Y (n, k1, ...) as rows: test, effect, statistic, p,
    decision ('ok', 'violated: ...' or 'undefined: ...').

    ``anova`` (the output of rm_anova for these values) adds one Mauchly row per effect.
    """
    rows = []
    res = residuals(Y)
    W, p, note = _shapiro(res.ravel())
    rows.append(("shapiro_wilk", "residuals, pooled", W, p,
                 _decision(p, alpha, note, "violated: residuals not normal")))
    cells = pd.MultiIndex.from_product([levels[f] for f in within]).tolist()
    for j, cell in enumerate(cells):
        W, p, note = _shapiro(res[:, j])
        rows.append(("shapiro_wilk", f"residuals, {describe_cell(within, cell)}", W, p,
                     _decision(p, alpha, note, "violated: residuals not normal")))
    for name, (stat, p) in homogeneity(Y).items():
        note = "" if np.isfinite(p) else "undefined: no variation within cells"
        rows.append((name, "across cells", stat, p,
                     _decision(p, alpha, note, "violated: unequal variances")))
    if anova is not None:
        for r in anova.itertuples(index=False):
            if r.df1 < 2:
                note = "undefined: one df, sphericity holds trivially"
            elif r.df2 / r.df1 < r.df1:  # n - 1 < d
                note = f"undefined: n - 1 < df ({int(r.df2 / r.df1)} < {int(r.df1)})"
            else:
                note = "" if np.isfinite(r.p_mauchly) else "undefined: degenerate covariance"
            rows.append(("mauchly", r.source, r.W_mauchly, r.p_mauchly,
                         _decision(r.p_mauchly, alpha, note,
                                   "violated: use the Greenhouse-Geisser p")))
    return pd.DataFrame(rows, columns=["test", "effect", "statistic", "p", "decision"])
