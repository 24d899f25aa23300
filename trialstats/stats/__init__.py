"""Statistics of within-subject experiments: aggregation, RM-ANOVA, assumptions, pairwise
comparisons, normalized scores and the trial-level linear mixed model. See
``docs/statistics.md`` for what is computed and how.

>>> import pingouin as pg
>>> from trialstats.stats import rm_anova
>>> aov = rm_anova(pg.read_dataset("rm_anova"), dv="DesireToKill", subject="Subject",
...                within="Disgustingness")
>>> round(float(aov["F"][0]), 3)
12.044
"""

from __future__ import annotations

from trialstats.stats.aggregate import Aggregated, aggregate_cells
from trialstats.stats.analysis import AnalysisResult, run_analysis
from trialstats.stats.anova import STATISTICS, rm_anova, rm_anova_batch
from trialstats.stats.assumptions import assumption_checks, choose_transform, homogeneity
from trialstats.stats.lmm import LMMResult, lmm
from trialstats.stats.pairwise import adjust_p, pairwise_tests, simple_effects
from trialstats.stats.scores import normalized_scores, overall, score

__all__ = [
    "STATISTICS",
    "Aggregated",
    "AnalysisResult",
    "LMMResult",
    "adjust_p",
    "aggregate_cells",
    "assumption_checks",
    "choose_transform",
    "homogeneity",
    "lmm",
    "normalized_scores",
    "overall",
    "pairwise_tests",
    "rm_anova",
    "rm_anova_batch",
    "run_analysis",
    "score",
    "simple_effects",
]
