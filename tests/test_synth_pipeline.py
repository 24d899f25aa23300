"""End to end: ``trialstats analyze`` on generated trial logs recovers the generated truth.

The logs come from :func:`trialstats.synth.write_trial_logs`: their D2C, TCT and SE are produced
by paths, speeds and steering along the study's route, and invalid trials by driving too slowly,
so the whole chain (logs -> metrics -> validity -> aggregation -> transforms -> ANOVA ->
pairwise -> scores) is tested against a known truth.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from trialstats.cli import main
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.synth import (
    MetricTruth,
    WithinDesign,
    cell_means,
    compound_symmetry,
    simulate_trials,
    write_trial_logs,
)

#: each fixture writes and analyzes a whole study's logs (seconds): python -m pytest -m slow
pytestmark = pytest.mark.slow

PROTOCOL = load_protocol(bundled_protocol_path())
STUDY = WithinDesign.from_protocol(PROTOCOL)
BASELINE = {"method": "DC", "delay_ms": 0}
METHODS = ["DC", "PTGC", "ePTGC"]
N_SUBJECTS, REPS = 9, 2
DELAY_STEPS = np.arange(5.0)


def _truths(scale: float) -> dict[str, MetricTruth]:
    """``scale`` = 1: large effects (DC worst, ePTGC best, worse with delay); 0: none at all."""
    def truth(base, method, delay, sds, baseline, lognormal=False):
        mu = cell_means(STUDY, base, main={"method": scale * np.asarray(method),
                                           "delay_ms": scale * delay * (DELAY_STEPS - 2)})
        return MetricTruth(mu, compound_symmetry(15, sds[0], sds[1]), trial_sd=sds[2],
                           scale="lognormal" if lognormal else "normal",
                           baseline_mean=base - scale * (baseline if not lognormal else 0.6))
    return {
        "D2C": truth(np.log(250.0), [0.5, 0.0, -0.5], 0.15, (0.2, 0.1, 0.15), 0.6, True),
        "TCT": truth(95.0, [8.0, 0.0, -8.0], 4.0, (6.0, 2.0, 3.0), 15.0),
        "SE": truth(13.0, [3.0, 0.0, -3.0], 1.2, (2.0, 0.6, 1.0), 4.0),
    }


def _run(tmp_path_factory, name: str, scale: float, seed: int):
    """Generate, write and analyze one study; the results and the generated table."""
    base = tmp_path_factory.mktemp(name)
    table = simulate_trials(STUDY, _truths(scale), n_subjects=N_SUBJECTS, repetitions=REPS,
                            invalid_rate=0.05, seed=seed, baseline=BASELINE)
    written = write_trial_logs(table, protocol=PROTOCOL, folder=base / "logs", seed=seed)
    assert main(["analyze", str(base / "logs"), "--out", str(base / "out")]) == 0
    out = {f: pd.read_csv(base / "out" / f"{f}.csv")
           for f in ("metrics", "anova", "pairwise", "descriptives", "scores")}
    return written, out


@pytest.fixture(scope="module")
def large(tmp_path_factory):
    return _run(tmp_path_factory, "large", 1.0, seed=7)


@pytest.fixture(scope="module")
def null(tmp_path_factory):
    return _run(tmp_path_factory, "null", 0.0, seed=8)


def test_every_generated_trial_is_accounted_for(large):
    written, out = large
    metrics = out["metrics"].set_index("file")
    assert sorted(metrics.index) == sorted(written["file"])
    w = written.set_index("file").loc[metrics.index]
    # invalid trials were driven too slowly, and only they are excluded, for that reason
    assert (metrics["valid"].to_numpy() == w["valid"].to_numpy()).all()
    assert set(metrics.loc[~metrics["valid"], "exclusion"]) == {"slow"}
    assert (~w["valid"]).sum() > 0
    ok = w["valid"].to_numpy()
    for col in ("D2C", "TCT", "SE"):
        np.testing.assert_allclose(metrics[col].to_numpy()[ok], w[col].to_numpy()[ok],
                                   rtol=1e-4)


def test_large_effects_are_significant(large):
    _, out = large
    anova = out["anova"].set_index(["metric", "source"])
    for metric in ("D2C", "TCT", "SE"):
        for source in ("method", "delay_ms"):
            assert anova.loc[(metric, source), "p_gg"] < 1e-3, (metric, source)
    # the generated truth is additive on the analysis scale: no interaction to find
    for metric in ("D2C", "TCT", "SE"):
        assert anova.loc[(metric, "method:delay_ms"), "p_gg"] > 0.05 / 3, metric
    transforms = out["anova"].groupby("metric")["transform"].first()
    assert transforms["TCT"] == "none" and transforms["SE"] == "none"  # as the protocol says


def test_the_generated_ordering_of_methods_is_recovered(large):
    _, out = large
    desc = out["descriptives"]
    desc = desc[(desc["scale"] == "analyzed") & ~desc["baseline"].astype(bool)]
    pairs = out["pairwise"]
    method_pairs = pairs[pairs["factor"] == "method"]
    for metric in ("D2C", "TCT", "SE"):
        means = desc[desc["metric"] == metric].groupby("method")["mean"].mean()
        assert means["DC"] > means["PTGC"] > means["ePTGC"], metric
        sub = method_pairs[method_pairs["metric"] == metric]
        assert len(sub) == 15  # 3 pairs at each of 5 delays
        # every pair differs in the generated direction, significantly after Holm
        order = {m: i for i, m in enumerate(METHODS)}
        sign = np.sign(sub["mean_diff"].to_numpy())
        expected = np.where([order[a] < order[b] for a, b in zip(sub["A"], sub["B"],
                                                                 strict=True)], 1.0, -1.0)
        assert (sign == expected).all(), metric
        assert sub["significant"].astype(bool).all(), metric


def test_guided_methods_score_as_improvements(large):
    _, out = large
    scores = out["scores"]
    assert len(scores) == 2 * 5
    eptgc = scores[scores["method"] == "ePTGC"]
    assert (eptgc["P_overall"] > 0).all()
    for metric in ("TCT", "SE"):
        assert (eptgc[f"signed_{metric}"] > 0).all()


def test_no_effect_is_found_where_there_is_none(null):
    _, out = null
    anova = out["anova"]
    # 9 ANOVA tests and 15 Holm families: Bonferroni over them keeps the chance that this check
    # fails on a true null (for any seed) at or below 5% each
    assert (anova["p_gg"] > 0.05 / len(anova)).all(), anova[["metric", "source", "p_gg"]]
    method_pairs = out["pairwise"][out["pairwise"]["factor"] == "method"]
    assert (method_pairs["p_adj"] > 0.05 / 15).all()


def test_power_from_the_pipelines_metrics_table(large, tmp_path, capsys):
    # the metrics.csv of `trialstats analyze` is a pilot for `trialstats power`
    _, out = large
    pilot = tmp_path / "metrics.csv"
    out["metrics"].to_csv(pilot, index=False)
    code = main(["power", "--protocol", str(bundled_protocol_path()), "--pilot", str(pilot),
                 "--participants", "6,9", "--sims", "300", "-o", str(tmp_path / "power.csv")])
    assert code == 0
    assert "D2C: 9 participants, transform log" in capsys.readouterr().out
    curve = pd.read_csv(tmp_path / "power.csv")
    big = curve[(curve["participants"] == 9) & curve["effect"].isin(["method", "delay_ms"])]
    assert (big["power"] > 0.9).all()
