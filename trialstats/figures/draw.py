"""The figure builders, with matplotlib's object API (no pyplot, no global state).

Each builder takes plain DataFrames or arrays and returns a :class:`matplotlib.figure.Figure`
sized for an A4 page (6.3 in wide, 9 pt text), so it is legible when printed at 100 %.
:func:`save_figure` writes it as PDF (vector) and PNG with fixed metadata, so the same figure
gives byte-identical files.

>>> import pandas as pd
>>> cells = pd.DataFrame({"method": ["A", "B", "A", "B"], "delay": [1, 1, 2, 2],
...                       "mean": [1.0, 2.0, 1.5, 3.0], "ci_low": [0.8, 1.7, 1.2, 2.6],
...                       "ci_high": [1.2, 2.3, 1.8, 3.4]})
>>> pairs = pd.DataFrame({"at": [2], "a": ["A"], "b": ["B"], "p_adj": [0.003]})
>>> fig = comparison_figure(cells, pairs=pairs, method="method", delay="delay",
...                         method_levels=["A", "B"], delay_levels=[1, 2], ylabel="y")
>>> len(fig.axes)
1
"""

from __future__ import annotations

import io
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from trialstats._atomic import atomic_write_bytes

if TYPE_CHECKING:
    from trialstats.route import Route
from trialstats.protocol import all_numeric, level_text

#: one text size for every figure: 9 pt at 100 % print size
STYLE: dict[Any, Any] = {
    "font.size": 9.0,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9.0,
    "xtick.labelsize": 8.5,
    "ytick.labelsize": 8.5,
    "legend.fontsize": 8.5,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "pdf.fonttype": 42,  # TrueType text: searchable and copyable in the PDF
    "svg.hashsalt": "trialstats",
    "path.simplify": True,
}
WIDTH_IN = 6.3
#: the route map is drawn smaller: it is a map, not a chart to read values off
ROUTE_WIDTH_IN = 4.2
#: the first three are the study's DC, PTGC, ePTGC; more levels continue with tab10
PALETTE = ("#555555", "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2",
           "#bcbd22", "#17becf", "#ff7f0e")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "h", "<")
PNG_DPI = 200


def color_of(i: int) -> str:
    return PALETTE[i % len(PALETTE)]


def stars(p: float) -> str:
    """Significance stars: ``*`` p < .05, ``**`` p < .01, ``***`` p < .001 (else empty).

    >>> stars(0.0004), stars(0.03), stars(0.2)
    ('***', '*', '')
    """
    if not np.isfinite(p):
        return ""
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else ""


def new_figure(height_in: float, width_in: float = WIDTH_IN) -> Figure:
    """A Figure in the figures' style with its own Agg canvas: it never opens a window and
    never touches the user's backend (no ``matplotlib.use``, no pyplot), so it is safe in
    worker processes, on servers and inside a user's Jupyter session alike."""
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


#: the font's layout tables (OpenType substitution, positioning, glyph classes, math layout,
#: the legacy kerning table): matplotlib shapes the text itself from the installed font and a
#: PDF places every glyph, so no viewer reads them, yet decoding them was three quarters of
#: the font subsetting of each PDF (DejaVu Sans' kerning and ligature lookups)
UNUSED_IN_PDF = ("GSUB", "GPOS", "GDEF", "MATH", "kern")
_SUBSET_LOCK = threading.Lock()


@contextmanager
def _lean_font_subsets() -> Iterator[None]:
    """While a PDF is written, the fonts matplotlib's PDF backend hands to fontTools' subsetter
    (``fontTools.subset.load_font``) come without :data:`UNUSED_IN_PDF`: the same glyphs and
    metrics, a smaller font program, 18 instead of 75 ms. matplotlib offers no option for it,
    so ``load_font`` is swapped for the time of the save (under a lock)."""
    from fontTools import subset

    with _SUBSET_LOCK:
        original = subset.load_font

        def load_font(*args: Any, **kwargs: Any) -> Any:
            font = original(*args, **kwargs)
            for tag in UNUSED_IN_PDF:
                if tag in font:
                    del font[tag]  # before the subsetter reads them (it would decode them)
            return font

        subset.load_font = load_font
        try:
            yield
        finally:
            subset.load_font = original


