"""trialstats.stats.lmm on the study's 414-trial table vs statsmodels' MixedLM alone.

The table: 9 participants x 3 methods x 5 delays x 3 repetitions from
``trialstats.synth.simulate_trials`` with the truth of ``protocols/eptgc_effects.toml``, 18
trials removed (seeded) as the validity filter removes them: 387 trials, the factorial part of
the study's 414 valid trials (the baseline rows stay out of the model, as in ``analyze``).
Timed: for each of D2C (log), TCT and SE, the REML fit with ``(1 | participant)``,
type-III F tests with Satterthwaite AND Kenward-Roger df, the 15 marginal means and 15
contrasts per df method (``lmm(..., ddf=[both])``). Baseline in the same run: statsmodels'
``MixedLM.from_formula(...).fit(reml=True)`` of the same three models, which gives the fit and
Wald z tests only. Best of ``--repeat`` runs each. Prints a table; figures go in
benchmarks/README.md. Run: python benchmarks/bench_lmm.py
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import scipy
import statsmodels
import statsmodels.formula.api as smf

from trialstats.protocol import load_protocol
from trialstats.stats.lmm import lmm
from trialstats.synth import WithinDesign, load_effects, simulate_trials

ROOT = Path(__file__).resolve().parents[1]
METRICS = {"D2C": "log", "TCT": "none", "SE": "none"}


def study_table(seed: int = 16) -> pd.DataFrame:
    proto = load_protocol(ROOT / "protocols" / "eptgc.toml")
    truths = load_effects(ROOT / "protocols" / "eptgc_effects.toml", proto)
    design = WithinDesign.from_protocol(proto)
    table = simulate_trials(design, truths, n_subjects=9, repetitions=3, seed=seed,
                            baseline=proto.design.baseline)
    rng = np.random.default_rng(seed)
    drop = rng.choice(len(table), size=18, replace=False)
    return table.drop(table.index[drop]).reset_index(drop=True)


def fit_ours(data: pd.DataFrame) -> list:
    return [lmm(data, dv=m, within=["method", "delay_ms"], subject="participant",
                ddf=["satterthwaite", "kenward-roger"], transform=tr)
            for m, tr in METRICS.items()]


def fit_statsmodels(data: pd.DataFrame) -> list:
    out = []
    d = data.assign(D2C=np.log(data["D2C"]))
    for m in METRICS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = smf.mixedlm(f"{m} ~ C(method, Sum) * C(delay_ms, Sum)", d,
                                groups=d["participant"])
            out.append(model.fit(reml=True))
    return out


def best(fn, data, repeat: int) -> tuple[float, list]:
    times, res = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = fn(data)
        times.append(time.perf_counter() - t0)
    return min(times), res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="best of this many runs")
    args = ap.parse_args()
    data = study_table()
    t_ours, ours = best(fit_ours, data, args.repeat)
    t_sm, sm = best(fit_statsmodels, data, args.repeat)
    # both sides fit the same model: the REML variance estimates agree
    diffs = []
    for r, s in zip(ours, sm, strict=True):
        diffs.append(abs(r.sigma**2 / s.scale - 1))
    print(f"numpy {np.__version__}, scipy {scipy.__version__}, statsmodels "
          f"{statsmodels.__version__}, Python {platform.python_version()}")
    print(f"table: {len(data)} trials, {data['participant'].nunique()} participants; "
          f"3 metrics; max relative difference of the residual variance: {max(diffs):.1e}")
    print()
    print("| what | seconds | x statsmodels |")
    print("|---|---:|---:|")
    print(f"| trialstats lmm: fit + Satterthwaite + Kenward-Roger + EMMs + contrasts "
          f"| {t_ours:.3f} | {t_ours / t_sm:.2f} |")
    print(f"| statsmodels MixedLM: fit only (Wald z) | {t_sm:.3f} | 1.00 |")


if __name__ == "__main__":
    main()
