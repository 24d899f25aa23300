"""Benchmark: the whole ``trialstats metrics`` command against merely reading the files.

Generates N trial logs (default 2,000; about 100 s at 20 Hz each, Parquet with a JSON sidecar) in
a temporary folder, then times, in the same run and on the same warm page cache:

* baseline: ``pyarrow.parquet.read_table`` of every trial file, serially in this process;
  ``ParquetFile(path).read()`` (issue 17's baseline), and the same from the file's bytes
  (the read trialstats does);
* the command: ``python -m trialstats.cli metrics LOGS -o OUT.csv`` as a fresh process
  (interpreter start, imports, route, reading, projection, metrics, CSV), default ``--jobs``;
* the same command with ``--jobs 1``;
* the command with the projection's numpy code (``TRIALSTATS_NUMBA=0``: what runs without
  numba), in the same interleaved rounds, and its outputs compared byte for byte;
* a per-stage breakdown of the serial work in this process (read, project, metrics), the
  projection both by the numba kernels and by the numpy code.

Goal (issue 2): command / baseline <= 1.5; issue 17: command / ``ParquetFile.read`` <= 1.25.
``--start`` instead times only what the command does on one core before its workers fork, in
fresh processes (the imports and the route, numba's import, the compiled projection's first
call with its k-d tree; or, without numba, the k-d tree alone), the median of ``--rounds``.
Usage::

    python benchmarks/bench_metrics.py [--n 2000] [--rounds 5] [--keep DIR]
    python benchmarks/bench_metrics.py --start [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from trialstats.logs import discover_trials, read_log_arrays, read_sidecar, sidecar_path
from trialstats.metrics import metrics_from_projection
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route, numpy_projection, prepare_projection
from trialstats.sim.writer import log_bytes


def generate(folder: Path, n: int, plain: bool = False, seed: int = 1) -> None:
    """N laps of the study route at ~6.2 m/s with smooth random offsets and steering noise.

    By default the files are written by the simulator's writer (``trialstats.sim.writer``, as
    in ``sample_logs/``: its decimals, float32, zstd, byte-stream split or a dictionary per
    column); ``plain`` writes float64 with pyarrow's defaults (snappy).
    """
    proto = load_protocol(bundled_protocol_path())
    route = Route.from_protocol(proto)
    rng = np.random.default_rng(seed)
    methods = ["DC", "PTGC", "ePTGC"]
    delays = [200, 400, 600, 800, 1000]
    shutil.copy(bundled_protocol_path(), folder / "protocol.toml")
    for i in range(n):
        duration = rng.uniform(95.0, 105.0)
        t = np.arange(0.0, duration + 3.0, 0.05)
        v = route.length / duration
        s = t * v
        # sum of a few slow sinusoids: lateral wander within about +-2.5 m
        e = np.zeros_like(s)
        for _ in range(4):
            e += rng.uniform(0.2, 0.6) * np.sin(s / rng.uniform(5.0, 40.0) + rng.uniform(0, 6))
        p = route.point_at(s)
        h = route.heading_at(s)
        x = p[:, 0] - np.sin(h) * e
        y = p[:, 1] + np.cos(h) * e
        steer = 30.0 * np.sin(t / 3.0) + rng.normal(0.0, 2.0, len(t))
        cols = {"t": np.round(t, 3), "x": x, "y": y, "steer": steer,
                "speed": np.full(len(t), v), "throttle": np.full(len(t), 0.3),
                "brake": np.zeros(len(t)), "steer_applied": steer, "roll": np.zeros(len(t))}
        # 16 conditions (15 + the baseline) x 3 repetitions per participant, all different
        participant, cond, rep = i // 48 + 1, (i % 48) // 3, i % 3 + 1
        stem = f"p{participant:02d}_{i:05d}"
        if plain:
            table = pa.table({**cols, "rollover": np.zeros(len(t), np.int8)})
            pq.write_table(table, folder / f"{stem}.parquet")
        else:  # by the simulator's own writer
            (folder / f"{stem}.parquet").write_bytes(
                log_bytes(cols | {"rollover": np.zeros(len(t), np.int8)}))
        method, delay = ("DC", 0) if cond == 15 else (methods[cond // 5], delays[cond % 5])
        meta = {"participant": f"P{participant:02d}", "method": method, "delay_ms": delay,
                "repetition": rep}
        (folder / f"{stem}.json").write_text(json.dumps(meta))


def bare_read(folder: Path) -> float:
    """pyarrow.parquet.read_table of every trial file: the canonical way to read them."""
    start = time.perf_counter()
    for path in sorted(folder.glob("*.parquet")):
        pq.read_table(path)
    return time.perf_counter() - start


def bare_read_file(folder: Path) -> float:
    """pyarrow.parquet.ParquetFile(path).read(): the fastest pyarrow read found, and the one
    trialstats uses (it skips the dataset layer of read_table)."""
    start = time.perf_counter()
    for path in sorted(folder.glob("*.parquet")):
        pq.ParquetFile(path).read(use_threads=False)
    return time.perf_counter() - start


def bare_read_bytes(folder: Path) -> float:
    """pyarrow.parquet.ParquetFile(BufferReader(the file's bytes)).read(): the read trialstats
    does (``logs._read_columns``): one read of the file, then Arrow parses from memory,
    without the handoffs to Arrow's I/O threads of a read by path."""
    start = time.perf_counter()
    for path in sorted(folder.glob("*.parquet")):
        pq.ParquetFile(pa.BufferReader(path.read_bytes())).read(use_threads=False)
    return time.perf_counter() - start


def run_command(folder: Path, out: Path, jobs: int | None,
                numba: bool = True) -> tuple[float, float]:
    """Wall and CPU seconds (user + system, all processes) of the command."""
    cmd = [sys.executable, "-m", "trialstats.cli", "metrics", str(folder), "-o", str(out)]
    if jobs is not None:
        cmd += ["--jobs", str(jobs)]
    env = {**os.environ, "TRIALSTATS_NUMBA": "1" if numba else "0"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stderr=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def timed(read) -> tuple[float, float]:
    """Wall and CPU seconds of a baseline read in this process."""
    cpu = time.process_time()
    wall = read()
    return wall, time.process_time() - cpu


def stages(folder: Path) -> dict[str, float]:
    proto = load_protocol(folder / "protocol.toml")
    route = Route.from_protocol(proto)
    numba = prepare_projection()  # loaded before the clock starts, as the command does
    totals = dict.fromkeys(("read_log_arrays", "read_sidecar",
                            "project_path" + (" (numba kernels)" if numba else " (numpy)"),
                            "metrics", "(project_path by the numpy code)",
                            "(k-d tree query of every sample)"), 0.0)
    for path in discover_trials(folder):
        t0 = time.process_time()
        log = read_log_arrays(path)
        t1 = time.process_time()
        read_sidecar(sidecar_path(path), proto)
        t2 = time.process_time()
        x, y = log["x"], log["y"]
        s, e = route.project_path(x, y)
        t3 = time.process_time()
        metrics_from_projection(log["t"], x, y, s, e, log["steer"], route, proto.validity,
                                log["rollover"], log["roll"])
        t4 = time.process_time()
        totals["read_log_arrays"] += t1 - t0
        totals["read_sidecar"] += t2 - t1
        totals["project_path" + (" (numba kernels)" if numba else " (numpy)")] += t3 - t2
        totals["metrics"] += t4 - t3
        with numpy_projection():
            t5 = time.process_time()
            route.project_path(x, y)
            totals["(project_path by the numpy code)"] += time.process_time() - t5
        # for comparison: a k-d tree query of every sample, what the anchors replace
        t5 = time.process_time()
        route._tree.query(np.column_stack([x, y]))
        totals["(k-d tree query of every sample)"] += time.process_time() - t5
    return totals


#: run in a fresh process by ``--start``: the command's serial start, stage by stage (wall s)
START_SCRIPT = """
import json, os, sys, time
t0 = time.perf_counter()
import trialstats.table  # noqa: F401  (what the metrics command imports)
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route, prepare_projection
route = Route.from_protocol(load_protocol(bundled_protocol_path()))
t1 = time.perf_counter()
if os.environ.get("TRIALSTATS_NUMBA") != "0":
    import numba  # noqa: F401
t2 = time.perf_counter()
prepare_projection(2000, route, forking=True)
t3 = time.perf_counter()
json.dump([t1 - t0, t2 - t1, t3 - t2], sys.stdout)
"""


def serial_start(rounds: int) -> None:
    """Print the median wall seconds of the command's start before its workers fork."""
    rows = []
    for numba in (True, False):
        env = {**os.environ, "TRIALSTATS_NUMBA": "1" if numba else "0"}
        runs = [json.loads(subprocess.run([sys.executable, "-c", START_SCRIPT], check=True,
                                          capture_output=True, text=True, env=env).stdout)
                for _ in range(rounds)]
        med = np.median(np.array(runs), axis=0)
        tag = "numba" if numba else "numpy"
        what = ("numba's import", "the kernels' first call and the k-d tree") if numba else \
            ("(no numba)", "the k-d tree (scipy.spatial)")
        rows += [(f"{tag}: trialstats.table, the protocol, the route", med[0]),
                 (f"{tag}: {what[0]}", med[1]), (f"{tag}: {what[1]}", med[2]),
                 (f"{tag}: total", med.sum())]
    print(f"the metrics command's serial start, median of {rounds} fresh processes (wall s); "
          f"load average {os.getloadavg()[0]:.1f}")
    for name, value in rows:
        print(f"  {name:<52} {value:6.3f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="number of trial logs (default 2000)")
    ap.add_argument("--plain", action="store_true",
                    help="float64 snappy files instead of the simulator's float32 zstd")
    ap.add_argument("--rounds", type=int, default=5,
                    help="interleaved rounds of baseline and command; the minimum counts")
    ap.add_argument("--keep", type=Path, default=None,
                    help="generate into this folder and keep it (default: a temporary folder)")
    ap.add_argument("--start", action="store_true",
                    help="only time the command's serial start, in fresh processes")
    args = ap.parse_args()
    if args.start:
        serial_start(args.rounds)
        return 0
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench_metrics_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        t = time.perf_counter()
        if not any(work.glob("*.parquet")):
            generate(work, args.n, args.plain)
        n = len(list(work.glob("*.parquet")))
        samples = sum(pq.read_metadata(p).num_rows for p in work.glob("*.parquet"))
        print(f"{n} logs, {samples / n:.0f} samples each on average "
              f"(generated in {time.perf_counter() - t:.1f} s); {os.cpu_count()} cores; "
              f"load average {os.getloadavg()[0]:.1f} at the start")
        out = work.parent / f"{work.name}_metrics.csv"
        bare_read(work)  # warm the page cache
        # interleaved rounds, so a burst of load from elsewhere hits both sides alike
        times: dict[str, list[tuple[float, float]]] = {"read_table": [], "ParquetFile": [],
                                                       "bytes": [], "cmd": [], "cmd_numpy": [],
                                                       "cmd1": []}
        out_numpy = work.parent / f"{work.name}_metrics_numpy.csv"
        for _ in range(args.rounds):
            times["read_table"].append(timed(lambda: bare_read(work)))
            times["ParquetFile"].append(timed(lambda: bare_read_file(work)))
            times["bytes"].append(timed(lambda: bare_read_bytes(work)))
            times["cmd"].append(run_command(work, out, None))
            times["cmd_numpy"].append(run_command(work, out_numpy, None, numba=False))
        same = out.read_bytes() == out_numpy.read_bytes()
        out_numpy.unlink(missing_ok=True)
        times["cmd1"].append(run_command(work, out, 1))
        best = {k: min(v) for k, v in times.items()}  # the round with the least wall time
        table = pd.read_csv(out)
        assert len(table) == n and table["valid"].all(), "benchmark logs should all be valid"
        parts = stages(work)
        base, base_cpu = best["read_table"]
        rows = [("pyarrow read_table, serial (baseline)", best["read_table"]),
                ("pyarrow ParquetFile.read, serial", best["ParquetFile"]),
                ("  the same from the file's bytes, serial", best["bytes"]),
                ("trialstats metrics (default jobs)", best["cmd"]),
                ("  the same, numpy projection (no numba)", best["cmd_numpy"]),
                ("trialstats metrics --jobs 1", best["cmd1"])]
        print(f"\n{'what (best of ' + str(args.rounds) + ' rounds)':<42}{'wall s':>8}"
              f"{'ratio':>7}{'cpu s':>8}{'ratio':>7}")
        for name, (sec, cpu) in rows:
            print(f"{name:<42}{sec:>8.2f}{sec / base:>7.2f}{cpu:>8.2f}{cpu / base_cpu:>7.2f}")
        print("\nserial work in this process, by stage (CPU s; ratio to the baseline's CPU):")
        for name, sec in parts.items():
            print(f"  {name:<40}{'':>8}{'':>7}{sec:>8.2f}{sec / base_cpu:>7.2f}")
        ratio = best["cmd"][0] / base
        print("\nall wall ratios of the command, round by round: "
              + ", ".join(f"{c[0] / r[0]:.2f}" for c, r in zip(times["cmd"],
                                                                  times["read_table"],
                                                                  strict=True)))
        print("command / ParquetFile.read, round by round: "
              + ", ".join(f"{c[0] / r[0]:.2f}" for c, r in zip(times["cmd"],
                                                                  times["ParquetFile"],
                                                                  strict=True))
              + "; numpy projection: "
              + ", ".join(f"{c[0] / r[0]:.2f}" for c, r in zip(times["cmd_numpy"],
                                                                  times["ParquetFile"],
                                                                  strict=True)))
        print("command / ParquetFile.read from the file's bytes (the read trialstats does), "
              "round by round: " + ", ".join(f"{c[0] / r[0]:.2f}" for c, r in zip(
                  times["cmd"], times["bytes"], strict=True))
              + f"; best {best['cmd'][0] / best['bytes'][0]:.2f}")
        print(f"metrics.csv byte-identical with and without the numba kernels: {same}")
        print(f"goal: command / read_table <= 1.5 -> {ratio:.2f} "
              f"({'met' if ratio <= 1.5 else 'missed'}); command / ParquetFile.read = "
              f"{best['cmd'][0] / best['ParquetFile'][0]:.2f} (goal 1.25; numpy projection "
              f"{best['cmd_numpy'][0] / best['ParquetFile'][0]:.2f}); load average "
              f"{os.getloadavg()[0]:.1f} at the end")
        out.unlink(missing_ok=True)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
