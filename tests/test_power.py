"""Power: vectorized tests against scipy/statsmodels, analytic power against closed forms,
effects files and pilots, and the ``trialstats power`` command."""

from __future__ import annotations

from unittest import mock

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy import stats
from statsmodels.stats.multitest import multipletests

from trialstats.cli import main
from trialstats.errors import UsageError
from trialstats.power import (
    adjust_batch,
    analytic_power,
    holm_adjust,
    noncentrality,
    paired_t_pvalues,
    power_curve,
    smallest_n,
)
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.synth import MetricTruth, WithinDesign, cell_means, compound_symmetry
from trialstats.synth.effects import fit_pilot, load_effects
from trialstats.synth.tidy import simulate_trials

PROTOCOL = load_protocol(bundled_protocol_path())
STUDY = WithinDesign.from_protocol(PROTOCOL)
EFFECTS = bundled_protocol_path().parents[2] / "protocols" / "eptgc_effects.toml"
floats = st.floats(-100, 100, allow_nan=False, allow_infinity=False)


@given(arrays(float, (3, 7), elements=floats), arrays(float, (3, 7), elements=floats))
@settings(max_examples=40, deadline=None)
def test_paired_t_matches_scipy(a, b):
    ours = paired_t_pvalues(a - b)
    for i in range(3):
        if np.std(a[i] - b[i]) < 1e-9:
            continue  # zero variance: both are nan or 0/0 conventions; not a test case
        ref = stats.ttest_rel(a[i], b[i]).pvalue
        assert ours[i] == pytest.approx(ref, rel=1e-9, abs=1e-12)


@pytest.mark.filterwarnings("ignore:divide by zero:RuntimeWarning")  # statsmodels' sidak, p=1
@pytest.mark.parametrize("method", ["holm", "bonferroni", "sidak", "fdr_bh"])
@given(p=arrays(float, (3, 5), elements=st.floats(0, 1)))
@settings(max_examples=25, deadline=None)
def test_every_adjustment_matches_statsmodels(method, p):
    ours = adjust_batch(p, method)
    # statsmodels' Holm ends with gc.collect(), a full collection of this test process's heap
    # per call (14 s of the suite for these 75 calls); the values do not depend on it
    with mock.patch("gc.collect", lambda *args: 0):
        for i in range(len(p)):
            np.testing.assert_allclose(ours[i], multipletests(p[i], method=method)[1],
                                       atol=1e-10)
    if method == "holm":  # the name the Monte Carlo tests use
        np.testing.assert_array_equal(holm_adjust(p), ours)


def test_noncentrality_is_the_textbook_formula():
    alpha = np.array([0.4, 0.0, -0.4])
    mu = cell_means(STUDY, 7.0, main={"method": alpha})
    cov = compound_symmetry(15, subject_sd=3.0, residual_sd=0.8)
    # lambda = n b sum(alpha^2) / sigma^2 (Cohen 1988; Maxwell & Delaney), b = 5 delays
    assert noncentrality(STUDY, mu, cov, 9, "method") == pytest.approx(
        9 * 5 * np.sum(alpha**2) / 0.64)
    assert noncentrality(STUDY, mu, cov, 9, "delay_ms") == pytest.approx(0.0, abs=1e-20)


def test_two_level_power_equals_noncentral_t_power():
    # one within factor with two levels: F = t^2 of the paired t test, so the noncentral F
    # power must equal the two-sided noncentral t power with delta = sqrt(n) * diff / sd_diff
    d = WithinDesign.from_levels({"method": ["DC", "ePTGC"]})
    cov = np.array([[4.0, 2.5], [2.5, 3.0]])
    mu = np.array([10.0, 9.0])
    n = 12
    sd_diff = np.sqrt(4.0 + 3.0 - 2 * 2.5)
    delta = np.sqrt(n) * 1.0 / sd_diff
    crit = stats.t.isf(0.025, n - 1)
    expected = stats.nct.sf(crit, n - 1, delta) + stats.nct.cdf(-crit, n - 1, delta)
    assert analytic_power(d, mu, cov, n, "method") == pytest.approx(expected, rel=1e-6)


