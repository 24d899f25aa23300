"""The ``trialstats`` command: a thin shell over the library.

Each subcommand lives in ``trialstats/commands/<name>.py`` and provides ``add_parser(subparsers)``
(which registers its options and sets ``func``) and a ``run(args) -> int``. User errors
(:class:`~trialstats.errors.TrialstatsError`) become one line on stderr; usage errors exit 2.
Ctrl-C exits 130 and SIGTERM 143, both after the same clean-up (no half-written output).
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import signal
import sys
import threading
from collections.abc import Sequence
from typing import NoReturn

from trialstats.errors import TrialstatsError, UsageError

COMMANDS = ("simulate", "simulate-sweep", "metrics", "anova", "lmm", "analyze", "power")


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every clean-up Ctrl-C gets runs for it too (the
    half-built output folder of :func:`trialstats._atomic.atomic_dir` is removed).

    >>> issubclass(Terminated, KeyboardInterrupt)
    True
    """


_MAIN_PID: int | None = None


def _on_sigterm(signum: int, frame: object) -> None:
    if os.getpid() != _MAIN_PID:
        # a forked worker inherited the handler: end as SIGTERM ends a process
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    raise Terminated


def _redeliver(unraisable: object) -> None:
    """``sys.unraisablehook`` while a command runs: a signal handler may run inside a weakref
    callback or ``__del__`` (matplotlib and the import system make many), where Python prints
    the KeyboardInterrupt it raises and drops it, so the run went on (the Ctrl-C "swallowed
    during plotting"). Deliver the signal again; its handler then runs in the ordinary code
    (or, should it land in a callback again, this repeats)."""
    exc_type = getattr(unraisable, "exc_type", None)
    if isinstance(exc_type, type) and issubclass(exc_type, KeyboardInterrupt):
        # raised here it would be dropped again: a timer signal raises it a moment later,
        # in whatever the main thread runs then (no thread to start, nothing that waits)
        _PENDING[:] = [exc_type]
        signal.signal(signal.SIGALRM, _raise_pending)
        signal.setitimer(signal.ITIMER_REAL, 0.01)
        return
    _PREVIOUS_HOOK(unraisable)  # type: ignore[arg-type]


_PREVIOUS_HOOK = sys.unraisablehook
_PENDING: list[type[BaseException]] = []


def _raise_pending(signum: int, frame: object) -> None:
    if _PENDING:
        raise _PENDING.pop()


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2, as for every usage error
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
        module = name.replace("-", "_")  # simulate-sweep: trialstats/commands/simulate_sweep.py
        importlib.import_module(f"trialstats.commands.{module}").add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    global _MAIN_PID, _PREVIOUS_HOOK
    previous = None
    hook = sys.unraisablehook
    if threading.current_thread() is threading.main_thread():
        _MAIN_PID = os.getpid()
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
        _PREVIOUS_HOOK, sys.unraisablehook = hook, _redeliver
    try:
        return int(args.func(args) or 0)
    except Terminated:
        sys.stderr.write("trialstats: terminated\n")
        return 128 + signal.SIGTERM
    except UsageError as exc:
        sys.stderr.write(f"trialstats {args.command}: error: {exc}\n")
        return 2
    except TrialstatsError as exc:
        sys.stderr.write(f"trialstats {args.command}: error: {exc}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("trialstats: interrupted\n")
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
            sys.unraisablehook = hook


def console() -> NoReturn:
    """The ``trialstats`` program (and ``python -m trialstats.cli``): :func:`main`, then exit.

    The process ends right after the command, and the interpreter's last garbage collection
    would walk every object its imports made (after ``analyze``, with pandas, scipy.stats and
    matplotlib: 0.3 s, a tenth of the run); ``gc.freeze`` leaves them out of it. They are freed
    with the process all the same, and the output files were closed by the command already.
    """
    # one OpenBLAS thread (numpy's and scipy's, unless the user set a number): trialstats runs
    # in processes, one per core, on small matrices, where OpenBLAS's own threads only spin
    # beside them (the mixed model of analyze took twice the CPU, importing numpy and scipy
    # 0.17 CPU-s more); set before they are imported (analyze's and simulate's files: the
    # same bytes either way)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    status = main()
    gc.freeze()
    raise SystemExit(status)


if __name__ == "__main__":  # pragma: no cover
    console()
