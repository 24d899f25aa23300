"""Per-trial tidy tables from a known truth: repetitions, lognormal metrics, invalid trials.

A trial's value on the *analysis scale* is its subject-cell latent value (drawn from
``N(means, cov)`` per subject, see :mod:`trialstats.synth.model`) plus trial noise
``N(0, trial_sd**2)`` (``trial_sd`` may differ per cell: heteroscedastic metrics). For
``scale="lognormal"`` the recorded value is ``exp`` of it, so the log is the analysis scale.
Metrics are independent of each other given the cell.

>>> from trialstats.synth.model import WithinDesign, cell_means, compound_symmetry
>>> d = WithinDesign.from_levels({"method": ["DC", "ePTGC"], "delay_ms": [200, 400]})
>>> truth = MetricTruth(cell_means(d, 80.0, main={"method": [5.0, -5.0]}),
...                     compound_symmetry(4, 6.0, 2.0), trial_sd=3.0)
>>> df = simulate_trials(d, {"TCT": truth}, n_subjects=3, repetitions=2, seed=1)
>>> len(df), list(df.columns)
(24, ['participant', 'method', 'delay_ms', 'repetition', 'TCT', 'valid', 'exclusion'])
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from trialstats.synth.model import Level, WithinDesign, simulate_batch

#: what an invalid synthetic trial is excluded for in a tidy table (logs use a real mechanism)
INVALID_REASON = "synthetic_invalid"


@dataclass(frozen=True)
class MetricTruth:
    """The truth of one metric on its analysis scale.

    ``means``: cell means, shape ``design.shape``; ``cov``: covariance of a subject's
    subject-cell latent values (flattened, C order); ``trial_sd``: trial-to-trial SD within a
    subject-cell (scalar or per cell); ``scale``: ``"normal"`` or ``"lognormal"``;
    ``baseline_mean``: mean of the baseline condition outside the factorial (e.g. DC at 0 ms),
    drawn independently with the average cell variance, or None for no baseline trials.
    """

    means: np.ndarray
    cov: np.ndarray
    trial_sd: float | np.ndarray = 0.0
    scale: str = "normal"
    baseline_mean: float | None = None

    def __post_init__(self) -> None:
        if self.scale not in ("normal", "lognormal"):
            raise ValueError(f"scale must be 'normal' or 'lognormal', not {self.scale!r}")


def simulate_trials(design: WithinDesign, truths: Mapping[str, MetricTruth], *, n_subjects: int,
                    repetitions: int = 1, invalid_rate: float = 0.0, seed: int = 0,
                    subject: str = "participant", repetition: str = "repetition",
                    baseline: Mapping[str, Level] | None = None) -> pd.DataFrame:
    """A tidy table, one row per trial: subject, factors, repetition, one column per metric,
    ``valid`` and ``exclusion``.

    Subjects are ``P01``, ``P02``, ...; each trial is invalid with probability
    ``invalid_rate`` (``valid=False``, ``exclusion='synthetic_invalid'``, values kept).
    ``baseline`` (factor -> level, e.g. ``{"method": "DC", "delay_ms": 0}``) adds the baseline
    condition's trials for metrics with a ``baseline_mean``. Seeded: same arguments, same table.
    """
    rng = np.random.default_rng(seed)
    cells = design.cells()
    conds = list(cells)
    has_baseline = baseline is not None and all(
        t.baseline_mean is not None for t in truths.values())
    if has_baseline:
        conds.append(tuple(baseline[name] for name in design.names))
    n_cond = len(conds)
    rows = {subject: np.repeat([f"P{i + 1:02d}" for i in range(n_subjects)],
                               n_cond * repetitions)}
    cond_idx = np.tile(np.repeat(np.arange(n_cond), repetitions), n_subjects)
    for j, name in enumerate(design.names):
        rows[name] = [conds[c][j] for c in cond_idx]
    rows[repetition] = np.tile(np.arange(1, repetitions + 1), n_subjects * n_cond)
    for metric, truth in truths.items():
        latent = simulate_batch(truth.means, truth.cov, n_subjects, 1, rng)[0]
        latent = latent.reshape(n_subjects, design.n_cells)
        sd = np.broadcast_to(np.asarray(truth.trial_sd, dtype=float), design.shape).ravel()
        if has_baseline:
            base_sd = float(np.sqrt(np.mean(np.diag(truth.cov))))
            base = truth.baseline_mean + base_sd * rng.standard_normal((n_subjects, 1))
            latent = np.hstack([latent, base])
            sd = np.append(sd, sd.mean())
        noise = rng.standard_normal((n_subjects, n_cond, repetitions)) * sd[None, :, None]
        value = (latent[:, :, None] + noise).ravel()
        rows[metric] = np.exp(value) if truth.scale == "lognormal" else value
    invalid = rng.random(len(cond_idx)) < invalid_rate
    rows["valid"] = ~invalid
    rows["exclusion"] = np.where(invalid, INVALID_REASON, "")
    return pd.DataFrame(rows)
