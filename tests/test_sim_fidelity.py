"""Fidelity: simulate the study's whole design and analyze it with the real pipeline.

The simulator talks to the toolkit only through its files: ``simulate_to_dir`` writes the 432
trials, ``trialstats.table.metrics_table`` reads them back and ``trialstats.stats.run_analysis``
runs the study's analysis. Each test is one claim of issue 4 about what the study found
(Section IV of Zhang et al., "A Delay Compensation Framework Based on Eye-Movement for
Teleoperated Ground Vehicles"); the simulator's effects must come from its mechanisms
(no parameter is per method or per delay), so a claim they do not produce is to be marked
here as a strict expected failure rather than written in (none is, at present). Seed 0 is one
of the seeds the calibration passes chose their parameters on (docs/simulator.md), so passing
here is in-sample; ``tests/test_sim_fidelity_seeds.py`` checks seeds the calibration never saw.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from trialstats.pipeline import protocol_analysis
from trialstats.protocol import bundled_protocol_path, load_protocol

pytestmark = pytest.mark.slow
BIG = (600, 800, 1000)


@pytest.fixture(scope="module")
def simulated(tmp_path_factory, fidelity):
    # benchmarks/sim_fidelity.py's study(): simulate_to_dir, metrics_table, run_analysis
    proto = load_protocol(bundled_protocol_path())
    table, res = fidelity.study(proto, 0, tmp_path_factory.mktemp("fidelity") / "logs")
    return proto, table, res


@pytest.fixture(scope="module")
def study(simulated):
    proto, table, _ = simulated
    return proto, table


@pytest.fixture(scope="module")
def analysis(simulated):
    return simulated[2]


def _means(table: pd.DataFrame) -> pd.DataFrame:
    return table[table["valid"]].groupby(["method", "delay_ms"])[["D2C", "TCT", "SE"]].mean()


def test_every_file_is_accounted_for(study) -> None:
    _, table = study
    assert len(table) == 432


def test_all_zero_delay_trials_valid(study) -> None:
    _, table = study
    base = table[table["delay_ms"] == 0]
    assert len(base) == 27 and base["valid"].all()


def test_at_least_85_percent_of_trials_valid(study) -> None:
    _, table = study
    assert table["valid"].mean() >= 0.85  # the study: 395 of 432


@pytest.mark.parametrize("metric", ["D2C", "TCT", "SE"])
def test_direct_control_degrades_with_delay(study, metric) -> None:
    _, table = study
    dc = _means(table).loc["DC", metric]
    values = [dc.loc[d] for d in (0, 200, 400, 600, 800, 1000)]
    assert np.all(np.diff(values) > 0), values


def test_at_most_98_percent_of_trials_valid(study) -> None:
    # the study lost 37 of 432; the simulated operators lose trials to distractions timed on
    # a delayed view (off the road, overcorrection rollovers) and to driving slowly
    _, table = study
    assert table["valid"].mean() <= 0.98


def test_most_exclusions_are_at_large_delays_and_some_leave_the_road(study) -> None:
    # the same distractions come at every delay; judged on an older picture and answered
    # later, they end off the road mostly at large delays
    _, table = study
    invalid = table[~table["valid"]]
    assert "offroad" in set(invalid["exclusion"].str.split(";").explode())
    assert (invalid["delay_ms"] >= 800).mean() > 0.5, invalid[["file", "exclusion"]]


@pytest.mark.parametrize(("method", "metric"), [
    ("PTGC", "TCT"), ("PTGC", "SE"), ("ePTGC", "TCT"), ("ePTGC", "SE")])
def test_guided_methods_beat_direct_control_at_large_delays(study, method, metric) -> None:
    _, table = study
    m = _means(table)[metric]
    for d in BIG:
        assert m.loc[(method, d)] < m.loc[("DC", d)], (d, m.loc[(method, d)], m.loc[("DC", d)])


@pytest.mark.parametrize("metric", ["TCT", "SE"])
def test_eptgc_beats_ptgc_at_large_delays(study, metric) -> None:
    _, table = study
    m = _means(table)[metric]
    for d in BIG:
        assert m.loc[("ePTGC", d)] < m.loc[("PTGC", d)], (d, m.loc[("ePTGC", d)])


def test_eptgc_overall_score_above_ptgc_at_most_delays(analysis) -> None:
    s = analysis.scores.set_index(["method", "delay_ms"])["P_overall"]
    delays = sorted({d for _, d in s.index})
    better = sum(s.loc[("ePTGC", d)] > s.loc[("PTGC", d)] for d in delays)
    assert better > len(delays) / 2, s.to_dict()


@pytest.mark.parametrize(("metric", "source"), [
    (m, s) for m in ("D2C", "TCT", "SE") for s in ("method", "delay_ms", "method:delay_ms")])
def test_anova_effects_significant(analysis, metric, source) -> None:
    aov = analysis.anova.set_index(["metric", "source"])
    assert aov.loc[(metric, source), "p"] < 0.05, aov.loc[(metric, source)].to_dict()


def test_log_d2c_effects_significant(simulated) -> None:
    # the study's Table IV is for log(D2C) whatever a homogeneity test says about this sample
    proto, table, _ = simulated
    metrics = dict(proto.metrics)
    metrics["D2C"] = dataclasses.replace(metrics["D2C"], transform="log")
    res = protocol_analysis(table[table["valid"]].reset_index(drop=True),
                            dataclasses.replace(proto, metrics=metrics))
    aov = res.anova[res.anova["metric"] == "D2C"].set_index("source")
    assert (aov["transform"] == "log").all()
    assert (aov["p"] < 0.05).all(), aov["p"].to_dict()
    assert (aov["p_gg"] < 0.05).all(), aov["p_gg"].to_dict()


@pytest.mark.parametrize(("metric", "source"), [
    (m, s) for m in ("D2C", "TCT", "SE") for s in ("method", "delay_ms", "method:delay_ms")])
def test_anova_effects_significant_greenhouse_geisser(analysis, metric, source) -> None:
    # the report tells readers to read the GG-corrected p, so the claim is checked there too
    aov = analysis.anova.set_index(["metric", "source"])
    assert aov.loc[(metric, source), "p_gg"] < 0.05, aov.loc[(metric, source)].to_dict()
