"""``trialstats metrics``: one row of per-trial metrics for every trial file in a logs folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from trialstats.commands import add_compute_options, compute_of
from trialstats.errors import UsageError

HELP = "per-trial metrics (D2C, TCT, SE, ...) and the validity filter for a folder of trial logs"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "metrics",
        help=HELP,
        description=HELP[0].upper() + HELP[1:] + ". Every file found shows up as a row: analyzed, "
        "excluded with a reason (offroad, rollover, slow, unfinished) or marked 'error' with a "
        "one-line message. Formats: docs/log-format.md.",
    )
    p.add_argument("logs_dir", metavar="LOGS_DIR", type=Path,
                   help="folder of trial logs (.csv, .csv.gz, .parquet), each with a sidecar "
                   "<stem>.json; searched recursively")
    p.add_argument("--protocol", metavar="FILE", type=Path, default=None,
                   help="protocol TOML describing the study (default: LOGS_DIR/protocol.toml)")
    p.add_argument("-o", "--output", metavar="OUT.csv", type=Path, required=True,
                   help="where to write the metrics table: OUT.csv, or OUT.parquet for Parquet "
                   "(written atomically, row by row as the trials are read)")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 1 if any file could not be analyzed (exclusion "
                   "'error'); by default such files are reported in the table and the exit "
                   "status is 0")
    add_compute_options(p, "all cores for large folders, 1 for small ones")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    import sys

    from trialstats.inputs import check_output, check_outside
    from trialstats.protocol import load_protocol
    from trialstats.table import write_metrics

    logs_dir: Path = args.logs_dir
    if not logs_dir.is_dir():
        raise UsageError(f"{logs_dir}: no such folder")
    check_output(args.output)
    if args.output.suffix.lower() not in (".csv", ".parquet"):
        raise UsageError(f"-o {args.output}: expected a .csv or .parquet file name")
    check_outside(args.output, logs_dir, f"-o {args.output}")
    proto_path = args.protocol if args.protocol is not None else logs_dir / "protocol.toml"
    if args.protocol is None and not proto_path.is_file():
        raise UsageError(f"{proto_path}: no such protocol file (give one with --protocol FILE)")
    protocol = load_protocol(proto_path)
    try:
        counts = write_metrics(logs_dir, protocol, args.output, show_progress=True,
                               compute=compute_of(args, protocol))
    except OSError as exc:  # a path that cannot be written: one line, not a traceback
        raise UsageError(f"{args.output}: cannot write: {exc.strerror or exc}") from None
    n, n_valid, n_err = counts["files"], counts["valid"], counts["errors"]
    sys.stderr.write(f"{n} files: {n_valid} valid, {n - n_valid} excluded "
                     f"({n_err} errors) -> {args.output}\n")
    if args.strict and n_err:
        return 1
    return 0
