"""Synthetic within-subject designs with known effects (the truth the statistics must recover).

Three layers, each usable alone:

- :mod:`trialstats.synth.model` -- the truth: a :class:`WithinDesign`, cell means built from a
  grand mean, main effects and an interaction, covariance structures over cells, and the fast
  batched generator :func:`simulate_batch` (``Y`` of shape ``(B, n, k1, k2, ...)``) for Monte
  Carlo studies;
- :mod:`trialstats.synth.tidy` -- per-trial tidy tables (repetitions, lognormal or
  heteroscedastic metrics, invalid trials), like the output of ``trialstats metrics``;
- :mod:`trialstats.synth.logs` -- trial logs along a protocol's route whose D2C, TCT and SE are
  the chosen values, in the log format of ``docs/log-format.md``;
- :mod:`trialstats.synth.effects` -- the truth from an effects file or fitted to a pilot.

The format of effects files and the power command are described in ``docs/power.md``.
"""

from __future__ import annotations

from trialstats.synth.effects import fit_pilot, load_effects
from trialstats.synth.logs import write_trial_logs
from trialstats.synth.model import (
    WithinDesign,
    ar1_covariance,
    cell_means,
    compound_symmetry,
    random_slopes_covariance,
    simulate_batch,
)
from trialstats.synth.tidy import MetricTruth, simulate_trials

__all__ = [
    "MetricTruth",
    "WithinDesign",
    "ar1_covariance",
    "cell_means",
    "compound_symmetry",
    "fit_pilot",
    "load_effects",
    "random_slopes_covariance",
    "simulate_batch",
    "simulate_trials",
    "write_trial_logs",
]
