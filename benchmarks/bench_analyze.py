"""``trialstats analyze`` end to end (all outputs) against its own first step, same run.

Times, as a user would see them (a fresh ``python -m trialstats.cli`` process each, imports
included): ``trialstats metrics LOGS -o metrics.csv`` (the bare metrics step, the baseline) and
``trialstats analyze LOGS --out DIR`` (metrics, statistics, every CSV, summary.json, 9 figures
as PDF + PNG, report.pdf). Also, in-process: reading every trial file with ``read_log`` (the
floor any analysis pays). The logs are ``sample_logs/`` when it holds a protocol, else a study
simulated once into ``benchmarks/_work/logs`` (9 participants x 16 conditions x 3 repetitions).
Prints a table; figures go in benchmarks/README.md. Goal: analyze in at most 20 s here.

Run: /tmp/venv/bin/python benchmarks/bench_analyze.py [--logs DIR] [--repeat N]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WORK = ROOT / "benchmarks" / "_work"


def _cli(*args: str) -> float:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "trialstats.cli", *args], cwd=ROOT,
                          capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    if proc.returncode != 0:
        sys.exit(f"trialstats {' '.join(args)} failed:\n{proc.stderr}")
    return elapsed


def _logs(arg: str | None) -> Path:
    if arg is not None:
        return Path(arg)
    sample = ROOT / "sample_logs"
    if (sample / "protocol.toml").is_file():
        return sample
    logs = WORK / "logs"
    if not (logs / "protocol.toml").is_file():
        print(f"simulating the study into {logs} (once) ...", file=sys.stderr)
        _cli("simulate", "--out", str(logs))
    return logs


def _read_all(logs: Path) -> tuple[float, int]:
    from trialstats.logs import discover_trials, read_log

    start = time.perf_counter()
    n = 0
    for path in discover_trials(logs):
        try:
            read_log(path)
            n += 1
        except Exception:  # a bad file costs its reading attempt, nothing more
            pass
    return time.perf_counter() - start, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default=None, help="logs folder (default: sample_logs/)")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each step; best is shown")
    args = ap.parse_args()
    logs = _logs(args.logs)
    WORK.mkdir(parents=True, exist_ok=True)
    read_s, n_read = min(_read_all(logs) for _ in range(args.repeat))
    metrics_s = min(_cli("metrics", str(logs), "-o", str(WORK / "metrics.csv"))
                    for _ in range(args.repeat))
    analyze_s = min(_cli("analyze", str(logs), "--out", str(WORK / "report"))
                    for _ in range(args.repeat))
    n_out = sum(1 for p in (WORK / "report").rglob("*") if p.is_file())

    import matplotlib
    import numpy
    import pandas
    import typst

    print(f"logs: {logs.relative_to(ROOT) if logs.is_relative_to(ROOT) else logs} "
          f"({n_read} trial files read)")
    print(f"Python {platform.python_version()}, numpy {numpy.__version__}, pandas "
          f"{pandas.__version__}, matplotlib {matplotlib.__version__}, typst "
          f"{typst.__version__}; {os.cpu_count()} cores; best of {args.repeat}")
    print()
    print("| step | seconds | x metrics step |")
    print("|---|---:|---:|")
    print(f"| read every trial file (read_log, in-process) | {read_s:.2f} | "
          f"{read_s / metrics_s:.2f} |")
    print(f"| `trialstats metrics` (baseline) | {metrics_s:.2f} | 1.00 |")
    print(f"| `trialstats analyze` (all {n_out} outputs) | {analyze_s:.2f} | "
          f"{analyze_s / metrics_s:.2f} |")
    print()
    verdict = "met" if analyze_s <= 20.0 else "NOT met"
    print(f"goal: analyze in at most 20 s -- {verdict} ({analyze_s:.1f} s)")


if __name__ == "__main__":
    main()
