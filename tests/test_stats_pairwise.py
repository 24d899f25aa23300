"""Pairwise simple effects and simple-effect F tests against pingouin and closed forms."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from scipy import stats

from trialstats.stats import adjust_p, pairwise_tests, simple_effects

TOL = dict(rtol=1e-8, atol=1e-12)
LEVELS = {"method": ["DC", "PTGC", "ePTGC"], "delay": [200, 400, 600, 800, 1000]}


def _data(seed: int, n: int = 9) -> np.ndarray:
    rng = np.random.default_rng(seed)
    Y = rng.normal(size=(n, 3, 5)) + rng.normal(size=(n, 1, 1)) * 2
    Y[:, 0, :] += np.linspace(0.2, 2.0, 5)  # DC worse as the delay grows
    return Y


def _long(Y: np.ndarray) -> pd.DataFrame:
    s, m, d = np.indices(Y.shape).reshape(3, -1)
    return pd.DataFrame({"subject": s, "method": np.array(LEVELS["method"])[m],
                         "delay": np.array(LEVELS["delay"])[d], "y": Y.reshape(-1)})


def test_families_and_their_sizes() -> None:
    out = pairwise_tests(_data(0), within=["method", "delay"], levels=LEVELS)
    fam = out.groupby("family").size()
    assert fam["method | delay=400"] == 3 and fam["delay | method=PTGC"] == 10
    assert len(fam) == 5 + 3 and len(out) == 5 * 3 + 3 * 10
    assert set(out.loc[out["factor"] == "method", "fixed_level"]) == set(LEVELS["delay"])


@pytest.mark.parametrize("method", ["holm", "bonferroni", "sidak", "fdr_bh"])
@pytest.mark.parametrize("seed", range(2))
def test_matches_pingouin_pairwise_tests_per_family(method: str, seed: int) -> None:
    Y = _data(seed)
    df = _long(Y)
    ours = pairwise_tests(Y, within=["method", "delay"], levels=LEVELS, p_adjust=method)
    pg_method = {"bonferroni": "bonf", "fdr_bh": "fdr_bh"}.get(method, method)
    for delay in LEVELS["delay"]:
        ref = pg.pairwise_tests(df[df["delay"] == delay], dv="y", within="method",
                                subject="subject", padjust=pg_method)
        got = ours[(ours["factor"] == "method") & (ours["fixed_level"] == delay)]
        # pingouin orders levels alphabetically too: DC, PTGC, ePTGC
        assert got["A"].tolist() == ref["A"].tolist() and got["B"].tolist() == ref["B"].tolist()
        np.testing.assert_allclose(got["t"], ref["T"], **TOL)
        np.testing.assert_allclose(got["p"], ref["p_unc"], **TOL)
        np.testing.assert_allclose(got["p_adj"], ref["p_corr"], **TOL)
    for m in LEVELS["method"]:
        ref = pg.pairwise_tests(df[df["method"] == m], dv="y", within="delay",
                                subject="subject", padjust=pg_method)
        got = ours[(ours["factor"] == "delay") & (ours["fixed_level"] == m)]
        np.testing.assert_allclose(got["t"], ref["T"], **TOL)
        np.testing.assert_allclose(got["p_adj"], ref["p_corr"], **TOL)


def test_effect_size_ci_and_significance_closed_form() -> None:
    Y = _data(4)
    out = pairwise_tests(Y, within=["method", "delay"], levels=LEVELS, alpha=0.05)
    n = Y.shape[0]
    np.testing.assert_allclose(out["dz"], out["t"] / np.sqrt(n), **TOL)
    r = out.iloc[7]
    a = LEVELS[r["factor"]].index(r["A"])
    b = LEVELS[r["factor"]].index(r["B"])
    j = LEVELS[r["fixed_factor"]].index(r["fixed_level"])
    d = Y[:, a, j] - Y[:, b, j] if r["factor"] == "method" else Y[:, j, a] - Y[:, j, b]
    half = stats.t.ppf(0.975, n - 1) * d.std(ddof=1) / np.sqrt(n)
    assert r["mean_diff"] == pytest.approx(d.mean(), rel=1e-12)
    assert (r["ci_low"], r["ci_high"]) == pytest.approx((d.mean() - half, d.mean() + half))
    assert (out["significant"] == (out["p_adj"] < 0.05)).all()
    assert (out["df"] == n - 1).all()


def test_adjust_none_and_holm_by_hand() -> None:
    p = np.array([0.01, 0.04, 0.03])
    assert adjust_p(p, "none").tolist() == p.tolist()
    # Holm by hand: sorted 0.01*3, max(0.03*2, .03), max(0.04*1, 0.06)
    np.testing.assert_allclose(adjust_p(p, "holm"), [0.03, 0.06, 0.06])
    np.testing.assert_allclose(adjust_p(p, "bonferroni"), [0.03, 0.12, 0.09])


def test_one_factor_design_has_one_family() -> None:
    Y = _data(1)[:, :, 0]
    out = pairwise_tests(Y, within=["method"], levels={"method": LEVELS["method"]})
    assert out["family"].unique().tolist() == ["method"] and len(out) == 3
    assert out["fixed_factor"].isna().all()
    assert simple_effects(Y, ["method"], {"method": LEVELS["method"]}).empty


def test_simple_effects_match_pingouin_one_way() -> None:
    Y = _data(2)
    df = _long(Y)
    out = simple_effects(Y, ["method", "delay"], LEVELS)
    assert len(out) == 5 + 3
    for delay in LEVELS["delay"]:
        row = out[(out["factor"] == "method") & (out["fixed_level"] == delay)].iloc[0]
        ref = pg.rm_anova(df[df["delay"] == delay], dv="y", within="method",
                          subject="subject", correction=True)
        assert row["F"] == pytest.approx(ref["F"][0], rel=1e-8)
        assert row["p_gg"] == pytest.approx(ref["p_GG_corr"][0], rel=1e-8)
        assert row["eps_gg"] == pytest.approx(ref["eps"][0], rel=1e-8)
    row = out[(out["factor"] == "delay") & (out["fixed_level"] == "ePTGC")].iloc[0]
    ref = pg.rm_anova(df[df["method"] == "ePTGC"], dv="y", within="delay", subject="subject",
                      correction=True)
    assert (row["df1"], row["df2"]) == (4, 32)
    assert row["p_gg"] == pytest.approx(ref["p_GG_corr"][0], rel=1e-8)