def figure_bytes(fig: Figure) -> dict[str, bytes]:
    """``fig`` encoded as PDF and PNG: ``{"pdf": ..., "png": ...}``, with fixed metadata (PDF
    without creation date), so the same figure gives the same bytes.

    matplotlib draws the figure once, into the PDF; the PNG is that PDF rasterized at
    :data:`PNG_DPI` (:func:`pdf_to_png`), so both files show exactly the same drawing and the
    figure is not drawn a second time (the second pass, Agg, cost 40 % of every figure).
    """
    with matplotlib.rc_context(STYLE):
        buf = io.BytesIO()
        with _lean_font_subsets():
            fig.savefig(buf, format="pdf", metadata={"CreationDate": None})
    pdf = buf.getvalue()
    return {"pdf": pdf, "png": pdf_to_png(pdf, PNG_DPI)}


#: a page of exactly the figure's size holding nothing but the figure's PDF
_PNG_PAGE = """#set page(width: {w}pt, height: {h}pt, margin: 0pt, fill: white)
#place(top + left, image("figure.pdf", width: 100%, height: 100%))
"""


def pdf_to_png(pdf: bytes, dpi: float = PNG_DPI) -> bytes:
    """The first page of a one-page PDF (a figure's) as PNG at ``dpi``, by Typst (a core
    dependency: it typesets the report, whose figures are these PDFs).

    Typst renders a PDF in a fifth of the time matplotlib's Agg takes to draw the figure
    again, and deterministically (same PDF, same PNG bytes). The page size is the PDF's
    MediaBox. Only Typst's PNG export is used here: it is safe in a process forked from one
    that has used Typst (its PDF export is not: it waits for threads a fork does not copy)."""
    import tempfile

    import typst

    from trialstats._scratch import scratch

    w, h = _media_box(pdf)
    # Typst reads the PDF from a file: a folder in the scratch space ($TMPDIR); the machine
    # failing it (full, unwritable) is a one-line usage error, not a traceback (Typst's own
    # errors are no OSError, and stay what they are)
    with scratch("the temporary folder of a figure's PNG") as folder, \
            tempfile.TemporaryDirectory(prefix="trialstats-png-", dir=folder) as tmp:
        (Path(tmp) / "figure.pdf").write_bytes(pdf)
        page = _PNG_PAGE.format(w=f"{w:g}", h=f"{h:g}").encode()
        png = typst.Compiler(page, root=tmp, ignore_system_fonts=True).compile(
            format="png", ppi=dpi)
    page_png = png[0] if isinstance(png, list) else png
    if not isinstance(page_png, bytes):
        raise RuntimeError("typst returned no PNG for a figure")
    return _with_dpi(page_png, dpi)


def _with_dpi(png: bytes, dpi: float) -> bytes:
    """``png`` with a ``pHYs`` chunk saying ``dpi`` (after the header): Typst writes none, and
    without it a word processor would show a 200 dpi figure at 72 or 96 dpi, 2-3 times too big.

    >>> import io
    >>> from PIL import Image
    >>> plain = io.BytesIO()
    >>> Image.new("RGB", (2, 1)).save(plain, "PNG")  # no pHYs chunk
    >>> [round(v) for v in Image.open(io.BytesIO(_with_dpi(plain.getvalue(), 200))).info["dpi"]]
    [200, 200]
    """
    import struct
    import zlib

    ihdr_end = 8 + 4 + 4 + 13 + 4  # signature, then the header chunk (13 bytes of data)
    if png[12:16] != b"IHDR":
        return png
    at = 8
    while at + 8 <= len(png):  # the chunks before the image data: is there one already?
        size, kind = struct.unpack(">I", png[at:at + 4])[0], png[at + 4:at + 8]
        if kind == b"pHYs":
            return png
        if kind in (b"IDAT", b"IEND"):
            break
        at += 12 + size
    per_metre = round(dpi / 0.0254)
    data = struct.pack(">IIB", per_metre, per_metre, 1)  # unit 1: the metre
    chunk = (struct.pack(">I", len(data)) + b"pHYs" + data
             + struct.pack(">I", zlib.crc32(b"pHYs" + data)))
    return png[:ihdr_end] + chunk + png[ihdr_end:]


