"""Benchmark: ``trialstats metrics`` with every registered measure against the study's three.

On a logs folder (default ``sample_logs/``: 432 trials with gaze companions) it times, as fresh
processes in interleaved rounds, ``python -m trialstats.cli metrics LOGS -o OUT.csv`` with

* the baseline: the folder's own protocol (D2C, TCT, SE);
* all measures: the same protocol whose ``[metrics]`` lists every registered measure once
  (19 of them, an AOI for the dwell share), written by :func:`all_measures_protocol`;
* and with regions: five more (SDLP over the curves, TCT over the curves and the straights,
  D2C over the curve entries, SRR with the cognitive-load setting).

It reports CPU seconds (user + system of the child, which do not depend on what else the
machine runs) and wall seconds per round, and the ratio. Goal (issue 15): all measures add at
most 50 % (ratio <= 1.5). Usage::

    python benchmarks/bench_measures.py [--logs sample_logs] [--rounds 5] [--jobs 1]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: every registered measure once, over the whole trial
ALL_MEASURES = """\
[metrics]
D2C = { transform = "auto" }
TCT = { transform = "none" }
SE = { transform = "none" }
MLP = {}
SDLP = {}
lane_departures = { vehicle_width_m = 1.8 }
offroad_time = {}
SRR = {}
steering_entropy = {}
TLC = { vehicle_width_m = 1.8 }
steering_rate = {}
speed_mean = {}
speed_sd = {}
gaze_valid = {}
gaze_sd_x = {}
gaze_sd_y = {}
PRC = { radius = 0.1 }
dwell_top = { metric = "gaze_dwell", aoi = [0.0, 0.0, 1.0, 0.4] }
fixations = {}
"""
#: and then some again over regions and with the other SRR setting
REGIONS = """\
SDLP_curves = { metric = "SDLP", roi = "curves" }
TCT_curves = { metric = "TCT", roi = "curves" }
TCT_straights = { metric = "TCT", roi = "straights" }
D2C_entries = { metric = "D2C", roi = "curve_entries", roi_length_m = 30.0 }
SRR_small = { metric = "SRR", gap_deg = 0.1, cutoff_hz = 2.0 }

"""


def all_measures_protocol(text: str, regions: bool = False) -> str:
    """``text`` (a protocol) with its ``[metrics]`` table replaced by :data:`ALL_MEASURES`
    (and :data:`REGIONS`)."""
    lines = text.splitlines(keepends=True)
    out, skip = [], False
    for line in lines:
        if line.strip().startswith("["):
            skip = line.strip() == "[metrics]"
            if skip:
                out.append(ALL_MEASURES + (REGIONS if regions else "\n"))
                continue
        if not skip:
            out.append(line)
    return "".join(out)


def run(logs: Path, protocol: Path, out: Path, jobs: int | None) -> tuple[float, float]:
    """(CPU, wall) seconds of one ``trialstats metrics`` process."""
    cmd = [sys.executable, "-m", "trialstats.cli", "metrics", str(logs), "-o", str(out),
           "--protocol", str(protocol)]
    if jobs is not None:
        cmd += ["--jobs", str(jobs)]
    before = os.times()
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system
                                                           - before.children_system)
    return cpu, wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=Path, default=Path("sample_logs"))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=None, help="--jobs of the command (default: its)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        base = args.logs / "protocol.toml"
        full = tmp_path / "all_measures.toml"
        text = base.read_text(encoding="utf-8")
        full.write_text(all_measures_protocol(text), encoding="utf-8")
        more = tmp_path / "with_regions.toml"
        more.write_text(all_measures_protocol(text, regions=True), encoding="utf-8")
        rows = []
        for r in range(args.rounds):
            b = run(args.logs, base, tmp_path / "base.csv", args.jobs)
            a = run(args.logs, full, tmp_path / "all.csv", args.jobs)
            g = run(args.logs, more, tmp_path / "regions.csv", args.jobs)
            rows.append((r + 1, *b, *a, *g))
    print("| round | study's 3: CPU s (wall) | all 19: CPU s (wall) | ratio | with regions: "
          "CPU s (wall) | ratio |")
    print("|---|---|---|---|---|---|")
    for r, bc, bw, ac, aw, gc, gw in rows:
        print(f"| {r} | {bc:.2f} ({bw:.2f}) | {ac:.2f} ({aw:.2f}) | {ac / bc:.2f} | "
              f"{gc:.2f} ({gw:.2f}) | {gc / bc:.2f} |")
    bc, ac, gc = (min(x[i] for x in rows) for i in (1, 3, 5))
    print(f"\nbest CPU: study's 3 {bc:.2f} s, all 19 measures {ac:.2f} s (ratio {ac / bc:.2f}, "
          f"goal <= 1.5), with the regions {gc:.2f} s (ratio {gc / bc:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
