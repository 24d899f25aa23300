"""rm_anova_batch vs pingouin.rm_anova: datasets per second, same datasets, same run.

10,000 datasets of 9 subjects x 3 x 5 (the study's design), each with GG and HF epsilon and
Mauchly's test for every effect, against ``pingouin.rm_anova`` (two-way, which computes GG and
Mauchly) looping over a sample of the same datasets. The sample's F, p_GG and Mauchly p are
checked to agree, so the two sides do the same work. Prints a table; figures go in
benchmarks/README.md. Run: /tmp/venv/bin/python benchmarks/bench_anova.py [--sample N]
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings

import numpy as np
import pandas as pd
import pingouin as pg
import scipy

from trialstats.stats import rm_anova_batch

B, N, LEVELS = 10_000, 9, (3, 5)
FACTORS = ["method", "delay"]


def datasets(seed: int = 2026) -> np.ndarray:
    rng = np.random.default_rng(seed)
    K = int(np.prod(LEVELS))
    # correlated, non-spherical errors and a subject effect, as real data have
    L = rng.normal(size=(K, K)) * 0.4 + np.eye(K)
    Y = rng.normal(size=(B, N, K)) @ L + rng.normal(size=(B, N, 1)) * 2.0
    return Y.reshape(B, N, *LEVELS)


def long_table(Y: np.ndarray) -> pd.DataFrame:
    s, m, d = np.indices(Y.shape).reshape(3, -1)
    return pd.DataFrame({"subject": s, "method": m, "delay": d, "y": Y.reshape(-1)})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sample", type=int, default=100, help="datasets given to pingouin")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many batch runs")
    args = ap.parse_args()
    Y = datasets()

    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = rm_anova_batch(Y, within=FACTORS)
        times.append(time.perf_counter() - t0)
    t_batch = min(times)

    sample = np.linspace(0, B - 1, args.sample).astype(int)
    tables = [long_table(Y[b]) for b in sample]  # building the tables is not timed
    t0 = time.perf_counter()
    ref = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for df in tables:
            ref.append(pg.rm_anova(df, dv="y", within=FACTORS, subject="subject"))
    t_pg = time.perf_counter() - t0

    worst = 0.0
    for i, b in enumerate(sample):
        for j, source in enumerate(["method", "delay", "method:delay"]):
            for ours, theirs in (("F", "F"), ("p_gg", "p_GG_corr"), ("p_mauchly", "p_spher")):
                a, r = res[source][ours][b], ref[i][theirs][j]
                worst = max(worst, abs(a - r) / max(abs(r), 1e-300))
    rate_batch, rate_pg = B / t_batch, args.sample / t_pg
    print(f"numpy {np.__version__}, scipy {scipy.__version__}, pingouin {pg.__version__}, "
          f"Python {platform.python_version()}")
    print(f"design: {N} subjects x {LEVELS[0]} x {LEVELS[1]}; max relative difference of F, "
          f"p_gg, p_mauchly on the sample: {worst:.1e}")
    print()
    print("| method | datasets | seconds | datasets/s | x pingouin |")
    print("|---|---:|---:|---:|---:|")
    print(f"| rm_anova_batch (GG, HF, Mauchly) | {B:,} | {t_batch:.3f} | {rate_batch:,.0f} | "
          f"{rate_batch / rate_pg:,.0f} |")
    print(f"| pingouin.rm_anova loop | {args.sample:,} | {t_pg:.2f} | {rate_pg:,.1f} | 1 |")
    print()
    goal = rate_batch / rate_pg >= 1000
    print(f"goal >= 1,000x pingouin's datasets/s: {'met' if goal else 'NOT met'}")


if __name__ == "__main__":
    main()
