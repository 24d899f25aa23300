"""Monte Carlo validation of the statistics on designs whose truth is known.

Each case simulates thousands of datasets with :func:`trialstats.synth.simulate_batch` and runs
them through ``rm_anova_batch`` in one call; rejection rates are compared with exact binomial
intervals (scipy.stats.binom), power with the noncentral F distribution. Seeds are fixed, so
the tests are deterministic; the intervals say the checks would pass for most seeds.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from trialstats.power import analytic_power, holm_adjust, paired_t_pvalues
from trialstats.stats import rm_anova_batch
from trialstats.synth import (
    WithinDesign,
    ar1_covariance,
    cell_means,
    compound_symmetry,
    random_slopes_covariance,
    simulate_batch,
)
from trialstats.synth.model import unequal_variances

ALPHA = 0.05
B = 4000
STUDY = WithinDesign.from_levels({"method": ["DC", "PTGC", "ePTGC"],
                                  "delay_ms": [200, 400, 600, 800, 1000]})


def binomial_interval(count: int, p: float = ALPHA, level: float = 0.99) -> tuple[float, float]:
    lo, hi = stats.binom.interval(level, count, p)
    return lo / count, hi / count


def null_rates(design: WithinDesign, cov: np.ndarray, n: int, seed: int, column: str):
    y = simulate_batch(np.zeros(design.shape), cov, n, B, np.random.default_rng(seed))
    res = rm_anova_batch(y, within=list(design.names))
    return {src: float(np.mean(res[src][column] < ALPHA)) for src in design.sources}


@pytest.mark.parametrize(("levels", "n", "seed"), [
    ({"method": ["DC", "PTGC", "ePTGC"], "delay_ms": [200, 400, 600, 800, 1000]}, 9, 11),
    ({"A": [1, 2], "B": [1, 2, 3, 4]}, 6, 12),
    ({"A": [1, 2, 3], "B": [1, 2], "C": [1, 2]}, 8, 13),
])
def test_uncorrected_f_has_its_nominal_size_under_sphericity(levels, n, seed):
    design = WithinDesign.from_levels(levels)
    cov = compound_symmetry(design.n_cells, subject_sd=2.0, residual_sd=1.0)
    lo, hi = binomial_interval(B)
    for source, rate in null_rates(design, cov, n, seed, "p").items():
        assert lo <= rate <= hi, f"{source}: rejection rate {rate:.4f} outside [{lo}, {hi}]"


def _ar1_unequal():
    # strongly autocorrelated delays with growing variance: epsilon of delay ~ 0.4
    return unequal_variances(ar1_covariance(STUDY, 1.0, 0.9, factor="delay_ms", subject_sd=1.0),
                             np.tile(np.linspace(1.0, 3.0, 5), 3))


def _random_slopes():
    # each driver has his own slope over the delay (SD 0.004 per ms): epsilon of delay ~ 0.34
    return compound_symmetry(15, 1.0, 1.0) + random_slopes_covariance(STUDY, "delay_ms", 0.004)


@pytest.mark.parametrize(("make_cov", "liberal", "seed"), [
    (_ar1_unequal, ["delay_ms", "method:delay_ms"], 21),
    (_random_slopes, ["delay_ms"], 22),
])
def test_gg_is_never_liberal_when_sphericity_is_broken(make_cov, liberal, seed):
    cov = make_cov()
    _, hi = binomial_interval(B)
    uncorrected = null_rates(STUDY, cov, 12, seed, "p")
    corrected = null_rates(STUDY, cov, 12, seed, "p_gg")
    # the uncorrected F is liberal here, so the check below has something to catch ...
    for source in liberal:
        assert uncorrected[source] > hi, f"{source}: uncorrected {uncorrected[source]:.4f}"
    # ... and Greenhouse-Geisser stays at or below alpha (up to Monte Carlo error)
    for source, rate in corrected.items():
        assert rate <= hi, f"{source}: GG rejection rate {rate:.4f} > {hi}"


@pytest.mark.parametrize("n", [6, 9, 15])
def test_empirical_power_matches_noncentral_f(n):
    mu = cell_means(STUDY, 3.0, main={"method": [0.25, 0.0, -0.25],
                                      "delay_ms": [-0.3, -0.15, 0.0, 0.15, 0.3]},
                    interaction={"method:delay_ms": 0.3 * np.outer([1, 0, -1], [-2, -1, 0, 1, 2])
                                 / 2})
    cov = compound_symmetry(15, subject_sd=1.5, residual_sd=1.0)
    y = simulate_batch(mu, cov, n, B, np.random.default_rng(100 + n))
    res = rm_anova_batch(y, within=list(STUDY.names))
    for source in STUDY.sources:
        expected = analytic_power(STUDY, mu, cov, n, source, ALPHA)
        observed = float(np.mean(res[source]["p"] < ALPHA))
        lo, hi = binomial_interval(B, expected)
        assert 0.05 < expected < 0.99  # a case where power is informative
        assert lo <= observed <= hi, f"{source} n={n}: {observed:.4f} vs analytic {expected:.4f}"


def _method_pairs_at_each_delay(y):
    """Holm-adjusted p of the 3 method pairs at each delay: (B, 5 delays, 3 pairs)."""
    pairs = [(0, 1), (0, 2), (1, 2)]
    diffs = np.stack([y[:, :, a, :] - y[:, :, b, :] for a, b in pairs], axis=-1)  # (B,n,5,3)
    p = paired_t_pvalues(np.moveaxis(diffs, 1, -1))  # (B, 5, 3)
    return p, holm_adjust(p)


def test_holm_keeps_the_familywise_error_at_alpha_under_the_complete_null():
    cov = compound_symmetry(15, subject_sd=1.0, residual_sd=1.0)
    y = simulate_batch(np.zeros(STUDY.shape), cov, 9, B, np.random.default_rng(31))
    p, p_holm = _method_pairs_at_each_delay(y)
    fwe_raw = np.mean((p < ALPHA).any(axis=-1), axis=0)   # per delay family
    fwe_holm = np.mean((p_holm < ALPHA).any(axis=-1), axis=0)
    _, hi = binomial_interval(B)
    assert np.all(fwe_raw > hi)  # unadjusted tests do inflate it
    assert np.all(fwe_holm <= hi), fwe_holm


def test_holm_keeps_the_familywise_error_at_alpha_with_some_true_effects():
    # ePTGC differs from the other two at every delay; DC vs PTGC is a true null
    mu = cell_means(STUDY, 0.0, main={"method": [0.0, 0.0, -1.5]})
    cov = ar1_covariance(STUDY, 1.0, 0.5, subject_sd=1.0)  # correlated comparisons
    y = simulate_batch(mu, cov, 9, B, np.random.default_rng(32))
    _, p_holm = _method_pairs_at_each_delay(y)
    false_rejection = np.mean(p_holm[:, :, 0] < ALPHA, axis=0)  # pair (DC, PTGC)
    _, hi = binomial_interval(B)
    assert np.all(false_rejection <= hi), false_rejection
    assert np.all(np.mean(p_holm[:, :, 1] < ALPHA, axis=0) > 0.3)  # the true effects are seen