def _media_box(pdf: bytes) -> tuple[float, float]:
    """Width and height (pt) of a PDF's first ``/MediaBox`` (matplotlib writes one page)."""
    import re

    m = re.search(rb"/MediaBox\s*\[\s*([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s*\]",
                  pdf)
    if m is None:
        raise ValueError("not a PDF with a /MediaBox")
    x0, y0, x1, y1 = (float(v) for v in m.groups())
    return x1 - x0, y1 - y0


def write_figure(files: dict[str, bytes], folder: str | Path, stem: str) -> list[Path]:
    """Write :func:`figure_bytes`'s files as ``folder/stem.EXT`` (each atomically)."""
    paths = []
    for ext, data in files.items():
        path = Path(folder) / f"{stem}.{ext}"
        atomic_write_bytes(path, data)
        paths.append(path)
    return paths


def save_figure(fig: Figure, folder: str | Path, stem: str) -> list[Path]:
    """Write ``fig`` as ``folder/stem.pdf`` and ``folder/stem.png`` (atomically, fixed metadata).

    PDF without creation date and PNG without software tag: same figure, same bytes.
    """
    return write_figure(figure_bytes(fig), folder, stem)


def _cell(cells: pd.DataFrame, method: str, delay: str, m: object, d: object) -> pd.Series | None:
    hit = cells[(cells[method] == m) & (cells[delay] == d)]
    return None if hit.empty else hit.iloc[0]


# -- Figs. 5-7: means with 95 % CIs per method at each delay, significant pairs starred -------
def comparison_figure(data: pd.DataFrame, *, pairs: pd.DataFrame, method: str, delay: str,
                      method_levels: Sequence[object], delay_levels: Sequence[object],
                      ylabel: str, log_y: bool = False, title: str | None = None,
                      delay_unit: str = "") -> Figure:
    """Means with 95 % CIs of every method at every delay, with significant pairs marked.

    ``data``: one row per cell with columns ``method``, ``delay`` (as named), ``mean``,
    ``ci_low``, ``ci_high``. ``pairs``: the significant pairs to mark, columns ``at`` (delay
    level), ``a``, ``b`` (method levels) and ``p_adj``; a bracket with stars joins them.
    """
    fig = new_figure(2.75)
    with matplotlib.rc_context(STYLE):
        ax = fig.add_subplot()
        k = len(method_levels)
        width = 0.8 / k
        offset = {m: (i - (k - 1) / 2) * width for i, m in enumerate(method_levels)}
        top_of_group: dict[object, float] = {}
        lo_all, hi_all = np.inf, -np.inf
        for i, m in enumerate(method_levels):
            xs, ys, lo, hi = [], [], [], []
            for j, d in enumerate(delay_levels):
                c = _cell(data, method, delay, m, d)
                if c is None or not np.isfinite(c["mean"]):
                    continue
                xs.append(j + offset[m])
                ys.append(float(c["mean"]))
                lo.append(float(c["ci_low"]))
                hi.append(float(c["ci_high"]))
                top_of_group[d] = max(top_of_group.get(d, -np.inf), float(c["ci_high"]))
            if not xs:
                continue
            ys_a, lo_a, hi_a = np.array(ys), np.array(lo), np.array(hi)
            lo_all, hi_all = min(lo_all, lo_a.min()), max(hi_all, hi_a.max())
            ax.errorbar(xs, ys_a, yerr=[ys_a - lo_a, hi_a - ys_a], fmt=MARKERS[i % len(MARKERS)],
                        color=color_of(i), capsize=3, markersize=5, linewidth=1.2,
                        label=level_text(m))
        if not np.isfinite(lo_all):
            lo_all, hi_all = 0.0, 1.0
        if log_y:
            ax.set_yscale("log")
            lo_all = max(lo_all, 1e-12)
            span = np.log10(max(hi_all, lo_all * 1.0001)) - np.log10(lo_all)
            step = max(span, 0.05) * 0.09

            def up(y: float, n: float) -> float:
                return y * 10 ** (step * n)
        else:
            step = max(hi_all - lo_all, 1e-12) * 0.09

            def up(y: float, n: float) -> float:
                return y + step * n
        top = hi_all
        for j, d in enumerate(delay_levels):
            sel = pairs[pairs["at"] == d] if len(pairs) else pairs
            base = top_of_group.get(d)
            if base is None:
                continue
            # short brackets first so the long one arches over them
            order = sorted(sel.itertuples(index=False),
                           key=lambda r: abs(offset.get(r.a, 0) - offset.get(r.b, 0)))
            for n, r in enumerate(order):
                if r.a not in offset or r.b not in offset:
                    continue
                x1, x2 = j + offset[r.a], j + offset[r.b]
                y = up(base, 0.6 + 1.25 * n)
                ax.plot([x1, x1, x2, x2], [up(y, -0.25), y, y, up(y, -0.25)], color="black",
                        linewidth=0.8)
                ax.text((x1 + x2) / 2, up(y, -0.1), stars(float(r.p_adj)), ha="center",
                        va="bottom", fontsize=9)
                top = max(top, up(y, 0.7))
        ax.set_ylim(top=up(top, 0.3))
        ax.set_xticks(range(len(delay_levels)),
                      [f"{level_text(d)}{delay_unit}" for d in delay_levels])
        ax.set_xlim(-0.6, len(delay_levels) - 0.4)
        ax.set_xlabel(delay)
        ax.set_ylabel(ylabel)
        if title:
            ax.set_title(title)
        fig.legend(*ax.get_legend_handles_labels(), title=None, ncols=k, frameon=False,
                   loc="outside upper center")
        ax.grid(axis="y", linewidth=0.4, alpha=0.5)
    return fig


