"""The trial-level LMM against R (lme4 1.1, lmerTest 3.1, pbkrtest 0.5, emmeans 1.8): values
stored by tests/data/lmm_reference.R, from the tables of tests/data/make_lmm_data.py."""

from __future__ import annotations

import importlib
import itertools
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from trialstats.errors import InputError, UsageError
from trialstats.stats import rm_anova
from trialstats.stats.lmm import lmm

DATA = Path(__file__).parent / "data"
WITHIN = ["method", "delay_ms"]
DDF = {"Satterthwaite": "satterthwaite", "Kenward-Roger": "kenward-roger"}
CASES = [("balanced", "intercept"), ("balanced", "rm_anova"), ("missing", "intercept"),
         ("missing", "rm_anova"), ("slopes", "slopes"), ("slopes", "intercept"),
         ("unequal", "intercept"), ("unequal", "rm_anova")]


def _ref(name: str) -> pd.DataFrame:
    ref = pd.read_csv(DATA / f"lmm_reference_{name}.csv")
    if "ddf" in ref:
        ref["ddf"] = ref["ddf"].map(DDF)
    return ref


_FITS: dict[tuple[str, str], object] = {}


def _fit(dataset: str, model: str):
    if (dataset, model) not in _FITS:
        data = pd.read_csv(DATA / f"lmm_{dataset}.csv")
        _FITS[dataset, model] = lmm(
            data, dv="y", within=WITHIN, subject="subject",
            random="intercept" if model == "slopes" else model,
            random_slopes=["method"] if model == "slopes" else (),
            ddf=["satterthwaite", "kenward-roger"])
    return _FITS[dataset, model]


def _rel(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a / b - 1)))


@pytest.mark.parametrize(("dataset", "model"), CASES)
def test_fit_and_F_tests_match_lmerTest_and_pbkrtest(dataset: str, model: str) -> None:
    res = _fit(dataset, model)
    assert res.notes == []  # none of these fits is singular, in R either
    fit = _ref("fit")
    fit = fit[(fit["dataset"] == dataset) & (fit["model"] == model)].set_index("what")["value"]
    assert res.deviance == pytest.approx(fit["deviance"], rel=1e-9)
    assert res.sigma == pytest.approx(fit["sigma"], rel=1e-5)
    ref = _ref("anova")
    ref = ref[(ref["dataset"] == dataset) & (ref["model"] == model)]
    ref = ref.assign(source=ref["source"].str.replace("delay", "delay_ms"))
    got = res.anova.merge(ref, on=["ddf", "source"], suffixes=("", "_R"))
    assert len(got) == 6  # 3 terms x 2 df methods
    assert (got["df1"] == got["df1_R"]).all()
    for col in ("F", "df2", "p"):
        assert _rel(got[col], got[f"{col}_R"]) < 1e-4, col


@pytest.mark.parametrize(("dataset", "model"), CASES)
def test_marginal_means_and_contrasts_match_emmeans(dataset: str, model: str) -> None:
    res = _fit(dataset, model)
    ref = _ref("emmeans")
    ref = ref[(ref["dataset"] == dataset) & (ref["model"] == model)]
    got = res.emmeans.merge(ref, on=["ddf", "method", "delay_ms"], suffixes=("", "_R"))
    assert len(got) == 2 * 15
    assert _rel(got["emmean"], got["emmean_R"]) < 1e-6
    assert _rel(got["SE"], got["SE_R"]) < 1e-6
    assert _rel(got["df"], got["df_R"]) < 1e-4
    ref = _ref("pairs")
    ref = ref[(ref["dataset"] == dataset) & (ref["model"] == model)].copy()
    ref[["A", "B"]] = ref["contrast"].str.split(" - ", expand=True)
    pw = res.pairwise.rename(columns={"fixed_level": "delay_ms"})
    got = pw.merge(ref, on=["ddf", "delay_ms", "A", "B"], suffixes=("", "_R"))
    assert len(got) == 2 * 15
    assert np.max(np.abs(got["estimate"] - got["estimate_R"])) < 1e-6
    assert _rel(got["SE"], got["SE_R"]) < 1e-6
    assert _rel(got["df"], got["df_R"]) < 1e-4
    assert _rel(got["t"], got["t_R"]) < 1e-6
    assert _rel(got["p_adj"], got["p_holm"]) < 1e-4


def test_rm_anova_structure_equals_the_rm_anova_on_balanced_data() -> None:
    data = pd.read_csv(DATA / "lmm_balanced.csv")
    aov = rm_anova(data, dv="y", subject="subject", within=WITHIN).set_index("source")
    r_aov = pd.read_csv(DATA / "lmm_reference_aov.csv")
    r_aov["source"] = r_aov["source"].str.replace("delay", "delay_ms")
    r_aov = r_aov.set_index("source")
    res = _fit("balanced", "rm_anova").anova
    # Kenward-Roger's df are closed-form; Satterthwaite's come from numerical derivatives of
    # the deviance, as in lmerTest (whose own df here is 15.999996 for 16)
    for ddf, tol in (("satterthwaite", 1e-5), ("kenward-roger", 1e-6)):
        got = res[res["ddf"] == ddf].set_index("source")
        for src in aov.index:
            for col in ("F", "df1", "df2", "p"):
                # trialstats' own RM-ANOVA and R's aov with error strata
                assert got.loc[src, col] == pytest.approx(aov.loc[src, col], rel=tol)
                assert got.loc[src, col] == pytest.approx(r_aov.loc[src, col], rel=tol)


