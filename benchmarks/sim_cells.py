"""Cell means of a small simulated design, or of a logs folder: the side figures docs/simulator.md
quotes from outside the full study (calibration runs, steering rates).

Default: 9 participants x DC/PTGC/ePTGC x 0/200/600/1000 ms x 2 repetitions (18 trials per
cell, fixed seeds), simulated in one batch with the protocol's ``[simulator]`` table and any
``--set`` overrides, written to a temporary folder and read back by ``metrics_table``. Prints
per method x delay the means of D2C, TCT, SE, the share of valid trials and the operator's
mean steering-wheel rate (deg/s; all trials). With ``--logs DIR`` only the steering rates and
the distractions of an existing logs folder are printed (e.g. ``sample_logs/``): distractions
are the runs of missing gaze of at least ``DISTRACTION_S`` (a blink loses 0.1 s), per cell
their number per minute of driving, their mean duration and the share of the time they take
(of the cell, and in the trial where it is largest). Usage::

    python benchmarks/sim_cells.py [--set context_curve_s=0 ...]
    python benchmarks/sim_cells.py --logs sample_logs
"""

from __future__ import annotations

import argparse
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
from sim_fidelity import protocol_with  # this folder: the same --set as the fidelity script

from trialstats.sim.design import Trial
from trialstats.sim.runner import simulate_batch
from trialstats.sim.writer import write_protocol, write_trial
from trialstats.table import metrics_table

STEM = re.compile(r"_(DC|PTGC|ePTGC)_(\d+)ms_r\d+$")
GAZE_HZ = 90.0
DISTRACTION_S = 0.25  # a blink loses one 0.1 s tick; a distraction is longer


def _trial_files(folder: Path, suffix: str) -> Iterator[tuple[str, int, Path]]:
    """(method, delay, path) of the simulator's files ending in ``suffix`` in ``folder``."""
    for path in sorted(folder.glob(f"*_r*{suffix}")):
        m = STEM.search(path.name.removesuffix(suffix))
        if m is not None:
            yield m.group(1), int(m.group(2)), path


def steering_rates(folder: Path) -> pd.DataFrame:
    """Mean |change of the steering command| per second of each trial log in ``folder``."""
    rows = []
    for method, delay, path in _trial_files(folder, ".parquet"):
        if path.name.endswith(".gaze.parquet"):
            continue
        log = pd.read_parquet(path, columns=["t", "steer"])
        rate = np.abs(np.diff(log["steer"].to_numpy())).sum() / (log["t"].iloc[-1]
                                                                  - log["t"].iloc[0])
        rows.append((method, delay, rate))
    return pd.DataFrame(rows, columns=["method", "delay_ms", "steer_rate"])


def distractions(folder: Path) -> pd.DataFrame:
    """Per gaze file in ``folder``: method, delay, duration (s), number and total time of the runs
    of missing gaze lasting at least ``DISTRACTION_S``."""
    rows = []
    for method, delay, path in _trial_files(folder, ".gaze.parquet"):
        gaze = pd.read_parquet(path, columns=["t", "gaze_x"])
        lost = gaze["gaze_x"].isna().to_numpy().astype(np.int8)
        edges = np.diff(np.concatenate([[0], lost, [0]]))
        runs = (np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)) / GAZE_HZ
        runs = runs[runs >= DISTRACTION_S]
        rows.append((method, delay, float(gaze["t"].iloc[-1]), len(runs), float(runs.sum())))
    return pd.DataFrame(rows, columns=["method", "delay_ms", "t", "n", "away_s"])


def distraction_summary(trials: pd.DataFrame) -> pd.DataFrame:
    """Per method x delay: distractions per minute, mean duration (s), share of the time away
    (%) and its largest share in one trial (%)."""
    trials = trials.assign(share=100.0 * trials["away_s"] / trials["t"])
    g = trials.groupby(["method", "delay_ms"])
    total = g[["t", "n", "away_s"]].sum()
    return pd.DataFrame({"per_min": 60.0 * total["n"] / total["t"],
                         "mean_s": total["away_s"] / total["n"],
                         "share_%": 100.0 * total["away_s"] / total["t"],
                         "max_share_%": g["share"].max()})


def small_design() -> list[Trial]:
    trials, i = [], 0
    for p in range(9):
        for method in ("DC", "PTGC", "ePTGC"):
            for delay in (0, 200, 600, 1000):
                for r in range(2):
                    i += 1
                    trials.append(Trial(f"P{p + 1:02d}", method, delay, r + 1, 24, 48,
                                        1000 + i, 77 + p))
    return trials


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--logs", type=Path, default=None,
                        help="only the steering rates and distractions of this logs folder")
    args = parser.parse_args()
    if args.logs is not None:
        rates = steering_rates(args.logs)
        print("steering-wheel rate (deg/s)")
        print(rates.groupby(["delay_ms", "method"])["steer_rate"].mean().unstack()
              .round(1).to_string())
        away = distractions(args.logs)
        print(f"\ndistractions (missing gaze >= {DISTRACTION_S} s)")
        print(distraction_summary(away).round(2).to_string())
        print(f"all: {60.0 * away['n'].sum() / away['t'].sum():.2f} per minute, "
              f"{away['away_s'].sum() / away['n'].sum():.2f} s each, "
              f"{100.0 * away['away_s'].sum() / away['t'].sum():.1f} % of the time")
        return
    proto = protocol_with(args.overrides, parser)
    results = simulate_batch(proto, small_design())
    with tempfile.TemporaryDirectory(prefix="sim_cells_") as tmp:
        folder = Path(tmp)
        write_protocol(folder, proto)
        for res in results:
            write_trial(folder, res)
        table = metrics_table(folder, protocol=proto)
        rates = steering_rates(folder)
    cells = table.groupby(["method", "delay_ms"])[["D2C", "TCT", "SE", "valid"]].mean()
    cells = cells.join(rates.groupby(["method", "delay_ms"])["steer_rate"].mean())
    print(f"[simulator] table: {proto.simulator or 'the defaults'}; 18 trials per cell")
    with pd.option_context("display.width", 200):
        print(cells.round(2).unstack(0).to_string())


if __name__ == "__main__":
    main()
