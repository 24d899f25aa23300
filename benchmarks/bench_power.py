"""Benchmark: the power curve of the study's design, 6-24 participants, 10,000 studies per point.

Goal (issue 6): at most 30 s on the 2-core machine for the curve. The baseline, in the same run,
is the straightforward loop a user would write with pingouin: per simulated study, a long table,
``pingouin.rm_anova`` (with sphericity correction) and the pairwise paired t tests with Holm
(scipy.stats.ttest_rel + statsmodels multipletests), timed on a small sample of studies and
reported as studies per second and as a ratio.

    /tmp/venv/bin/python benchmarks/bench_power.py [--sims 10000] [--baseline 40]
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from trialstats.power import method_pairs, power_curve
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.synth import WithinDesign, load_effects, simulate_batch

ROOT = Path(__file__).resolve().parents[1]


def pingouin_study(y: np.ndarray, design: WithinDesign) -> tuple[np.ndarray, np.ndarray]:
    """One simulated study the ordinary way: pingouin RM-ANOVA + paired t + Holm per delay."""
    import pingouin as pg
    from scipy import stats
    from statsmodels.stats.multitest import multipletests

    n = y.shape[0]
    a, b = design.names
    cells = design.cells()
    long = pd.DataFrame({
        "subject": np.repeat(np.arange(n), len(cells)),
        a: [c[0] for c in cells] * n,
        b: [c[1] for c in cells] * n,
        "y": y.reshape(n, -1).ravel(),
    })
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        aov = pg.rm_anova(data=long, dv="y", within=[a, b], subject="subject",
                          correction=True)
    p_anova = aov["p_GG_corr"].to_numpy(dtype=float)
    p_pairs = []
    for fam in method_pairs(design, a, b):
        p = []
        for comp in fam:
            ia = design.levels[0].index(comp.a)
            ib = design.levels[0].index(comp.b)
            j = design.levels[1].index(comp.at)
            p.append(stats.ttest_rel(y[:, ia, j], y[:, ib, j]).pvalue)
        p_pairs.append(multipletests(p, method="holm")[1])
    return p_anova, np.concatenate(p_pairs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sims", type=int, default=10_000)
    ap.add_argument("--baseline", type=int, default=40, help="studies timed with pingouin")
    args = ap.parse_args()
    protocol = load_protocol(bundled_protocol_path())
    design = WithinDesign.from_protocol(protocol)
    truths = load_effects(ROOT / "protocols" / "eptgc_effects.toml", protocol)
    participants = list(range(6, 25))
    kw = dict(alpha=0.05, method="method", reference="DC", delay="delay_ms")

    rows = []
    t0 = time.perf_counter()
    curve = power_curve(design, {"TCT": truths["TCT"]}, n_subjects=participants,
                        sims=args.sims, seed=1, **kw)
    t_one = time.perf_counter() - t0
    rows.append(("trialstats, TCT only", len(participants) * args.sims, t_one))
    t0 = time.perf_counter()
    power_curve(design, truths, n_subjects=participants, sims=args.sims, seed=1, **kw)
    t_all = time.perf_counter() - t0
    rows.append(("trialstats, D2C+TCT+SE", 3 * len(participants) * args.sims, t_all))

    rng = np.random.default_rng(2)
    y = simulate_batch(truths["TCT"].means, truths["TCT"].cov, 15, args.baseline, rng)
    t0 = time.perf_counter()
    for i in range(args.baseline):
        pingouin_study(y[i], design)
    t_pg = time.perf_counter() - t0
    rows.append(("pingouin loop (n = 15)", args.baseline, t_pg))

    pg_rate = args.baseline / t_pg
    print(f"power curve: {len(participants)} participant counts (6-24) x {args.sims} studies, "
          "3 ANOVA effects (GG) + 10 Holm-adjusted pairwise comparisons each")
    print(f"{'method':<26}{'studies':>10}{'seconds':>10}{'studies/s':>12}{'x pingouin':>12}")
    for name, count, sec in rows:
        rate = count / sec
        print(f"{name:<26}{count:>10}{sec:>10.2f}{rate:>12.0f}{rate / pg_rate:>12.0f}")
    print(f"pingouin loop for the TCT curve would take about "
          f"{len(participants) * args.sims / pg_rate / 60:.0f} min")
    n9 = curve[(curve["participants"] == 9) & (curve["kind"] == "anova")]
    print("TCT power at n = 9 (GG):", dict(zip(n9["effect"], n9["power"].round(3), strict=True)))


if __name__ == "__main__":
    main()
