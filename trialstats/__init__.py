"""trialstats: from raw logs of human-in-the-loop driving experiments to statistics and a report.

The data flows one way, one module per stage::

    protocol -> logs -> route -> metrics -> validity -> table -> stats -> figures / report

The public API is re-exported here; names are imported lazily so that ``import trialstats``
stays fast for the CLI.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: public name -> module that defines it
_EXPORTS = {
    "load_protocol": "trialstats.protocol",
    "parse_protocol": "trialstats.protocol",
    "bundled_protocol_path": "trialstats.protocol",
    "Protocol": "trialstats.protocol",
    "Design": "trialstats.protocol",
    "Factor": "trialstats.protocol",
    "RouteSpec": "trialstats.protocol",
    "Validity": "trialstats.protocol",
    "MetricSpec": "trialstats.protocol",
    "Analysis": "trialstats.protocol",
    "LanePathEntry": "trialstats.protocol",
    "Route": "trialstats.route",
    "read_xodr": "trialstats.opendrive",
    "parse_xodr": "trialstats.opendrive",
    "lane_route": "trialstats.opendrive",
    "UsageError": "trialstats.errors",
    "InputError": "trialstats.errors",
    "TrialstatsError": "trialstats.errors",
    "simulate_to_dir": "trialstats.sim",
    "SimConfig": "trialstats.sim",
    "discover_trials": "trialstats.logs",
    "read_log": "trialstats.logs",
    "read_sidecar": "trialstats.logs",
    "read_gaze": "trialstats.logs",
    "trial_metrics": "trialstats.metrics",
    "d2c": "trialstats.metrics",
    "tct": "trialstats.metrics",
    "steering_effort": "trialstats.metrics",
    "avg_speed_kmh": "trialstats.metrics",
    "max_offroad_s": "trialstats.metrics",
    "finish_time": "trialstats.metrics",
    "cut_trial": "trialstats.metrics",
    "MEASURES": "trialstats.measures.registry",
    "MeasurePlan": "trialstats.measures.plan",
    "region_intervals": "trialstats.measures.regions",
    "mlp": "trialstats.measures.core",
    "sdlp": "trialstats.measures.core",
    "lane_departures": "trialstats.measures.core",
    "offroad_time": "trialstats.measures.core",
    "steering_reversal_rate": "trialstats.measures.core",
    "entropy_errors": "trialstats.measures.core",
    "entropy_alpha": "trialstats.measures.core",
    "steering_entropy": "trialstats.measures.core",
    "time_to_line_crossing": "trialstats.measures.core",
    "steering_rate": "trialstats.measures.core",
    "speed_stats": "trialstats.measures.core",
    "percent_road_centre": "trialstats.measures.core",
    "dwell_share": "trialstats.measures.core",
    "fixations_ivt": "trialstats.measures.core",
    "exclusion_reasons": "trialstats.validity",
    "apply_validity": "trialstats.validity",
    "metrics_table": "trialstats.table",
    "table_to_csv": "trialstats.table",
    "rm_anova_batch": "trialstats.stats",
    "rm_anova": "trialstats.stats",
    "lmm": "trialstats.stats",
    "LMMResult": "trialstats.stats",
    "run_analysis": "trialstats.stats",
    "AnalysisResult": "trialstats.stats",
    "AnalysisOptions": "trialstats.options",
    "check_option": "trialstats.options",
    "aggregate_cells": "trialstats.stats",
    "pairwise_tests": "trialstats.stats",
    "normalized_scores": "trialstats.stats",
    "simple_effects": "trialstats.stats",
    "adjust_p": "trialstats.stats",
    "assumption_checks": "trialstats.stats",
    "choose_transform": "trialstats.stats",
    "homogeneity": "trialstats.stats",
    "score": "trialstats.stats",
    "overall": "trialstats.stats",
    "Aggregated": "trialstats.stats",
    "WithinDesign": "trialstats.synth",
    "MetricTruth": "trialstats.synth",
    "cell_means": "trialstats.synth",
    "simulate_batch": "trialstats.synth",
    "compound_symmetry": "trialstats.synth",
    "ar1_covariance": "trialstats.synth",
    "random_slopes_covariance": "trialstats.synth",
    "simulate_trials": "trialstats.synth",
    "write_trial_logs": "trialstats.synth",
    "load_effects": "trialstats.synth",
    "fit_pilot": "trialstats.synth",
    "power_curve": "trialstats.power",
    "analytic_power": "trialstats.power",
    "smallest_n": "trialstats.power",
    "power_figure": "trialstats.figures",
    "save_figure": "trialstats.figures",
    "comparison_figure": "trialstats.figures",
    "interaction_figure": "trialstats.figures",
    "overall_score_figure": "trialstats.figures",
    "route_figure": "trialstats.figures",
    "steering_figure": "trialstats.figures",
    "analyze": "trialstats.pipeline",
    "read_metrics_csv": "trialstats.metrics_csv",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'trialstats' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
