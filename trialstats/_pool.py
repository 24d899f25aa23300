"""Process pools: ending one at once when the run is interrupted (Ctrl-C, SIGTERM) or fails;
keeping long-lived objects out of garbage collection while workers are forked."""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """Drop the queued work and end the workers now.

    Leaving a pool's ``with`` block waits until every submitted task is done; on SIGTERM only
    this process is signalled (Ctrl-C reaches the workers through the terminal), so without
    this the run would go on to the end before its clean-up. ``_processes`` is the executor's
    own table of workers: the standard library offers no public way to end them.
    """
    # taken before shutdown(), which forgets the table
    workers = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in workers:
        proc.terminate()


@contextmanager
def long_lived_heap() -> Iterator[Callable[[], None]]:
    """For the block, the objects that exist when its ``settle()`` is called are left out of
    garbage collection (``gc.freeze``); all are collected as usual again after it.

    Why: a full collection walks every tracked object, and after the imports of pandas,
    scipy.stats and matplotlib those are about a million, ~70 ms a walk (``analyze`` made three
    in its own process, more in each forked worker, where walking the inherited objects also
    writes to their pages, which the fork then has to copy). Modules and their objects live
    for the process anyway. A caller that froze objects itself (``gc.get_freeze_count()``) is
    left alone: then ``settle`` does nothing.
    """
    if gc.get_freeze_count():
        yield lambda: None
        return
    try:
        yield gc.freeze
    finally:
        gc.unfreeze()
