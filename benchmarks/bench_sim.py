"""Benchmark: simulating the study's design (432 trials) against simpler ways of doing it.

Times, in the same run on this machine:

* the command: ``trialstats simulate --out DIR`` as a fresh process (imports, schedule, the
  batch simulation over two processes, writing 3 x 432 files), default ``--jobs``;
* the same with ``--jobs 1`` (one batch of 432 trials in one process);
* in this process: one batch of all 432 trials (simulation only, no files);
* baseline: the same trials one at a time (the loop a non-vectorized simulator runs), timed on
  a sample of 12 trials and scaled to 432;
* the cost of writing the files alone, and the size of the files written.

The figure is trial-steps per second: 100 Hz vehicle steps summed over the trials, as simulated
(each trial runs until it ends). Goal (issue 4): the design in at most 10 s. Usage::

    python benchmarks/bench_sim.py [--sample 12]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.sim.config import SimConfig
from trialstats.sim.design import schedule
from trialstats.sim.runner import simulate_batch
from trialstats.sim.writer import write_trial


def _steps(results) -> int:
    return sum(round(r.log["t"][-1] / SimConfig.dt_s) for r in results)


def _sizes(folder: Path) -> tuple[int, int]:
    """Bytes of all files in ``folder`` and of the gaze files among them."""
    files = [p for p in folder.iterdir() if p.is_file()]
    return (sum(p.stat().st_size for p in files),
            sum(p.stat().st_size for p in files if p.name.endswith(".gaze.parquet")))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sample", type=int, default=12,
                        help="trials simulated one at a time for the baseline (default 12)")
    args = parser.parse_args()
    proto = load_protocol(bundled_protocol_path())
    cfg = SimConfig.from_protocol(proto)
    trials = schedule(proto, 9, 3, seed=0)
    work = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    rows = []
    try:
        for jobs in (None, 1):
            cmd = [sys.executable, "-m", "trialstats.cli", "simulate", "--out",
                   str(work / "logs")]
            if jobs:
                cmd += ["--jobs", str(jobs)]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            rows.append((f"trialstats simulate{' --jobs 1' if jobs else ''}",
                         time.perf_counter() - t0))
        t0 = time.perf_counter()
        results = simulate_batch(proto, trials, cfg)
        batch_s = time.perf_counter() - t0
        steps = _steps(results)
        rows.append(("one batch of 432, no files", batch_s))
        t0 = time.perf_counter()
        out = work / "write"
        out.mkdir()
        for res in results:
            write_trial(out, res)
        rows.append(("writing the 1296 files only", time.perf_counter() - t0))
        sizes = _sizes(out)
        sample = trials[:: max(1, len(trials) // args.sample)][: args.sample]
        t0 = time.perf_counter()
        alone = [simulate_batch(proto, [t], cfg)[0] for t in sample]
        one_s = time.perf_counter() - t0
        scaled = one_s * steps / max(_steps(alone), 1)
        rows.append((f"one trial at a time (baseline; {len(sample)} timed, scaled)", scaled))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    base = rows[-1][1]
    print(f"design: 432 trials, {steps:,} trial-steps at 100 Hz")
    print(f"{'run':58s} {'seconds':>8s} {'trial-steps/s':>14s} {'x baseline':>10s}")
    for name, sec in rows:
        rate = steps / sec if "writing" not in name else float("nan")
        print(f"{name:58s} {sec:8.2f} {rate:14,.0f} {base / sec:10.1f}")
    total, gaze = sizes
    print(f"files: {total / 1e6:.1f} MB ({total / len(trials) / 1e3:.0f} KB per trial, "
          f"{gaze / total:.0%} of it gaze)")


if __name__ == "__main__":
    main()
