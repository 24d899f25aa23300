"""A whole experiment into a folder: worker processes, their files, the progress bar.

:func:`simulate_to_dir` schedules the protocol's design, splits the trials over up to two
processes (each one vectorized batch that writes its own files) and replaces the output folder
atomically. The files do not depend on the number of processes.

>>> from trialstats.protocol import load_protocol, bundled_protocol_path
>>> simulate_to_dir(load_protocol(bundled_protocol_path()), "logs")  # doctest: +SKIP
'simulated 432 trials (423 finished, 9 rolled over, 0 unfinished) into logs'
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from trialstats.protocol import Protocol
from trialstats.sim.config import SimConfig
from trialstats.sim.design import Trial, schedule
from trialstats.sim.runner import simulate_batch


def simulate_to_dir(protocol: Protocol, out: str | os.PathLike[str], participants: int = 9,
                    repetitions: int = 3, seed: int = 0, jobs: int | None = None) -> str:
    """Simulate the protocol's experiment into folder ``out`` (replaced atomically).

    Returns a one-line summary. The trials are split over ``jobs`` processes (default: up to
    2), each simulating its share as one batch and writing its files; the files do not depend
    on ``jobs``. A progress bar (trials simulated, then written) goes to stderr on a terminal.
    """
    from trialstats._atomic import atomic_dir
    from trialstats.sim.writer import write_protocol

    cfg = SimConfig.from_protocol(protocol)
    trials = schedule(protocol, participants, repetitions, seed)
    jobs = max(1, min(jobs or min(2, os.cpu_count() or 1), len(trials)))
    with atomic_dir(out) as work:
        write_protocol(work, protocol)
        counts = _run_and_write(protocol, trials, cfg, Path(work), jobs)
    n_fin, n_roll = (sum(c[i] for c in counts) for i in (0, 1))
    return (f"simulated {len(trials)} trials ({n_fin} finished, {n_roll} rolled over, "
            f"{len(trials) - n_fin - n_roll} unfinished) into {out}")


_COUNTER: Any = None  # shared count of progress units, set in each worker
#: sets the bar's count directly, when the work runs in this process
_SET_DONE: Callable[[int], None] | None = None


def _init_worker(counter: Any, set_done: Callable[[int], None] | None = None) -> None:
    global _COUNTER, _SET_DONE
    _COUNTER, _SET_DONE = counter, set_done


def _tick(k: int) -> None:
    if _COUNTER is not None:
        with _COUNTER.get_lock():
            _COUNTER.value += k
        if _SET_DONE is not None:
            _SET_DONE(_COUNTER.value)


def _simulate_and_write(args: tuple[Protocol, list[Trial], SimConfig, Path]) -> tuple[int, int]:
    from trialstats.sim.writer import write_trial

    protocol, trials, cfg, folder = args
    results = simulate_batch(protocol, trials, cfg, progress=_tick)
    for res in results:
        write_trial(folder, res)
        _tick(1)
    return sum(r.finished for r in results), sum(r.rolled_over for r in results)


def _run_and_write(protocol: Protocol, trials: list[Trial], cfg: SimConfig, folder: Path,
                   jobs: int) -> list[tuple[int, int]]:
    import multiprocessing as mp
    import time

    from trialstats._pool import stop_pool
    from trialstats._progress import progress_bar

    fork = mp.get_context("fork")
    counter = fork.Value("l", 0)
    parts = [(protocol, trials[i::jobs], cfg, folder) for i in range(jobs)]
    total = 2 * len(trials)
    with progress_bar(total, "simulating, then writing trials") as set_done:
        try:
            if jobs == 1:  # no process polls the counter here: the ticks advance the bar
                _init_worker(counter, set_done)
                return [_simulate_and_write(parts[0])]
            with ProcessPoolExecutor(max_workers=jobs, mp_context=fork,
                                     initializer=_init_worker, initargs=(counter,)) as pool:
                try:
                    futures = [pool.submit(_simulate_and_write, part) for part in parts]
                    while True:
                        if set_done is not None:
                            set_done(counter.value)
                        if all(f.done() for f in futures):
                            return [f.result() for f in futures]
                        time.sleep(0.1)
                except BaseException:  # SIGTERM reaches only this process: end the workers
                    stop_pool(pool)
                    raise
        finally:
            _init_worker(None)

