"""``trialstats simulate``: stage a teleoperated-driving study in software, write its logs."""

from __future__ import annotations

import argparse
from pathlib import Path

from trialstats.commands import add_compute_options, compute_of
from trialstats.errors import UsageError


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "simulate",
        help="simulate the study (DC, PTGC, ePTGC under delay) and write trial logs",
        description="Simulate a human-in-the-loop teleoperated-driving experiment: every "
        "participant drives every condition of the protocol's design (plus its baseline) "
        "'--repetitions' times in a seeded random order. Writes, per trial, <stem>.parquet "
        "(20 Hz log), <stem>.json (sidecar) and <stem>.gaze.parquet (90 Hz gaze), and "
        "DIR/protocol.toml, a verbatim copy of the protocol. See docs/simulator.md.",
    )
    p.add_argument("--protocol", metavar="FILE", type=Path, default=None,
                   help="protocol TOML (default: the bundled study protocol, eptgc)")
    p.add_argument("--out", metavar="DIR", type=Path, required=True,
                   help="output folder; replaced as a whole, atomically")
    p.add_argument("--participants", metavar="N", type=int, default=9,
                   help="number of simulated participants (default: 9)")
    p.add_argument("--repetitions", metavar="R", type=int, default=3,
                   help="repetitions of each condition per participant (default: 3)")
    p.add_argument("--seed", metavar="S", type=int, default=0,
                   help="random seed; the same seed gives byte-identical files (default: 0)")
    add_compute_options(p, "up to 2 on this machine, by CPU count")
    p.set_defaults(func=run)
    return p


def check_design_size(args: argparse.Namespace) -> None:
    """``--participants`` and ``--repetitions`` (simulate, simulate-sweep): at least 1 each."""
    if args.participants < 1:
        raise UsageError(f"--participants: expected an integer >= 1, got {args.participants}")
    if args.repetitions < 1:
        raise UsageError(f"--repetitions: expected an integer >= 1, got {args.repetitions}")


def run(args: argparse.Namespace) -> int:
    from trialstats.inputs import check_location
    from trialstats.protocol import bundled_protocol_path, load_protocol
    from trialstats.sim.parallel import simulate_to_dir

    check_design_size(args)
    if args.seed < 0:
        raise UsageError(f"--seed: expected an integer >= 0, got {args.seed}")
    # load_protocol names a missing or bad protocol file in a one-line usage error
    protocol = load_protocol(args.protocol if args.protocol is not None
                             else bundled_protocol_path())
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} is a file; expected a folder to write the logs into")
    check_location(out, f"--out {out}")  # under a file, in a read-only folder: before any work
    # the folder is replaced as a whole: never throw away a folder of something else
    try:
        foreign = out.is_dir() and any(out.iterdir()) and not (out / "protocol.toml").is_file()
    except OSError as exc:
        raise UsageError(f"--out: {out}: cannot read the folder: {exc.strerror}") from None
    if foreign:
        raise UsageError(f"--out: {out} is a non-empty folder without protocol.toml (not "
                         "simulated logs); refusing to replace it, choose a new folder")
    try:
        summary = simulate_to_dir(protocol, args.out, participants=args.participants,
                                  repetitions=args.repetitions, seed=args.seed,
                                  compute=compute_of(args, protocol))
    except FloatingPointError as exc:  # a model driven out of range by the [simulator] values
        raise UsageError(f"{protocol.path or '<protocol>'}: [simulator]: {exc}; check its "
                         "values") from None
    print(summary)
    return 0
