"""rm_anova_batch and rm_anova against pingouin and statsmodels (independent implementations)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from statsmodels.stats.anova import AnovaRM

from trialstats.errors import InputError, UsageError
from trialstats.stats import STATISTICS, rm_anova, rm_anova_batch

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
    res = rm_anova_batch(Y[None], within=["A"])["A"]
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
    res = rm_anova_batch(Y[None], within=["A", "B"])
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
    res = rm_anova_batch(Y[None], within=names)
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
    whole = rm_anova_batch(Y, within=["A", "B"])
    for b in range(5):
        one = rm_anova_batch(Y[b:b + 1], within=["A", "B"])
        for source, stat in one.items():
            for key, v in stat.items():
                np.testing.assert_allclose(whole[source][key][b], v[0], rtol=1e-12, atol=1e-14)


def test_mauchly_undefined_when_too_few_subjects() -> None:
    # 3 subjects, 5 levels: d = 4 > n - 1 = 2, the covariance is singular -> NaN, GG still defined
    Y = np.random.default_rng(1).normal(size=(1, 3, 5))
    r = rm_anova_batch(Y, within=["A"])["A"]
    assert np.isnan(r["W_mauchly"][0]) and np.isnan(r["p_mauchly"][0])
    assert 0.25 <= r["eps_gg"][0] <= 1 and r["eps_hf"][0] <= 1


def test_bad_shapes_are_rejected() -> None:
    with pytest.raises(ValueError, match="shape"):
        rm_anova_batch(np.zeros((2, 5, 3)), within=["A", "B"])
    with pytest.raises(ValueError, match="two levels"):
        rm_anova_batch(np.zeros((2, 5, 1)), within=["A"])
    with pytest.raises(ValueError, match="NaN"):
        rm_anova_batch(np.full((1, 5, 3), np.nan), within=["A"])


# --- published values and documented examples ---------------------------------------------

DATA = Path(__file__).parent / "data"


def test_maxwell_delaney_table_12_1_published_F() -> None:
    # Maxwell & Delaney, Table 12.1 (via afex md_12.1): F = 40.72, 33.77, 45.31
    df = pd.read_csv(DATA / "md_12_1.csv")
    aov = rm_anova(df, dv="rt", subject="id", within=["angle", "noise"]).set_index("source")
    assert aov.loc["angle", "F"] == pytest.approx(40.72, abs=0.005)
    assert aov.loc["noise", "F"] == pytest.approx(33.77, abs=0.005)
    assert aov.loc["angle:noise", "F"] == pytest.approx(45.31, abs=0.005)
    assert (aov.loc["angle:noise", "df1"], aov.loc["angle:noise", "df2"]) == (2, 18)


#: JASP's published RM-ANOVA of Field's attitude data (jasp-stats/jaspAnova,
#: tests/testthat/test-anovarepeatedmeasures.R, "Within subjects table" and "Sphericity"):
#: SS, F, p, GG and HF df1 and p, Mauchly W, chi2 and p.
JASP_ATTITUDE = {
    "drink": dict(SS=2092.34444444444, F=5.10598105687077, p=0.0108629307294978,
                  gg_df1=1.15422864073086, p_gg=0.0297686804863521, hf_df1=1.18148845405137,
                  p_hf=0.028813909529067, W=0.267241056560857, chi2=23.7528754979348,
                  p_mauchly=6.95230186958065e-06, ss_error=7785.87777777778),
    "imagery": dict(SS=21628.6777777778, F=122.564824909945, p=2.68019659683571e-17,
                    gg_df1=1.49488144635967, p_gg=1.75728558571484e-13,
                    hf_df1=1.59368408969683, p_hf=3.14280380271786e-14, W=0.662101262364057,
                    chi2=7.42206186804268, p_mauchly=0.0244523015633462,
                    ss_error=3352.87777777778),
    "drink:imagery": dict(SS=2624.42222222222, F=17.1549223629789, p=4.58904028152479e-10,
                          gg_df1=3.19359175963514, p_gg=1.90024850184092e-08,
                          hf_df1=3.91435133471376, p_hf=6.80963952075043e-10,
                          W=0.595043993796251, chi2=9.04133890303752,
                          p_mauchly=0.435658665786593, ss_error=2906.68888888889),
}


def test_attitude_matches_jasp_published_table() -> None:
    df = pd.read_csv(DATA / "attitude_long.csv")
    aov = rm_anova(df, dv="att", subject="participant",
                   within=["drink", "imagery"]).set_index("source")
    tol = dict(rel=1e-8)
    for source, ref in JASP_ATTITUDE.items():
        r = aov.loc[source]
        assert r["SS"] == pytest.approx(ref["SS"], **tol)
        assert r["SS"] / r["eta2_p"] - r["SS"] == pytest.approx(ref["ss_error"], **tol)
        assert r["F"] == pytest.approx(ref["F"], **tol)
        assert r["p"] == pytest.approx(ref["p"], **tol)
        assert r["df1"] * r["eps_gg"] == pytest.approx(ref["gg_df1"], **tol)
        assert r["p_gg"] == pytest.approx(ref["p_gg"], **tol)
        assert r["df1"] * r["eps_hf"] == pytest.approx(ref["hf_df1"], **tol)
        assert r["p_hf"] == pytest.approx(ref["p_hf"], **tol)
        assert r["W_mauchly"] == pytest.approx(ref["W"], **tol)
        assert r["chi2_mauchly"] == pytest.approx(ref["chi2"], **tol)
        assert r["p_mauchly"] == pytest.approx(ref["p_mauchly"], **tol)


def test_pingouin_documented_examples() -> None:
    # pingouin's rm_anova docstring: one-way F = 12.043878, ng2 = 0.025784 on "rm_anova"
    # (NaN rows dropped, averaged over the other factor); two-way "rm_anova2" F = 33.852,
    # 26.959, 12.632 and interaction eps = 0.727
    one = rm_anova(pg.read_dataset("rm_anova"), dv="DesireToKill", subject="Subject",
                   within="Disgustingness")
    assert one["F"][0] == pytest.approx(12.043878, abs=1e-6)
    assert one["eta2_g"][0] == pytest.approx(0.025784, abs=1e-6)
    two = rm_anova(pg.read_dataset("rm_anova2"), dv="Performance", subject="Subject",
                   within=["Time", "Metric"]).set_index("source")
    assert two["F"].round(3).tolist() == [33.852, 26.959, 12.632]
    assert round(two.loc["Time:Metric", "eps_gg"], 3) == 0.727


def test_obk_within_part_matches_pingouin_and_statsmodels() -> None:
    # O'Brien & Kaiser's data, the 3 x 5 within part (the study's shape), between factors ignored
    df = pd.read_csv(DATA / "obk_long.csv")
    ours = rm_anova(df, dv="value", subject="id", within=["phase", "hour"]).set_index("source")
    ref = pg.rm_anova(df, dv="value", within=["phase", "hour"], subject="id", effsize="ng2")
    sm = AnovaRM(df, "value", "id", within=["phase", "hour"]).fit().anova_table
    for i, source in enumerate(["phase", "hour", "phase:hour"]):
        np.testing.assert_allclose(ours.loc[source, "F"], ref["F"][i], **TOL)
        np.testing.assert_allclose(ours.loc[source, "p_gg"], ref["p_GG_corr"][i], **TOL)
        np.testing.assert_allclose(ours.loc[source, "eta2_g"], ref["ng2"][i], **TOL)
        np.testing.assert_allclose(ours.loc[source, "p_mauchly"], ref["p_spher"][i], **TOL)
        np.testing.assert_allclose(ours.loc[source, "F"], sm.loc[source, "F Value"], **TOL)


# --- the tidy-table front end -------------------------------------------------------------

def _with_repetitions(rng: np.random.Generator, n: int = 8) -> pd.DataFrame:
    rows = []
    for s in range(n):
        u = rng.normal(scale=2.0)
        for a in ("a1", "a2", "a3"):
            for b in (200, 400):
                for rep in range(int(rng.integers(1, 4))):  # 1 to 3 repetitions per cell
                    y = 10 + u + (a == "a2") * 1.5 + (b == 400) * 0.8 + rng.normal()
                    rows.append({"subject": f"P{s}", "a": a, "b": b, "rep": rep, "y": y})
    return pd.DataFrame(rows)


@pytest.mark.parametrize("how", ["mean", "median"])
def test_listwise_deletion_with_repetitions(how: str) -> None:
    df = _with_repetitions(np.random.default_rng(3))
    drop = (df["subject"] == "P2") & (df["a"] == "a3") & (df["b"] == 400)
    df = df[~drop]
    aov = rm_anova(df, dv="y", subject="subject", within=["a", "b"], aggregate=how)
    removed = aov.attrs["removed"]
    assert removed["subject"].tolist() == ["P2"]
    assert "a=a3, b=400" in removed["reason"][0]
    # oracle: aggregate by hand, drop P2, pingouin
    cells = df.groupby(["subject", "a", "b"], as_index=False)["y"].agg(how)
    cells = cells[cells["subject"] != "P2"]
    ref = pg.rm_anova(cells, dv="y", within=["a", "b"], subject="subject", effsize="ng2")
    np.testing.assert_allclose(aov["F"], ref["F"], **TOL)
    np.testing.assert_allclose(aov["eta2_g"], ref["ng2"], **TOL)
    counts = aov.attrs["cell_counts"].set_index(["subject", "a", "b"])
    sizes = df.groupby(["subject", "a", "b"]).size()
    assert counts.loc[("P2", "a3", 400), "n_trials"] == 0
    assert not counts.loc[("P2", "a1", 200), "complete"]
    for key, size in sizes.items():
        assert counts.loc[key, "n_trials"] == size


def test_three_factor_tidy_matches_statsmodels() -> None:
    rng = np.random.default_rng(11)
    Y = _random(rng, 7, (2, 3, 2))
    names = ["F1", "F2", "F3"]
    df = _long(Y, names)
    ours = rm_anova(df, dv="y", subject="subject", within=names).set_index("source")
    sm = AnovaRM(df, "y", "subject", within=names).fit().anova_table
    assert list(ours.index) == ["F1", "F2", "F3", "F1:F2", "F1:F3", "F2:F3", "F1:F2:F3"]
    np.testing.assert_allclose(ours["F"], sm.loc[ours.index, "F Value"], **TOL)


def test_log_transform_is_anova_of_logged_cell_means() -> None:
    df = _with_repetitions(np.random.default_rng(5))
    aov = rm_anova(df, dv="y", subject="subject", within=["a", "b"], transform="log")
    cells = df.groupby(["subject", "a", "b"], as_index=False)["y"].mean()
    cells["y"] = np.log(cells["y"])
    ref = pg.rm_anova(cells, dv="y", within=["a", "b"], subject="subject")
    np.testing.assert_allclose(aov["F"], ref["F"], **TOL)
    assert aov.attrs["transform"]["chosen"] == "log"


def test_log_of_non_positive_values_names_metric_and_count() -> None:
    df = _with_repetitions(np.random.default_rng(5))
    df.loc[df.index[:3], "y"] = [0.0, -1.0, -2.0]
    with pytest.raises(InputError, match=r"y: cannot log-transform: 3 of \d+ values are <= 0"):
        rm_anova(df, dv="y", subject="subject", within=["a", "b"], transform="log")


def test_fewer_than_two_complete_subjects_is_an_error() -> None:
    df = _long(np.arange(12.0).reshape(3, 4), ["A"])
    df = df[~((df["subject"] != "s00") & (df["A"] == "A3"))]
    with pytest.raises(InputError, match="1 subject"):
        rm_anova(df, dv="y", subject="subject", within="A")


def test_bad_inputs_name_the_column_and_row() -> None:
    df = _long(np.arange(12.0).reshape(3, 4), ["A"]).astype({"y": object})
    with pytest.raises(UsageError, match="no column 'z'"):
        rm_anova(df, dv="z", subject="subject", within="A")
    df.loc[5, "y"] = "n/a"
    with pytest.raises(InputError, match=r"column 'y', data row 6: expected a finite number"):
        rm_anova(df, dv="y", subject="subject", within="A")
    df.loc[5, "y"] = -np.inf  # was a ValueError from the ANOVA core, not a message
    with pytest.raises(InputError, match=r"column 'y', data row 6: expected a finite number, "
                                         r"got -inf"):
        rm_anova(df, dv="y", subject="subject", within="A")


# --- invariances ------------------------------------------------------------------------

def _all_stats(aov: pd.DataFrame) -> np.ndarray:
    return aov[list(STATISTICS)].to_numpy(dtype=float)


@pytest.mark.parametrize("seed", range(3))
def test_invariances(seed: int) -> None:
    rng = np.random.default_rng(300 + seed)
    Y = _random(rng, 9, (3, 5))
    df = _long(Y, ["m", "d"])
    base = _all_stats(rm_anova(df, dv="y", subject="subject", within=["m", "d"]))
    # a constant added per subject
    shifted = df.copy()
    shifted["y"] += shifted["subject"].map({s: rng.normal(scale=50) for s in df["subject"]})
    # a permutation of subjects (new names, shuffled rows)
    perm = df.copy()
    names = rng.permutation(df["subject"].unique())
    perm["subject"] = perm["subject"].map(dict(zip(df["subject"].unique(), names, strict=True)))
    perm = perm.sample(frac=1.0, random_state=seed)
    # a relabelling of the levels that changes their order
    relab = df.copy()
    relab["m"] = relab["m"].map({"m0": "z", "m1": "a", "m2": "k"})
    relab["d"] = relab["d"].map({f"d{i}": f"x{(7 * i) % 5}" for i in range(5)})
    # a constant added to every value
    offset = df.assign(y=df["y"] + 1e4)
    for other in (perm, relab, offset, shifted):
        got = _all_stats(rm_anova(other, dv="y", subject="subject", within=["m", "d"]))
        if other is shifted:
            # generalized eta squared has the subjects' SS in its denominator (Bakeman 2005):
            # it is the one statistic that subject offsets must change
            g = list(STATISTICS).index("eta2_g")
            assert not np.allclose(got[:, g], base[:, g])
            got, want = np.delete(got, g, axis=1), np.delete(base, g, axis=1)
        else:
            want = base
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(2, 8), k1=st.integers(2, 4), k2=st.integers(2, 3),
       seed=st.integers(0, 2**31 - 1))
def test_sums_of_squares_add_up_to_the_total(n: int, k1: int, k2: int, seed: int) -> None:
    # the balanced two-way within design partitions the total SS exactly:
    # SS_total = SS_subjects + sum over effects of (SS_effect + SS_error of the effect)
    Y = np.random.default_rng(seed).normal(size=(1, n, k1, k2)) * 3 + 5
    res = rm_anova_batch(Y, within=["A", "B"])
    total = np.sum((Y - Y.mean()) ** 2)
    subj = k1 * k2 * np.sum((Y.mean(axis=(2, 3)) - Y.mean()) ** 2)
    parts = subj + sum(r["SS"][0] + r["SS"][0] * r["df2"][0] / (r["F"][0] * r["df1"][0])
                       for r in res.values())
    assert parts == pytest.approx(total, rel=1e-9)
    for r in res.values():
        assert 1 / r["df1"][0] - 1e-12 <= r["eps_gg"][0] <= r["eps_hf"][0] + 1e-12
        assert r["eps_hf"][0] <= 1.0


@pytest.mark.parametrize("name", ["md_12_1.csv", "attitude.csv", "attitude_long.csv",
                                  "obk_long.csv"])
def test_data_copies_match_the_shared_originals(name: str) -> None:
    # CI puts shared/ beside the repository; elsewhere the copies stand alone
    original = Path(__file__).resolve().parents[2] / "shared" / "datasets" / name
    if not original.is_file():
        pytest.skip(f"{original} not present")
    assert (DATA / name).read_bytes() == original.read_bytes()

