"""The report's figures from the analysis results: which data go into which figure.

:func:`make_figures` writes every figure (PDF + PNG) into a folder and returns one record per
figure (``stem``, ``kind``, ``metric``, ``caption``) for the report. The drawing itself is in
:mod:`trialstats.figures.draw`.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Sequence
from concurrent.futures.process import BrokenProcessPool
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from trialstats.errors import TrialstatsError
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


@dataclass(frozen=True)
class FigureJob:
    """One figure of the report, ready to draw: the builder of :mod:`trialstats.figures.draw`
    and its arguments (plain data, so a job can go to a worker process), and its record."""

    stem: str
    kind: str
    caption: str
    builder: str
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    metric: str | None = None
    #: the figure's place in the report (route, steering, per metric, overall score)
    order: tuple[int, ...] = ()

    def draw(self) -> DrawnFigure:
        """Draw and encode it (PDF + PNG bytes); the bytes depend on the job alone."""
        fig = getattr(F, self.builder)(*self.args, **self.kwargs)
        files = F.figure_bytes(fig)
        # shown at the size it was drawn, relative to the 6.3 in of a full-width figure
        width = f"{100 * fig.get_figwidth() / F.WIDTH_IN:.0f}%"
        return DrawnFigure(self.stem, files, width)

    def record(self, width: str | None) -> dict[str, Any]:
        return {"stem": self.stem, "kind": self.kind, "metric": self.metric,
                "caption": self.caption, "width": width}


@dataclass(frozen=True)
class DrawnFigure:
    stem: str
    #: file extension -> bytes
    files: dict[str, bytes]
    width: str


def sample_figures(protocol: Any, samples: Any) -> list[FigureJob]:
    """The route map (with the sample trials' paths when there are any) and their steering."""
    from trialstats.route import Route

    method, delay = protocol.analysis.method_factor, protocol.analysis.delay_factor
    route = samples.route if samples is not None else Route.from_protocol(protocol)
    regions = route_regions(protocol, route)
    region_note = ("; bands: the regions the measures are computed over" if regions else "")
    n_curves = len(route.curves)
    curves = (f"curves C1-C{n_curves}" if n_curves > 1 else "curve C1" if n_curves else
              "no curves")
    if samples is None:
        return [FigureJob(
            "route", "route",
            f"The route: road edges, dashed centreline, {curves} with their radii"
            f"{region_note} (as the study's Fig. 4; no trajectories because no logs were "
            "read).", "route_figure", (route, []), {"regions": regions}, order=(0,))]
    colors = [F.color_of(i) for i in range(len(samples.trials))]
    traj = [(t.label, t.x, t.y) for t in samples.trials]
    where = f"participant {samples.subject} at {delay} = {level_text(samples.delay)}"
    traces = [(f"{t.label} ({t.file})", t.s, t.steer) for t in samples.trials]
    return [
        FigureJob("route", "route",
                  f"The route (road edges, dashed centreline, {curves} with their radii"
                  f"{region_note}) and the paths driven by {where} with each {method} (as the "
                  "study's Fig. 4).", "route_figure", (samples.route, traj),
                  {"colors": colors, "regions": regions}, order=(0,)),
        FigureJob("steering", "steering",
                  f"Steering angle of {where} along the route, one panel per {method}; green "
                  "lines mark curve entries, dashed blue lines curve exits (as the study's "
                  "Fig. 8). Files: " + ", ".join(t.file for t in samples.trials) + ".",
                  "steering_figure", (samples.route, traces), {"colors": colors},
                  order=(1,)),
    ]


def _per_metric(protocol: Any, analysis: Any) -> bool:
    a = protocol.analysis
    return not (analysis is None or a.method_factor is None or a.delay_factor is None
                or len(protocol.design.factors) != 2)


def _levels(protocol: Any) -> tuple[str, str, list[Any], list[Any]]:
    method, delay = protocol.analysis.method_factor, protocol.analysis.delay_factor
    design = protocol.design
    return method, delay, list(design.factor(method).levels), list(design.factor(delay).levels)


def _label(analysis: Any, protocol: Any, metric: str) -> tuple[str, str]:
    """The axis label of a metric and how the captions name it (``log(D2C)`` if logged)."""
    tr_rows = analysis.transforms[analysis.transforms["metric"] == metric]
    tr = str(tr_rows["chosen"].iloc[0]) if len(tr_rows) else "none"
    return (axis_label(metric, tr, unit_of(protocol, metric)),
            f"log({metric})" if tr == "log" else metric)


def analysis_figures(analysis: Any, protocol: Any) -> list[FigureJob]:
    """Per metric the comparison (Figs. 5-7) and the interaction plot, from the RM-ANOVA's
    cells and pairwise comparisons (none unless the design is method x delay)."""
    if not _per_metric(protocol, analysis):
        return []
    design = protocol.design
    method, delay, methods, delays = _levels(protocol)
    desc = analysis.descriptives
    jobs = []
    for i, metric in enumerate(protocol.metrics):
        label, shown = _label(analysis, protocol, metric)
        cells = _cells(desc, metric, "analyzed")
        pairs = significant_pairs(analysis.pairwise, metric, method, delay)
        jobs.append(FigureJob(
            f"{metric}_comparison", "comparison",
            f"Mean {shown} with 95% CI of each {method} at each {delay} (analyzed scale); "
            "brackets join pairs that differ significantly after adjustment: * p < .05, "
            "** p < .01, *** p < .001 (as the study's Figs. 5-7).", "comparison_figure",
            (cells,), {"pairs": pairs, "method": method, "delay": delay,
                       "method_levels": methods, "delay_levels": delays, "ylabel": label},
            metric, (2, i, 0)))
        base = None
        b = desc[(desc["metric"] == metric) & (desc["scale"] == "analyzed")
                 & desc["baseline"].astype(bool)]
        if len(b) and design.baseline is not None:
            r = b.iloc[0]
            blabel = ", ".join(f"{level_text(v)}" for v in design.baseline.values())
            bdelay = design.baseline.get(delay, 0)
            base = F.BaselinePoint(f"baseline ({blabel})", bdelay, float(r["mean"]),
                                   float(r["ci_low"]), float(r["ci_high"]))
        jobs.append(FigureJob(
            f"{metric}_interaction", "interaction",
            f"Interaction plot of {shown}: mean (95% CI) against {delay}, one line per "
            f"{method}" + ("; the star and the dotted line are the baseline condition."
                           if base is not None else "."), "interaction_figure",
            (cells,), {"method": method, "delay": delay, "method_levels": methods,
                       "delay_levels": delays, "ylabel": label, "baseline": base},
            metric, (2, i, 1)))
    return jobs


def lmm_figures(analysis: Any, protocol: Any, lmm: Any) -> list[FigureJob]:
    """Per metric the mixed model's estimated marginal means, drawn as the interaction plot."""
    if lmm is None or not _per_metric(protocol, analysis):
        return []
    from trialstats.report.lmm_section import DDF_NAMES

    method, delay, methods, delays = _levels(protocol)
    jobs = []
    for i, metric in enumerate(protocol.metrics):
        emm = lmm.emmeans
        if emm is None or not len(emm):
            continue
        emm = emm[(emm["metric"] == metric) & (emm["ddf"] == lmm.ddf)]
        if not len(emm):
            continue
        label, shown = _label(analysis, protocol, metric)
        # the interaction plot's drawing, on the model's marginal means
        jobs.append(FigureJob(
            f"{metric}_lmm_emmeans", "lmm",
            f"Estimated marginal means of {shown} from the linear mixed model "
            f"({lmm.fits[metric]['formula']}) with 95% CI ({DDF_NAMES[lmm.ddf]} df), against "
            f"{delay}, one line per {method}.", "interaction_figure",
            (emm.rename(columns={"emmean": "mean"}),),
            {"method": method, "delay": delay, "method_levels": methods,
             "delay_levels": delays, "ylabel": label}, metric, (2, i, 2)))
    return jobs


def score_figures(analysis: Any, protocol: Any) -> list[FigureJob]:
    """The overall normalized score (Fig. 11), when there are scores."""
    if not _per_metric(protocol, analysis):
        return []
    scores = analysis.scores
    if scores is None or not len(scores):
        return []
    method, delay, methods, delays = _levels(protocol)
    others = [m for m in methods if m != protocol.design.factor(method).reference]
    return [FigureJob(
        "overall_score", "overall",
        f"Overall normalized score P (%) of each {method} at each {delay} (as the study's "
        "Fig. 11); only significant improvements count (the gates of Table V).",
        "overall_score_figure", (scores,),
        {"method": method, "delay": delay, "method_levels": others, "delay_levels": delays},
        order=(3,))]


def figure_jobs(analysis: Any, protocol: Any, samples: Any,
                lmm: Any = None) -> list[FigureJob]:
    """Every figure of the report, in report order."""
    jobs = [*sample_figures(protocol, samples), *analysis_figures(analysis, protocol),
            *lmm_figures(analysis, protocol, lmm), *score_figures(analysis, protocol)]
    return sorted(jobs, key=lambda j: j.order)


def _draw(job: FigureJob) -> DrawnFigure:
    return job.draw()


def _die_with_parent(parent: int | None) -> None:
    """A figure worker's initializer: on Linux, be killed when the parent dies.

    A worker whose parent is killed outright (SIGKILL, the out-of-memory killer) would wait on
    its task queue forever; ``PR_SET_PDEATHSIG`` makes the kernel kill it instead. ``parent``:
    the pid of the process that forked the worker, or None when a forkserver did (the worker's
    parent is then the server, which exits when this process dies)."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the queue's pipes end it when they can
        return
    if parent is not None and os.getppid() != parent:  # it died before the request took effect
        os._exit(1)


def _broken(exc: BaseException) -> TrialstatsError:
    return TrialstatsError("a figure worker process ended abruptly (out of memory?); rerun "
                           "with --jobs 1 to draw the figures in this process")


def warm_up() -> None:
    """What every process pays on its first figure (the PDF backend with fontTools, Typst for
    the PNG, the default font), paid once in the parent before the workers are forked (0.13 s
    each otherwise)."""
    import fontTools.subset  # noqa: F401
    import matplotlib.backends.backend_pdf  # noqa: F401
    import typst  # noqa: F401
    from matplotlib import font_manager

    font_manager.get_font(font_manager.findfont(font_manager.FontProperties()))


class FigureDrawer:
    """Draws figure jobs in ``workers`` forked processes as they are submitted (with one
    worker: in this process, at :meth:`finish`), and writes them into ``folder`` in report
    order.

    Each figure is drawn from its job alone, so the files do not depend on the number of
    workers nor on which worker drew what. ``on_done(done, total)`` is called as figures are
    finished (for a progress bar; from a thread of this process). Use it as a context
    manager: leaving it by an exception ends the workers at once.
    """

    def __init__(self, folder: Path, workers: int = 1,
                 on_done: Callable[[int, int], None] | None = None) -> None:
        self.folder = Path(folder)
        self.workers = max(1, int(workers))
        self.on_done = on_done
        self._jobs: list[FigureJob] = []
        self._futures: list[Any] = []
        self.done = 0
        self._lock = threading.Lock()
        self._pool: Any = None

    def __enter__(self) -> FigureDrawer:
        return self

    def __exit__(self, exc_type: Any, *exc: object) -> None:
        if self._pool is None:
            return
        if exc_type is not None:
            from trialstats._pool import stop_pool

            stop_pool(self._pool)
        else:
            self._pool.shutdown(wait=True)
        self._pool = None

    @property
    def total(self) -> int:
        return len(self._jobs)

    def _tick(self, _: Any = None) -> None:
        with self._lock:  # reported in order, so a bar never steps back
            self.done += 1
            if self.on_done is not None:
                self.on_done(self.done, self.total)

    def watch(self, on_done: Callable[[int, int], None]) -> None:
        """Report the figures done so far to ``on_done(done, total)``, then each one as it
        is finished."""
        with self._lock:
            self.on_done = on_done
            on_done(self.done, self.total)

    def submit(self, jobs: Sequence[FigureJob]) -> None:
        """Start drawing ``jobs`` (with one worker they wait for :meth:`finish`)."""
        self._jobs.extend(jobs)
        if self.workers == 1 or not jobs:
            return
        if self._pool is None:
            from concurrent.futures import ProcessPoolExecutor

            from trialstats._pool import is_fork, worker_context

            # fork: the workers start with matplotlib imported; with fork every worker is
            # started at the first submit, so threads started later here are not copied. But
            # never fork while another thread runs (after analyze --scheduler dask, a dask
            # client's loop and offload threads live on): a lock one of them holds would stay
            # held in the child, which could hang drawing; worker_context gives a forkserver
            ctx = worker_context()
            forked = is_fork(ctx)
            if forked:
                warm_up()
            self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx,
                                             initializer=_die_with_parent,
                                             initargs=(os.getpid() if forked else None,))
        from trialstats._pool import long_lived_heap

        # the workers are forked at the first submit: what exists then stays out of their
        # garbage collections (unless the caller froze a heap of its own, analyze does)
        with long_lived_heap() if not self._futures else nullcontext(lambda: None) as settle:
            settle()
            for job in jobs:
                try:
                    future = self._pool.submit(_draw, job)
                except BrokenProcessPool as exc:
                    raise _broken(exc) from None
                future.add_done_callback(self._tick)
                self._futures.append(future)

    def planned(self) -> list[dict[str, Any]]:
        """The records of the submitted figures in report order, before they are drawn
        (``width`` None)."""
        return [j.record(None) for j in sorted(self._jobs, key=lambda j: j.order)]

    def finish(self) -> list[dict[str, Any]]:
        """Wait for every figure and write its files; their records in report order."""
        self.folder.mkdir(parents=True, exist_ok=True)
        drawn = []
        for i, job in enumerate(self._jobs):
            if i < len(self._futures):
                try:
                    drawn.append(self._futures[i].result())
                except BrokenProcessPool as exc:
                    raise _broken(exc) from None
            else:
                drawn.append(job.draw())
                self._tick()
        records = []
        for job, fig in sorted(zip(self._jobs, drawn, strict=True), key=lambda p: p[0].order):
            F.write_figure(fig.files, self.folder, job.stem)
            records.append(job.record(fig.width))
        return records


def make_figures(analysis: Any, protocol: Any, samples: Any, folder: Path,
                 lmm: Any = None, workers: int = 1) -> list[dict[str, Any]]:
    """Write the figures into ``folder``; one record per figure, in report order.

    ``workers`` processes draw them (the files are the same for any number)."""
    with FigureDrawer(folder, workers) as drawer:
        drawer.submit(figure_jobs(analysis, protocol, samples, lmm))
        return drawer.finish()
