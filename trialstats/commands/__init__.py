"""Subcommands of the trialstats CLI, one module each."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from trialstats.compute import Compute
    from trialstats.protocol import Protocol


def add_compute_options(p: argparse.ArgumentParser, default_workers: str) -> None:
    """``--scheduler`` and ``-j/--jobs/--workers``, the same on every command that computes."""
    p.add_argument("--scheduler", metavar="WHERE", default=None,
                   help="where the work runs: local (this machine's processes), dask (a local "
                   "dask cluster) or the address of a running dask.distributed scheduler, "
                   "tcp://HOST:PORT (default: the protocol's [compute] scheduler, else local); "
                   "the output does not depend on it (docs/compute.md)")
    p.add_argument("-j", "--jobs", "--workers", dest="jobs", metavar="N", type=int,
                   default=None,
                   help=f"worker processes for local and dask (default: {default_workers}); "
                   "the output does not depend on it")


def compute_of(args: argparse.Namespace, protocol: Protocol) -> Compute:
    """The protocol's [compute] with the command line's --scheduler and --jobs over it."""
    from trialstats.errors import UsageError

    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs: expected a number >= 1, got {args.jobs}")
    return protocol.compute.but(scheduler=args.scheduler, workers=args.jobs)
