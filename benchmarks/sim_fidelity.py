"""The simulator's fidelity claims (issue 4) over several seeds, through the real pipeline.

For each seed: ``simulate_to_dir`` writes the study's design (9 participants x 3 repetitions,
432 trials), ``trialstats.table.metrics_table`` reads the files back and
``trialstats.pipeline.protocol_analysis`` runs the protocol's analysis (the one
``trialstats analyze`` runs, every setting of the protocol included), exactly as
``tests/test_sim_fidelity.py`` does for seed 0. Each claim is then checked per delay where it is
stated per delay, so a seed has 33 checks, the count ``docs/simulator.md`` reports:

* every 0 ms trial valid; 85-98 % of all trials valid (2)
* DC's D2C, TCT and SE grow with every delay step (3)
* PTGC and ePTGC below DC in TCT and SE at 600, 800 and 1000 ms (12)
* ePTGC below PTGC in TCT and SE there (6)
* ePTGC's overall score above PTGC's at most delays (1)
* Control, Delay and Control x Delay significant for D2C, TCT and SE, uncorrected (9)

and, beside them (not counted), the same nine ANOVA effects with the Greenhouse-Geisser p.
Simulator parameters can be overridden (``--set key=value``, as the protocol's
``[simulator]`` table would) to see what a change does across seeds. Usage::

    python benchmarks/sim_fidelity.py [--seeds 0 1 2 3 4] [--set caution=0.5 ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from trialstats.pipeline import protocol_analysis
from trialstats.protocol import Protocol, bundled_protocol_path, load_protocol
from trialstats.sim.parallel import simulate_to_dir
from trialstats.stats.analysis import AnalysisResult
from trialstats.table import metrics_table

BIG = (600, 800, 1000)
METRICS = ("D2C", "TCT", "SE")
SOURCES = ("method", "delay_ms", "method:delay_ms")


def protocol_with(overrides: list[str], parser: argparse.ArgumentParser) -> Protocol:
    """The bundled study protocol with ``--set KEY=NUMBER`` overrides in its [simulator] table
    (validated when the simulation reads them)."""
    proto = load_protocol(bundled_protocol_path())
    sim = dict(proto.simulator)
    for item in overrides:
        key, _, value = item.partition("=")
        try:
            sim[key] = float(value)
        except ValueError:
            parser.error(f"--set {item}: expected KEY=NUMBER")
    return dataclasses.replace(proto, simulator=sim)


def study(proto: Protocol, seed: int, folder: Path) -> tuple[pd.DataFrame, AnalysisResult]:
    """Simulate one study into ``folder`` and analyze it: (metrics table, AnalysisResult)."""
    simulate_to_dir(proto, folder, participants=9, repetitions=3, seed=seed)
    table = metrics_table(folder, protocol=proto)
    # the analysis trialstats analyze runs, with every setting of the protocol
    res = protocol_analysis(table[table["valid"]].reset_index(drop=True), proto)
    return table, res


def checks(table: pd.DataFrame, res: AnalysisResult) -> list[tuple[str, bool, bool]]:
    """(check, holds, counted) for one study; 33 counted checks."""
    out: list[tuple[str, bool, bool]] = []
    base = table[table["delay_ms"] == 0]
    out.append(("0 ms trials all valid", bool(base["valid"].all()), True))
    out.append(("85-98 % valid", bool(0.85 <= table["valid"].mean() <= 0.98), True))
    m = table[table["valid"]].groupby(["method", "delay_ms"])[list(METRICS)].mean()
    for metric in METRICS:
        dc = [m.loc[("DC", d), metric] for d in (0, 200, 400, 600, 800, 1000)]
        out.append((f"DC {metric} grows", bool(np.all(np.diff(dc) > 0)), True))
    for metric in ("TCT", "SE"):
        for method in ("PTGC", "ePTGC"):
            for d in BIG:
                out.append((f"{method} < DC {metric} {d}",
                            bool(m.loc[(method, d), metric] < m.loc[("DC", d), metric]), True))
        for d in BIG:
            out.append((f"ePTGC < PTGC {metric} {d}",
                        bool(m.loc[("ePTGC", d), metric] < m.loc[("PTGC", d), metric]), True))
    s = res.scores.set_index(["method", "delay_ms"])["P_overall"]
    delays = sorted({d for _, d in s.index})
    better = sum(s.loc[("ePTGC", d)] > s.loc[("PTGC", d)] for d in delays)
    out.append(("ePTGC overall > PTGC most delays", bool(better > len(delays) / 2), True))
    aov = res.anova.set_index(["metric", "source"])
    for column, counted in (("p", True), ("p_gg", False)):
        for metric in METRICS:
            for source in SOURCES:
                label = f"{metric} {source} {'p' if counted else 'p_gg'} < .05"
                out.append((label, bool(aov.loc[(metric, source), column] < 0.05), counted))
    return out


def _means_row(table: pd.DataFrame) -> dict[str, float]:
    m = table[table["valid"]].groupby(["method", "delay_ms"])[list(METRICS)].mean()
    row = {"valid %": 100.0 * float(table["valid"].mean())}
    row.update({f"DC {metric} 0": float(m.loc[("DC", 0), metric]) for metric in METRICS})
    row.update({f"{meth} {metric} {d}": float(m.loc[(meth, d), metric])
                for metric in METRICS for d in (200, 400, *BIG)
                for meth in ("DC", "PTGC", "ePTGC")})
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE",
                        help="simulator parameters, as in the protocol's [simulator] table")
    parser.add_argument("--means", action="store_true",
                        help="also print the share of valid trials and the means")
    args = parser.parse_args()
    proto = protocol_with(args.overrides, parser)
    results: dict[int, list[tuple[str, bool, bool]]] = {}
    means: dict[int, dict[str, float]] = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="sim_fidelity_") as tmp:
        for seed in args.seeds:
            table, res = study(proto, seed, Path(tmp) / f"seed{seed}")
            results[seed] = checks(table, res)
            means[seed] = _means_row(table)
    names = [c[0] for c in results[args.seeds[0]]]
    counted = {c[0]: c[2] for c in results[args.seeds[0]]}
    width = max(len(n) for n in names)
    print(f"[simulator] table: {proto.simulator or 'the defaults'}; seeds {args.seeds}; "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"{'check':<{width}}  " + " ".join(f"s{s:<3}" for s in args.seeds) + "  holds")
    for i, name in enumerate(names):
        ok = [results[s][i][1] for s in args.seeds]
        mark = "" if counted[name] else "  (not counted)"
        print(f"{name:<{width}}  " + " ".join(f"{'ok' if v else '--':<4}" for v in ok)
              + f"  {sum(ok)}/{len(ok)}{mark}")
    fails = [sum(not c[1] for c in results[s] if c[2]) for s in args.seeds]
    total = sum(c[2] for c in results[args.seeds[0]])
    print(f"{'failed (of ' + str(total) + ' counted)':<{width}}  "
          + " ".join(f"{f:<4}" for f in fails) + f"  mean {np.mean(fails):.1f}")
    if args.means:
        frame = pd.DataFrame(means).T
        with pd.option_context("display.width", 200, "display.max_columns", 40):
            print(frame.round(1).T.to_string())


if __name__ == "__main__":
    main()
