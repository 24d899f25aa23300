"""One home for every option set: the CLI, the protocol parser and the API accept the same
values and reject anything else with one line naming the key and the allowed values."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from trialstats.errors import TrialstatsError, UsageError
from trialstats.options import (
    AGGREGATES,
    DEFAULT_VALIDITY,
    EXCLUSION_REASONS,
    HOMOGENEITY_TESTS,
    P_ADJUST,
    TRANSFORMS,
    check_option,
)


def _choices(command: str, dest: str) -> tuple[str, ...]:
    from trialstats.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return tuple(next(a for a in sub._actions if a.dest == dest).choices)


@pytest.mark.parametrize(("dest", "allowed"), [("p_adjust", P_ADJUST), ("transform", TRANSFORMS),
                                               ("homogeneity", HOMOGENEITY_TESTS),
                                               ("aggregate", AGGREGATES)])
def test_cli_choices_are_the_option_sets(dest: str, allowed: tuple[str, ...]) -> None:
    assert _choices("anova", dest) == allowed


def test_validity_defaults_have_one_source() -> None:
    from trialstats.protocol import Validity, parse_protocol

    v = Validity()
    assert {k: getattr(v, k) for k in DEFAULT_VALIDITY} == DEFAULT_VALIDITY
    text = ('[design]\nsubject = "s"\nrepetition = "r"\nfactors = [{ name = "f", levels = '
            '["a", "b"] }]\n[route]\nwidth_m = 7.0\nsegments = [{ straight = 10.0 }]\n')
    assert parse_protocol(text, "x.toml").validity == v


def test_exclusion_reasons_of_validity_and_accounting_agree() -> None:
    from trialstats.validity import REASONS

    assert [r for r in EXCLUSION_REASONS if r in REASONS] == list(REASONS)
    assert set(EXCLUSION_REASONS) - set(REASONS) == {"missing"}


def test_usage_error_is_a_value_error_and_a_trialstats_error() -> None:
    with pytest.raises(ValueError) as exc:
        check_option("aggregate", "max", AGGREGATES)
    assert isinstance(exc.value, UsageError) and isinstance(exc.value, TrialstatsError)
    assert str(exc.value) == "aggregate: expected one of 'mean', 'median'; got 'max'"


@pytest.mark.parametrize("call", [
    lambda: __import__("trialstats.stats", fromlist=["adjust_p"]).adjust_p(np.ones(2), "tukey"),
    lambda: __import__("trialstats.power", fromlist=["adjust_batch"]).adjust_batch(
        np.ones((1, 2)), "tukey"),
])
def test_every_p_adjustment_checker_gives_the_same_message(call) -> None:
    with pytest.raises(UsageError, match=r"^p_adjust: expected one of 'holm', .*; got 'tukey'$"):
        call()


def test_rm_anova_and_rm_anova_batch_raise_the_same_error_class() -> None:
    from trialstats.stats import rm_anova, rm_anova_batch

    with pytest.raises(UsageError):
        rm_anova_batch(np.zeros((1, 1, 2)), within=["f"])  # one subject
    df = pd.DataFrame({"s": [1, 2], "f": ["a", "a"], "y": [1.0, 2.0]})
    with pytest.raises(UsageError):
        rm_anova(df, dv="y", subject="s", within=["f", "f", "f", "f"])


def test_public_api_speaks_pingouins_vocabulary_keyword_only_after_the_data() -> None:
    import inspect

    import trialstats

    # the data (and, for the Monte Carlo, the design and truths) positional; the rest by name
    positional = {"rm_anova": ["data"], "aggregate_cells": ["data"], "run_analysis": ["data"],
                  "rm_anova_batch": ["Y"], "pairwise_tests": ["Y"],
                  "metrics_table": ["logs_dir"], "comparison_figure": ["data"],
                  "interaction_figure": ["data"], "overall_score_figure": ["data"],
                  "power_curve": ["design", "truths"],
                  "simulate_trials": ["design", "truths"], "fit_pilot": ["data"],
                  "write_trial_logs": ["data"]}
    for name, expected in positional.items():
        params = inspect.signature(getattr(trialstats, name)).parameters.values()
        first = [p.name for p in params if p.kind is not inspect.Parameter.KEYWORD_ONLY]
        assert first == expected, name
    # one name per notion: no table/factors/test/other/participants
    banned = {"table", "factors", "test", "other", "participants"}
    for name in positional:
        assert not banned & set(inspect.signature(getattr(trialstats, name)).parameters), name
