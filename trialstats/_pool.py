"""Process pools: ending one at once when the run is interrupted (Ctrl-C, SIGTERM) or fails;
keeping long-lived objects out of garbage collection while workers are forked."""

from __future__ import annotations

import gc
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any

#: what a forkserver imports once, before it forks the workers (their modules); only used when
#: this process runs other threads (worker_context)
FORKSERVER_PRELOAD = ("trialstats.compute", "trialstats.table", "trialstats.figures.report",
                      "matplotlib.backends.backend_pdf", "fontTools.subset", "typst")


def worker_context() -> Any:
    """The multiprocessing context to start worker processes with: ``fork`` while this process
    runs no other thread, else ``forkserver``; None where there is no fork (the platform's
    default, spawn).

    Why: fork copies only the calling thread, not the others, and a lock another thread holds
    at that moment (the allocator's, logging's, an import lock, a dask client's event loop and
    offload thread, alive after ``--scheduler dask`` and for as long as a client passed to the
    API lives) stays held forever in the child, which can then hang on its first use. Fork is
    what keeps the usual run fast (a worker starts with everything imported and the context in
    memory), so it is kept when it is safe: ``threading.active_count() == 1`` is exactly "no
    other thread", checked right before the pool starts its workers (the callers start their
    own threads after the fork). Otherwise a forkserver, started by fork and exec (safe with
    threads), imports :data:`FORKSERVER_PRELOAD` once and forks the workers from its single
    thread; the tasks and their context are pickled to it, and the outputs are the same.

    >>> worker_context().get_start_method() in ("fork", "forkserver")
    True
    """
    import multiprocessing as mp

    if "fork" not in mp.get_all_start_methods():
        return None
    if threading.active_count() == 1:
        return mp.get_context("fork")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(FORKSERVER_PRELOAD))
    return ctx


def is_fork(ctx: Any) -> bool:
    """Whether ``ctx`` (from :func:`worker_context`) forks this process."""
    return ctx is not None and ctx.get_start_method() == "fork"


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
