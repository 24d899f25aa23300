"""Cell means of a small simulated design, or of a logs folder: the side figures docs/simulator.md
quotes from outside the full study (calibration runs, steering rates).

Default: 9 participants x DC/PTGC/ePTGC x 0/200/600/1000 ms x 2 repetitions (18 trials per
cell, fixed seeds), simulated in one batch with the protocol's ``[simulator]`` table and any
``--set`` overrides, written to a temporary folder and read back by ``metrics_table``. Prints
per method x delay the means of D2C, TCT, SE, the share of valid trials and the operator's
mean steering-wheel rate (deg/s; all trials). With ``--logs DIR`` only the steering rates of an
existing logs folder are printed (e.g. ``sample_logs/``). Usage::

    python benchmarks/sim_cells.py [--set context_weight=0 ...]
    python benchmarks/sim_cells.py --logs sample_logs
"""

from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from sim_fidelity import protocol_with  # this folder: the same --set as the fidelity script

from trialstats.sim.design import Trial
from trialstats.sim.runner import simulate_batch
from trialstats.sim.writer import write_protocol, write_trial
from trialstats.table import metrics_table

STEM = re.compile(r"_(DC|PTGC|ePTGC)_(\d+)ms_r\d+$")


def steering_rates(folder: Path) -> pd.DataFrame:
    """Mean |change of the steering command| per second of each trial log in ``folder``."""
    rows = []
    for path in sorted(folder.glob("*_r*.parquet")):
        m = STEM.search(path.name.removesuffix(".parquet"))
        if m is None:
            continue
        log = pd.read_parquet(path, columns=["t", "steer"])
        rate = np.abs(np.diff(log["steer"].to_numpy())).sum() / (log["t"].iloc[-1]
                                                                  - log["t"].iloc[0])
        rows.append((m.group(1), int(m.group(2)), rate))
    return pd.DataFrame(rows, columns=["method", "delay_ms", "steer_rate"])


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
                        help="only the steering rates of this logs folder")
    args = parser.parse_args()
    if args.logs is not None:
        rates = steering_rates(args.logs)
        print(rates.groupby(["delay_ms", "method"])["steer_rate"].mean().unstack()
              .round(1).to_string())
        return
    proto = protocol_with(args.overrides, parser)
    results = simulate_batch(proto, small_design())
    with tempfile.TemporaryDirectory(prefix="sim_cells_") as tmp:
        folder = Path(tmp)
        write_protocol(folder, proto)
        for res in results:
            write_trial(folder, res)
        table = metrics_table(folder, proto)
        rates = steering_rates(folder)
    cells = table.groupby(["method", "delay_ms"])[["D2C", "TCT", "SE", "valid"]].mean()
    cells = cells.join(rates.groupby(["method", "delay_ms"])["steer_rate"].mean())
    print(f"[simulator] table: {proto.simulator or 'the defaults'}; 18 trials per cell")
    with pd.option_context("display.width", 200):
        print(cells.round(2).unstack(0).to_string())


if __name__ == "__main__":
    main()
