"""Benchmark: simulating the study's design (432 trials), compiled kernels against the numpy code.

Times, in the same run on this machine, each the best of ``--repeat`` runs, as wall time and as
CPU seconds (the command's own and its workers'; on a shared machine the CPU seconds are
inflated much less by other jobs than the wall time):

* the command: ``trialstats simulate --out DIR`` as a fresh process (imports, schedule, two
  worker processes each simulating and writing its half, 3 x 432 files), with numba, its
  kernels cached (the usual run) and once with an empty cache (the first run on a machine:
  compilation included);
* the same with ``TRIALSTATS_NUMBA=0``: the numpy code the kernels replace (the baseline: the
  simulator before the kernels, and what runs without numba; the same files);
* ``--against TREE``: the same command from another source tree (``PYTHONPATH=TREE``), for
  example a checkout of an earlier release;
* ``--jobs 1``, with and without numba;
* the command's start-up and exit alone: a fresh interpreter's imports and the kernels' load
  (``parallel._warm_up``), what runs before the workers fork;
* in this process: one worker's share of the default split (216 trials, simulation only); one
  batch of all 432 trials (simulation only), with numba, with numba but
  ``kernels.FUSED`` off (the kernels called one by one with numpy's ``tan``, ``arctan``,
  ``arctan2`` calls between them, as before the fused tick; no gaze kernels, no compiled
  operator tick or link packets), without numba,
  and writing the 1,296 files alone.

The figure is trial-steps per second: 100 Hz vehicle steps summed over the trials, as simulated
(each trial runs until it ends). Goal (issue 17): the design in at most 4 s. Usage::

    python benchmarks/bench_sim.py [--repeat 3] [--against TREE] [--alternate N]

``--alternate N`` (with ``--against``): only the command, this tree's and TREE's taken in turn
N times each, their median and least wall and CPU seconds and the ratio of the medians: on a
shared machine, whose speed drifts over minutes, the comparison the other rows cannot give.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.sim import kernels
from trialstats.sim.config import SimConfig
from trialstats.sim.design import schedule
from trialstats.sim.runner import simulate_batch
from trialstats.sim.writer import write_trial


def _steps(results) -> int:
    return sum(round(r.log["t"][-1] / SimConfig.dt_s) for r in results)


def _children_cpu() -> float:
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def _command(out: Path, jobs: int | None, env: dict[str, str], repeat: int
             ) -> tuple[float, float]:
    """Best wall time and the CPU seconds of that run, of ``trialstats simulate`` (run from
    the output's folder: ``python -m`` puts the working folder first on the path, which would
    shadow ``--against``)."""
    cmd = [sys.executable, "-m", "trialstats.cli", "simulate", "--out", str(out)]
    if jobs:
        cmd += ["--jobs", str(jobs)]
    best = (float("inf"), 0.0)
    for _ in range(repeat):
        c0, t0 = _children_cpu(), time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, env=env, cwd=out.parent)
        best = min(best, (time.perf_counter() - t0, _children_cpu() - c0))
    return best


START_UP = """
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.sim import parallel
from trialstats.sim.config import SimConfig
from trialstats.sim.design import schedule
import trialstats.cli, trialstats.sim.writer
proto = load_protocol(bundled_protocol_path())
parallel._warm_up(proto, SimConfig.from_protocol(proto), schedule(proto, 9, 3, 0))
"""


def _start_up(env: dict[str, str], repeat: int, cwd: Path) -> tuple[float, float]:
    """What the command does before its workers start: a fresh interpreter's imports and the
    kernels' load (``parallel._warm_up``), and its exit."""
    best = (float("inf"), 0.0)
    for _ in range(repeat):
        c0, t0 = _children_cpu(), time.perf_counter()
        subprocess.run([sys.executable, "-c", START_UP], check=True, capture_output=True,
                       env=env, cwd=cwd)
        best = min(best, (time.perf_counter() - t0, _children_cpu() - c0))
    return best


def _in_process(func, repeat: int) -> tuple[float, float, object]:
    best = (float("inf"), 0.0, None)
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        value = func()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if wall < best[0]:
            best = (wall, cpu, value)
    return best


