"""``trialstats simulate-sweep``: many simulated studies, one analysed summary row each."""

from __future__ import annotations

import argparse
from pathlib import Path

from trialstats.commands import add_compute_options, compute_of
from trialstats.errors import UsageError

HELP = "simulate a grid of simulator parameters x seeds and analyze every study (one row each)"

#: what marks a folder as a sweep's output (an existing --out is replaced only if it has it)
SWEEP_CSV = "sweep.csv"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "simulate-sweep", help=HELP,
        description="Simulate one study per combination of the --set values and seed, analyze "
        "it as 'trialstats analyze' does and write one summary row per study to "
        f"DIR/{SWEEP_CSV}: the parameters, seed, valid share, each metric's transform and its "
        "ANOVA p, Greenhouse-Geisser p and partial eta squared per effect, and the mean "
        "normalized scores per method. The studies are the parallel tasks (--scheduler); the "
        "rows do not depend on where they ran. See docs/compute.md.",
    )
    p.add_argument("--protocol", metavar="FILE", type=Path, default=None,
                   help="protocol TOML (default: the bundled study protocol, eptgc)")
    p.add_argument("--set", dest="overrides", metavar="KEY=V1,V2", action="append", default=[],
                   help="a [simulator] parameter and the values to sweep it over (repeatable; "
                   "all combinations are simulated)")
    p.add_argument("--seeds", metavar="LO:HI", default="0:10",
                   help="seeds LO to HI-1, or a list like 0,3,7 (default 0:10); a study with "
                   "seed S has the trials of 'trialstats simulate --seed S'")
    p.add_argument("--participants", metavar="N", type=int, default=9,
                   help="simulated participants per study (default: 9)")
    p.add_argument("--repetitions", metavar="R", type=int, default=3,
                   help="repetitions of each condition per participant (default: 3)")
    p.add_argument("--out", metavar="DIR", type=Path, required=True,
                   help=f"output folder ({SWEEP_CSV}, protocol.toml; replaced atomically)")
    p.add_argument("--logs", action="store_true",
                   help="also keep every study's logs in DIR/logs/study_NNNNN/ (the workers "
                   "must see DIR)")
    add_compute_options(p, "all cores of this machine")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from trialstats._atomic import atomic_dir, atomic_write_text
    from trialstats.commands.simulate import check_design_size
    from trialstats.inputs import check_location
    from trialstats.protocol import bundled_protocol_path, load_protocol
    from trialstats.sweep import parse_seeds, parse_set, run_sweep
    from trialstats.table import table_to_csv

    grid = parse_set(args.overrides)
    seeds = parse_seeds(args.seeds)
    check_design_size(args)
    protocol = load_protocol(args.protocol if args.protocol is not None
                             else bundled_protocol_path())
    compute = compute_of(args, protocol)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} is a file; expected a folder")
    check_location(out, f"--out {out}")  # under a file, in a read-only folder: before any work
    if out.is_dir() and any(out.iterdir()) and not (out / SWEEP_CSV).is_file():
        raise UsageError(f"--out: {out} is a non-empty folder without {SWEEP_CSV} (not a "
                         "sweep); refusing to replace it, choose a new folder")
    with atomic_dir(out) as work:
        atomic_write_text(work / "protocol.toml", protocol.source_text)
        table = run_sweep(protocol, grid, seeds, participants=args.participants,
                      repetitions=args.repetitions, compute=compute,
                      logs_dir=work / "logs" if args.logs else None, show_progress=True)
        atomic_write_text(work / SWEEP_CSV, table_to_csv(table))
    failed = int((table["error"] != "").sum())
    print(f"{len(table)} simulated studies ({failed} could not be analysed) -> "
          f"{out / SWEEP_CSV}")
    return 0
