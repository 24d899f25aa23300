"""The report says what the CSV files say: its numbers are checked against them, cell by cell.

The report is typeset from ``AnalyzeResult.report_data``; these tests read the CSV files the
run wrote and hold every number of the report's tables and APA sentences against them (as the
rounding shown allows). Where ``pdftotext`` exists the typeset PDF is checked too.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pandas as pd
import pytest
from test_pipeline import make_metrics_csv, write_protocol

from trialstats.pipeline import analyze
from trialstats.report import format as fmt
from trialstats.report.render import render_pdf


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    make_metrics_csv(root / "m.csv", n_subjects=6, repetitions=2, seed=3)
    result = analyze(root / "m.csv", protocol=write_protocol(root / "p"), out=root / "out")
    return root / "out", result


def _tables(data: dict) -> list[dict]:
    return [b for b in data["blocks"] if b["kind"] == "table"]


def _table(data: dict, caption_start: str) -> dict:
    hits = [t for t in _tables(data) if t["caption"].startswith(caption_start)]
    assert len(hits) == 1, caption_start
    return hits[0]


def _close(shown: str, value: float) -> bool:
    """Is ``shown`` (as printed) ``value`` rounded to the decimals it shows?"""
    if shown == "< .001":
        return value < 0.001
    text = shown.replace("−", "-")
    if text.startswith("."):
        text = "0" + text
    decimals = len(text.split(".")[1]) if "." in text else 0
    return abs(float(text) - value) <= 0.5 * 10.0 ** -decimals + 1e-12


def test_anova_tables_are_the_csv(run) -> None:
    out, result = run
    anova = pd.read_csv(out / "anova.csv")
    for metric, block in anova.groupby("metric", sort=False):
        label = f"log({metric})" if block["transform"].iloc[0] == "log" else metric
        t = _table(result.report_data, f"Repeated-measures ANOVA of {label} ")
        assert t["header"][:5] == ["effect", "df1", "df2", "F", "p"]
        assert len(t["rows"]) == len(block) == 3
        for row, r in zip(t["rows"], block.itertuples(), strict=True):
            assert row[0] == r.source
            assert _close(row[1], r.df1) and _close(row[2], r.df2)
            assert _close(row[3], r.F) and row[3] == f"{r.F:.2f}"
            assert _close(row[4], r.p) and _close(row[5], r.eps_gg) and _close(row[6], r.p_gg)
            assert _close(row[7], r.eta2_p) and _close(row[8], r.eta2_g)


def test_table_iv_has_the_gg_corrected_p(run) -> None:
    out, result = run
    anova = pd.read_csv(out / "anova.csv")
    t = _table(result.report_data, "Summary of the ANOVAs")
    metrics = list(dict.fromkeys(anova["metric"]))
    for row in t["rows"]:
        source = row[0].replace(" x ", ":")
        for shown, m in zip(row[1:], metrics, strict=True):
            p = anova[(anova.metric == m) & (anova.source == source)]["p_gg"].iloc[0]
            assert _close(shown, p)


def test_table_v_shows_gated_scores_in_percent(run) -> None:
    out, result = run
    scores = pd.read_csv(out / "scores.csv")
    t = _table(result.report_data, "Normalized scores in %")
    delays = [int(d) for d in t["header"][2:]]
    method = None
    checked = 0
    for row in t["rows"]:
        method = row[0] or method
        metric = row[1].removeprefix("P ")
        for shown, d in zip(row[2:], delays, strict=True):
            r = scores[(scores.method == method) & (scores.delay_ms == d)].iloc[0]
            if metric == "overall":
                expected = 100 * r["P_overall"]
            else:
                expected = 100 * r[f"P_{metric}"] if r[f"gate_{metric}"] > 0 else 0.0
            assert _close(shown, expected), (method, metric, d)
            checked += 1
    assert checked == 2 * 4 * 3  # methods x (3 metrics + overall) x delays
    # the overall score is the gated sum (Eq. 10), recomputed here from the CSV
    recomputed = sum(scores[f"gate_{m}"] * scores[f"P_{m}"] for m in ("D2C", "TCT", "SE"))
    np.testing.assert_allclose(scores["P_overall"], recomputed, rtol=1e-12)


def test_descriptives_and_pairs_are_the_csv(run) -> None:
    out, result = run
    desc = pd.read_csv(out / "descriptives.csv")
    raw = desc[(desc.metric == "TCT") & (desc.scale == "raw")]
    t = _table(result.report_data, "Descriptive statistics of TCT")
    assert len(t["rows"]) == len(raw) == 10  # 9 cells and the baseline
    for row in t["rows"]:
        hit = raw[(raw.method == row[0]) & (raw.delay_ms == int(row[1]))]
        assert len(hit) == 1
        r = hit.iloc[0]
        assert int(row[2]) == r.n_subjects and int(row[3]) == r.n_trials
        assert _close(row[4], r["mean"]) and _close(row[5], r["sd"])
        lo, hi = row[6].strip("[]").split(", ")
        assert _close(lo, r.ci_low) and _close(hi, r.ci_high)
    pw = pd.read_csv(out / "pairwise.csv")
    sel = pw[(pw.metric == "SE") & (pw.factor == "method") & (pw.fixed_factor == "delay_ms")]
    t = _table(result.report_data, "Pairwise comparisons of method at each delay_ms for SE")
    assert len(t["rows"]) == len(sel) == 9
    for row, r in zip(t["rows"], sel.itertuples(), strict=True):
        assert row[1] == f"{r.A} - {r.B}"
        assert _close(row[2], r.mean_diff) and _close(row[6], r.p_adj)
        assert row[8] == ("*" if r.significant else "")


def test_accounting_is_the_metrics_csv(run) -> None:
    out, result = run
    metrics = pd.read_csv(out / "metrics.csv", keep_default_na=False)
    t = _table(result.report_data, "Files and trials.")
    counts = dict(t["rows"])
    assert int(counts["files found"]) == len(metrics)
    assert int(counts["valid"]) == int((metrics["valid"].astype(str) == "True").sum())
    n_slow = int(metrics["exclusion"].str.contains("slow").sum())
    assert n_slow == 2 and int(counts["excluded: slow (average speed too low)"]) == n_slow
    cells = _table(result.report_data, "Valid trials / trials found per cell")
    valid = metrics[metrics["valid"].astype(str) == "True"]
    for row in cells["rows"]:
        for shown, d in zip(row[1:], cells["header"][1:], strict=True):
            if not shown:
                continue
            n = int(((valid.method == row[0]) & (valid.delay_ms.astype(int) == int(d))).sum())
            found = int(((metrics.method == row[0]) & (metrics.delay_ms.astype(int) == int(d)))
                        .sum())
            assert shown == f"{n} / {found}"
    listed = _table(result.report_data, "Excluded and unreadable files")
    assert sorted(r[0] for r in listed["rows"]) == \
        sorted(metrics.loc[metrics["valid"].astype(str) != "True", "file"])


def test_apa_sentences_are_built_from_the_anova(run) -> None:
    out, result = run
    anova = pd.read_csv(out / "anova.csv")
    text = " ".join(b["text"] for b in result.report_data["blocks"] if b["kind"] == "par")
    for r in anova.itertuples():
        df1, df2 = r.df1 * r.eps_gg, r.df2 * r.eps_gg
        p = "p < .001" if r.p_gg < 0.001 else f"p = {r.p_gg:.3f}".replace("0.", ".", 1)
        eta = f"{r.eta2_p:.2f}".replace("0.", ".", 1)
        expected = f"F({df1:.2f}, {df2:.2f}) = {r.F:.2f}, {p}, partial eta squared = {eta}"
        assert expected in text, expected


@pytest.mark.skipif(shutil.which("pdftotext") is None, reason="needs poppler's pdftotext")
def test_typeset_pdf_contains_the_numbers(run) -> None:
    out, _ = run
    text = subprocess.run(["pdftotext", "-layout", str(out / "report.pdf"), "-"],
                          capture_output=True, text=True, check=True).stdout
    flat = re.sub(r"\s+", " ", text)
    anova = pd.read_csv(out / "anova.csv")
    for r in anova.itertuples():
        assert f"= {r.F:.2f}," in flat  # the APA sentence
    assert "Greenhouse-Geisser" in flat and "Table V" in flat


def test_format_rules() -> None:
    assert fmt.fmt_p(0.000999) == "< .001"
    assert fmt.fmt_p(0.001) == ".001"
    assert fmt.fmt_p(0.04951) == ".050"
    assert fmt.fmt_p(float("nan")) == fmt.DASH
    assert fmt.fmt_unit(0.7512) == ".75" and fmt.fmt_unit(1.0) == "1.00"
    assert fmt.fmt_num(-0.004, 2) == "0.00" and fmt.fmt_num(2.345, 1) == "2.3"
    assert fmt.fmt_pct(0.415) == "42" and fmt.fmt_pct(0.0) == "0"
    assert fmt.apa_f(1.51, 12.08, 23.41, 0.0001, 0.75) == \
        "F(1.51, 12.08) = 23.41, p < .001, partial eta squared = .75"
    assert fmt.apa_f(2, 16, 3.1, 0.0723, 0.279) == \
        "F(2.00, 16.00) = 3.10, p = .072, partial eta squared = .28"
    assert fmt.decimals_for([0.0]) == 2 and fmt.decimals_for([12.0, 15.0]) == 1


def test_render_is_deterministic_and_prints_markup_literally(tmp_path) -> None:
    data = {"title": "T", "subtitle": "S", "version": "0", "blocks": [
        {"kind": "heading", "level": 1, "text": "A #heading with $math$"},
        {"kind": "par", "text": "*not bold* _not emph_ #emph[x] @ref <lbl>"},
        {"kind": "table", "caption": "c", "header": ["a", "b"], "align": ["l", "r"],
         "rows": [["x", "1"], ["#y", "$2$"]], "bold_rows": [1]},
    ]}
    first, second = render_pdf(data, tmp_path), render_pdf(data, tmp_path)
    assert first == second and first.startswith(b"%PDF")
    assert b"CreationDate" not in first
    if shutil.which("pdftotext"):
        (tmp_path / "r.pdf").write_bytes(first)
        text = subprocess.run(["pdftotext", str(tmp_path / "r.pdf"), "-"], capture_output=True,
                              text=True, check=True).stdout
        assert "*not bold* _not emph_ #emph[x] @ref <lbl>" in text
        assert "$2$" in text and "#y" in text


def test_report_data_is_json(run) -> None:
    _, result = run
    assert json.loads(json.dumps(result.report_data, allow_nan=False)) == result.report_data



def test_pairs_sentence_gives_the_direction_of_each_difference(run) -> None:
    out, result = run
    pw = pd.read_csv(out / "pairwise.csv")
    sel = pw[(pw.metric == "TCT") & (pw.factor == "method") & (pw.A == "DC") & pw.significant]
    assert len(sel) > 0
    sentence = _after_table(result.report_data,
                            "Pairwise comparisons of method at each delay_ms for TCT")["text"]
    assert sentence.startswith("Of the 9 pairwise comparisons")
    for other, grp in sel.groupby("B"):
        part = sentence.split(f"{other} differed from DC at ")[1].split(";")[0]
        for r in grp.itertuples():
            word = "lower" if r.mean_diff > 0 else "higher"  # mean_diff = DC - other
            assert f"{r.fixed_level} ({word})" in part


def _after_table(data: dict, caption_start: str) -> dict:
    blocks = data["blocks"]
    i = next(i for i, b in enumerate(blocks)
             if b["kind"] == "table" and b["caption"].startswith(caption_start))
    return blocks[i + 1]
