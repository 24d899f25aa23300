"""Benchmark: a simulation sweep on a local dask cluster of 2 workers against the same sweep
run serially (issue 17).

The studies are small so 200 of them fit in minutes: the study's validity rules and analysis,
but a design of 2 methods (DC, ePTGC) x 2 delays (200, 800 ms) plus the 0 ms baseline, 2
simulated participants, 1 repetition: 10 trials per study (the full study has 432), on a
254 m loop (the study's is 622 m). Each is
simulated, its metrics read and the protocol's analysis run (``trialstats simulate-sweep``), and
the command is run twice as a fresh process, in the same run:

* serially: ``--scheduler local --jobs 1`` (every study in the command's own process);
* ``--scheduler dask --jobs 2``: a ``distributed.LocalCluster`` of 2 single-threaded worker
  processes, its start-up included in the time.

Printed: the wall times, the speed-up, whether the two ``sweep.csv`` are byte-identical, and
the machine's load average before and after (the machine is shared: a busy machine slows the
parallel run more than the serial one). Goal: speed-up >= 1.7 on 2 cores, identical rows.
Usage::

    python benchmarks/bench_sweep.py [--studies 200]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from trialstats.protocol import bundled_protocol_path

WORK = Path(__file__).resolve().parent / "_work" / "sweep"


def small_protocol(folder: Path) -> Path:
    """The bundled study protocol with the smaller design."""
    text = bundled_protocol_path().read_text(encoding="utf-8")
    text = text.replace('levels = ["DC", "PTGC", "ePTGC"]', 'levels = ["DC", "ePTGC"]')
    text = text.replace("levels = [200, 400, 600, 800, 1000]", "levels = [200, 800]")
    assert 'levels = ["DC", "ePTGC"]' in text and "levels = [200, 800]" in text
    # a shorter loop: straights of 60 and 20 m joined by four 90-degree left turns of 15 m
    # radius (254 m; the study's is 622 m), so a trial takes about 40 s instead of 100 s
    start, end = text.index("segments = ["), text.index("[validity]")
    loop = ", ".join(["{ straight = 60.0 }", "{ arc_radius = 15.0, angle_deg = 90.0 }",
                      "{ straight = 20.0 }", "{ arc_radius = 15.0, angle_deg = 90.0 }"] * 2)
    text = text[:start] + f"segments = [{loop}]\n\n" + text[end:]
    path = folder / "small.toml"
    path.write_text(text, encoding="utf-8")
    return path


def sweep(protocol: Path, studies: int, out: Path, scheduler: list[str]) -> float:
    cmd = [sys.executable, "-m", "trialstats.cli", "simulate-sweep", "--protocol", str(protocol),
           "--seeds", f"0:{studies}", "--participants", "2", "--repetitions", "1",
           "--out", str(out), *scheduler]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--studies", type=int, default=200)
    args = parser.parse_args()
    WORK.mkdir(parents=True, exist_ok=True)
    protocol = small_protocol(WORK)
    load0 = os.getloadavg()
    serial = sweep(protocol, args.studies, WORK / "serial", ["--scheduler", "local",
                                                             "--jobs", "1"])
    load1 = os.getloadavg()
    dask = sweep(protocol, args.studies, WORK / "dask", ["--scheduler", "dask", "--jobs", "2"])
    load2 = os.getloadavg()
    same = ((WORK / "serial" / "sweep.csv").read_bytes()
            == (WORK / "dask" / "sweep.csv").read_bytes())
    rows = (WORK / "serial" / "sweep.csv").read_text().count("\n") - 1
    print(f"{args.studies} studies of 10 trials (2 participants x 5 conditions x 1 repetition)")
    print(f"load average (1 min) before, between, after: {load0[0]:.1f} {load1[0]:.1f} "
          f"{load2[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'run':<28} {'wall s':>8} {'studies/s':>10}")
    print(f"{'serial (local, 1 process)':<28} {serial:>8.1f} {args.studies / serial:>10.2f}")
    print(f"{'dask LocalCluster, 2 workers':<28} {dask:>8.1f} {args.studies / dask:>10.2f}")
    print(f"speed-up {serial / dask:.2f}x; sweep.csv byte-identical: {same} ({rows} rows)")


if __name__ == "__main__":
    main()