def test_power_curve_under_the_null_is_alpha_and_seeded():
    truth = {"TCT": MetricTruth(np.zeros(STUDY.shape), compound_symmetry(15, 1.0, 1.0))}
    kw = dict(n_subjects=[6, 9], sims=3000, seed=4, method="method", reference="DC",
              delay="delay_ms")
    a = power_curve(STUDY, truth, **kw)
    assert a.equals(power_curve(STUDY, truth, **kw))
    lo, hi = stats.binom.interval(0.99, 3000, 0.05)
    anova = a[a["kind"] == "anova"]
    assert anova["power_uncorrected"].between(lo / 3000, hi / 3000).all()
    assert (anova["power"] <= hi / 3000).all()
    pairwise = a[a["kind"] == "pairwise"]
    assert len(pairwise) == 2 * 10  # 2 methods vs DC at 5 delays, for 2 counts
    assert (pairwise["power"] <= hi / 3000).all()  # Holm: each at most alpha


def test_smallest_n_reads_the_curve():
    curve = pd.DataFrame({"metric": "m", "effect": "e", "kind": "anova",
                          "participants": [6, 9, 12], "power": [0.5, 0.81, 0.9]})
    assert smallest_n(curve)["n_needed"].tolist() == [9]
    assert smallest_n(curve, 0.95)["n_needed"].isna().all()


def test_example_effects_file_reproduces_its_means():
    truths = load_effects(EFFECTS, PROTOCOL)
    assert list(truths) == ["D2C", "TCT", "SE"]
    tct = truths["TCT"]
    assert tct.means.shape == (3, 5) and tct.means[0, 4] == 115.0
    # variance of a subject-cell mean: 8^2 + 3^2 + 6^2 / 3
    assert tct.cov[0, 0] == pytest.approx(64 + 9 + 12)
    assert tct.cov[0, 1] == pytest.approx(64)


@pytest.mark.parametrize(("text", "message"), [
    ("[metrics.TCT]\ngrand_mean = 1\nsubject_sd = 1\nresidual_sd = 1\nfoo = 2\n",
     "unknown key 'metrics.TCT.foo'"),
    ("[metrics.TCT]\nmeans = [[1, 2], [3, 4]]\nsubject_sd = 1\nresidual_sd = 1\n",
     "key 'metrics.TCT.means': expected 3 x 5 numbers"),
    ("[metrics.TCT]\ngrand_mean = 1\nsubject_sd = 1\n", "missing required key "
     "'metrics.TCT.residual_sd'"),
    ("[metrics.TCT]\ngrand_mean = 1\nmain.speed = [1, 2]\nsubject_sd = 1\nresidual_sd = 1\n",
     "key 'metrics.TCT.main.speed': expected a factor"),
    ("[metrics.TCT]\ngrand_mean = 1\nsubject_sd = 1\nresidual_sd = 1\nar1 = { rho = 2 }\n",
     "ar1.rho"),
    ("metrics = 3\n", "missing required table"),
])
def test_bad_effects_files_name_the_file_and_key(tmp_path, text, message):
    path = tmp_path / "spec.toml"
    path.write_text(text)
    with pytest.raises(UsageError, match=message) as err:
        load_effects(path, PROTOCOL)
    assert str(path) in str(err.value)


def _pilot_table(n_subjects: int, seed: int) -> pd.DataFrame:
    mu = cell_means(STUDY, 80.0, main={"method": [4.0, 0.0, -4.0]})
    truth = MetricTruth(mu, compound_symmetry(15, 6.0, 2.0), trial_sd=3.0, baseline_mean=70.0)
    df = simulate_trials(STUDY, {"TCT": truth}, n_subjects=n_subjects, repetitions=3,
                         invalid_rate=0.05, seed=seed, baseline={"method": "DC", "delay_ms": 0})
    df.insert(0, "file", [f"trial_{i:04d}.csv" for i in range(len(df))])
    return df


def test_fit_pilot_gives_the_means_and_covariance_of_subject_cell_means():
    pilot = _pilot_table(9, seed=8)
    truths, info = fit_pilot(pilot, protocol=PROTOCOL, metrics=["TCT"])
    assert info["TCT"] == {"participants": 9, "transform": "none", "removed": []}
    valid = pilot[pilot["valid"] & (pilot["delay_ms"] != 0)]
    wide = valid.pivot_table(index="participant", columns=["method", "delay_ms"],
                             values="TCT", aggfunc="mean")
    wide = wide[[(m, d) for m in ["DC", "PTGC", "ePTGC"] for d in [200, 400, 600, 800, 1000]]]
    np.testing.assert_allclose(truths["TCT"].means.ravel(), wide.mean().to_numpy())
    np.testing.assert_allclose(truths["TCT"].cov, np.cov(wide.to_numpy(), rowvar=False))


