"""Type-I error of the mixed model's F tests under the null, with missing trials (issue 16).

The study's design (9 subjects x 3 methods x 5 delays x 3 repetitions) with no method, delay
or interaction effect; every trial is lost with probability 0.1 and one subject loses a third
of its cells, as the validity filter does. Two truths, each fitted with its own structure:

* ``intercept``: subject and residual variance; fitted ``(1 | subject)``;
* ``rm_anova``: subject, subject x method and subject x delay variances; fitted with
  ``random = "rm_anova"`` (zero-variance terms dropped as singular, as lme4 users do).

For each, the share of the fitted datasets with p < alpha for each effect with Satterthwaite df,
and for the Wald z (chi-square) test, the same F with infinite denominator df (what
statsmodels' MixedLM gives). Seeded. Prints a table; figures go in benchmarks/README.md.
Run: python benchmarks/mc_lmm.py [--reps 1000]
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import pandas as pd
from scipy import stats

from trialstats.stats.lmm import FitError, lmm

METHODS, DELAYS, REPS, N = ["DC", "PTGC", "ePTGC"], [200, 400, 600, 800, 1000], 3, 9


def dataset(rng: np.random.Generator, truth: str) -> pd.DataFrame:
    rows = []
    lost_subject = set(rng.choice(len(METHODS) * len(DELAYS), size=5, replace=False))
    for s in range(N):
        u = rng.normal(0, 2.0)
        um = rng.normal(0, 1.0, size=3) if truth == "rm_anova" else np.zeros(3)
        ud = rng.normal(0, 1.0, size=5) if truth == "rm_anova" else np.zeros(5)
        for c, (mi, di) in enumerate(itertools.product(range(3), range(5))):
            if s == 0 and c in lost_subject:
                continue
            for _ in range(REPS):
                if rng.uniform() < 0.1:
                    continue
                rows.append({"subject": s, "method": METHODS[mi], "delay": DELAYS[di],
                             "y": 60 + u + um[mi] + ud[di] + rng.normal(0, 2.0)})
    return pd.DataFrame(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=1000)
    ap.add_argument("--alpha", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--truth", nargs="+", default=["intercept", "rm_anova"],
                    choices=["intercept", "rm_anova"])
    args = ap.parse_args()
    print(f"{args.reps} datasets per truth, alpha = {args.alpha}; MC standard error "
          f"{np.sqrt(args.alpha * (1 - args.alpha) / args.reps):.4f}")
    print()
    print("| truth and fit | effect | median df2 | Satterthwaite F | Wald z | simplified | "
          "failed |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for truth in args.truth:
        rng = np.random.default_rng(args.seed)
        hits: dict[str, list] = {}
        singular = failed = 0
        for _ in range(args.reps):
            try:
                res = lmm(dataset(rng, truth), dv="y", within=["method", "delay"],
                          subject="subject", random=truth, marginal=False)
            except FitError:
                failed += 1
                continue
            singular += bool(res.notes)
            for r in res.anova.itertuples(index=False):
                z_p = float(stats.chi2.sf(r.F * r.df1, r.df1))
                hits.setdefault(r.source, []).append((r.p < args.alpha, z_p < args.alpha,
                                                      r.df2))
        for source, h in hits.items():
            a = np.array(h, dtype=float)
            print(f"| {truth} | {source} | {np.median(a[:, 2]):.1f} | {a[:, 0].mean():.4f} | "
                  f"{a[:, 1].mean():.4f} | {singular / args.reps:.3f} | {failed} |")


if __name__ == "__main__":
    main()
