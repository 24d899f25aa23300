"""`analyze` with the trial-level mixed model: protocol keys, output files, summary.json,
the report section, scores from the mixed model, and what is said when a fit is simplified."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_pipeline import MINI_PROTOCOL, make_metrics_csv

from trialstats.errors import UsageError
from trialstats.pipeline import analyze
from trialstats.protocol import parse_protocol
from trialstats.report.lmm_section import lmm_blocks
from trialstats.stats.lmm import lmm
from trialstats.stats.lmm_analysis import LMMAnalysis, run_lmm_analysis


def _protocol(folder: Path, **analysis: object) -> Path:
    lines = "\n".join(f"{k} = {json.dumps(v)}" for k, v in analysis.items())
    path = folder / "protocol.toml"
    path.write_text(MINI_PROTOCOL + "[analysis]\n" + lines + "\n", encoding="utf-8")
    return path


def _texts(result) -> list[str]:
    return [str(b.get("text") or b.get("caption") or "") for b in result.report_data["blocks"]]


def test_both_writes_the_tables_summary_and_section(tmp_path: Path) -> None:
    table = make_metrics_csv(tmp_path / "m.csv", n_subjects=5, repetitions=2)
    proto = _protocol(tmp_path, model="both", random="rm_anova", ddf="kenward-roger")
    res = analyze(tmp_path / "m.csv", proto, out=tmp_path / "out")
    out = tmp_path / "out"
    for name in ("lmm.csv", "lmm_emmeans.csv", "lmm_pairwise.csv",
                 "figures/TCT_lmm_emmeans.pdf"):
        assert (out / name).is_file(), name
    got = pd.read_csv(out / "lmm.csv")
    assert list(got.columns) == ["metric", "transform", "ddf", "source", "F", "df1", "df2", "p"]
    assert set(got["ddf"]) == {"satterthwaite", "kenward-roger"}
    assert got.loc[got["metric"] == "D2C", "transform"].eq("log").all()
    # the same numbers as the library on the valid factorial trials, log(D2C) per trial
    valid = table[table["valid"] & ~((table["method"] == "DC") & (table["delay_ms"] == 0))]
    direct = lmm(valid, dv="D2C", within=["method", "delay_ms"], subject="participant",
                 random="rm_anova", ddf=["satterthwaite", "kenward-roger"], transform="log")
    mine = got[got["metric"] == "D2C"].reset_index(drop=True)
    assert np.allclose(mine["F"], direct.anova["F"], rtol=1e-9)
    assert np.allclose(mine["df2"], direct.anova["df2"], rtol=1e-9)
    summary = json.loads((out / "summary.json").read_text())
    fit = summary["lmm"]["fits"]["TCT"]
    assert summary["lmm"]["ddf"] == "kenward-roger" and fit["n_trials"] == len(
        table[table["valid"] & (table["delay_ms"] > 0)])
    assert fit["variances"][-1]["term"] == "Residual" and fit["variances"][-1]["variance"] > 0
    texts = _texts(res)
    assert any(t.startswith("Linear mixed model of log(D2C)") for t in texts)
    assert any("Repeated-measures ANOVA of TCT" in t for t in texts)  # both analyses shown
    emm = pd.read_csv(out / "lmm_emmeans.csv")
    assert len(emm) == 3 * 2 * 9  # metrics x df methods x cells


def test_lmm_only_replaces_the_anova_table_and_can_gate_the_scores(tmp_path: Path) -> None:
    make_metrics_csv(tmp_path / "m.csv", n_subjects=5, repetitions=2)
    proto = _protocol(tmp_path, model="lmm", scores_from="lmm")
    res = analyze(tmp_path / "m.csv", proto, out=tmp_path / "out")
    texts = _texts(res)
    assert not any("Repeated-measures ANOVA of TCT" in t for t in texts)
    assert any(t.startswith("Linear mixed model of TCT") for t in texts)
    pw = pd.read_csv(tmp_path / "out" / "lmm_pairwise.csv")
    pw = pw[(pw["ddf"] == "satterthwaite") & (pw["metric"] == "TCT") & (pw["A"] == "DC")]
    scores = pd.read_csv(tmp_path / "out" / "scores.csv")
    for r in scores.itertuples(index=False):
        hit = pw[(pw["B"] == r.method) & (pw["fixed_level"] == r.delay_ms)].iloc[0]
        better = hit["estimate"] > 0  # DC - method > 0: the method is lower, i.e. better
        assert (r.gate_TCT > 0) == bool(hit["significant"] and better)


@pytest.mark.slow
def test_singular_slopes_are_dropped_and_the_report_says_so(tmp_path: Path) -> None:
    make_metrics_csv(tmp_path / "m.csv", n_subjects=5, repetitions=2)
    proto = _protocol(tmp_path, model="both", random_slopes=["method"])
    res = analyze(tmp_path / "m.csv", proto, out=tmp_path / "out")
    fits = res.lmm.fits
    dropped = [m for m, f in fits.items() if f["notes"]]
    assert dropped  # the simulated table has no subject x method slopes
    m = dropped[0]
    assert "(1 + method | participant)" in fits[m]["requested"]
    assert fits[m]["formula"].endswith("+ (1 | participant)")
    assert any(t.startswith("Fitted instead of what was asked") for t in _texts(res))


def test_a_metric_that_cannot_be_modelled_is_said_not_raised(tmp_path: Path) -> None:
    table = make_metrics_csv(tmp_path / "m.csv", n_subjects=4, repetitions=1)
    from trialstats.protocol import MetricSpec
    from trialstats.stats import run_analysis

    table = table.assign(flat=np.where(table["delay_ms"] == 0, 1.0, 2.0))
    ana = run_analysis(table, subject="participant", within=["method", "delay_ms"],
                       metrics={"TCT": MetricSpec("TCT"), "flat": MetricSpec("flat")},
                       baseline={"method": "DC", "delay_ms": 0})
    res = run_lmm_analysis(table, ana, subject="participant", within=["method", "delay_ms"],
                           metrics=["TCT", "flat"], baseline={"method": "DC", "delay_ms": 0})
    assert res.fits["flat"]["error"] and "without variance" in res.fits["flat"]["error"]
    assert set(res.anova["metric"]) == {"TCT"}
    blocks, _ = lmm_blocks(res, "flat", "flat", 0.05)
    assert "No mixed model of flat" in blocks[-1]["text"]


def test_disagreement_gets_one_sentence() -> None:
    fits = {"TCT": {"error": None, "n_trials": 10, "n_subjects": 2, "notes": [],
                    "formula": "TCT ~ method + (1 | s)", "variances": [
                        {"term": "Residual", "name": "", "variance": 1.0}]}}
    anova = pd.DataFrame([{"metric": "TCT", "transform": "none", "ddf": "satterthwaite",
                           "source": "method", "F": 5.0, "df1": 1, "df2": 8.0, "p": 0.03}])
    agreement = pd.DataFrame([{"metric": "TCT", "source": "method", "p_rm_anova": 0.2,
                               "p_lmm": 0.03, "ddf": "satterthwaite",
                               "significant_rm_anova": False, "significant_lmm": True,
                               "agree": False}])
    res = LMMAnalysis(anova, pd.DataFrame(), pd.DataFrame(), fits, agreement, "intercept", (),
                      "satterthwaite")
    _, sentences = lmm_blocks(res, "TCT", "TCT", 0.05)
    said = [s for s in sentences if "disagree" in s]
    assert len(said) == 1 and "only the mixed model finds it significant" in said[0]


@pytest.mark.parametrize(("text", "key"), [
    ('model = "glmm"', "analysis.model"),
    ('random = "nested"', "analysis.random"),
    ('random_slopes = ["speed"]', "analysis.random_slopes"),
    ('scores_from = "lmm"', "analysis.scores_from"),
    ('model = "both"\nrandom = "rm_anova"\nrandom_slopes = ["method"]', "analysis.random_slopes"),
])
def test_protocol_keys_are_checked(text: str, key: str) -> None:
    with pytest.raises(UsageError, match=key):
        parse_protocol(MINI_PROTOCOL + "[analysis]\n" + text + "\n")
