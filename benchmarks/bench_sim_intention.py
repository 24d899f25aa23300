"""Benchmark: how often ePTGC's intention classifier is right (the figures docs/simulator.md gives).

The first 9 ePTGC trials of the schedule of 3 participants x 1 repetition (seed 0) are simulated
one at a time; the classifier's class at every 10 Hz fit is compared with the truth: the heading
change of the route over the next 2 s of the *delayed* view the gaze looks at (a turn is more
than 20 deg); ``tests/test_sim_output.py`` uses the same function. Prints the accuracy and,
per class, the precision and recall. Usage::

    python benchmarks/bench_sim_intention.py [--trials 9]
"""

from __future__ import annotations

import argparse

import numpy as np

from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route
from trialstats.sim import runner
from trialstats.sim.design import schedule
from trialstats.sim.gaze import LEFT, RIGHT, STRAIGHT


def classes_and_truth(proto, route: Route, trial) -> tuple[list[int], list[int]]:
    """One trial simulated alone: the classifier's class at each 10 Hz fit from 2 s on, and
    the truth at the same fits (used by ``tests/test_sim_output.py`` too)."""
    original = runner.GazeBatch.tick
    captured: list[int] = []

    def spy(self, *args, **kwargs):  # the class after each tick's fit (a batch of one row;
        # the fit ends the tick, in the numpy code and in the compiled one)
        out = original(self, *args, **kwargs)
        captured.append(int(self.intent[0]))
        return out

    runner.GazeBatch.tick = spy
    try:
        res = runner.simulate_batch(proto, [trial])[0]
    finally:
        runner.GazeBatch.tick = original
    t, x, y = res.log["t"], res.log["x"], res.log["y"]
    s, _ = route.project_path(x, y)
    heading = np.unwrap(route.heading_at(s))
    delay = trial.delay_ms / 1000 / 2  # the gaze looks at the downlink's video
    got, truth = [], []
    for k in range(20, len(captured)):
        j = np.searchsorted(t, k * 0.1 - delay)
        j2 = np.searchsorted(t, k * 0.1 - delay + 2.0)
        if j2 >= len(t):
            break
        turn = np.degrees(heading[j2] - heading[j])
        truth.append(LEFT if turn > 20 else RIGHT if turn < -20 else STRAIGHT)
        got.append(captured[k])
    return got, truth


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=9, help="ePTGC trials (default 9)")
    args = parser.parse_args()
    proto = load_protocol(bundled_protocol_path())
    route = Route.from_protocol(proto)
    trials = [t for t in schedule(proto, 3, 1, seed=0) if t.method == "ePTGC"][: args.trials]
    got, truth = [], []
    for trial in trials:
        g, tr = classes_and_truth(proto, route, trial)
        got += g
        truth += tr
    got_a, truth_a = np.array(got), np.array(truth)
    print(f"{len(trials)} ePTGC trials, {len(got_a):,} fits: accuracy "
          f"{(got_a == truth_a).mean():.1%}")
    print(f"{'class':10s} {'precision':>9s} {'recall':>7s}")
    for name, c in (("straight", STRAIGHT), ("left", LEFT), ("right", RIGHT)):
        hit = ((got_a == c) & (truth_a == c)).sum()
        print(f"{name:10s} {hit / max((got_a == c).sum(), 1):9.3f} "
              f"{hit / max((truth_a == c).sum(), 1):7.3f}")


if __name__ == "__main__":
    main()
