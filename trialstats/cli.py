"""The ``trialstats`` command: a thin shell over the library.

Each subcommand lives in ``trialstats/commands/<name>.py`` and provides ``add_parser(subparsers)``
(which registers its options and sets ``func``) and a ``run(args) -> int``. User errors
(:class:`~trialstats.errors.TrialstatsError`) become one line on stderr; usage errors exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from trialstats.errors import TrialstatsError, UsageError

COMMANDS = ("simulate", "metrics", "anova", "analyze", "power")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for every usage error
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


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
