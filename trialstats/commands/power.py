"""``trialstats power``: power against the number of participants, from a pilot or an effects file.

The work is done by :mod:`trialstats.power`; this module parses options, prints the table and
writes the CSV and the figure.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from trialstats.commands import add_compute_options, compute_of
from trialstats.errors import UsageError

if TYPE_CHECKING:
    import pandas as pd

    from trialstats.protocol import Level, Protocol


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
        "the CSV) and prints the smallest number of participants reaching 80% power.",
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
                   help="seed of the random generator, an integer >= 0 (default 0)")
    p.add_argument("--target", type=float, default=0.8, metavar="P",
                   help="the power to reach in the one-line answers (default 0.8)")
    p.add_argument("-o", "--output", type=Path, default=Path("power.csv"), metavar="power.csv",
                   help="CSV to write; the figure goes next to it as .pdf and .png "
                   "(default power.csv)")
    add_compute_options(p, "1, this process")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import pandas as pd

    from trialstats.figures import power_figure, save_figure
    from trialstats.inputs import check_output, write_output
    from trialstats.power import power_curve, smallest_n
    from trialstats.protocol import load_protocol
    from trialstats.synth.effects import fit_pilot, load_effects
    from trialstats.synth.model import WithinDesign

    participants = parse_participants(args.participants)
    if args.sims < 1:
        raise UsageError(f"--sims {args.sims}: expected a positive number of simulations")
    if args.seed < 0:  # numpy's seed sequence takes non-negative integers only
        raise UsageError(f"--seed {args.seed}: expected an integer >= 0")
    if not 0 < args.target < 1:
        raise UsageError(f"--target {args.target}: expected a power between 0 and 1")
    if args.output.suffix.lower() != ".csv":
        raise UsageError(f"-o {args.output}: expected a .csv file name")
    for path in (args.output, *(args.output.with_suffix(x) for x in (".pdf", ".png"))):
        check_output(path)
    protocol = load_protocol(args.protocol)
    compute = compute_of(args, protocol)
    design = WithinDesign.from_protocol(protocol)
    if args.effects is not None:
        truths = load_effects(args.effects, protocol)
        source = f"effects file {args.effects}"
    else:
        from trialstats.commands.anova import read_csv_table

        if not args.pilot.is_file():
            raise UsageError(f"{args.pilot}: no such pilot metrics table")
        table = read_csv_table(args.pilot)  # unreadable: exit 1, as for 'trialstats anova'
        truths, info = fit_pilot(table, protocol=protocol, where=str(args.pilot))
        source = f"pilot {args.pilot} (" + ", ".join(
            f"{m}: {v['participants']} participants"
            + (f" ({', '.join(v['removed'])} left out: a cell without a valid trial)"
               if v["removed"] else "")
            + f", transform {v['transform']}"
            for m, v in info.items()) + ")"
    analysis = protocol.analysis
    method, delay = analysis.method_factor, analysis.delay_factor
    reference = design_reference(protocol, method)
    curve = power_curve(design, truths, n_subjects=participants, sims=args.sims,
                        seed=args.seed, alpha=analysis.alpha, method=method,
                        reference=reference, delay=delay, p_adjust=analysis.p_adjust,
                        compute=compute)
    write_output(args.output, curve.to_csv(index=False, lineterminator="\n"))
    fig = power_figure(curve, args.target)
    try:
        figures = save_figure(fig, args.output.parent, args.output.stem)
    except OSError as exc:  # e.g. a read-only folder: one line, as for the CSV
        raise UsageError(f"{args.output.with_suffix('.pdf')}: cannot write: "
                         f"{exc.strerror or exc}") from None
    print_table(curve, source, args.sims)
    for row in smallest_n(curve, args.target).itertuples():
        if pd.isna(row.n_needed):
            answer = f"does not reach {args.target:.0%} power with up to " \
                     f"{row.max_participants} participants"
        else:
            first = " (the fewest evaluated)" if row.n_needed == participants[0] else ""
            answer = f"reaches {args.target:.0%} power with {row.n_needed} participants{first}"
        print(f"{row.metric} {row.effect}: {answer}")
    print(f"wrote {args.output}, " + ", ".join(str(f) for f in figures))
    return 0


def design_reference(protocol: Protocol, method: str | None) -> Level | None:
    """The reference level of the method factor (the comparisons' baseline), or None."""
    if method is None:
        return None
    return protocol.design.factor(method).reference


def print_table(curve: pd.DataFrame, source: str, sims: int) -> None:
    """Power in percent, one row per metric and effect, one column per participant count."""
    from rich.console import Console
    from rich.table import Table

    counts = sorted(set(curve["participants"]))
    # the source line is printed plainly: a rich title would wrap long paths mid-word
    print(f"power (%) from {source}; {sims} simulated studies per participant count")
    table = Table()
    table.add_column("metric")
    table.add_column("effect")
    for n in counts:
        table.add_column(str(n), justify="right")
    for (metric, effect), g in curve.groupby(["metric", "effect"], sort=False):
        by_n = dict(zip(g["participants"], g["power"], strict=True))
        table.add_row(metric, effect, *(f"{100 * by_n[n]:.0f}" for n in counts))
    Console(width=max(100, 30 + 5 * len(counts))).print(table)