def _alternate(tree: Path, rounds: int) -> None:
    """``trialstats simulate`` of this tree and of ``tree`` in turn, ``rounds`` times each."""
    import statistics

    env = dict(os.environ)
    runs = {"this tree": env, tree.name: {**env, "PYTHONPATH": str(tree.resolve())}}
    work = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    load_before = os.getloadavg()
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in runs}
    try:
        out = work / "logs"
        for run_env in runs.values():  # the kernels compiled and cached, if they were not yet
            _command(out, None, run_env, 1)
        for _ in range(rounds):
            for name, run_env in runs.items():
                times[name].append(_command(out, None, run_env, 1))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load_after = os.getloadavg()
    print(f"Python {sys.version.split()[0]}, {os.cpu_count()} cores, {rounds} rounds taken in "
          f"turn; load average {load_before[0]:.1f} before, {load_after[0]:.1f} after")
    print(f"{'`trialstats simulate`':32s} {'median s':>9s} {'least s':>8s} {'CPU s':>7s}")
    med = {}
    for name, values in times.items():
        walls, cpus = [w for w, _ in values], [c for _, c in values]
        med[name] = statistics.median(walls)
        print(f"{name:32s} {med[name]:9.2f} {min(walls):8.2f} {statistics.median(cpus):7.2f}")
    print(f"this tree / {tree.name} (medians): {med['this tree'] / med[tree.name]:.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per row (best counts)")
    parser.add_argument("--against", type=Path, help="also time this source tree's command")
    parser.add_argument("--alternate", type=int, metavar="N",
                        help="only the command, this tree's and --against's in turn, N times")
    args = parser.parse_args()
    if args.alternate:
        if args.against is None:
            sys.exit("bench_sim.py: --alternate needs --against TREE")
        _alternate(args.against, args.alternate)
        return
    if not kernels.ENABLED:
        sys.exit("bench_sim.py compares the numba kernels with the numpy code: install numba")
    proto = load_protocol(bundled_protocol_path())
    cfg = SimConfig.from_protocol(proto)
    trials = schedule(proto, 9, 3, seed=0)
    work = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    env = dict(os.environ)
    numpy_env = {**env, "TRIALSTATS_NUMBA": "0"}
    load_before = os.getloadavg()
    rows: list[tuple[str, float, float]] = []
    try:
        out = work / "logs"
        _command(out, None, env, 1)  # the kernels compiled and cached, if they were not yet
        rows.append(("`trialstats simulate`, numba", *_command(out, None, env, args.repeat)))
        cold = {**env, "NUMBA_CACHE_DIR": str(work / "empty-cache")}
        rows.append(("`trialstats simulate`, numba, empty cache (compiles)",
                     *_command(out, None, cold, 1)))
        rows.append(("`trialstats simulate`, numpy (baseline)",
                     *_command(out, None, numpy_env, args.repeat)))
        if args.against:
            tree = {**env, "PYTHONPATH": str(args.against.resolve())}
            rows.append((f"`trialstats simulate` from {args.against.name}",
                         *_command(out, None, tree, args.repeat)))
        rows.append(("`trialstats simulate --jobs 1`, numba", *_command(out, 1, env, 1)))
        rows.append(("`trialstats simulate --jobs 1`, numpy", *_command(out, 1, numpy_env, 1)))
        rows.append(("start-up and exit (imports, the kernels' load), numba",
                     *_start_up(env, args.repeat, work)))
        wall, cpu, _ = _in_process(lambda: simulate_batch(proto, trials[0::2], cfg),
                                   args.repeat)
        rows.append(("one worker's share (216 trials) in-process, numba, no files", wall, cpu))
        wall, cpu, results = _in_process(lambda: simulate_batch(proto, trials, cfg), 1)
        rows.append(("one batch of 432 in-process, numba, no files", wall, cpu))
        if kernels.FUSED:  # the kernels one by one, numpy's calls between them
            kernels.FUSED = False
            try:
                wall, cpu, _ = _in_process(lambda: simulate_batch(proto, trials, cfg), 1)
            finally:
                kernels.FUSED = True
            rows.append(("the same, kernels.FUSED off (no fused/gaze/operator ticks)", wall,
                         cpu))
        kernels.ENABLED = False
        try:
            wall, cpu, _ = _in_process(lambda: simulate_batch(proto, trials, cfg), 1)
        finally:
            kernels.ENABLED = True
        rows.append(("one batch of 432 in-process, numpy, no files", wall, cpu))
        steps = _steps(results)

        def write_all() -> None:
            folder = Path(tempfile.mkdtemp(dir=work))
            for res in results:
                write_trial(folder, res, atomic=False)

        wall, cpu, _ = _in_process(write_all, args.repeat)
        rows.append(("writing the 1,296 files only", wall, cpu))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load_after = os.getloadavg()
    base = next(r for r in rows if "(baseline)" in r[0])
    print(f"Python {sys.version.split()[0]}, {os.cpu_count()} cores, best of {args.repeat}; "
          f"load average {load_before[0]:.1f} before, {load_after[0]:.1f} after")
    print(f"design: 432 trials, {steps:,} trial-steps at 100 Hz")
    print(f"{'run':62s} {'wall s':>7s} {'CPU s':>7s} {'trial-steps/s':>14s} "
          f"{'x numpy':>8s} {'x numpy CPU':>11s}")
    for name, wall, cpu in rows:
        # (rows that are a part of the design's work: no rate, no ratio)
        writing = name.startswith(("writing", "start-up", "one worker's"))
        rate = f"{steps / wall:14,.0f}" if not writing else f"{'':14s}"
        ratio = f"{base[1] / wall:8.2f} {base[2] / cpu:11.2f}" if not writing else ""
        print(f"{name:62s} {wall:7.2f} {cpu:7.2f} {rate} {ratio}")


if __name__ == "__main__":
    main()