# -- interaction plot with the zero-delay baseline ---------------------------------------------
@dataclass(frozen=True)
class BaselinePoint:
    """The baseline condition's mean and 95 % CI, drawn at its own delay level."""

    label: str
    delay: float
    mean: float
    ci_low: float
    ci_high: float


def interaction_figure(data: pd.DataFrame, *, method: str, delay: str,
                       method_levels: Sequence[object], delay_levels: Sequence[object],
                       ylabel: str, baseline: BaselinePoint | None = None,
                       log_y: bool = False, title: str | None = None) -> Figure:
    """Mean (95 % CI) against delay, one line per method, the baseline as a reference line.

    The x axis is numeric when every delay level is a number (so 0 ms sits where it belongs),
    else categorical. ``data`` has the columns of :func:`comparison_figure`.
    """
    fig = new_figure(2.55)
    numeric = all_numeric(delay_levels)
    pos = ({d: float(d) for d in delay_levels} if numeric  # type: ignore[arg-type]
           else {d: float(i) for i, d in enumerate(delay_levels)})
    spacing = (np.diff(sorted(pos.values())).min() if len(pos) > 1 else 1.0)
    jitter = spacing * 0.04
    with matplotlib.rc_context(STYLE):
        ax = fig.add_subplot()
        k = len(method_levels)
        for i, m in enumerate(method_levels):
            xs, ys, lo, hi = [], [], [], []
            for d in delay_levels:
                c = _cell(data, method, delay, m, d)
                if c is None or not np.isfinite(c["mean"]):
                    continue
                xs.append(pos[d] + (i - (k - 1) / 2) * jitter)
                ys.append(float(c["mean"]))
                lo.append(float(c["ci_low"]))
                hi.append(float(c["ci_high"]))
            if not xs:
                continue
            y = np.array(ys)
            ax.errorbar(xs, y, yerr=[y - np.array(lo), np.array(hi) - y], color=color_of(i),
                        marker=MARKERS[i % len(MARKERS)], markersize=4.5, capsize=2.5,
                        linewidth=1.3, label=level_text(m))
        if baseline is not None and np.isfinite(baseline.mean):
            bx = baseline.delay if numeric else -1.0
            ax.errorbar([bx], [baseline.mean],
                        yerr=[[baseline.mean - baseline.ci_low],
                              [baseline.ci_high - baseline.mean]],
                        color="black", marker="*", markersize=9, capsize=2.5, linestyle="none",
                        label=baseline.label)
            ax.axhline(baseline.mean, color="black", linewidth=0.8, linestyle=":")
            if not numeric:
                ticks = [-1.0, *pos.values()]
                labels = [level_text(baseline.delay), *map(level_text, delay_levels)]
                ax.set_xticks(ticks, labels)
        if numeric:
            ticks = sorted({*pos.values(), *([baseline.delay] if baseline else [])})
            ax.set_xticks(ticks, [level_text(t) for t in ticks])
        elif baseline is None:
            ax.set_xticks(list(pos.values()), [level_text(d) for d in delay_levels])
        if log_y:
            ax.set_yscale("log")
        ax.set_xlabel(delay)
        ax.set_ylabel(ylabel)
        if title:
            ax.set_title(title)
        fig.legend(*ax.get_legend_handles_labels(), frameon=False,
                   ncols=k + (baseline is not None), loc="outside upper center")
        ax.grid(linewidth=0.4, alpha=0.5)
        ax.margins(y=0.18)
    return fig