def test_fit_pilot_leaves_out_incomplete_participants():
    pilot = _pilot_table(5, seed=9)
    pilot.loc[(pilot["participant"] == "P02") & (pilot["method"] == "PTGC")
              & (pilot["delay_ms"] == 600), "valid"] = False
    truths, info = fit_pilot(pilot, protocol=PROTOCOL, metrics=["TCT"])
    assert info["TCT"]["participants"] == 4 and info["TCT"]["removed"] == ["P02"]
    kept = pilot[(pilot["participant"] != "P02") & pilot["valid"] & (pilot["delay_ms"] > 0)]
    assert truths["TCT"].means[0, 0] == pytest.approx(
        kept[(kept["method"] == "DC") & (kept["delay_ms"] == 200)]
        .groupby("participant")["TCT"].mean().mean())


def test_fit_pilot_auto_logs_a_heteroscedastic_metric():
    mu = cell_means(STUDY, np.log(200.0), main={"delay_ms": np.log([1, 2, 4, 8, 16])})
    # on the raw scale the SD grows with the mean: the protocol's homogeneity test (Levene for
    # the study) rejects, so auto logs it
    truth = MetricTruth(mu, compound_symmetry(15, 0.3, 0.2), trial_sd=0.2, scale="lognormal")
    table = simulate_trials(STUDY, {"D2C": truth}, n_subjects=12, repetitions=2, seed=3)
    _, info = fit_pilot(table, protocol=PROTOCOL, metrics=["D2C"])
    assert info["D2C"]["transform"] == "log"


def test_power_command_writes_csv_and_figures_deterministically(tmp_path, capsys):
    pilot = tmp_path / "pilot.csv"
    _pilot_table(9, seed=1).to_csv(pilot, index=False)
    outs = []
    for run in ("a", "b"):
        out = tmp_path / run / "power.csv"
        code = main(["power", "--protocol", str(bundled_protocol_path()), "--pilot", str(pilot),
                     "--participants", "6:12:3", "--sims", "200", "--seed", "3", "-o", str(out)])
        assert code == 0
        outs.append([(out.parent / f"power.{ext}").read_bytes() for ext in ("csv", "pdf", "png")])
    assert outs[0] == outs[1]
    text = capsys.readouterr().out
    assert "TCT method: reaches 80% power with 6 participants" in text
    curve = pd.read_csv(tmp_path / "a" / "power.csv")
    assert set(curve["participants"]) == {6, 9, 12}
    assert list(curve.columns) == ["metric", "effect", "kind", "participants", "sims", "power",
                                   "mc_se", "power_uncorrected"]


@pytest.mark.parametrize(("args", "message"), [
    (["--participants", "6-24"], "--participants '6-24': expected LO:HI"),
    (["--participants", "2:5"], "at least 3 participants"),
    (["--sims", "0"], "--sims 0"),
    (["-o", "power.txt"], "expected a .csv"),
    (["--seed", "-1"], "--seed -1: expected an integer >= 0"),
])
def test_power_usage_errors_exit_2_with_one_line(tmp_path, capsys, args, message):
    code = main(["power", "--protocol", str(bundled_protocol_path()), "--effects", str(EFFECTS),
                 *args])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and err.count("\n") == 1


@pytest.mark.parametrize("taken", ["power.csv", "power.png"])
def test_power_output_that_is_a_folder_is_a_usage_error(tmp_path, capsys, taken):
    (tmp_path / taken).mkdir()
    code = main(["power", "--protocol", str(bundled_protocol_path()), "--effects", str(EFFECTS),
                 "--participants", "6", "--sims", "10", "-o", str(tmp_path / "power.csv")])
    err = capsys.readouterr().err
    assert code == 2 and f"{tmp_path / taken}: is a folder" in err and err.count("\n") == 1


def test_unreadable_pilot_is_a_one_line_input_error_as_in_anova(tmp_path, capsys):
    pilot = tmp_path / "pilot.csv"
    pilot.write_text("")
    code = main(["power", "--protocol", str(bundled_protocol_path()), "--pilot", str(pilot),
                 "-o", str(tmp_path / "p.csv")])
    err = capsys.readouterr().err
    assert code == 1 and f"{pilot}: cannot read as CSV" in err and err.count("\n") == 1


def test_power_needs_exactly_one_source(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["power", "--protocol", str(bundled_protocol_path())])
    assert exc.value.code == 2
    assert "one of the arguments --pilot --effects is required" in capsys.readouterr().err


