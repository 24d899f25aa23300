"""Benchmark: ``trialstats metrics`` on fleets of 2,000 to 20,000 trials (issue 17).

Generates 20,000 trial logs once into ``benchmarks/_work/scale/all/`` (``bench_metrics.generate``:
laps of the study route written as the simulator writes its logs, ~100 s at 20 Hz, Parquet + JSON
sidecar; about 1.1 GB), then folders of the first N of them (hard links) and runs, for each N, the
command ``python -m trialstats.cli metrics DIR -o OUT.csv`` as a fresh process (default
``--jobs``: both cores), on a warm page cache (each folder is read once before it is timed).
Printed per N: wall time, time per trial, the ratio of the time per trial to the smallest
fleet's, and the peak resident memory of the largest process of the run (the command or one of
its workers) and of the command process alone with ``--jobs 1`` (everything in one process).

Goal: time per trial flat from 2,000 to 20,000 trials (within +-15 %), peak memory flat.
Usage::

    python benchmarks/bench_scale.py [--sizes 2000 5000 10000 20000] [--repeat 1]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from bench_metrics import generate  # this folder: the simulator-like log writer

WORK = Path(__file__).resolve().parent / "_work" / "scale"

# run the command as a child and report the peak RSS of its largest descendant (Linux: KiB)
_RUNNER = """
import json, resource, subprocess, sys, time
t = time.perf_counter()
subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
wall = time.perf_counter() - t
print(json.dumps({"wall": wall,
                  "rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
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
    out = subprocess.run([sys.executable, "-c", _RUNNER, *cmd], check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2000, 5000, 10000, 20000])
    parser.add_argument("--repeat", type=int, default=1, help="timed runs per size (best of)")
    parser.add_argument("--links", type=int, default=0, metavar="N",
                        help="instead: one run of N trials (e.g. 100000) made of hard links to "
                        "the generated files, written as Parquet")
    args = parser.parse_args()
    src = fleet(max(args.sizes))
    if args.links:
        folder = copies(src, args.links)
        load = os.getloadavg()[0]
        r = run(folder, None, "out.parquet")
        print(f"{args.links} trials (hard links to {max(args.sizes)} files) -> Parquet: "
              f"{r['wall']:.0f} s, {1000 * r['wall'] / args.links:.2f} ms/trial, peak "
              f"{r['rss_mb']:.0f} MB; load average {load:.1f} -> {os.getloadavg()[0]:.1f}")
        return
    rows = []
    load = os.getloadavg()
    for n in args.sizes:
        folder = subset(src, n)
        for p in folder.iterdir():  # warm the page cache, as for every later run
            p.read_bytes()
        best = min((run(folder, None) for _ in range(args.repeat)), key=lambda r: r["wall"])
        one = run(folder, 1)
        rows.append((n, best["wall"], best["rss_mb"], one["wall"], one["rss_mb"]))
    base = rows[0][1] / rows[0][0]
    base1 = rows[0][3] / rows[0][0]
    print(f"load average (1, 5, 15 min) at the start: {load[0]:.1f} {load[1]:.1f} "
          f"{load[2]:.1f}; at the end: " + " ".join(f"{x:.1f}" for x in os.getloadavg()))
    print(f"{'trials':>7} {'wall s':>8} {'ms/trial':>9} {'ratio':>6} {'peak MB':>8}"
          f" | {'-j1 wall':>8} {'ms/trial':>9} {'ratio':>6} {'peak MB':>8}")
    for n, wall, rss, wall1, rss1 in rows:
        print(f"{n:>7} {wall:>8.1f} {1000 * wall / n:>9.2f} {wall / n / base:>6.2f} "
              f"{rss:>8.0f} | {wall1:>8.1f} {1000 * wall1 / n:>9.2f} {wall1 / n / base1:>6.2f} "
              f"{rss1:>8.0f}")


if __name__ == "__main__":
    main()
