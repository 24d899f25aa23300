"""Ending a process pool at once when the run is interrupted (Ctrl-C, SIGTERM) or fails."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor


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
