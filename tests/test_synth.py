"""The generator produces the truth it is given (checked against closed forms)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trialstats.synth import (
    MetricTruth,
    WithinDesign,
    ar1_covariance,
    cell_means,
    compound_symmetry,
    random_slopes_covariance,
    simulate_batch,
    simulate_trials,
)
from trialstats.synth.model import helmert, unequal_variances

DESIGN = WithinDesign.from_levels({"method": ["DC", "PTGC", "ePTGC"],
                                   "delay_ms": [200, 400, 600, 800, 1000]})


@given(st.integers(2, 7))
@settings(max_examples=10, deadline=None)
def test_helmert_is_orthonormal_and_orthogonal_to_ones(k):
    h = helmert(k)
    assert h.shape == (k - 1, k)
    np.testing.assert_allclose(h @ h.T, np.eye(k - 1), atol=1e-12)
    np.testing.assert_allclose(h @ np.ones(k), 0.0, atol=1e-12)


def test_contrasts_reproduce_textbook_sums_of_squares():
    rng = np.random.default_rng(3)
    mu = rng.normal(size=DESIGN.shape)
    grand = mu.mean()
    a, b = mu.mean(axis=1) - grand, mu.mean(axis=0) - grand
    ab = mu - grand - a[:, None] - b[None, :]
    # ||C mu||^2 equals the per-subject textbook effect sums of squares
    ss = {"method": 5 * np.sum(a**2), "delay_ms": 3 * np.sum(b**2),
          "method:delay_ms": np.sum(ab**2)}
    for source, expected in ss.items():
        c = DESIGN.contrast(source)
        assert c.shape[0] == DESIGN.df1(source)
        assert np.sum((c @ mu.ravel()) ** 2) == pytest.approx(expected, rel=1e-12)


def test_cell_means_adds_effects():
    mu = cell_means(DESIGN, 10.0, main={"method": [1, 0, -1], "delay_ms": [0, 1, 2, 3, 4]},
                    interaction={"method:delay_ms": np.eye(3, 5)})
    assert mu.shape == (3, 5)
    assert mu[0, 0] == 12.0 and mu[2, 4] == 13.0 and mu[1, 1] == 12.0
    with pytest.raises(ValueError, match="expected 5 values"):
        cell_means(DESIGN, 0.0, main={"delay_ms": [1, 2]})


def test_batch_has_the_requested_mean_and_covariance():
    mu = cell_means(DESIGN, 5.0, main={"method": [1.0, 0.0, -1.0]})
    cov = ar1_covariance(DESIGN, 2.0, 0.6, factor="delay_ms", subject_sd=1.5)
    y = simulate_batch(mu, cov, n=400, batch=50, rng=np.random.default_rng(0))
    assert y.shape == (50, 400, 3, 5)
    flat = y.reshape(-1, 15)
    np.testing.assert_allclose(flat.mean(axis=0), mu.ravel(), atol=0.05)
    np.testing.assert_allclose(np.cov(flat, rowvar=False), cov, atol=0.12)


def test_covariance_structures_break_sphericity_only_when_asked():
    def sphericity_gap(cov, source):
        c = DESIGN.contrast(source)
        s = c @ cov @ c.T
        return np.abs(s - np.eye(len(s)) * np.trace(s) / len(s)).max()

    cs = compound_symmetry(15, 3.0, 1.0)
    assert all(sphericity_gap(cs, src) < 1e-12 for src in DESIGN.sources)
    ar = ar1_covariance(DESIGN, 1.0, 0.8, factor="delay_ms")
    assert sphericity_gap(ar, "delay_ms") > 0.1
    assert sphericity_gap(ar, "method") < 1e-12  # AR over delay, averaged: method untouched
    slopes = cs + random_slopes_covariance(DESIGN, "delay_ms", 0.005)
    assert sphericity_gap(slopes, "delay_ms") > 0.1
    uneq = unequal_variances(cs, np.linspace(1, 3, 15))
    assert sphericity_gap(uneq, "method:delay_ms") > 0.1


def test_trials_are_seeded_and_have_the_truth():
    truth = MetricTruth(cell_means(DESIGN, np.log(300.0)), compound_symmetry(15, 0.3, 0.1),
                        trial_sd=0.2, scale="lognormal", baseline_mean=np.log(100.0))
    kw = dict(n_subjects=40, repetitions=3, invalid_rate=0.1,
              baseline={"method": "DC", "delay_ms": 0})
    a = simulate_trials(DESIGN, {"D2C": truth}, seed=5, **kw)
    b = simulate_trials(DESIGN, {"D2C": truth}, seed=5, **kw)
    assert a.equals(b)
    assert len(a) == 40 * 16 * 3
    assert set(a["repetition"]) == {1, 2, 3}
    base = a[a["delay_ms"] == 0]
    assert set(base["method"]) == {"DC"} and len(base) == 40 * 3
    assert np.log(a.loc[a["delay_ms"] != 0, "D2C"]).mean() == pytest.approx(np.log(300), abs=0.1)
    assert np.log(base["D2C"]).mean() == pytest.approx(np.log(100), abs=0.15)
    # invalid rate: 1920 Bernoulli(0.1) draws, 4 binomial SDs
    assert abs((~a["valid"]).mean() - 0.1) < 4 * np.sqrt(0.09 / len(a))
    assert set(a.loc[~a["valid"], "exclusion"]) == {"synthetic_invalid"}


def test_trial_noise_and_subject_variance_add_up():
    truth = MetricTruth(np.zeros(DESIGN.shape), compound_symmetry(15, 2.0, 1.0), trial_sd=3.0)
    df = simulate_trials(DESIGN, {"y": truth}, n_subjects=300, repetitions=2, seed=2)
    # var of a single trial = subject 4 + residual 1 + trial 9
    assert df["y"].var() == pytest.approx(14.0, rel=0.06)


def test_written_logs_have_the_chosen_metrics(tmp_path):
    from trialstats.logs import read_log, read_sidecar
    from trialstats.protocol import bundled_protocol_path, load_protocol
    from trialstats.route import Route
    from trialstats.synth import write_trial_logs

    protocol = load_protocol(bundled_protocol_path())
    route = Route.from_protocol(protocol)
    truths = {"D2C": MetricTruth(cell_means(DESIGN, np.log(300.0)), compound_symmetry(15, .2, .1),
                                 scale="lognormal"),
              "TCT": MetricTruth(cell_means(DESIGN, 90.0), compound_symmetry(15, 5.0, 2.0)),
              "SE": MetricTruth(cell_means(DESIGN, 12.0), compound_symmetry(15, 2.0, 1.0))}
    table = simulate_trials(DESIGN, truths, n_subjects=1, repetitions=1, seed=3).iloc[:4].copy()
    table["valid"] = [True, True, True, False]
    a = write_trial_logs(table, protocol=protocol, folder=tmp_path / "a", seed=1, fmt="csv")
    write_trial_logs(table, protocol=protocol, folder=tmp_path / "b", seed=1, fmt="csv")
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == sorted(["protocol.toml", *a["file"],
                            *[f.replace(".csv", ".json") for f in a["file"]]])
    for name in names:  # seeded: byte-identical
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    for row in a.to_dict("records"):
        log = read_log(tmp_path / "a" / row["file"])
        side = read_sidecar(tmp_path / "a" / row["file"].replace(".csv", ".json"), protocol)
        assert side == {k: row[k] for k in ("participant", "method", "delay_ms", "repetition")}
        # independent check of the definitions: s advances linearly in time to L at TCT,
        # offsets from the centreline integrate to D2C, |steer| averages to SE
        t, x, y, steer = (log[c].to_numpy() for c in ("t", "x", "y", "steer"))
        done = t <= row["TCT"] + 1e-6  # the CSV keeps 6 decimals
        assert t[done][-1] == pytest.approx(row["TCT"], abs=1e-6)
        s = t[done] / row["TCT"] * route.length
        e = np.hypot(*(np.column_stack([x[done], y[done]]) - route.point_at(s)).T)
        assert np.trapezoid(e, s) == pytest.approx(row["D2C"], rel=2e-3)  # |e| sampled
        assert np.trapezoid(np.abs(steer[done]), t[done]) / row["TCT"] == pytest.approx(
            row["SE"], rel=2e-2)
    slow = a[~a["valid"]].iloc[0]
    assert route.length / slow["TCT"] * 3.6 < protocol.validity.min_avg_speed_kmh
    assert (tmp_path / "a" / "protocol.toml").read_text() == protocol.source_text


def test_a_d2c_beyond_the_road_is_refused():
    from trialstats.protocol import bundled_protocol_path, load_protocol
    from trialstats.route import Route
    from trialstats.synth.logs import trial_log

    route = Route.from_protocol(load_protocol(bundled_protocol_path()))
    with pytest.raises(ValueError, match="beyond 90% of the half road width"):
        trial_log(route, 5000.0, 90.0, 10.0, np.random.default_rng(0))

