"""A whole experiment into a folder: batches of trials as tasks, their files, the progress bar.

:func:`simulate_to_dir` schedules the protocol's design, splits the trials into batches (each
one vectorized :func:`~trialstats.sim.runner.simulate_batch`), runs them where the protocol's
``[compute]`` (or ``compute``) says -- this machine's processes, a dask cluster
(:mod:`trialstats.compute`) -- and replaces the output folder atomically. Every trial has its
own seed, so the files do not depend on the batches, the scheduler or the number of workers.

>>> from trialstats.protocol import load_protocol, bundled_protocol_path
>>> simulate_to_dir(load_protocol(bundled_protocol_path()), "logs")  # doctest: +SKIP
'simulated 432 trials (423 finished, 9 rolled over, 0 unfinished) into logs'
"""

from __future__ import annotations

import dataclasses
import math
import os
from contextlib import nullcontext
from pathlib import Path

from trialstats._progress import status
from trialstats.compute import Compute, default_cores, map_ordered, tick
from trialstats.protocol import Protocol
from trialstats.sim.config import SimConfig
from trialstats.sim.design import Trial, schedule
from trialstats.sim.runner import batch_seconds, simulate_batch

#: trials per batch on a remote scheduler when neither workers nor chunk_size say
REMOTE_BATCH = 48


def simulate_to_dir(protocol: Protocol, out: str | os.PathLike[str], participants: int = 9,
                    repetitions: int = 3, seed: int = 0, jobs: int | None = None,
                    compute: Compute | None = None, show_progress: bool = True) -> str:
    """Simulate the protocol's experiment into folder ``out`` (replaced atomically).

    Returns a one-line summary. ``compute`` (default: the protocol's ``[compute]``) says
    where the batches run; ``jobs`` overrides its workers (default on this machine: up to 2
    processes, each simulating its share as one batch and writing its files; on a dask
    scheduler the workers send the files' bytes back, so no shared file system is needed).
    The files do not depend on either. A progress bar goes to stderr on a terminal: every
    batch's simulated seconds as its clock passes them (up to the time limit), then every
    trial written; with the elapsed time and an ETA.
    """
    from trialstats._atomic import atomic_dir
    from trialstats.sim.writer import write_protocol

    cfg = SimConfig.from_protocol(protocol)
    trials = schedule(protocol, participants, repetitions, seed)
    compute = (compute or protocol.compute).but(workers=jobs)
    parts = _batches(trials, compute)
    if compute.is_local:
        _warm_up(protocol, cfg, trials, show_progress)
    with atomic_dir(out) as work:
        write_protocol(work, protocol)
        folder = Path(work) if compute.is_local else None
        counts = []
        for n_fin, n_roll, files in map_ordered(
                _simulate_and_write, parts, context=(protocol, cfg, folder), compute=compute,
                default_workers=min(len(parts), default_cores()), units=lambda _part: 0,
                total=len(parts) * batch_seconds(cfg) + len(trials),
                description="simulating (s per batch), then writing (trials)",
                show_progress=show_progress):
            _write_files(Path(work), files)
            counts.append((n_fin, n_roll))
    n_fin, n_roll = (sum(c[i] for c in counts) for i in (0, 1))
    return (f"simulated {len(trials)} trials ({n_fin} finished, {n_roll} rolled over, "
            f"{len(trials) - n_fin - n_roll} unfinished) into {out}")


def _warm_up(protocol: Protocol, cfg: SimConfig, trials: list[Trial],
             show_progress: bool = False) -> None:
    """Load (or, the first time on a machine, compile) the numba kernels in this process, so
    that the forked workers inherit them instead of each loading them again."""
    from trialstats.sim import kernels

    if not kernels.ENABLED or not trials:
        return
    # a guided trial (every kernel, the tracker's included) and the shortest possible run
    guided = sorted((t for t in trials if t.method != "DC"), key=lambda t: t.delay_ms)
    # on a machine's first run numba compiles the kernels here, for half a minute, before
    # the bar can count anything: say so on a terminal (a flash on the later runs)
    with status("loading the simulator's compiled kernels (the first run on a machine "
                "compiles them: about half a minute)") if show_progress else nullcontext():
        simulate_batch(protocol, (guided or trials)[:1],
                       dataclasses.replace(cfg, time_limit_s=0.5))


def _batches(trials: list[Trial], compute: Compute) -> list[list[Trial]]:
    """The batches: one per worker (the vectorized step is cheapest per trial in large
    batches), or of ``compute.chunk_size`` trials."""
    if compute.chunk_size is not None:
        n = math.ceil(len(trials) / compute.chunk_size)
    elif compute.workers is not None:
        n = compute.workers
    elif compute.is_local:
        n = min(2, default_cores())
    elif compute.scheduler == "dask":
        n = default_cores()
    else:  # a cluster of unknown size
        n = math.ceil(len(trials) / REMOTE_BATCH)
    n = max(1, min(n, len(trials)))
    return [trials[i::n] for i in range(n)]


def _simulate_and_write(context: tuple[Protocol, SimConfig, Path | None], trials: list[Trial]
                        ) -> tuple[int, int, list[tuple[str, bytes]]]:
    """Simulate one batch and write its files into the folder, or (no folder: a remote
    worker) return them as (name, bytes)."""
    from trialstats.sim.writer import trial_files, write_trial

    protocol, cfg, folder = context
    results = simulate_batch(protocol, trials, cfg, clock=tick)
    files: list[tuple[str, bytes]] = []
    for res in results:
        if folder is None:
            files += trial_files(res)
        else:
            # atomic_dir's build folder: nobody reads it before it is complete, so the files
            # need no temporary name and rename of their own
            write_trial(folder, res, atomic=False)
        tick(1)
    return (sum(r.finished for r in results), sum(r.rolled_over for r in results), files)


def _write_files(folder: Path, files: list[tuple[str, bytes]]) -> None:
    for name, data in files:  # into atomic_dir's build folder: moved into place when complete
        (folder / name).write_bytes(data)
