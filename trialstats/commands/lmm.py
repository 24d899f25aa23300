"""``trialstats lmm``: trial-level linear mixed model of a tidy table (CSV in, CSV out).

One block of rows per dependent variable, with ``metric`` and ``transform`` in front: the
type-III F tests (the columns of ``lmm.csv`` of ``analyze``), and optionally the estimated
marginal means and the pairwise contrasts of the first within factor at each level of the
others (see ``docs/statistics.md``). What was simplified (a singular fit) goes to stderr.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from trialstats.protocol import P_ADJUST


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "lmm",
        help="trial-level linear mixed model (REML, Satterthwaite or Kenward-Roger F tests)",
        description="Linear mixed model of every trial (REML, as lme4): type-III F tests of "
        "the within factors (sum-to-zero contrasts) with Satterthwaite (lmerTest) or "
        "Kenward-Roger (pbkrtest) denominator df, estimated marginal means and pairwise "
        "contrasts (emmeans). Subjects with missing cells stay in the model.",
    )
    p.add_argument("table", metavar="TABLE.csv", help="tidy table, one row per trial")
    p.add_argument("--dv", nargs="+", required=True, metavar="COL",
                   help="dependent variable column(s); one model each")
    p.add_argument("--subject", required=True, metavar="COL", help="subject column")
    p.add_argument("--within", nargs="+", required=True, metavar="COL",
                   help="within-subject factor column(s), one to three; the first is the one "
                   "compared pairwise")
    p.add_argument("--random", choices=("intercept", "rm_anova"), default="intercept",
                   help="random effects: intercept = (1|subject); rm_anova = (1|subject) + "
                   "(1|subject:each within effect), the RM-ANOVA's error strata "
                   "(default: intercept)")
    p.add_argument("--random-slopes", nargs="+", default=[], metavar="FACTOR",
                   help="random slopes of these within factors: (1 + A | subject), "
                   "unstructured (with --random intercept)")
    p.add_argument("--ddf", choices=("satterthwaite", "kenward-roger"), default="satterthwaite",
                   help="denominator df method (default: satterthwaite)")
    p.add_argument("--transform", choices=("none", "log"), default="none",
                   help="none or log (per trial; all values > 0) (default: none)")
    p.add_argument("--alpha", type=float, default=0.05,
                   help="significance level of the pairwise contrasts (default: 0.05)")
    p.add_argument("--p-adjust", choices=P_ADJUST, default="holm",
                   help="p-value adjustment within each family of contrasts (default: holm)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.csv",
                   help="where to write the F tests")
    p.add_argument("--emmeans", metavar="EMM.csv", default=None,
                   help="also write the estimated marginal means of every cell here")
    p.add_argument("--pairwise", metavar="PAIRS.csv", default=None,
                   help="also write the pairwise contrasts here")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    import sys

    from trialstats.commands.anova import _in_file, read_csv_table
    from trialstats.errors import InputError, UsageError
    from trialstats.inputs import check_output, write_output
    from trialstats.stats.lmm import lmm, lmm_frames

    if not 0 < args.alpha < 1:
        raise UsageError(f"--alpha: expected a number between 0 and 1, got {args.alpha}")
    if len(set(args.dv)) != len(args.dv):
        raise UsageError(f"--dv: a column is named twice in {args.dv}")
    outputs = [Path(p).resolve() for p in (args.output, args.emmeans, args.pairwise)
               if p is not None]
    if Path(args.table).resolve() in outputs:
        raise UsageError(f"{args.table}: an output would overwrite the input table")
    if len(set(outputs)) < len(outputs):
        raise UsageError("-o, --emmeans and --pairwise must name different files")
    for path in outputs:
        check_output(path)
    table = read_csv_table(args.table)
    results = {}
    for dv in args.dv:
        try:
            res = lmm(table, dv=dv, within=args.within, subject=args.subject,
                      random=args.random, random_slopes=args.random_slopes, ddf=args.ddf,
                      transform=args.transform, p_adjust=args.p_adjust, alpha=args.alpha)
        except UsageError as exc:
            raise UsageError(_in_file(str(exc), args.table)) from None
        except InputError as exc:
            raise InputError(_in_file(str(exc), args.table)) from None
        for note in res.notes:
            sys.stderr.write(f"trialstats lmm: {args.table}: {dv}: {note}\n")
        results[(dv, args.transform)] = res
    frames = lmm_frames(results)
    csv = {k: v.to_csv(index=False, lineterminator="\n") for k, v in frames.items()}
    write_output(args.output, csv["lmm"])
    if args.emmeans is not None:
        write_output(args.emmeans, csv["lmm_emmeans"])
    if args.pairwise is not None:
        write_output(args.pairwise, csv["lmm_pairwise"])
    return 0
