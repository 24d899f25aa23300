"""A progress bar on stderr, shown only when stderr is a terminal."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

T = TypeVar("T")


@contextmanager
def progress_bar(total: int | None,
                 description: str = "") -> Iterator[Callable[[int], None] | None]:
    """A rich bar on stderr, as a function that sets the count done; None if not a terminal.

    For work counted elsewhere (worker processes adding to a shared counter) as well as for
    :func:`progress`. The bar shows the count done of ``total``, the time spent and, from
    the rate so far, the time remaining.
    """
    if not sys.stderr.isatty():
        yield None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task(description, total=total)
        yield lambda done: bar.update(task, completed=done)


@contextmanager
def status(message: str) -> Iterator[None]:
    """``message`` as one line on stderr while the block runs, if stderr is a terminal (for
    work that cannot count its progress), cleared when the block ends. Drawn once, without
    rich's redrawing thread: a fork right after the block (the local workers) must find this
    process single-threaded (``trialstats._pool.worker_context``), and rich stops that thread
    without waiting for it."""
    if not sys.stderr.isatty():
        yield
        return
    from rich.console import Console
    from rich.live import Live
    from rich.text import Text

    with Live(Text(message), console=Console(stderr=True), auto_refresh=False,
              transient=True) as live:
        live.refresh()
        yield


def progress(items: Iterable[T], total: int | None = None, description: str = "") -> Iterator[T]:
    """Yield ``items``, drawing a rich progress bar on stderr if it is a terminal."""
    with progress_bar(total, description) as set_done:
        if set_done is None:
            yield from items
            return
        for done, item in enumerate(items, 1):
            yield item
            set_done(done)
