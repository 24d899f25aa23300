"""Assumption checks and the transform decision, against statsmodels / pingouin / scipy."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
import statsmodels.formula.api as smf
from scipy import stats

from trialstats.errors import InputError, UsageError
from trialstats.stats import assumption_checks, choose_transform, rm_anova
from trialstats.stats.anova import anova_frame


def _long(Y: np.ndarray) -> pd.DataFrame:
    s, c = np.indices(Y.shape).reshape(2, -1)
    return pd.DataFrame({"subject": s, "cell": [f"c{i}" for i in c], "y": Y.reshape(-1)})


def test_residual_normality_and_homogeneity_match_independent_fits() -> None:
    rng = np.random.default_rng(0)
    Y = rng.normal(size=(10, 6)) * np.linspace(1, 3, 6) + rng.normal(size=(10, 1))
    out = assumption_checks(Y, ["cell"], {"cell": [f"c{i}" for i in range(6)]})
    df = _long(Y)
    # residuals of the additive model from an OLS fit, then scipy's Shapiro-Wilk
    resid = smf.ols("y ~ C(subject) + C(cell)", df).fit().resid.to_numpy()
    pooled = out[out["effect"] == "residuals, pooled"].iloc[0]
    ref = stats.shapiro(resid)
    assert pooled["statistic"] == pytest.approx(ref.statistic, rel=1e-6)
    assert pooled["p"] == pytest.approx(ref.pvalue, rel=1e-5)
    cell2 = out[out["effect"] == "residuals, cell=c2"].iloc[0]
    assert cell2["p"] == pytest.approx(stats.shapiro(resid[df["cell"] == "c2"]).pvalue, rel=1e-5)
    bf = out[out["test"] == "brown_forsythe"].iloc[0]
    ref = pg.homoscedasticity(df, dv="y", group="cell", method="levene")  # median-centred
    assert bf["statistic"] == pytest.approx(ref["W"].iloc[0], rel=1e-10)
    assert bf["p"] == pytest.approx(ref["pval"].iloc[0], rel=1e-10)
    lev = out[out["test"] == "levene"].iloc[0]
    ref = pg.homoscedasticity(df, dv="y", group="cell", method="levene", center="mean")
    assert lev["p"] == pytest.approx(ref["pval"].iloc[0], rel=1e-10)
    assert set(out["decision"]) <= {"ok", "violated: residuals not normal",
                                    "violated: unequal variances"}


def test_mauchly_rows_say_why_they_are_undefined() -> None:
    rng = np.random.default_rng(1)
    Y = rng.normal(size=(4, 2, 5))  # n - 1 = 3 < 4 df for the 5-level factor
    levels = {"a": [1, 2], "b": [1, 2, 3, 4, 5]}
    out = assumption_checks(Y, ["a", "b"], levels, anova_frame(Y, ["a", "b"]))
    m = out[out["test"] == "mauchly"].set_index("effect")
    assert m.loc["a", "decision"].startswith("undefined: one df")
    assert m.loc["b", "decision"] == "undefined: n - 1 < df (3 < 4)"
    assert np.isnan(m.loc["b", "p"])


def _lognormal_cells(seed: int, spread: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mu = np.log(np.array([1.0, 3.0, 10.0, 30.0]))  # scale grows with the mean, as for D2C
    return np.exp(mu + spread * rng.normal(size=(30, 4)))


def test_auto_logs_when_homogeneity_is_rejected() -> None:
    Y = _lognormal_cells(2, 0.5)
    row = choose_transform(Y, "auto", 0.05, "D2C", Y.ravel())
    assert row["chosen"] == "log" and row["test"] == "brown_forsythe" and row["p"] < 0.05
    ref = stats.levene(*Y.T, center="median")
    assert row["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    # the same data already logged: homogeneous, so auto keeps them
    keep = choose_transform(np.log(Y), "auto", 0.05, "D2C", np.log(Y).ravel() + 100)
    assert keep["chosen"] == "none" and "not rejected" in keep["reason"]


def test_auto_follows_the_homogeneity_test_asked_for() -> None:
    # skewed cells of one distribution: the mean-centred Levene test rejects, the
    # median-centred Brown-Forsythe test does not (scipy is the oracle for both p values)
    Y = np.exp(0.8 * np.random.default_rng(8).normal(size=(12, 4)))
    lev = choose_transform(Y, "auto", 0.05, "D2C", Y.ravel(), homogeneity="levene")
    bf = choose_transform(Y, "auto", 0.05, "D2C", Y.ravel(), homogeneity="brown_forsythe")
    assert lev["p"] == pytest.approx(stats.levene(*Y.T, center="mean").pvalue, rel=1e-12)
    assert bf["p"] == pytest.approx(stats.levene(*Y.T, center="median").pvalue, rel=1e-12)
    assert (lev["test"], lev["chosen"]) == ("levene", "log")
    assert (bf["test"], bf["chosen"]) == ("brown_forsythe", "none")
    assert choose_transform(Y, "auto", 0.05, "D2C", Y.ravel())["test"] == "brown_forsythe"
    with pytest.raises(UsageError, match="homogeneity: expected one of"):
        choose_transform(Y, "auto", 0.05, "D2C", Y.ravel(), homogeneity="bartlett")


def test_auto_does_not_log_non_positive_values_and_log_refuses_them() -> None:
    Y = _lognormal_cells(3, 0.5)
    Y[0, 0] = 0.0
    row = choose_transform(Y, "auto", 0.05, "D2C", Y.ravel())
    assert row["chosen"] == "none" and "1 values are <= 0" in row["reason"]
    with pytest.raises(InputError, match="D2C: cannot log-transform: 1 of 120 values"):
        choose_transform(Y, "log", 0.05, "D2C", Y.ravel())


def test_rm_anova_auto_records_the_decision() -> None:
    Y = _lognormal_cells(4, 0.6)
    aov = rm_anova(_long(Y), dv="y", subject="subject", within="cell", transform="auto")
    t = aov.attrs["transform"]
    assert (t["requested"], t["chosen"]) == ("auto", "log")
    ref = pg.rm_anova(_long(np.log(Y)), dv="y", within="cell", subject="subject")
    assert aov["F"][0] == pytest.approx(ref["F"][0], rel=1e-10)


def test_rm_anova_and_run_analysis_take_the_homogeneity_test() -> None:
    from trialstats.options import AnalysisOptions
    from trialstats.protocol import MetricSpec
    from trialstats.stats import run_analysis

    Y = np.exp(0.8 * np.random.default_rng(8).normal(size=(12, 4)))  # Levene rejects, BF not
    lev = rm_anova(_long(Y), dv="y", subject="subject", within="cell", transform="auto",
                   homogeneity="levene")
    bf = rm_anova(_long(Y), dv="y", subject="subject", within="cell", transform="auto")
    assert (lev.attrs["transform"]["chosen"], bf.attrs["transform"]["chosen"]) == ("log", "none")
    levene = run_analysis(_long(Y), subject="subject", within=["cell"],
                          metrics={"y": MetricSpec("y", transform="auto")},
                          options=AnalysisOptions(homogeneity="levene"))
    assert levene.transforms["chosen"].tolist() == ["log"]
    with pytest.raises(UsageError, match="homogeneity: expected one of"):
        AnalysisOptions(homogeneity="welch")
    with pytest.raises(UsageError, match="options: expected an AnalysisOptions"):
        run_analysis(_long(Y), subject="subject", within=["cell"],
                     metrics={"y": MetricSpec("y", transform="auto")},
                     options={"homogeneity": "welch"})


def test_on_skewed_cells_levene_rejects_too_often_and_brown_forsythe_does_not() -> None:
    # docs/statistics.md: why auto's default is Brown-Forsythe. 2,000 seeded draws of 12
    # subjects x 4 cells from one log-normal distribution (log-sd 0.8): equal variances hold
    rates = {"levene": 0, "brown_forsythe": 0}
    for seed in range(2000):
        Y = np.exp(0.8 * np.random.default_rng(seed).normal(size=(12, 4)))
        rates["levene"] += stats.levene(*Y.T, center="mean").pvalue < 0.05
        rates["brown_forsythe"] += stats.levene(*Y.T, center="median").pvalue < 0.05
    assert rates == {"levene": 554, "brown_forsythe": 85}  # 27.7 % and 4.2 % (the docs)
    # the second is inside the 99 % binomial interval of the nominal 5 %, the first far above
    lo, hi = stats.binom.ppf([0.005, 0.995], 2000, 0.05)
    assert lo <= rates["brown_forsythe"] <= hi < rates["levene"]
