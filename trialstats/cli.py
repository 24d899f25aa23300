"""The ``trialstats`` command: a thin shell over the library.

Each subcommand lives in ``trialstats/commands/<name>.py`` and provides ``add_parser(subparsers)``
(which registers its options and sets ``func``) and a ``run(args) -> int``. User errors
(:class:`~trialstats.errors.TrialstatsError`) become one line on stderr; usage errors exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from typing import NoReturn

from trialstats.errors import TrialstatsError, UsageError

COMMANDS = ("simulate", "metrics", "anova", "lmm", "analyze", "power")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2, as for every usage error
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def check_output(path: str | os.PathLike[str]) -> None:
    """A usage error before any work is done when an output path names an existing folder.

    >>> check_output(".")
    Traceback (most recent call last):
    trialstats.errors.UsageError: .: is a folder, expected the path of a file
    """
    if os.path.isdir(path):
        raise UsageError(f"{os.fspath(path)}: is a folder, expected the path of a file")


def write_output(path: str | os.PathLike[str], text: str) -> None:
    """Write a command's output file atomically; a path that cannot be written (a folder, no
    permission, a read-only disk) is a one-line usage error instead of a traceback."""
    from trialstats._atomic import atomic_write_text

    check_output(path)
    try:
        atomic_write_text(path, text)
    except OSError as exc:
        raise UsageError(f"{os.fspath(path)}: cannot write: {exc.strerror or exc}") from None


def build_parser() -> argparse.ArgumentParser:
    from trialstats import __version__

    parser = _Parser(
        prog="trialstats",
        description="Per-trial metrics, repeated-measures statistics and reports for "
        "human-in-the-loop driving and teleoperation experiments.",
    )
    parser.add_argument("--version", action="version", version=f"trialstats {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(f"trialstats.commands.{name}").add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        sys.stderr.write(f"trialstats {args.command}: error: {exc}\n")
        return 2
    except TrialstatsError as exc:
        sys.stderr.write(f"trialstats {args.command}: error: {exc}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("trialstats: interrupted\n")
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
