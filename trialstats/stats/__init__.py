"""Statistics of within-subject experiments: aggregation, RM-ANOVA, assumptions, pairwise
comparisons and normalized scores. See ``docs/statistics.md`` for what is computed and how.
"""

from __future__ import annotations

from trialstats.stats.anova import STATISTICS, rm_anova_batch

__all__ = ["STATISTICS", "rm_anova_batch"]
