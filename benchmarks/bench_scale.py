"""Benchmark: ``trialstats metrics`` on fleets of 2,000 to 20,000 trials (issue 17).

Generates 20,000 trial logs once into ``benchmarks/_work/scale/all/`` (``bench_metrics.generate``:
laps of the study route written as the simulator writes its logs, ~100 s at 20 Hz, Parquet + JSON
sidecar; about 1.1 GB), then folders of the first N of them (hard links) and runs, for each N, the
command ``python -m trialstats.cli metrics DIR -o OUT.csv`` as a fresh process (default
``--jobs``: both cores), on a warm page cache (each folder is read once before it is timed).
Printed per N and run: wall time and CPU time (user + system of the command and its worker
processes) per trial, their ratios to the smallest fleet's, the peak resident memory of the
largest process of the run (the command or one of its workers), the same with ``--jobs 1``
(everything in one process), and the 1-minute load average before the run. On a shared machine
the wall time measures the other jobs too; the CPU time per trial much less so.

Goal: time per trial flat from 2,000 to 20,000 trials (within +-15 %), peak memory flat.
Usage::

    python benchmarks/bench_scale.py [--sizes 2000 5000 10000 20000] [--repeat 1]
    python benchmarks/bench_scale.py --links 100000     # one run of 100,000 trials (Parquet)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench_metrics import generate  # this folder: the simulator-like log writer

WORK = Path(__file__).resolve().parent / "_work" / "scale"

# run the command as a child: wall time, CPU time of it and its (waited-for) descendants, and
# the peak RSS of its largest descendant (Linux: KiB)
_RUNNER = """
import json, resource, subprocess, sys, time
t = time.perf_counter()
subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
wall = time.perf_counter() - t
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"wall": wall, "cpu": ru.ru_utime + ru.ru_stime, "rss_mb": ru.ru_maxrss / 1024}))
"""


def fleet(n_max: int) -> Path:
    """The generated folder of ``n_max`` trials (reused when it is already there)."""
    folder = WORK / "all"
    stamp = folder / ".complete"
    if stamp.is_file() and int(stamp.read_text()) >= n_max:
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    for p in folder.iterdir():
        p.unlink()
    t = time.perf_counter()
    generate(folder, n_max)
    stamp.write_text(str(n_max))
    print(f"generated {n_max} trials in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    return folder


def subset(src: Path, n: int) -> Path:
    """A folder of the first ``n`` trials of ``src`` (hard links: no copy, same bytes)."""
    dest = WORK / f"n{n}"
    if (dest / ".complete").is_file():
        return dest
    dest.mkdir(parents=True, exist_ok=True)
    stems = sorted(p.name[:-len(".parquet")] for p in src.glob("*.parquet"))[:n]
    for stem in stems:
        for ext in (".parquet", ".json"):
            target = dest / f"{stem}{ext}"
            if not target.exists():
                os.link(src / f"{stem}{ext}", target)
    if not (dest / "protocol.toml").exists():
        os.link(src / "protocol.toml", dest / "protocol.toml")
    (dest / ".complete").write_text(str(n))
    return dest


def copies(src: Path, n: int) -> Path:
    """A folder of ``n`` trials made of the generated ones, each Parquet file hard-linked
    under several names with its own sidecar (another participant each time): a fleet larger
    than the disk would hold as distinct files, for the 100,000-trial run."""
    dest = WORK / f"links{n}"
    if (dest / ".complete").is_file():
        return dest
    dest.mkdir(parents=True, exist_ok=True)
    stems = sorted(p.name[:-len(".parquet")] for p in src.glob("*.parquet"))
    for i in range(n):
        stem, copy = stems[i % len(stems)], i // len(stems)
        target = dest / f"c{copy}_{stem}.parquet"
        if not target.exists():
            os.link(src / f"{stem}.parquet", target)
        meta = json.loads((src / f"{stem}.json").read_text())
        meta["participant"] = f"C{copy}{meta['participant']}"
        (dest / f"c{copy}_{stem}.json").write_text(json.dumps(meta))
    if not (dest / "protocol.toml").exists():
        os.link(src / "protocol.toml", dest / "protocol.toml")
    (dest / ".complete").write_text(str(n))
    return dest


def run(folder: Path, jobs: int | None, out: str = "out.csv") -> dict[str, float]:
    cmd = [sys.executable, "-m", "trialstats.cli", "metrics", str(folder), "-o",
           str(WORK / out)]
    if jobs is not None:
        cmd += ["--jobs", str(jobs)]
    load = os.getloadavg()[0]
    text = subprocess.run([sys.executable, "-c", _RUNNER, *cmd], check=True,
                          capture_output=True, text=True).stdout
    return {**json.loads(text), "load": load}


def _fit(x: list[int], y: list[float]) -> tuple[float, float]:
    """Least-squares line ``y = a + b x``: (a, b)."""
    mx, my = statistics.fmean(x), statistics.fmean(y)
    b = (sum((u - mx) * (v - my) for u, v in zip(x, y, strict=True))
         / sum((u - mx) ** 2 for u in x))
    return my - b * mx, b


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2000, 5000, 10000, 20000])
    parser.add_argument("--repeat", type=int, default=1, help="runs per size and --jobs")
    parser.add_argument("--links", type=int, default=0, metavar="N",
                        help="instead: one run of N trials (e.g. 100000) made of hard links to "
                        "the generated files, written as Parquet")
    parser.add_argument("--jobs1", action=argparse.BooleanOptionalAction, default=True,
                        help="also run with --jobs 1 (default: yes)")
    args = parser.parse_args()
    src = fleet(max(args.sizes))
    if args.links:
        folder = copies(src, args.links)
        r = run(folder, None, "out.parquet")
        print(f"{args.links} trials (hard links to {max(args.sizes)} files) -> Parquet: "
              f"{r['wall']:.0f} s wall, {1000 * r['wall'] / args.links:.2f} ms/trial, "
              f"CPU {1000 * r['cpu'] / args.links:.2f} ms/trial, peak {r['rss_mb']:.0f} MB; "
              f"load average {r['load']:.1f} -> {os.getloadavg()[0]:.1f}")
        return
    results: dict[tuple[int, int | None], list[dict[str, float]]] = {}
    for _ in range(args.repeat):  # rounds over all sizes: a busy spell spreads over them
        for n in args.sizes:
            folder = subset(src, n)
            for p in folder.iterdir():  # warm the page cache, as for every later run
                p.read_bytes()
            for jobs in (None, 1) if args.jobs1 else (None,):
                r = run(folder, jobs)
                results.setdefault((n, jobs), []).append(r)
                print(f"  {n} trials, --jobs {jobs or 'auto'}: {r['wall']:.1f} s wall, "
                      f"{r['cpu']:.1f} s CPU, {r['rss_mb']:.0f} MB, load {r['load']:.1f}",
                      file=sys.stderr, flush=True)
    print(f"{'trials':>7} {'jobs':>4} {'load':>5} {'wall s':>7} {'ms/trial':>8} {'ratio':>6} "
          f"{'CPU ms/trial':>12} {'ratio':>6} {'peak MB':>8}")
    for jobs in (None, 1) if args.jobs1 else (None,):
        base: dict[str, float] = {}
        for n in args.sizes:
            for r in results[(n, jobs)]:
                wall, cpu = r["wall"] / n, r["cpu"] / n
                base.setdefault("wall", wall)
                base.setdefault("cpu", cpu)
                print(f"{n:>7} {jobs or 'auto':>4} {r['load']:>5.1f} {r['wall']:>7.1f} "
                      f"{1000 * wall:>8.2f} {wall / base['wall']:>6.2f} {1000 * cpu:>12.2f} "
                      f"{cpu / base['cpu']:>6.2f} {r['rss_mb']:>8.0f}")
    # a fixed start-up (imports, the workers' start, the walk) plus a cost per trial: fitted
    # over every run, then each size's cost per trial beyond the start-up, against the smallest
    for jobs in (None, 1) if args.jobs1 else (None,):
        runs = [(n, r) for n in args.sizes for r in results[(n, jobs)]]
        for what in ("cpu", "wall"):
            fixed, slope = _fit([n for n, _ in runs], [r[what] for _, r in runs])
            per = {n: statistics.median((r[what] - fixed) / n for r in results[(n, jobs)])
                   for n in args.sizes}
            first = per[args.sizes[0]]
            print(f"--jobs {jobs or 'auto'} {what}: {fixed:.1f} s + {1000 * slope:.2f} ms x "
                  "trials; per trial beyond the start-up (median), / the smallest: "
                  + ", ".join(f"{n}: {1000 * v:.2f} ({v / first:.2f})" for n, v in per.items()))
    print("load average (1, 5, 15 min) at the end: "
          + " ".join(f"{x:.1f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
