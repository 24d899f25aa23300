"""rm_anova_batch and rm_anova against pingouin and statsmodels (independent implementations)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from statsmodels.stats.anova import AnovaRM

from trialstats.stats import rm_anova_batch

TOL = dict(rtol=1e-8, atol=1e-10)


def _long(Y: np.ndarray, names: list[str]) -> pd.DataFrame:
    """(n, k1, k2, ...) array -> tidy frame with subject, factor columns and y."""
    idx = np.indices(Y.shape).reshape(Y.ndim, -1)
    cols = {"subject": [f"s{i:02d}" for i in idx[0]]}
    for j, name in enumerate(names):
        cols[name] = [f"{name}{v}" for v in idx[j + 1]]
    cols["y"] = Y.reshape(-1)
    return pd.DataFrame(cols)


def _random(rng: np.random.Generator, n: int, levels: tuple[int, ...]) -> np.ndarray:
    """Correlated, non-spherical data with effects, so that every statistic is non-trivial."""
    K = int(np.prod(levels))
    L = rng.normal(size=(K, K)) * rng.uniform(0.2, 1.5, size=K)
    Y = rng.normal(size=(n, K)) @ L + rng.normal(size=K) * 0.7 + rng.normal(size=(n, 1)) * 2
    return Y.reshape(n, *levels)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n,k", [(6, 3), (9, 4), (12, 2)])
def test_one_way_matches_pingouin(seed: int, n: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    Y = _random(rng, n, (k,))
    res = rm_anova_batch(Y[None], factors=["A"])["A"]
    df = _long(Y, ["A"])
    aov = pg.rm_anova(df, dv="y", within="A", subject="subject", detailed=True, effsize="np2",
                      correction=True)
    assert res["SS"][0] == pytest.approx(aov["SS"][0], rel=1e-10)
    assert res["df2"][0] == aov["DF"][1]
    for ours, theirs in [("F", "F"), ("p", "p_unc"), ("eta2_p", "np2")]:
        np.testing.assert_allclose(res[ours][0], aov[theirs][0], **TOL)
    np.testing.assert_allclose(res["eps_gg"][0], pg.epsilon(df, "y", "A", "subject"), **TOL)
    np.testing.assert_allclose(res["eps_hf"][0],
                               pg.epsilon(df, "y", "A", "subject", correction="hf"), **TOL)
    ng2 = pg.rm_anova(df, dv="y", within="A", subject="subject", effsize="ng2")["ng2"][0]
    np.testing.assert_allclose(res["eta2_g"][0], ng2, **TOL)
    if k > 2:
        np.testing.assert_allclose(res["p_gg"][0], aov["p_GG_corr"][0], **TOL)
        _, W, chi2, _, p = pg.sphericity(df, "y", "A", "subject")
        np.testing.assert_allclose(res["W_mauchly"][0], W, **TOL)
        np.testing.assert_allclose(res["chi2_mauchly"][0], chi2, **TOL)
        np.testing.assert_allclose(res["p_mauchly"][0], p, **TOL)
    else:  # one df: sphericity holds trivially, the test is undefined
        assert res["eps_gg"][0] == 1.0 and np.isnan(res["W_mauchly"][0])


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n,levels", [(9, (3, 5)), (7, (2, 4)), (10, (3, 3))])
def test_two_way_matches_pingouin(seed: int, n: int, levels: tuple[int, int]) -> None:
    rng = np.random.default_rng(100 + seed)
    Y = _random(rng, n, levels)
    res = rm_anova_batch(Y[None], factors=["A", "B"])
    df = _long(Y, ["A", "B"])
    aov = pg.rm_anova(df, dv="y", within=["A", "B"], subject="subject", effsize="ng2")
    aov_p = pg.rm_anova(df, dv="y", within=["A", "B"], subject="subject", effsize="np2")
    for i, source in enumerate(["A", "B", "A:B"]):
        r = {key: v[0] for key, v in res[source].items()}
        assert (r["df1"], r["df2"]) == (aov["ddof1"][i], aov["ddof2"][i])
        for ours, theirs in [("SS", "SS"), ("MS", "MS"), ("F", "F"), ("p", "p_unc"),
                             ("p_gg", "p_GG_corr"), ("eta2_g", "ng2"), ("eps_gg", "eps")]:
            np.testing.assert_allclose(r[ours], aov[theirs][i], **TOL, err_msg=f"{source} {ours}")
        np.testing.assert_allclose(r["eta2_p"], aov_p["np2"][i], **TOL)
        if r["df1"] > 1:
            np.testing.assert_allclose(r["W_mauchly"], aov["W_spher"][i], **TOL)
            np.testing.assert_allclose(r["p_mauchly"], aov["p_spher"][i], **TOL)
    # pingouin's epsilon/sphericity on the interaction (two-level columns) and HF
    inter = res["A:B"]
    if inter["df1"][0] > 1:
        np.testing.assert_allclose(inter["eps_hf"][0], pg.epsilon(
            df, "y", ["A", "B"], "subject", correction="hf"), **TOL)
        _, W, chi2, _, p = pg.sphericity(df, "y", ["A", "B"], "subject")
        np.testing.assert_allclose(inter["W_mauchly"][0], W, **TOL)
        np.testing.assert_allclose(inter["chi2_mauchly"][0], chi2, **TOL)
        np.testing.assert_allclose(inter["p_mauchly"][0], p, **TOL)
    # HF of a main effect = HF of the one-way ANOVA of the subject means over the other factor
    main = _long(Y.mean(axis=2), ["A"])
    np.testing.assert_allclose(res["A"]["eps_hf"][0],
                               pg.epsilon(main, "y", "A", "subject", correction="hf"), **TOL)


@pytest.mark.parametrize("seed", range(3))
def test_three_way_matches_statsmodels(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    Y = _random(rng, 8, (2, 3, 4))
    names = ["F1", "F2", "F3"]  # statsmodels refuses a factor named "C" (patsy)
    res = rm_anova_batch(Y[None], factors=names)
    table = AnovaRM(_long(Y, names), "y", "subject", within=names).fit().anova_table
    for source in ["F1", "F2", "F3", "F1:F2", "F1:F3", "F2:F3", "F1:F2:F3"]:
        row = table.loc[source]
        r = res[source]
        assert (r["df1"][0], r["df2"][0]) == (row["Num DF"], row["Den DF"])
        np.testing.assert_allclose(r["F"][0], row["F Value"], **TOL, err_msg=source)
        np.testing.assert_allclose(r["p"][0], row["Pr > F"], **TOL, err_msg=source)


def test_batch_equals_one_at_a_time() -> None:
    rng = np.random.default_rng(7)
    Y = rng.normal(size=(5, 9, 3, 5))
    whole = rm_anova_batch(Y, ["A", "B"])
    for b in range(5):
        one = rm_anova_batch(Y[b:b + 1], ["A", "B"])
        for source, st in one.items():
            for key, v in st.items():
                np.testing.assert_allclose(whole[source][key][b], v[0], rtol=1e-12, atol=1e-14)


def test_mauchly_undefined_when_too_few_subjects() -> None:
    # 3 subjects, 5 levels: d = 4 > n - 1 = 2, the covariance is singular -> NaN, GG still defined
    Y = np.random.default_rng(1).normal(size=(1, 3, 5))
    r = rm_anova_batch(Y, ["A"])["A"]
    assert np.isnan(r["W_mauchly"][0]) and np.isnan(r["p_mauchly"][0])
    assert 0.25 <= r["eps_gg"][0] <= 1 and r["eps_hf"][0] <= 1


def test_bad_shapes_are_rejected() -> None:
    with pytest.raises(ValueError, match="shape"):
        rm_anova_batch(np.zeros((2, 5, 3)), ["A", "B"])
    with pytest.raises(ValueError, match="two levels"):
        rm_anova_batch(np.zeros((2, 5, 1)), ["A"])
    with pytest.raises(ValueError, match="NaN"):
        rm_anova_batch(np.full((1, 5, 3), np.nan), ["A"])
