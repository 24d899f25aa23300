"""The power analysis's figure: power against the number of participants, per metric."""

from __future__ import annotations

import matplotlib
import pandas as pd
from matplotlib.figure import Figure

from trialstats.figures.draw import STYLE, color_of, new_figure


def power_figure(curve: pd.DataFrame, target: float = 0.8) -> Figure:
    """Power curves, one panel per metric: ANOVA effects solid, pairwise comparisons dashed,
    the target power dotted. Save it with :func:`~trialstats.figures.save_figure`; the curve is
    :func:`trialstats.power.power_curve`'s."""
    metrics = list(dict.fromkeys(curve["metric"]))
    fig = new_figure(2.6 * len(metrics) + 0.4)
    with matplotlib.rc_context(STYLE):
        axes = fig.subplots(len(metrics), 2, squeeze=False, sharex=True)
        for row, metric in enumerate(metrics):
            for col, kind in enumerate(("anova", "pairwise")):
                ax = axes[row, col]
                sub = curve[(curve["metric"] == metric) & (curve["kind"] == kind)]
                # pairwise: one colour per level compared at, one line style per pair
                ats = list(dict.fromkeys(e.split(" @ ")[-1] for e in sub["effect"]))
                pairs = list(dict.fromkeys(e.split(" @ ")[0] for e in sub["effect"]))
                for i, (effect, g) in enumerate(sub.groupby("effect", sort=False)):
                    if kind == "anova":
                        color, style = color_of(i + 1), "-"
                    else:
                        pair, at = effect.split(" @ ")
                        color = color_of(ats.index(at) + 1)
                        style = ("--", "-", ":", "-.")[pairs.index(pair) % 4]
                    ax.plot(g["participants"], g["power"], color=color, linestyle=style,
                            marker=".", label=effect, linewidth=1.2)
                ax.axhline(target, color="#999999", linestyle=":", linewidth=1.0)
                ax.set_ylim(0, 1.02)
                ax.set_title(f"{metric}: {'RM-ANOVA (GG)' if kind == 'anova' else 'pairwise'}")
                ax.set_ylabel("power")
                if len(sub):
                    ax.legend(loc="lower right", fontsize=5.5, frameon=False,
                              ncol=1 if kind == "anova" else 2)
            for ax in axes[-1]:
                ax.set_xlabel("participants")
    return fig
