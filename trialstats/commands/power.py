"""``trialstats power``: power against the number of participants, from a pilot or an effects file.

The work is done by :mod:`trialstats.power`; this module parses options, prints the table and
writes the CSV and the figure.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from trialstats.errors import UsageError


def parse_participants(text: str) -> list[int]:
    """``"6:24"`` -> 6..24, ``"6:24:2"`` -> 6, 8, .., 24, ``"6,9,12"`` -> [6, 9, 12].

    >>> parse_participants("6:9")
    [6, 7, 8, 9]
    """
    try:
        if ":" in text:
            parts = [int(p) for p in text.split(":")]
            if len(parts) not in (2, 3):
                raise ValueError
            lo, hi = parts[0], parts[1]
            step = parts[2] if len(parts) == 3 else 1
            if step < 1 or hi < lo:
                raise ValueError
            values = list(range(lo, hi + 1, step))
        else:
            values = sorted({int(p) for p in text.split(",")})
    except ValueError:
        raise UsageError(
            f"--participants {text!r}: expected LO:HI, LO:HI:STEP or a list like 6,9,12"
        ) from None
    if not values or values[0] < 3:
        raise UsageError(f"--participants {text!r}: expected at least 3 participants")
    return values


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "power",
        help="power of the ANOVA effects and key pairwise comparisons against the number of "
        "participants",
        description="Estimate, by simulation, the power of every ANOVA effect per metric and of "
        "the study's key pairwise comparisons (each method vs the reference at each level of the "
        "other factor) for a range of participant counts. The truth comes from a pilot metrics "
        "table (cell means and subject x cell covariance, parametric bootstrap) or from an "
        "effects file (docs/power.md). Writes a CSV, a power-curve figure (PDF and PNG next to "
        "the CSV) and prints the smallest number of participants reaching 80%% power.",
    )
    p.add_argument("--protocol", required=True, type=Path, metavar="FILE",
                   help="the study's protocol TOML (design, metrics, analysis.alpha)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--pilot", type=Path, metavar="METRICS.csv",
                     help="a pilot metrics table (output of 'trialstats metrics')")
    src.add_argument("--effects", type=Path, metavar="SPEC.toml",
                     help="an effects file stating cell means and variance (docs/power.md)")
    p.add_argument("--participants", default="6:24", metavar="LO:HI",
                   help="participant counts to evaluate: LO:HI, LO:HI:STEP or 6,9,12 "
                   "(default 6:24)")
    p.add_argument("--sims", type=int, default=2000, metavar="N",
                   help="simulated studies per participant count (default 2000)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of the random generator (default 0)")
    p.add_argument("--target", type=float, default=0.8, metavar="P",
                   help="the power to reach in the one-line answers (default 0.8)")
    p.add_argument("-o", "--output", type=Path, default=Path("power.csv"), metavar="power.csv",
                   help="CSV to write; the figure goes next to it as .pdf and .png "
                   "(default power.csv)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from trialstats.power import run_power_command

    return run_power_command(args)
