"""``trialstats analyze`` end to end (all outputs) against its own first step, same run.

Times, as a user would see them (a fresh ``python -m trialstats.cli`` process each, imports
included): ``trialstats metrics LOGS -o metrics.csv`` (the bare metrics step, the baseline) and
``trialstats analyze LOGS --out DIR`` (metrics, statistics, every CSV, summary.json, 12 figures
as PDF + PNG, report.pdf). Also, in-process: reading every trial file with ``read_log`` (the
floor any analysis pays). The logs are ``sample_logs/`` when it holds a protocol, else a study
simulated once into ``benchmarks/_work/logs`` (9 participants x 16 conditions x 3 repetitions).
Prints a table (wall and CPU seconds, the CPU of worker processes included); figures go in
benchmarks/README.md. Goal (issue 17): analyze at most 2x the metrics step.

Run: python benchmarks/bench_analyze.py [--logs DIR] [--repeat N] [--stages]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

# as the trialstats program runs (trialstats.cli.console), so the in-process stages (--stages)
# are timed as the command runs them; before numpy is imported
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parent.parent
WORK = ROOT / "benchmarks" / "_work"


def _cli(*args: str) -> tuple[float, float]:
    """Wall and CPU seconds (user + system of the command and its worker processes)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "trialstats.cli", *args], cwd=ROOT,
                          capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"trialstats {' '.join(args)} failed:\n{proc.stderr}")
    return elapsed, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _digest(folder: Path) -> str:
    """One SHA-256 over every output file (name and bytes), to check the runs agree."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(folder).as_posix().encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def _import_cost(module: str, before: str = "", then: str = "") -> tuple[float, float]:
    """Wall and CPU seconds of importing ``module`` (after ``before``, timed with ``then``) in
    a fresh interpreter (best of 3)."""
    code = (before + "import time; t = time.perf_counter(); c = time.process_time(); import "
            + module + "; " + then + "print(time.perf_counter() - t, time.process_time() - c)")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           check=True, cwd=ROOT).stdout.split() for _ in range(3)]
    wall, cpu = min((float(a), float(b)) for a, b in runs)
    return wall, cpu


def stages(logs: Path, jobs: int) -> list[tuple[str, float, float]]:
    """analyze in this process, timed by stage: (stage, wall s, CPU s of this process).

    With figure workers the figures' CPU is in the workers, so the "figures: wait" stage is
    the time this process waits for them after the statistics, tables and summary."""
    import trialstats.figures.report as R
    import trialstats.pipeline as P

    out: list[tuple[str, float, float]] = [
        (f"import {m} (fresh process)", *_import_cost(m))
        for m in ("trialstats.table", "trialstats.pipeline")]
    out.append(("import pandas (fresh process, after trialstats.table; analyze: before the "
                "metrics workers fork)", *_import_cost("pandas", "import trialstats.table; ")))
    out.append(("import the later stages (fresh process, after pandas; analyze: in a thread "
                "while the metrics workers read)",
                *_import_cost("trialstats.pipeline", "import trialstats.table, pandas; ",
                              "trialstats.pipeline._import_later_stages(); ")))

    def timed(mod: object, name: str, label: str) -> None:
        func = getattr(mod, name)

        def wrapper(*a: object, **k: object) -> object:
            t, c = time.perf_counter(), time.process_time()
            result = func(*a, **k)
            out.append((label, time.perf_counter() - t, time.process_time() - c))
            return result
        setattr(mod, name, wrapper)

    for name, label in [("metrics_table", "metrics table (reading, projection, metrics)"),
                        ("sample_trials", "sample trials for the route/steering figures"),
                        ("_statistics", "statistics (RM-ANOVA, pairwise, scores)"),
                        ("mixed_model", "mixed model (LMM)"),
                        ("write_tables", "CSV tables"),
                        ("build_summary", "summary.json (SHA-256 of every input)"),
                        ("build_report_data", "report content"),
                        ("render_pdf", "report.pdf (Typst)")]:
        timed(P, name, label)
    timed(R.FigureDrawer, "finish", "figures: wait for the workers, write files"
          if jobs > 1 else "figures: draw and write (this process)")
    saved = list(out)
    start = time.perf_counter()
    cpu = time.process_time()
    P.analyze(logs, out=WORK / "report_stages", jobs=jobs)
    total = [("analyze() in all", time.perf_counter() - start, time.process_time() - cpu)]
    return saved + out[len(saved):] + total


def figure_costs() -> list[tuple[str, float]]:
    """CPU seconds to draw and encode (PDF + PNG) each figure of the last stages() run, in
    this process (warm: each drawn once before)."""
    import trialstats.figures.report as R
    import trialstats.pipeline as P

    jobs: list = []
    submit = R.FigureDrawer.submit

    def grab(self: object, js: list) -> None:
        jobs.extend(js)
        submit(self, js)
    R.FigureDrawer.submit = grab  # type: ignore[method-assign]
    try:
        P.analyze(_LOGS, out=WORK / "report_stages", jobs=1)
    finally:
        R.FigureDrawer.submit = submit  # type: ignore[method-assign]
    out = []
    for job in sorted(jobs, key=lambda j: j.order):
        job.draw()
        c = time.process_time()
        job.draw()
        out.append((job.stem, time.process_time() - c))
    return out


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


_LOGS = Path()


def main() -> None:
    global _LOGS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default=None, help="logs folder (default: sample_logs/)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="interleaved rounds of metrics and analyze; the best is shown")
    ap.add_argument("--stages", action="store_true",
                    help="also time analyze by stage in this process, and each figure")
    args = ap.parse_args()
    logs = _LOGS = _logs(args.logs)
    WORK.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    read_s, n_read = min(_read_all(logs) for _ in range(args.repeat))
    rounds: dict[str, list[tuple[float, float]]] = {"metrics": [], "analyze": [],
                                                    "analyze1": []}
    digests = set()
    for _ in range(args.repeat):  # interleaved: a burst of load hits both alike
        rounds["metrics"].append(_cli("metrics", str(logs), "-o", str(WORK / "metrics.csv")))
        rounds["analyze"].append(_cli("analyze", str(logs), "--out", str(WORK / "report")))
        digests.add(_digest(WORK / "report"))
        rounds["analyze1"].append(_cli("analyze", str(logs), "--out", str(WORK / "report"),
                                       "--jobs", "1"))
        digests.add(_digest(WORK / "report"))
    best = {k: min(v) for k, v in rounds.items()}
    n_out = sum(1 for p in (WORK / "report").rglob("*") if p.is_file())
    load_after = os.getloadavg()

    import matplotlib
    import numpy
    import pandas
    import typst

    print(f"logs: {logs.relative_to(ROOT) if logs.is_relative_to(ROOT) else logs} "
          f"({n_read} trial files read)")
    print(f"Python {platform.python_version()}, numpy {numpy.__version__}, pandas "
          f"{pandas.__version__}, matplotlib {matplotlib.__version__}, typst "
          f"{typst.__version__}; {os.cpu_count()} cores; best of {args.repeat}; load average "
          f"{load[0]:.1f} before, {load_after[0]:.1f} after")
    print()
    metrics_s, metrics_cpu = best["metrics"]
    print("| step | wall s | x metrics step | CPU s | x metrics step |")
    print("|---|---:|---:|---:|---:|")
    print(f"| read every trial file (read_log, in-process) | {read_s:.2f} | "
          f"{read_s / metrics_s:.2f} | | |")
    rows = [("`trialstats metrics` (baseline)", best["metrics"]),
            (f"`trialstats analyze` (all {n_out} outputs; default workers)", best["analyze"]),
            ("`trialstats analyze --jobs 1` (one process)", best["analyze1"])]
    for name, (sec, cpu) in rows:
        print(f"| {name} | {sec:.2f} | {sec / metrics_s:.2f} | {cpu:.2f} | "
              f"{cpu / metrics_cpu:.2f} |")
    print()
    print("every round's analyze / metrics: " + ", ".join(
        f"{a[0] / m[0]:.2f}" for a, m in zip(rounds["analyze"], rounds["metrics"],
                                             strict=True)))
    print(f"outputs of every run (default workers and --jobs 1) byte-identical: "
          f"{'yes' if len(digests) == 1 else 'NO'}")
    ratio = best["analyze"][0] / metrics_s
    print(f"goal: analyze at most 2x the metrics step -- {'met' if ratio <= 2 else 'NOT met'} "
          f"({ratio:.2f}x)")
    if args.stages:
        from trialstats.pipeline import _figure_workers
        from trialstats.protocol import load_protocol

        jobs = _figure_workers(load_protocol(logs / "protocol.toml"), None, None)
        print(f"\nanalyze by stage, in this process ({jobs} figure workers):\n")
        print("| stage | wall s | CPU s (this process) |")
        print("|---|---:|---:|")
        for name, wall, cpu in stages(logs, jobs):
            print(f"| {name} | {wall:.2f} | {cpu:.2f} |")
        costs = figure_costs()
        print("\nCPU s per figure (draw + PDF + PNG, warm, one process): "
              + ", ".join(f"{stem} {c:.2f}" for stem, c in costs)
              + f"; all {sum(c for _, c in costs):.2f}")


if __name__ == "__main__":
    main()
