"""Write the seeded trial tables that tests/data/lmm_reference.R fits (run from the repo root).

The study's design: 3 methods x 5 delays x 3 repetitions, 9 subjects. Every value comes from
random effects of subject, subject x method, subject x delay, subject x cell and a residual,
plus fixed method and delay effects; no outcome is set by hand.

    python tests/data/make_lmm_data.py
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pandas as pd

METHODS = ["DC", "EPTGC", "PTGC"]
DELAYS = [200, 400, 600, 800, 1000]
HERE = Path(__file__).resolve().parent


def simulate(seed: int, reps=3, n_subjects: int = 9, slopes: bool = False) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    subjects = [f"s{i + 1:02d}" for i in range(n_subjects)]
    method_eff = {"DC": 0.0, "EPTGC": -3.0, "PTGC": -1.5}
    rows = []
    for s in subjects:
        u = rng.normal(0, 4.0)
        # correlated subject slopes of the method (intercept, EPTGC, PTGC deviations)
        u_m = (rng.multivariate_normal([0, 0, 0], [[4, 2, 1], [2, 4, 1], [1, 1, 4]])
               if slopes else rng.normal(0, 1.5, size=3))
        u_d = rng.normal(0, 1.2, size=len(DELAYS))
        for (mi, m), (di, d) in itertools.product(enumerate(METHODS), enumerate(DELAYS)):
            u_md = rng.normal(0, 1.0)
            k = reps if isinstance(reps, int) else int(rng.integers(reps[0], reps[1] + 1))
            for r in range(k):
                mu = 60 + method_eff[m] + 0.012 * d + (0.004 * d if m == "DC" else 0.0)
                y = mu + u + u_m[mi] + u_d[di] + u_md + rng.normal(0, 2.5)
                rows.append({"subject": s, "method": m, "delay_ms": d, "repetition": r + 1,
                             "y": round(float(y), 6)})
    return pd.DataFrame(rows)


def main() -> None:
    simulate(16).to_csv(HERE / "lmm_balanced.csv", index=False)
    miss = simulate(17)
    rng = np.random.default_rng(170)
    cells = list(itertools.product(METHODS, DELAYS))
    gone = [cells[i] for i in rng.choice(len(cells), size=5, replace=False)]  # a third of s03
    drop = miss["subject"].eq("s03") & pd.Series(
        [(m, d) in gone for m, d in zip(miss["method"], miss["delay_ms"], strict=True)])
    miss = miss[~drop]
    # and a few single trials lost elsewhere, as to the validity filter
    lost = rng.choice(np.flatnonzero(~miss["subject"].eq("s03").to_numpy()), size=12,
                      replace=False)
    miss = miss.drop(miss.index[lost])
    miss.to_csv(HERE / "lmm_missing.csv", index=False)
    simulate(18, slopes=True).to_csv(HERE / "lmm_slopes.csv", index=False)
    simulate(19, reps=(1, 4)).to_csv(HERE / "lmm_unequal.csv", index=False)


if __name__ == "__main__":
    main()
