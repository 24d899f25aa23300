"""``trialstats analyze``: logs (or a metrics table) in, every result and a PDF report out."""

from __future__ import annotations

import argparse
from pathlib import Path

from trialstats.commands import add_compute_options

HELP = "run the whole analysis and write CSV/JSON results, figures and report.pdf"

DESCRIPTION = """\
Run the whole analysis: per-trial metrics and validity, aggregation per subject and cell,
assumption checks and transforms, the repeated-measures ANOVA per metric, pairwise comparisons
and normalized scores. Writes metrics.csv, anova.csv, pairwise.csv, scores.csv, summary.json,
figures/ (PDF + PNG) and report.pdf into --out, atomically (a failed run leaves no half report).
The figures are drawn by worker processes while the statistics run; on a terminal a bar counts
them.
"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "analyze", help=HELP, description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "input", metavar="INPUT", type=Path,
        help="a logs folder (with protocol.toml unless --protocol is given) or a metrics CSV "
        "as written by 'trialstats metrics' (then --protocol is required and no logs are read)",
    )
    parser.add_argument(
        "--protocol", metavar="FILE", type=Path, default=None,
        help="the study protocol (TOML); default: INPUT/protocol.toml for a logs folder",
    )
    parser.add_argument(
        "--out", metavar="DIR", type=Path, default=Path("reports"),
        help="output folder, replaced as a whole when the run succeeds (default: reports/)",
    )
    add_compute_options(parser, "all cores for reading large folders, 1 for small ones; the "
                        "figures are drawn by N local processes, default all cores")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    import sys

    from trialstats.compute import check_scheduler
    from trialstats.errors import UsageError
    from trialstats.pipeline import analyze

    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs: expected a number >= 1, got {args.jobs}")
    scheduler = None if args.scheduler is None else check_scheduler(args.scheduler)
    result = analyze(args.input, protocol=args.protocol, out=args.out, show_progress=True,
                     jobs=args.jobs, scheduler=scheduler)
    print(result.describe())
    if result.error is not None:
        # the data could not support the statistics; the report still shows the accounting
        sys.stderr.write(f"trialstats analyze: error: {result.error} (the data accounting is "
                         f"in {args.out}/report.pdf)\n")
        return 1
    return 0