def test_missing_pilot_column_is_a_one_line_error(tmp_path, capsys):
    pilot = tmp_path / "pilot.csv"
    _pilot_table(3, seed=1).drop(columns=["method"]).to_csv(pilot, index=False)
    code = main(["power", "--protocol", str(bundled_protocol_path()), "--pilot", str(pilot),
                 "-o", str(tmp_path / "p.csv")])
    err = capsys.readouterr().err
    assert code == 1 and str(pilot) in err and "missing column(s) ['method']" in err


def test_one_factor_design_has_anova_power_only_and_matches_analytic_power():
    d = WithinDesign.from_levels({"delay_ms": [200, 600, 1000]})
    mu, cov = np.array([0.0, 0.4, 0.8]), compound_symmetry(3, 1.0, 1.0)
    curve = power_curve(d, {"y": MetricTruth(mu, cov)}, n_subjects=[10], sims=4000, seed=2,
                        method="delay_ms", delay=None)
    assert curve["kind"].tolist() == ["anova"]
    expected = analytic_power(d, mu, cov, 10, "delay_ms")
    lo, hi = stats.binom.interval(0.99, 4000, expected)
    assert lo / 4000 <= curve["power_uncorrected"].iloc[0] <= hi / 4000



def test_fit_pilot_matches_float_levels_read_back_from_csv(tmp_path):
    # levels such as 0.5 and 1.0 come back from a CSV as floats; 1.0 must still be the level
    # 1.0 (the pilot reader once turned the text "1.0" into "1" and lost every such row)
    from trialstats.protocol import parse_protocol

    proto = parse_protocol("""
[design]
subject = "driver"
repetition = "run"
factors = [{ name = "gain", levels = [0.5, 1.0] }]
[route]
width_m = 4.0
segments = [{ straight = 100.0 }]
""", "gain.toml")
    rng = np.random.default_rng(4)
    rows = [{"driver": f"S{s}", "gain": g, "run": r, "TCT": 50 + s + 3 * g + rng.normal(),
             "valid": True} for s in range(5) for g in (0.5, 1.0) for r in (1, 2)]
    path = tmp_path / "pilot.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    table = pd.read_csv(path)
    truths, info = fit_pilot(table, protocol=proto, metrics=["TCT"])
    assert info["TCT"]["participants"] == 5
    expected = table.groupby(["driver", "gain"])["TCT"].mean().unstack("gain")[[0.5, 1.0]]
    np.testing.assert_allclose(truths["TCT"].means, expected.mean().to_numpy())
    np.testing.assert_allclose(truths["TCT"].cov, np.cov(expected.to_numpy(), rowvar=False))


def _skewed_one_factor(homogeneity: str):
    """A 12 x 4 one-factor pilot whose cells share one skewed distribution (Levene rejects,
    Brown-Forsythe does not), and a protocol deciding D2C's auto transform by ``homogeneity``."""
    from trialstats.protocol import parse_protocol

    text = f"""[design]
subject = "participant"
repetition = "repetition"
factors = [{{ name = "cell", levels = [1, 2, 3, 4] }}]
[route]
width_m = 4.0
segments = [{{ straight = 100.0 }}]
[metrics]
D2C = {{ transform = "auto" }}
[analysis]
homogeneity = "{homogeneity}"
"""
    Y = np.exp(0.8 * np.random.default_rng(8).normal(size=(12, 4)))
    table = pd.DataFrame([{"participant": f"P{i}", "repetition": 1, "cell": j + 1,
                           "D2C": Y[i, j], "valid": True} for i in range(12) for j in range(4)])
    assert stats.levene(*Y.T, center="mean").pvalue < 0.05  # the oracle: scipy
    assert stats.levene(*Y.T, center="median").pvalue >= 0.05
    return table, parse_protocol(text)


@pytest.mark.parametrize(("homogeneity", "chosen"), [("levene", "log"),
                                                      ("brown_forsythe", "none")])
def test_fit_pilot_and_analyze_decide_auto_by_the_protocols_test(homogeneity, chosen):
    from trialstats.pipeline import protocol_analysis

    table, proto = _skewed_one_factor(homogeneity)
    _, info = fit_pilot(table, protocol=proto, metrics=["D2C"])
    assert info["D2C"]["transform"] == chosen
    decision = protocol_analysis(table, proto).transforms.iloc[0]
    assert (decision["test"], decision["chosen"]) == (homogeneity, chosen)