# -- Fig. 11: overall normalized score -----------------------------------------------------------
def overall_score_figure(data: pd.DataFrame, *, method: str, delay: str,
                         method_levels: Sequence[object], delay_levels: Sequence[object],
                         column: str = "P_overall", first_color: int = 1) -> Figure:
    """Grouped bars of the overall normalized score (in %) per method at each delay.

    ``data`` has one row per (method, delay) with the ``column`` (a fraction). Bars are
    labelled with their value; the colours continue the method palette from ``first_color``
    (the reference method, which has no score, keeps colour 0).
    """
    fig = new_figure(2.7)
    with matplotlib.rc_context(STYLE):
        ax = fig.add_subplot()
        k = max(len(method_levels), 1)
        width = 0.8 / k
        for i, m in enumerate(method_levels):
            xs, ys = [], []
            for j, d in enumerate(delay_levels):
                hit = data[(data[method] == m) & (data[delay] == d)]
                if hit.empty or not np.isfinite(hit[column].iloc[0]):
                    continue
                xs.append(j + (i - (k - 1) / 2) * width)
                ys.append(100.0 * float(hit[column].iloc[0]))
            bars = ax.bar(xs, ys, width=width * 0.92, color=color_of(i + first_color),
                          label=level_text(m))
            ax.bar_label(bars, labels=[f"{v:.0f}" for v in ys], padding=1.5, fontsize=8)
        ax.set_xticks(range(len(delay_levels)), [level_text(d) for d in delay_levels])
        ax.set_xlabel(delay)
        ax.set_ylabel("overall score P (%)")
        ax.axhline(0, color="black", linewidth=0.6)
        ax.margins(y=0.15)
        fig.legend(*ax.get_legend_handles_labels(), frameon=False, ncols=k,
                   loc="outside upper center")
        ax.grid(axis="y", linewidth=0.4, alpha=0.5)
    return fig


# -- Fig. 4: the route with sample trajectories --------------------------------------------------
#: colours of the route regions on the route map (wide bands under the paths)
REGION_COLORS = ("#e6a100", "#7b3fbf", "#1b9e77", "#d6336c")


def _offset_line(xy: np.ndarray, dist: float) -> np.ndarray:
    """The polyline shifted ``dist`` to its left (vertex normals from central differences)."""
    d = np.gradient(xy, axis=0)
    n = np.column_stack([-d[:, 1], d[:, 0]])
    n /= np.maximum(np.hypot(n[:, 0], n[:, 1]), 1e-12)[:, None]
    return xy + dist * n


