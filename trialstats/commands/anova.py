"""``trialstats anova``: repeated-measures ANOVA of a tidy table (CSV in, CSV out).

One block of rows per dependent variable, with ``metric`` and ``transform`` columns in front of
the columns of :func:`trialstats.stats.rm_anova`. ``--pairwise`` also writes the pairwise simple
effects (see ``docs/statistics.md``).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from trialstats.options import (
    AGGREGATES,
    HOMOGENEITY_TESTS,
    P_ADJUST,
    TRANSFORMS,
    AnalysisOptions,
)

if TYPE_CHECKING:
    import pandas as pd


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "anova",
        help="repeated-measures ANOVA of a tidy table (CSV in, CSV out)",
        description="Repeated-measures ANOVA (type III, Greenhouse-Geisser and Huynh-Feldt "
        "corrections, Mauchly's test, partial and generalized eta squared) of one or more "
        "dependent variables of a tidy table. Repetitions are aggregated per subject x cell; "
        "subjects missing a cell are removed (listed on stderr).",
    )
    p.add_argument("table", metavar="TABLE.csv", help="tidy table, one row per trial")
    p.add_argument("--dv", nargs="+", required=True, metavar="COL",
                   help="dependent variable column(s); one ANOVA block each")
    p.add_argument("--subject", required=True, metavar="COL", help="subject column")
    p.add_argument("--within", nargs="+", required=True, metavar="COL",
                   help="within-subject factor column(s), one to three")
    p.add_argument("--transform", choices=TRANSFORMS, default="none",
                   help="none, log (all values > 0) or auto (log when the --homogeneity test "
                   "rejects at --alpha) (default: none)")
    p.add_argument("--homogeneity", choices=HOMOGENEITY_TESTS, default=HOMOGENEITY_TESTS[0],
                   help="the test that decides --transform auto: brown_forsythe "
                   "(median-centred) or levene (mean-centred, as SPSS) (default: brown_forsythe)")
    p.add_argument("--aggregate", choices=AGGREGATES, default="mean",
                   help="how repetitions per subject x cell are combined (default: mean)")
    p.add_argument("--alpha", type=float, default=0.05,
                   help="significance level of the auto transform and the pairwise tests "
                   "(default: 0.05)")
    p.add_argument("--p-adjust", choices=P_ADJUST, default="holm",
                   help="p-value adjustment of the pairwise comparisons (default: holm)")
    p.add_argument("-o", "--output", required=True, metavar="ANOVA.csv",
                   help="where to write the ANOVA table")
    p.add_argument("--pairwise", metavar="PAIRS.csv", default=None,
                   help="also write the pairwise simple effects (paired t-tests) here")
    p.set_defaults(func=run)
    return p


def read_csv_table(path: str | Path) -> pd.DataFrame:
    """A CSV input table: no such file is a usage error (exit 2), an unreadable one an
    InputError (exit 1), each one line naming the file."""
    import pandas as pd

    from trialstats.errors import InputError, UsageError
    from trialstats.logs import check_csv_text, first_line

    if not Path(path).exists():
        raise UsageError(f"{path}: no such file")
    check_csv_text(path)  # binary junk: stop before parsing it
    try:
        return pd.read_csv(path)
    except FileNotFoundError:
        raise UsageError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(f"{path}: cannot read as CSV: {first_line(exc)}") from None


def run(args: argparse.Namespace) -> int:
    import sys

    from trialstats.errors import InputError, UsageError
    from trialstats.inputs import check_output, write_output
    from trialstats.protocol import MetricSpec
    from trialstats.stats.analysis import run_analysis

    if not 0 < args.alpha < 1:
        raise UsageError(f"--alpha: expected a number between 0 and 1, got {args.alpha}")
    if not 1 <= len(args.within) <= 3:
        raise UsageError(f"--within: expected one to three factors, got {len(args.within)}")
    if len(set(args.dv)) != len(args.dv):
        raise UsageError(f"--dv: a column is named twice in {args.dv}")
    outputs = [Path(args.output).resolve()]
    if args.pairwise is not None:
        outputs.append(Path(args.pairwise).resolve())
    if Path(args.table).resolve() in outputs:
        raise UsageError(f"{args.table}: the output would overwrite the input table")
    if len(set(outputs)) < len(outputs):
        raise UsageError("-o and --pairwise name the same file")
    for path in outputs:
        check_output(path)
    table = read_csv_table(args.table)
    metrics = {dv: MetricSpec(dv, transform=args.transform) for dv in args.dv}
    try:
        options = AnalysisOptions(alpha=args.alpha, p_adjust=args.p_adjust,
                                  aggregate=args.aggregate, homogeneity=args.homogeneity)
        result = run_analysis(table, subject=args.subject, within=args.within, metrics=metrics,
                              options=options)
    except UsageError as exc:  # name the file: the message says "table: ..."
        raise UsageError(_in_file(str(exc), args.table)) from None
    except InputError as exc:
        raise InputError(_in_file(str(exc), args.table)) from None
    for row in result.removed.itertuples(index=False):
        sys.stderr.write(f"trialstats anova: {args.table}: removed subject {row.subject}: "
                         f"{row.reason}\n")
    for row in result.transforms.itertuples(index=False):
        if row.requested == "auto":
            sys.stderr.write(f"trialstats anova: {row.metric}: transform {row.chosen}: "
                             f"{row.reason}\n")
    write_output(args.output, result.anova.to_csv(index=False, lineterminator="\n"))
    if args.pairwise is not None:
        write_output(args.pairwise, result.pairwise.to_csv(index=False, lineterminator="\n"))
    return 0


def _in_file(message: str, path: str) -> str:
    return f"{path}:{message[len('table:'):]}" if message.startswith("table:") else (
        f"{path}: {message}")