def test_intercept_only_pools_the_strata_and_differs_from_the_anova() -> None:
    aov = rm_anova(pd.read_csv(DATA / "lmm_balanced.csv"), dv="y", subject="subject",
                   within=WITHIN).set_index("source")
    got = _fit("balanced", "intercept").anova.set_index("source")
    assert got.loc["method", "df2"].min() > 10 * aov.loc["method", "df2"]


def test_log_transform_is_per_trial_and_results_are_reproducible() -> None:
    data = pd.read_csv(DATA / "lmm_missing.csv")
    a = lmm(data, dv="y", within=WITHIN, subject="subject", transform="log")
    b = lmm(data.assign(y=np.log(data["y"])), dv="y", within=WITHIN, subject="subject")
    pd.testing.assert_frame_equal(a.anova, b.anova)
    c = lmm(data.sample(frac=1.0, random_state=3), dv="y", within=WITHIN, subject="subject",
            transform="log")
    # row order only changes rounding: the df come from finite differences of the deviance
    pd.testing.assert_frame_equal(a.anova, c.anova, rtol=1e-6)


def _no_slopes(seed: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(6):
        u = rng.normal(0, 2)
        for m, d, _ in itertools.product("abc", [1, 2], [1, 2]):
            rows.append({"subject": s, "method": m, "delay": d, "y": 10 + u + rng.normal()})
    return pd.DataFrame(rows)


def test_singular_slopes_are_dropped_and_said() -> None:
    data = _no_slopes(0)
    res = lmm(data, dv="y", within=["method", "delay"], subject="subject",
              random_slopes=["method"])
    assert res.requested == "y ~ method * delay + (1 + method | subject)"
    assert res.formula == "y ~ method * delay + (1 | subject)"
    assert "singular fit" in res.notes[0] and "random slopes were dropped" in res.notes[0]
    plain = lmm(data, dv="y", within=["method", "delay"], subject="subject")
    pd.testing.assert_frame_equal(res.anova, plain.anova)


def test_zero_variance_terms_are_dropped_and_said() -> None:
    res = lmm(_no_slopes(1), dv="y", within=["method", "delay"], subject="subject",
              random="rm_anova")
    assert "subject:method)" not in res.formula and "(1 | subject)" in res.formula
    assert res.notes and "estimated as 0; the term was dropped" in res.notes[0]


def test_bad_input_gives_one_line_messages() -> None:
    data = pd.read_csv(DATA / "lmm_missing.csv")
    one = data[data["method"] == "DC"]
    with pytest.raises(InputError, match="factor 'method' has 1 level"):
        lmm(one, dv="y", within=WITHIN, subject="subject")
    with pytest.raises(InputError, match="without variance"):
        lmm(data.assign(y=5.0), dv="y", within=WITHIN, subject="subject")
    with pytest.raises(UsageError, match="random: expected one of"):
        lmm(data, dv="y", within=WITHIN, subject="subject", random="nested")
    with pytest.raises(UsageError, match="random_slopes"):
        lmm(data, dv="y", within=WITHIN, subject="subject", random_slopes=["speed"])
    with pytest.raises(InputError, match="no trial"):
        lmm(data[~((data["method"] == "DC") & (data["delay_ms"] == 200))], dv="y",
            within=WITHIN, subject="subject")
    with pytest.raises(InputError, match=r"value\(s\) <= 0"):
        lmm(data.assign(y=data["y"] - 70), dv="y", within=WITHIN, subject="subject",
            transform="log")
    # a subject with a single trial is kept and said
    lone = pd.concat([data, pd.DataFrame([{"subject": "s99", "method": "DC",
                                           "delay_ms": 200, "y": 70.0}])])
    res = lmm(lone, dv="y", within=WITHIN, subject="subject")
    assert res.n_subjects == 10 and "s99 have a single trial" in res.notes[0]


def test_slopes_on_two_subjects_cannot_be_estimated_and_are_simplified() -> None:
    data = pd.read_csv(DATA / "lmm_slopes.csv")
    two = data[data["subject"].isin(["s01", "s02"])]
    res = lmm(two, dv="y", within=WITHIN, subject="subject", random_slopes=["method"])
    assert "(1 + method | subject)" not in res.formula and res.notes


@pytest.mark.slow
def test_a_flat_start_still_reaches_the_optimum() -> None:
    # a null dataset of benchmarks/mc_lmm.py (seed 2026, no. 128) on which L-BFGS-B with a
    # finite-difference gradient stopped far from the optimum (theta_4 = 0.014)
    data = pd.read_csv(DATA / "lmm_flat_start.csv")
    res = lmm(data, dv="y", within=["method", "delay"], subject="subject", random="rm_anova")
    assert res.notes == []
    from scipy import optimize

    from trialstats.stats.lmm_ddf import fixed_design
    from trialstats.stats.lmm_fit import Model

    codes = np.column_stack([pd.Categorical(data[f]).codes for f in ["method", "delay"]])
    subj = pd.Categorical(data["subject"]).codes
    X, _ = fixed_design(codes, ["method", "delay"], [3, 5])
    lmm_module = importlib.import_module("trialstats.stats.lmm")  # the name is the function
    terms = lmm_module._terms_for("rm_anova", [], codes, subj, ["method", "delay"], [3, 5], True)
    model = Model(X, data["y"].to_numpy(), subj, terms)
    # an independent optimiser (Nelder-Mead, no gradient) finds the same criterion
    nm = optimize.minimize(model.profiled, np.ones(4), method="Nelder-Mead",
                           options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20000})
    assert res.deviance == pytest.approx(nm.fun, rel=1e-11)
    assert np.allclose(res.theta, np.abs(nm.x), rtol=1e-4)
