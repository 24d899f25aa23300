"""The report's figures from the analysis results: which data go into which figure.

:func:`make_figures` writes every figure (PDF + PNG) into a folder and returns one record per
figure (``stem``, ``kind``, ``metric``, ``caption``) for the report. The drawing itself is in
:mod:`trialstats.figures.draw`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from trialstats.figures import draw as F
from trialstats.protocol import level_text

#: units of the study's metrics (docs/log-format.md)
UNITS = {"D2C": "m²", "TCT": "s", "SE": "deg"}


def unit_of(protocol: Any, metric: str) -> str:
    """The unit of a protocol's metric column (its measure's, from the registry); "" if none."""
    from trialstats.measures.registry import MEASURES

    spec = protocol.metrics.get(metric) if protocol is not None else None
    if spec is None or spec.kind not in MEASURES:
        return UNITS.get(metric, "")
    return MEASURES[spec.kind].unit


def axis_label(metric: str, transform: str, unit: str | None = None) -> str:
    """``TCT (s)``, or ``log(D2C in m²)`` for a log-transformed metric."""
    unit = UNITS.get(metric) if unit is None else unit
    if transform == "log":
        return f"log({metric} in {unit})" if unit else f"log({metric})"
    return f"{metric} ({unit})" if unit else metric


def _cells(desc: pd.DataFrame, metric: str, scale: str) -> pd.DataFrame:
    sel = desc[(desc["metric"] == metric) & (desc["scale"] == scale)
               & ~desc["baseline"].astype(bool)]
    return sel.reset_index(drop=True)


def route_regions(protocol: Any, route: Any) -> list[tuple[str, Any]]:
    """The distinct route regions of the protocol's measures (not ``all``), labelled with the
    columns measured over each, for the route map."""
    from trialstats.measures.plan import MeasurePlan

    found: dict[Any, tuple[list[str], Any]] = {}
    for it in MeasurePlan.from_protocol(protocol, route).items:
        if it.spec.roi == "all":
            continue
        key = (it.spec.roi, it.spec.roi_length_m)
        found.setdefault(key, ([], it.intervals))[0].append(it.spec.name)
    out = []
    for (roi, _), (names, intervals) in found.items():
        what = roi if isinstance(roi, str) else f"s {roi[0]:g}-{roi[1]:g} m"
        out.append((f"{what.replace('_', ' ')} ({', '.join(names)})", intervals))
    return out


def significant_pairs(pw: pd.DataFrame, metric: str, method: str, delay: str) -> pd.DataFrame:
    """The method pairs at each delay that are significant after adjustment, for the stars."""
    sel = pw[(pw["metric"] == metric) & (pw["factor"] == method)
             & (pw["fixed_factor"] == delay) & pw["significant"].astype(bool)]
    return pd.DataFrame({"at": sel["fixed_level"].to_numpy(), "a": sel["A"].to_numpy(),
                         "b": sel["B"].to_numpy(), "p_adj": sel["p_adj"].to_numpy(float)})


def make_figures(analysis: Any, protocol: Any, samples: Any, folder: Path,
                 lmm: Any = None) -> list[dict[str, Any]]:
    """Write the figures into ``folder``; one record per figure, in report order."""
    folder.mkdir(parents=True, exist_ok=True)
    design = protocol.design
    method, delay = protocol.analysis.method_factor, protocol.analysis.delay_factor
    records: list[dict[str, Any]] = []

    def save(fig: Any, stem: str, kind: str, caption: str, metric: str | None = None) -> None:
        F.save_figure(fig, folder, stem)
        # shown at the size it was drawn, relative to the 6.3 in of a full-width figure
        width = f"{100 * fig.get_figwidth() / F.WIDTH_IN:.0f}%"
        records.append({"stem": stem, "kind": kind, "metric": metric, "caption": caption,
                        "width": width})

    from trialstats.route import Route

    route = samples.route if samples is not None else Route.from_protocol(protocol)
    regions = route_regions(protocol, route)
    region_note = ("; bands: the regions the measures are computed over" if regions else "")
    n_curves = len(route.curves)
    curves = (f"curves C1-C{n_curves}" if n_curves > 1 else "curve C1" if n_curves else
              "no curves")
    if samples is not None:
        colors = [F.color_of(i) for i in range(len(samples.trials))]
        traj = [(t.label, t.x, t.y) for t in samples.trials]
        where = f"participant {samples.subject} at {delay} = {level_text(samples.delay)}"
        save(F.route_figure(samples.route, traj, colors=colors, regions=regions), "route",
             "route", f"The route (road edges, dashed centreline, {curves} with their radii"
             f"{region_note}) and the paths driven by {where} with each {method} (as the "
             "study's Fig. 4).")
        traces = [(f"{t.label} ({t.file})", t.s, t.steer) for t in samples.trials]
        save(F.steering_figure(samples.route, traces, colors=colors), "steering", "steering",
             f"Steering angle of {where} along the route, one panel per {method}; green lines "
             "mark curve entries, dashed blue lines curve exits (as the study's Fig. 8). Files: "
             + ", ".join(t.file for t in samples.trials) + ".")
    else:
        save(F.route_figure(route, [], regions=regions), "route", "route",
             f"The route: road edges, dashed centreline, {curves} with their radii"
             f"{region_note} (as the study's Fig. 4; no trajectories because no logs were "
             "read).")

    if analysis is None or method is None or delay is None or len(design.factors) != 2:
        return records  # the per-metric figures are drawn for a method x delay design
    methods = list(design.factor(method).levels)
    delays = list(design.factor(delay).levels)
    desc = analysis.descriptives
    for metric in protocol.metrics:
        tr_rows = analysis.transforms[analysis.transforms["metric"] == metric]
        tr = str(tr_rows["chosen"].iloc[0]) if len(tr_rows) else "none"
        label = axis_label(metric, tr, unit_of(protocol, metric))
        cells = _cells(desc, metric, "analyzed")
        pairs = significant_pairs(analysis.pairwise, metric, method, delay)
        shown = f"log({metric})" if tr == "log" else metric
        save(F.comparison_figure(cells, pairs=pairs, method=method, delay=delay,
                                 method_levels=methods, delay_levels=delays, ylabel=label),
             f"{metric}_comparison", "comparison",
             f"Mean {shown} with 95% CI of each {method} at each {delay} (analyzed scale); "
             "brackets join pairs that differ significantly after adjustment: * p < .05, "
             "** p < .01, *** p < .001 (as the study's Figs. 5-7).", metric)
        base = None
        b = desc[(desc["metric"] == metric) & (desc["scale"] == "analyzed")
                 & desc["baseline"].astype(bool)]
        if len(b) and design.baseline is not None:
            r = b.iloc[0]
            blabel = ", ".join(f"{level_text(v)}" for v in design.baseline.values())
            bdelay = design.baseline.get(delay, 0)
            base = F.BaselinePoint(f"baseline ({blabel})", bdelay, float(r["mean"]),
                                   float(r["ci_low"]), float(r["ci_high"]))
        save(F.interaction_figure(cells, method=method, delay=delay, method_levels=methods,
                                  delay_levels=delays, ylabel=label, baseline=base),
             f"{metric}_interaction", "interaction",
             f"Interaction plot of {shown}: mean (95% CI) against {delay}, one line per "
             f"{method}" + ("; the star and the dotted line are the baseline condition."
                            if base is not None else "."), metric)
        emm = None if lmm is None else lmm.emmeans
        if emm is not None and len(emm):
            emm = emm[(emm["metric"] == metric) & (emm["ddf"] == lmm.ddf)]
        if emm is not None and len(emm):
            from trialstats.report.lmm_section import DDF_NAMES

            # the interaction plot's drawing, on the model's marginal means
            cells_lmm = emm.rename(columns={"emmean": "mean"})
            save(F.interaction_figure(cells_lmm, method=method, delay=delay,
                                      method_levels=methods, delay_levels=delays,
                                      ylabel=label),
                 f"{metric}_lmm_emmeans", "lmm",
                 f"Estimated marginal means of {shown} from the linear mixed model "
                 f"({lmm.fits[metric]['formula']}) with 95% CI ({DDF_NAMES[lmm.ddf]} df), against "
                 f"{delay}, one line per {method}.", metric)
    scores = analysis.scores
    if scores is not None and len(scores):
        others = [m for m in methods if m != design.factor(method).reference]
        save(F.overall_score_figure(scores, method=method, delay=delay, method_levels=others,
                                    delay_levels=delays),
             "overall_score", "overall",
             f"Overall normalized score P (%) of each {method} at each {delay} (as the study's "
             "Fig. 11); only significant improvements count (the gates of Table V).")
    return records