def route_figure(route: Route, trajectories: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
                 *, colors: Sequence[str] | None = None,
                 regions: Sequence[tuple[str, np.ndarray]] = ()) -> Figure:
    """The route (road edges, centreline, start, curve radii) with driven paths on top.

    ``route`` is a :class:`trialstats.route.Route`; ``trajectories`` are ``(label, x, y)``;
    ``regions`` are ``(label, intervals)`` of arc length (rows ``[lo, hi]``, see
    :func:`trialstats.measures.regions.region_intervals`), drawn as wide translucent bands
    along the centreline, each in its own colour.
    """
    xy = np.asarray(route.xy)
    span = np.ptp(xy, axis=0)
    width = ROUTE_WIDTH_IN
    height = float(np.clip(width * span[1] / max(span[0], 1e-9), 2.5, ROUTE_WIDTH_IN))
    fig = new_figure(height, width)
    with matplotlib.rc_context(STYLE):
        ax = fig.add_subplot()
        half = route.width_m / 2
        for side in (-half, half):
            edge = _offset_line(xy, side)
            ax.plot(edge[:, 0], edge[:, 1], color="#999999", linewidth=0.8)
        ax.plot(xy[:, 0], xy[:, 1], color="#bbbbbb", linewidth=0.6, linestyle="--",
                label="centreline")
        for j, (label, intervals) in enumerate(regions):
            band = REGION_COLORS[j % len(REGION_COLORS)]
            for k, (lo, hi) in enumerate(np.asarray(intervals, dtype=float)):
                lo, hi = max(lo, 0.0), min(hi, route.length)
                if hi <= lo:
                    continue
                pts = route.point_at(np.linspace(lo, hi, max(2, int((hi - lo) / 0.5) + 1)))
                ax.plot(pts[:, 0], pts[:, 1], color=band, linewidth=7 - 1.5 * min(j, 3),
                        alpha=0.35, solid_capstyle="butt", label=label if k == 0 else None)
        for i, (label, x, y) in enumerate(trajectories):
            c = colors[i] if colors is not None else color_of(i)
            ax.plot(x, y, color=c, linewidth=1.0, label=label)
        start = xy[0]
        ax.plot([start[0]], [start[1]], marker=">", color="black", markersize=7, linestyle="none",
                label="start / finish")
        for n, curve in enumerate(route.curves, start=1):
            mid_s = (curve.start_s + curve.end_s) / 2
            pm = np.asarray(route.point_at(mid_s)).reshape(2)
            h = float(np.asarray(route.heading_at(mid_s)).reshape(-1)[0])
            left = np.array([-np.sin(h), np.cos(h)])
            # the label goes on the outside of the bend, away from its centre of curvature
            out = -left if curve.angle_deg > 0 else left
            # clear of the road edge by 3 % of the route's size, whatever its scale, and
            # anchored on the side facing the road so the text never runs back onto it
            tx, ty = pm + out * (route.width_m / 2 + 0.03 * float(span.max()))
            ha = "left" if out[0] > 0.35 else "right" if out[0] < -0.35 else "center"
            va = "bottom" if out[1] > 0.35 else "top" if out[1] < -0.35 else "center"
            ax.text(tx, ty, f"C{n}\nR {curve.radius:.0f} m", ha=ha, va=va,
                    fontsize=7.5, color="#333333", linespacing=1.1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.margins(0.04)
        ax.autoscale_view()
        # grow the limits until the curve labels' boxes fit (two passes: the scale changes)
        for _ in range(2):
            fig.draw_without_rendering()
            inv = ax.transData.inverted()
            for text in ax.texts:
                box = inv.transform(text.get_window_extent().expanded(1.1, 1.2))
                ax.update_datalim(box)
            ax.autoscale_view()
        handles, labels = ax.get_legend_handles_labels()
        # region labels name their columns and run long: two columns of them
        fig.legend(handles, labels, frameon=False, loc="outside lower center",
                   fontsize=7 if regions else 8, ncols=2 if regions else min(len(labels), 3))
    return fig


# -- Fig. 8: steering traces with curve entries and exits ----------------------------------------
def steering_figure(route: Route, traces: Sequence[tuple[str, np.ndarray, np.ndarray]],
                    *, title: str | None = None, colors: Sequence[str] | None = None) -> Figure:
    """Steering angle against distance along the route, one panel per trace.

    ``traces`` are ``(label, s, steer)``: ``s`` the projected arc length (m), ``steer`` in
    degrees. Green lines mark curve entries, blue lines curve exits (as in the study's Fig. 8).
    """
    n = max(len(traces), 1)
    fig = new_figure(0.8 + 1.05 * n)
    with matplotlib.rc_context(STYLE):
        axes = fig.subplots(n, 1, sharex=True, sharey=True, squeeze=False)[:, 0]
        for i, (ax, (label, s, steer)) in enumerate(zip(axes, traces, strict=False)):
            for curve in route.curves:
                ax.axvline(curve.start_s, color="#2ca02c", linewidth=0.9)
                ax.axvline(curve.end_s, color="#1f4fd8", linewidth=0.9, linestyle="--")
            c = colors[i] if colors is not None else color_of(i)
            ax.plot(s, steer, color=c, linewidth=0.8)
            ax.axhline(0, color="black", linewidth=0.4)
            ax.set_ylabel("steer (deg)")
            ax.set_title(label, loc="left", fontsize=9)
        axes[-1].set_xlabel("distance along the route s (m)")
        axes[0].set_xlim(0, route.length)
        if title:
            fig.suptitle(title, fontsize=9.5)
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], color="#2ca02c", linewidth=0.9, label="curve entry"),
                   Line2D([], [], color="#1f4fd8", linewidth=0.9, linestyle="--",
                          label="curve exit")]
        fig.legend(handles=handles, frameon=False, loc="outside lower center", ncols=2)
    return fig
