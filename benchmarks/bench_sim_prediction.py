"""Benchmark: the guided predictors' error against the path actually driven (paper Table II).

Simulates the guided trials (PTGC, ePTGC, every delay) of a design and measures, on every 5th
operator tick, each predicted front-axle path against where the vehicle's front axle then was
(:class:`trialstats.sim.probe.PredictionProbe`): FDE and ADE at 1, 2 and 3 s, beside the paper's
Table II (C-model for PTGC, E+C-model for ePTGC) with the ratio, and the shares of 3-s FDEs
above 1-4 m beside Table III (E+C-model). The errors come from the modelled inputs only: the
vehicle's state messages (the paper's position, speed and heading, the newest up to 0.1 s old
on the vehicle's clock and taken as the video frame's: the error present from the start of the
horizon), the operator's noisy and changing commands and pedals, and for ePTGC the gaze
intention (late, early or wrong). Goal (issue 13): within +-25 % of Table II. Usage::

    python benchmarks/bench_sim_prediction.py [--participants 3] [--seed 0]
"""

from __future__ import annotations

import argparse

from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.sim.design import schedule
from trialstats.sim.probe import PAPER_TABLE_II, PAPER_TABLE_III_EPTGC, PredictionProbe
from trialstats.sim.runner import simulate_batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--participants", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    proto = load_protocol(bundled_protocol_path())
    trials = [t for t in schedule(proto, args.participants, 1, seed=args.seed)
              if t.method != "DC"]
    probe = PredictionProbe(every=5)
    simulate_batch(proto, trials, probe=probe)
    err = probe.errors()
    print(f"{len(trials)} guided trials (seed {args.seed}); paths every 0.5 s")
    print(f"{'method':6s} {'horizon':>7s} {'FDE':>6s} {'paper':>6s} {'ratio':>6s} "
          f"{'ADE':>6s} {'paper':>6s} {'ratio':>6s} {'paths':>6s} {'along':>6s} {'across':>6s}")
    for _, row in err.iterrows():
        f_p, a_p = PAPER_TABLE_II[row["method"]][int(row["horizon_s"])]
        print(f"{row['method']:6s} {row['horizon_s']:6d}s {row['FDE']:6.2f} {f_p:6.2f} "
              f"{row['FDE'] / f_p:6.2f} {row['ADE']:6.2f} {a_p:6.2f} {row['ADE'] / a_p:6.2f} "
              f"{int(row['paths']):6d} {row['along']:6.2f} {row['across']:6.2f}")
    first = err.groupby("method")["first"].first()
    print("error at the first point (0.1 s): " + "; ".join(
        f"{m} {v:.2f} m" for m, v in first.items())
        + " (the state messages' age; along/across: the final error's components)")
    last = err[err["horizon_s"] == err["horizon_s"].max()].set_index("method")
    print("3-s FDE above 1/2/3/4 m: " + "; ".join(
        f"{m} " + "/".join(f"{100 * last.loc[m, f'gt{k}m']:.1f}" for k in (1, 2, 3, 4))
        for m in last.index) + " %; paper (E+C-model) "
        + "/".join(f"{100 * v:.1f}" for v in PAPER_TABLE_III_EPTGC.values()) + " %")


if __name__ == "__main__":
    main()
