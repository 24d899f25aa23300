"""Every set of allowed values in one place: one ``Literal`` alias and one tuple per option set,
and one checker, :func:`check_option`, in the spirit of scikit-learn's ``StrOptions`` and MNE's
``_check_option``: a wrong value is a one-line :class:`~trialstats.errors.UsageError` naming the
key and listing what is allowed.

The protocol parser, the statistics, the power analysis and the CLI's ``choices=`` all read the
tuples below, so adding a value (a p adjustment, a transform) is one edit here plus its
implementation.

>>> check_option("p_adjust", "holm", P_ADJUST)
'holm'
>>> check_option("p_adjust", "tukey", P_ADJUST)
Traceback (most recent call last):
...
trialstats.errors.UsageError: p_adjust: expected one of 'holm', ..., 'none'; got 'tukey'
>>> check_option("analysis.aggregate", "max", AGGREGATES, where="study.toml")
Traceback (most recent call last):
...
trialstats.errors.UsageError: study.toml: key 'analysis.aggregate': expected one of 'mean', ...
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, TypeVar, get_args

from trialstats.errors import UsageError

#: p-value adjustments of a family of pairwise comparisons (statsmodels' ``multipletests`` names)
PAdjust = Literal["holm", "bonferroni", "sidak", "fdr_bh", "none"]
P_ADJUST: tuple[PAdjust, ...] = get_args(PAdjust)

#: a metric's transform before the ANOVA; ``auto`` logs it when homogeneity is rejected
Transform = Literal["none", "log", "auto"]
TRANSFORMS: tuple[Transform, ...] = get_args(Transform)

#: the homogeneity-of-variance tests that can decide ``auto``; the first is the default:
#: median-centred, because the metrics are skewed (D2C most), where the mean-centred test
#: rejects equal variances too often (docs/statistics.md)
HomogeneityTest = Literal["brown_forsythe", "levene"]
HOMOGENEITY_TESTS: tuple[HomogeneityTest, ...] = get_args(HomogeneityTest)

#: how repetitions of one subject x cell are combined
Aggregate = Literal["mean", "median"]
AGGREGATES: tuple[Aggregate, ...] = get_args(Aggregate)

#: which way of a metric is better
Direction = Literal["lower", "higher"]
DIRECTIONS: tuple[Direction, ...] = get_args(Direction)

#: reasons a trial can be excluded for, in the order they are joined and counted.
#: ``missing`` occurs only for a metrics CSV row without a value of some metric (and without a
#: ``valid`` column); ``implausible`` a trial whose samples or metrics no vehicle could produce
#: (:mod:`trialstats.plausibility`); ``error`` is a file that cannot be analyzed at all
ExclusionReason = Literal["offroad", "rollover", "slow", "unfinished", "implausible", "missing",
                          "error"]
EXCLUSION_REASONS: tuple[ExclusionReason, ...] = get_args(ExclusionReason)

#: the validity rules' defaults, the study's values (paper Section IV-B);
#: :class:`trialstats.protocol.Validity` and the protocol parser take them from here
DEFAULT_VALIDITY: dict[str, float | bool] = {
    "max_offroad_s": 5.0, "min_avg_speed_kmh": 18.0, "rollover": True,
    # the plausibility stage (trialstats.plausibility): limits no road vehicle of a driving
    # study reaches, not the paper's
    "max_speed_kmh": 250.0, "max_offset_m": 50.0,
}

T = TypeVar("T")


def check_option(key: str, value: object, allowed: Sequence[T], *,
                 where: str | None = None) -> T:
    """``value`` if it is one of ``allowed``, else a one-line UsageError naming ``key``.

    ``where`` (a file name) makes the message a protocol file's: ``FILE: key 'KEY': ...``.
    """
    if value in allowed:  # returns the allowed object, so the result has the Literal type
        return allowed[list(allowed).index(value)]  # type: ignore[arg-type]
    listed = ", ".join(repr(v) for v in allowed)
    prefix = f"{where}: key '{key}'" if where is not None else key
    raise UsageError(f"{prefix}: expected one of {listed}; got {value!r}")


@dataclass(frozen=True)
class AnalysisOptions:
    """The settings of :func:`trialstats.run_analysis`, checked when made.

    The protocol's ``[analysis]`` table holds the same settings
    (``Protocol.analysis.options``); the defaults are the protocol's.

    >>> AnalysisOptions(alpha=0.01, p_adjust="bonferroni").aggregate
    'mean'
    >>> AnalysisOptions(homogeneity="bartlett")
    Traceback (most recent call last):
    ...
    trialstats.errors.UsageError: homogeneity: expected one of 'brown_forsythe', 'levene'; ...
    """

    #: significance level of every test
    alpha: float = 0.05
    #: p-value adjustment of each family of pairwise comparisons
    p_adjust: PAdjust = "holm"
    #: how repetitions of one subject x cell are combined
    aggregate: Aggregate = "mean"
    #: the test that decides a metric's ``auto`` transform
    homogeneity: HomogeneityTest = HOMOGENEITY_TESTS[0]

    def __post_init__(self) -> None:
        if isinstance(self.alpha, bool) or not isinstance(self.alpha, int | float) \
                or not 0 < self.alpha < 1:
            raise UsageError(f"alpha: expected a number between 0 and 1, got {self.alpha!r}")
        check_option("p_adjust", self.p_adjust, P_ADJUST)
        check_option("aggregate", self.aggregate, AGGREGATES)
        check_option("homogeneity", self.homogeneity, HOMOGENEITY_TESTS)
