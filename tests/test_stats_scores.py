"""Normalized scores (Eq. 9-10): Table V of the paper, the gate, and run_analysis end to end."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from trialstats.errors import InputError, UsageError
from trialstats.options import AnalysisOptions
from trialstats.protocol import Factor, MetricSpec
from trialstats.stats import normalized_scores, overall, run_analysis, score

METRICS = {m: MetricSpec(m) for m in ("D2C", "TCT", "SE")}

#: Table V (percent) at 400, 600, 800, 1000 ms (Zhang et al., "A Delay Compensation Framework
#: Based on Eye-Movement for Teleoperated Ground Vehicles"); 0 = not significant, gated out
TABLE_V = {
    "PTGC": {"D2C": [41, 59, 60, 35], "TCT": [48, 49, 33, 21], "SE": [0, 38, 28, 23],
             "overall": [30, 49, 41, 27]},
    "ePTGC": {"D2C": [82, 57, 44, 27], "TCT": [98, 83, 68, 45], "SE": [0, 73, 70, 50],
              "overall": [60, 71, 61, 41]},
}
DELAYS = [400, 600, 800, 1000]


def _table_v_inputs() -> tuple[pd.DataFrame, dict[str, float], pd.DataFrame]:
    """Means and comparisons that give Table V's per-metric rows: r_0 = 10, r_d = 20 and
    r_c = r_d - P * (r_d - r_0); the "0" entries are a small, non-significant change."""
    means, comps = [], []
    for m in METRICS:
        for d in DELAYS:
            means.append({"metric": m, "method": "DC", "delay": d, "mean": 20.0})
            for c, rows in TABLE_V.items():
                P = rows[m][DELAYS.index(d)] / 100
                significant = P > 0
                r_c = 20.0 - 10.0 * (P if significant else 0.05)
                means.append({"metric": m, "method": c, "delay": d, "mean": r_c})
                comps.append({"metric": m, "method": c, "delay": d, "mean_diff": r_c - 20.0,
                              "significant": significant})
    return pd.DataFrame(means), dict.fromkeys(METRICS, 10.0), pd.DataFrame(comps)


def test_table_v_overall_rows_from_per_metric_rows_and_gates() -> None:
    means, base, comps = _table_v_inputs()
    out = normalized_scores(means, base, comps, method="method", delay="delay",
                            reference="DC", metrics=METRICS).set_index(["method", "delay"])
    for c, rows in TABLE_V.items():
        for i, d in enumerate(DELAYS):
            r = out.loc[(c, d)]
            for m in METRICS:
                shown = rows[m][i]
                assert r[f"gate_{m}"] == pytest.approx(1 / 3 if shown else 0.0)
                if shown:
                    assert 100 * r[f"P_{m}"] == pytest.approx(shown)
            # the table's per-metric entries are rounded to whole percent, and so is the
            # overall: (a + b + c) / 3 of rounded entries is within 0.5 + 0.5 of the printed one
            assert abs(100 * r["P_overall"] - rows["overall"][i]) <= 1.0
    # exactly reproduced where no rounding carries over, e.g. ePTGC at 400 ms: (82 + 98 + 0) / 3
    assert 100 * out.loc[("ePTGC", 400), "P_overall"] == pytest.approx(60.0)
    assert 100 * out.loc[("ePTGC", 600), "P_overall"] == pytest.approx(71.0)


def test_significantly_worse_is_gated_out_and_signed_negative() -> None:
    means = pd.DataFrame({"metric": "SE", "method": ["DC", "X"], "delay": 800,
                          "mean": [30.0, 36.0]})
    comps = pd.DataFrame({"metric": ["SE"], "method": ["X"], "delay": [800],
                          "mean_diff": [6.0], "significant": [True]})
    out = normalized_scores(means, {"SE": 20.0}, comps, method="method", delay="delay",
                            reference="DC", metrics={"SE": MetricSpec("SE")}).iloc[0]
    assert out["P_SE"] == pytest.approx(0.6)       # Eq. 9's absolute value alone: "60%"
    assert out["signed_SE"] == pytest.approx(-0.6)
    assert out["gate_SE"] == 0.0 and out["P_overall"] == 0.0


def test_higher_is_better_direction() -> None:
    means = pd.DataFrame({"metric": "speed", "method": ["DC", "X"], "delay": 800,
                          "mean": [30.0, 36.0]})
    comps = pd.DataFrame({"metric": ["speed"], "method": ["X"], "delay": [800],
                          "mean_diff": [6.0], "significant": [True]})
    spec = {"speed": MetricSpec("speed", direction="higher", weight=0.5)}
    out = normalized_scores(means, {"speed": 40.0}, comps, method="method", delay="delay",
                            reference="DC", metrics=spec).iloc[0]
    assert out["signed_speed"] == pytest.approx(0.6) and out["gate_speed"] == 0.5
    assert out["P_overall"] == pytest.approx(0.3)


def test_score_closed_forms() -> None:
    P, signed = score([15.0, 25.0, 20.0], 20.0, 10.0)
    np.testing.assert_allclose(P, [0.5, 0.5, 0.0])
    np.testing.assert_allclose(signed, [0.5, -0.5, 0.0])
    P, signed = score(1.0, 2.0, 2.0)
    assert np.isnan(P) and np.isnan(signed)
    assert float(overall({"a": np.nan, "b": 0.5}, {"a": 0.0, "b": 1.0})) == 0.5


def _study_table(seed: int = 0, n: int = 9) -> pd.DataFrame:
    """A study-shaped table: DC degrades with delay, the guided methods less so; 3 reps."""
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(n):
        u = rng.normal(scale=3.0)
        for m, slope in (("DC", 20.0), ("PTGC", 10.0), ("ePTGC", 4.0)):
            for d in (200, 400, 600, 800, 1000):
                for rep in range(3):
                    t = 60 + u + slope * d / 1000 + rng.normal(scale=1.0)
                    rows.append({"subject": f"P{s}", "method": m, "delay_ms": d, "rep": rep,
                                 "TCT": t, "SE": 5 + t / 20 + rng.normal(scale=0.2)})
        for rep in range(3):
            t = 60 + u + rng.normal(scale=1.0)
            rows.append({"subject": f"P{s}", "method": "DC", "delay_ms": 0, "rep": rep,
                         "TCT": t, "SE": 5 + t / 20 + rng.normal(scale=0.2)})
    return pd.DataFrame(rows)


def test_run_analysis_scores_follow_from_the_table() -> None:
    table = _study_table()
    table = table.drop(index=table.index[(table["subject"] == "P3")
                                         & (table["method"] == "ePTGC")
                                         & (table["delay_ms"] == 600)])
    metrics = {"TCT": MetricSpec("TCT"), "SE": MetricSpec("SE", transform="log")}
    res = run_analysis(table, subject="subject", within=["method", "delay_ms"], metrics=metrics,
                       baseline={"method": "DC", "delay_ms": 0},
                       method=Factor("method", ("DC", "PTGC", "ePTGC"), "DC"),
                       delay="delay_ms")
    assert set(res.removed.loc[res.removed["subject"] == "P3", "metric"]) == {"TCT", "SE"}
    kept = table[table["subject"] != "P3"]
    # oracle: pandas group means of subject x cell means, baseline mean of subject means
    cell = kept.groupby(["subject", "method", "delay_ms"])["TCT"].mean()
    r = cell.groupby(["method", "delay_ms"]).mean()
    r0 = r.loc[("DC", 0)]
    got = res.scores.set_index(["method", "delay_ms"])
    for c in ("PTGC", "ePTGC"):
        for d in (200, 400, 600, 800, 1000):
            want = abs(r[(c, d)] - r[("DC", d)]) / abs(r[("DC", d)] - r0)
            assert got.loc[(c, d), "P_TCT"] == pytest.approx(want, rel=1e-12)
            pw = res.pairwise[(res.pairwise["metric"] == "TCT")
                              & (res.pairwise["factor"] == "method")
                              & (res.pairwise["fixed_level"] == d)
                              & (res.pairwise["A"] == "DC") & (res.pairwise["B"] == c)].iloc[0]
            gate = 1 / 3 if pw["significant"] and pw["mean_diff"] > 0 else 0.0
            assert got.loc[(c, d), "gate_TCT"] == pytest.approx(gate)
    np.testing.assert_allclose(got["P_overall"],
                               sum(got[f"gate_{m}"] * got[f"P_{m}"] for m in metrics))
    # baseline rows are out of the ANOVA, in the descriptives and the counts
    assert res.anova.groupby("metric")["df2"].max().tolist() == [8 * 7, 8 * 7]  # 8 kept
    desc = res.descriptives
    b = desc[desc["baseline"] & (desc["metric"] == "TCT") & (desc["scale"] == "raw")].iloc[0]
    assert b["mean"] == pytest.approx(r0) and b["n_subjects"] == 8 and b["n_trials"] == 24
    logged = desc[(desc["metric"] == "SE") & (desc["scale"] == "analyzed") & ~desc["baseline"]]
    se = np.log(kept.groupby(["subject", "method", "delay_ms"])["SE"].mean())
    se = se.drop(index=0, level="delay_ms").groupby(["method", "delay_ms"]).mean()
    np.testing.assert_allclose(logged["mean"], se.to_numpy(), rtol=1e-12)
    counts = res.cell_counts
    assert counts[(counts["metric"] == "TCT") & counts["baseline"]]["n_trials"].sum() == 27
    assert set(res.to_frames()) == {"anova", "pairwise", "simple_effects", "assumptions",
                                    "transforms", "descriptives", "scores", "cell_counts",
                                    "removed"}


def test_run_analysis_is_deterministic_and_row_order_free() -> None:
    table = _study_table(1)
    kw = dict(subject="subject", within=["method", "delay_ms"], metrics={"TCT": METRICS["TCT"]},
              baseline={"method": "DC", "delay_ms": 0}, method="method", delay="delay_ms",
              reference="DC")
    a = run_analysis(table, **kw)
    b = run_analysis(table.sample(frac=1.0, random_state=3), **kw)
    for name, frame in a.to_frames().items():
        pd.testing.assert_frame_equal(frame, b.to_frames()[name], check_exact=False,
                                      rtol=1e-12, obj=name)


def test_run_analysis_without_baseline_has_no_scores_and_checks_arguments() -> None:
    table = _study_table(2)
    table = table[table["delay_ms"] != 0]
    res = run_analysis(table, subject="subject", within=["method", "delay_ms"],
                       metrics={"TCT": METRICS["TCT"]})
    assert res.scores.empty and len(res.anova) == 3
    with pytest.raises(UsageError, match="reference"):
        run_analysis(table, subject="subject", within=["method", "delay_ms"],
                     metrics={"TCT": METRICS["TCT"]}, baseline={"method": "DC", "delay_ms": 0},
                     method="method", delay="delay_ms")
    with pytest.raises(UsageError, match="p_adjust"):
        run_analysis(table, subject="subject", within=["method", "delay_ms"],
                     metrics={"TCT": METRICS["TCT"]}, options=AnalysisOptions(p_adjust="tukey"))


def test_protocol_factors_fix_the_levels_so_a_level_without_rows_is_not_dropped() -> None:
    rng = np.random.default_rng(0)
    rows = [{"subject": s, "method": m, "delay": d, "TCT": 60 + d / 100 + rng.normal()}
            for s in range(6) for m in ("DC", "E") for d in (200, 400, 600)]
    table = pd.DataFrame(rows)
    table = table[table["delay"] != 600]  # e.g. every 600 ms trial excluded
    metrics = {"TCT": MetricSpec("TCT")}
    # by name: the levels present, a 2 x 2 design (df1 of delay = 1)
    res = run_analysis(table, subject="subject", within=["method", "delay"], metrics=metrics)
    assert res.anova.set_index("source").loc["delay", "df1"] == 1.0
    # by protocol factor: the design's 2 x 3 cells, and nobody has the 600 ms ones
    within = [Factor("method", ("DC", "E")), Factor("delay", (200, 400, 600))]
    with pytest.raises(InputError, match=r"0 subject\(s\) have a value in every one of the 6 "
                       r"cells .* no subject has a value in method=DC, delay=600; method=E, "
                       r"delay=600"):
        run_analysis(table, subject="subject", within=within, metrics=metrics)
    # and with every level present, factors and names give the same analysis
    full = pd.DataFrame(rows)
    by_name = run_analysis(full, subject="subject", within=["method", "delay"], metrics=metrics)
    by_factor = run_analysis(full, subject="subject", within=within, metrics=metrics)
    pd.testing.assert_frame_equal(by_name.anova, by_factor.anova)
