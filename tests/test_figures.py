"""The figures draw what they are given, mark what is significant, and save byte-identically."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from trialstats import figures as F
from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route

METHODS = ["DC", "PTGC", "ePTGC"]
DELAYS = [200, 400, 600]


@pytest.fixture(scope="module")
def route() -> Route:
    return Route.from_protocol(load_protocol(bundled_protocol_path()))


def _cells() -> pd.DataFrame:
    rows = []
    for i, m in enumerate(METHODS):
        for j, d in enumerate(DELAYS):
            mean = 10.0 + 3 * j - 2 * i
            rows.append({"method": m, "delay_ms": d, "mean": mean, "ci_low": mean - 1.0 - i / 10,
                         "ci_high": mean + 1.5})
    return pd.DataFrame(rows)


def _bracket_lines(ax) -> list:
    # a bracket is one 4-vertex black line; error bars and markers are other artists
    return [ln for ln in ax.lines if len(ln.get_xdata()) == 4]


@pytest.mark.parametrize("log_y", [False, True])
def test_comparison_draws_means_cis_and_one_bracket_per_pair(log_y: bool) -> None:
    cells = _cells()
    pairs = pd.DataFrame({"at": [200, 600, 600], "a": ["DC", "DC", "PTGC"],
                          "b": ["ePTGC", "PTGC", "ePTGC"], "p_adj": [0.0005, 0.02, 0.004]})
    fig = F.comparison_figure(cells, pairs=pairs, method="method", delay="delay_ms",
                              method_levels=METHODS, delay_levels=DELAYS, ylabel="y",
                              log_y=log_y)
    ax = fig.axes[0]
    brackets = _bracket_lines(ax)
    assert len(brackets) == 3
    labels = sorted(t.get_text() for t in ax.texts)
    assert labels == ["*", "**", "***"]
    # every bracket lies above the CIs of its delay group
    top = cells.groupby("delay_ms")["ci_high"].max()
    for ln, at in zip(sorted(brackets, key=lambda b: b.get_xdata()[0]), [200, 600, 600],
                      strict=True):
        assert min(ln.get_ydata()) > top[at]
    # the plotted means are the cells' means, method by method
    drawn = {}
    for coll in ax.containers:
        line = coll.lines[0]
        drawn[coll.get_label()] = np.asarray(line.get_ydata(), float)
    for m in METHODS:
        expected = cells[cells.method == m].sort_values("delay_ms")["mean"].to_numpy()
        np.testing.assert_allclose(drawn[m], expected)
    assert ax.get_yscale() == ("log" if log_y else "linear")


def test_comparison_without_pairs_has_no_brackets() -> None:
    empty = pd.DataFrame(columns=["at", "a", "b", "p_adj"])
    fig = F.comparison_figure(_cells(), pairs=empty, method="method", delay="delay_ms",
                              method_levels=METHODS, delay_levels=DELAYS, ylabel="y")
    assert _bracket_lines(fig.axes[0]) == [] and len(fig.axes[0].texts) == 0


def test_stars_thresholds() -> None:
    assert [F.stars(p) for p in (0.0009, 0.001, 0.0099, 0.01, 0.049, 0.05, np.nan)] == \
        ["***", "**", "**", "*", "*", "", ""]


def test_interaction_puts_baseline_at_its_delay() -> None:
    base = F.BaselinePoint("DC at 0 ms", 0, 7.0, 6.0, 8.0)
    fig = F.interaction_figure(_cells(), method="method", delay="delay_ms",
                               method_levels=METHODS, delay_levels=DELAYS, ylabel="y",
                               baseline=base)
    ax = fig.axes[0]
    xs = {c.get_label(): np.asarray(c.lines[0].get_xdata(), float) for c in ax.containers}
    assert xs["DC at 0 ms"].tolist() == [0.0]
    # the method lines sit at their delays (a small dodge, well below the level spacing)
    for m in METHODS:
        assert np.all(np.abs(xs[m] - np.array(DELAYS)) < 20)
    assert any(ln.get_linestyle() == ":" and ln.get_ydata()[0] == 7.0 for ln in ax.lines)


def test_overall_score_bars_are_percentages() -> None:
    scores = pd.DataFrame({"method": ["PTGC", "PTGC", "ePTGC", "ePTGC"],
                           "delay_ms": [200, 400, 200, 400], "P_overall": [0.0, 0.3, 0.1, 0.6]})
    fig = F.overall_score_figure(scores, method="method", delay="delay_ms",
                                 method_levels=["PTGC", "ePTGC"], delay_levels=[200, 400])
    heights = sorted(round(p.get_height(), 9) for p in fig.axes[0].patches)
    assert heights == [0.0, 10.0, 30.0, 60.0]


def test_route_edges_are_half_a_width_from_the_centreline(route: Route) -> None:
    fig = F.route_figure(route, [("path", route.xy[:, 0], route.xy[:, 1])])
    ax = fig.axes[0]
    edges = ax.lines[:2]
    for edge in edges:
        _, e = route.project_path(edge.get_xdata()[::25], edge.get_ydata()[::25])
        np.testing.assert_allclose(np.abs(e), route.width_m / 2, atol=0.05)
    assert sum("R " in t.get_text() for t in ax.texts) == len(route.curves) == 6


def test_steering_marks_every_curve_entry_and_exit(route: Route) -> None:
    s = np.linspace(0, route.length, 500)
    fig = F.steering_figure(route, [(m, s, np.sin(s / 30)) for m in METHODS])
    assert len(fig.axes) == 3
    for ax in fig.axes:
        verticals = sorted(ln.get_xdata()[0] for ln in ax.lines
                           if len(ln.get_xdata()) == 2 and ln.get_xdata()[0] == ln.get_xdata()[1])
        expected = sorted([c.start_s for c in route.curves] + [c.end_s for c in route.curves])
        np.testing.assert_allclose(verticals, expected)


def test_save_figure_is_byte_identical(tmp_path) -> None:
    outs = []
    for run in ("a", "b"):
        fig = F.comparison_figure(_cells(), pairs=pd.DataFrame(columns=["at", "a", "b", "p_adj"]),
                                  method="method", delay="delay_ms", method_levels=METHODS,
                                  delay_levels=DELAYS, ylabel="y")
        paths = F.save_figure(fig, tmp_path / run, "cmp")
        outs.append([p.read_bytes() for p in paths])
    assert [p.suffix for p in paths] == [".pdf", ".png"]
    assert outs[0] == outs[1]
    assert outs[0][0].startswith(b"%PDF") and outs[0][1].startswith(b"\x89PNG")
    assert b"CreationDate" not in outs[0][0]


def _comparison() -> object:
    return F.comparison_figure(_cells(), pairs=pd.DataFrame({"at": [200], "a": ["DC"],
                                                             "b": ["PTGC"], "p_adj": [0.01]}),
                               method="method", delay="delay_ms", method_levels=METHODS,
                               delay_levels=DELAYS, ylabel="D2C (m²)")


def test_the_png_is_the_figure_as_matplotlib_draws_it() -> None:
    """The PNG (the figure's PDF rasterized by Typst) has the figure's size at PNG_DPI, says
    that resolution, and shows what matplotlib's own raster backend (Agg, the oracle) draws
    of the same figure: the same pixels to within anti-aliasing, the same inked area."""
    import io

    from PIL import Image

    fig = _comparison()
    encoded = Image.open(io.BytesIO(F.figure_bytes(fig)["png"]))
    # it says its resolution, so a word processor shows it at the figure's size
    assert [round(v) for v in encoded.info["dpi"]] == [F.PNG_DPI, F.PNG_DPI]
    png = encoded.convert("L")
    buf = io.BytesIO()
    fig.set_layout_engine("none")  # Agg keeps the positions the PDF's layout gave
    fig.savefig(buf, format="png", dpi=F.PNG_DPI)
    agg = Image.open(buf).convert("L")
    assert png.size == agg.size == (round(F.WIDTH_IN * F.PNG_DPI), round(2.75 * F.PNG_DPI))
    a = np.asarray(png, dtype=float) / 255
    b = np.asarray(agg, dtype=float) / 255
    ink_a, ink_b = (a < 0.5).mean(), (b < 0.5).mean()
    assert 0.01 < ink_b and abs(ink_a - ink_b) < 0.1 * ink_b
    assert np.abs(a - b).mean() < 0.012  # 0.006 here; 0.018 with Agg's shifted by 3 px
    # the difference blurred over 9 px is small everywhere: nothing is missing or moved (the
    # text differs most, hinted by Agg and not by Typst: 0.23; one star more in a bracket's
    # label gives 0.38, the y label's text changed 0.53)
    k = 9
    kernel = np.ones(k) / k
    blur = np.abs(np.apply_along_axis(np.convolve, 0, np.apply_along_axis(
        np.convolve, 1, a - b, kernel, "same"), kernel, "same"))
    assert blur.max() < 0.3


def test_the_png_is_drawn_in_a_process_forked_after_typst_ran_here(tmp_path) -> None:
    """Figure workers are forked from a process that may have typeset a report with Typst
    before (a second analyze in one session); Typst's PDF export would hang in such a child
    (it waits on threads a fork does not copy), its PNG export, which the figures use, not."""
    import subprocess
    import sys

    code = (
        "import multiprocessing as mp\n"
        "from trialstats import figures as F\n"
        "from trialstats.report.render import render_pdf\n"
        "fig = F.new_figure(1.0)\n"
        "fig.add_subplot().plot([0, 1])\n"
        "pdf = F.figure_bytes(fig)['pdf']\n"
        f"open({str(tmp_path / 'f.pdf')!r}, 'wb').write(pdf)\n"
        "import typst\n"
        "typst.compile(b'= Report', format='pdf')\n"  # this process has run Typst's PDF export
        "with mp.get_context('fork').Pool(2) as pool:\n"
        "    pngs = pool.map(F.draw.pdf_to_png, [pdf, pdf, pdf])\n"
        "print(len(set(pngs)), pngs[0][:4] == b'\\x89PNG')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["1", "True"]


def _jobs(route: Route) -> list:
    """Three figure jobs of the report, submitted out of report order below."""
    from trialstats.figures.report import FigureJob

    cells = _cells()
    kw = {"method": "method", "delay": "delay_ms", "method_levels": METHODS,
          "delay_levels": DELAYS, "ylabel": "y"}
    return [
        FigureJob("b_interaction", "interaction", "b", "interaction_figure", (cells,), kw,
                  "M", (2, 0, 1)),
        FigureJob("route", "route", "r", "route_figure", (route, []), {}, order=(0,)),
        FigureJob("a_comparison", "comparison", "a", "comparison_figure", (cells,),
                  {**kw, "pairs": pd.DataFrame({"at": [200], "a": ["DC"], "b": ["PTGC"],
                                                "p_adj": [0.01]})}, "M", (2, 0, 0)),
    ]


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_drawer_writes_the_same_files_in_report_order_for_any_workers(route, tmp_path,
                                                                       workers) -> None:
    from trialstats.figures.report import FigureDrawer

    seen: list[tuple[int, int]] = []
    jobs = _jobs(route)
    with FigureDrawer(tmp_path / "w", workers, on_done=lambda d, t: seen.append((d, t))) as dr:
        dr.submit(jobs[:1])
        dr.submit(jobs[1:])
        assert [r["stem"] for r in dr.planned()] == ["route", "a_comparison", "b_interaction"]
        records = dr.finish()
    assert [r["stem"] for r in records] == ["route", "a_comparison", "b_interaction"]
    assert records[0]["width"] == f"{100 * F.ROUTE_WIDTH_IN / F.WIDTH_IN:.0f}%"
    # every figure reported once, the count ending at the total
    assert sorted(d for d, _ in seen) == [1, 2, 3] and max(seen) == (3, 3)
    # each figure's files are those of the same figure saved alone in this process
    for job in jobs:
        alone = F.save_figure(getattr(F, job.builder)(*job.args, **job.kwargs),
                              tmp_path / "alone", job.stem)
        for path in alone:
            assert (tmp_path / "w" / path.name).read_bytes() == path.read_bytes(), path.name


def test_a_failing_figure_stops_the_drawer_and_raises_in_order(route, tmp_path) -> None:
    from trialstats.figures.report import FigureDrawer, FigureJob

    bad = FigureJob("bad", "route", "x", "route_figure", ("not a route",), order=(1,))
    with pytest.raises(AttributeError), FigureDrawer(tmp_path / "w", 2) as dr:
        dr.submit([*_jobs(route)[1:2], bad])
        dr.finish()
    assert not (tmp_path / "w" / "bad.pdf").exists()


def _embedded_fonts(pdf: bytes) -> list:
    import io
    import re
    import zlib

    from fontTools.ttLib import TTFont

    fonts = []
    for m in re.finditer(rb"/Length1 \d+.*?stream\r?\n", pdf, re.S):
        end = pdf.index(b"endstream", m.end())
        fonts.append(TTFont(io.BytesIO(zlib.decompress(pdf[m.end():end]))))
    return fonts


def test_pdf_fonts_are_embedded_without_layout_tables_and_keep_their_glyphs(
        monkeypatch) -> None:
    """The embedded TrueType subsets have no GSUB/GPOS/GDEF (no PDF viewer reads them) and,
    against matplotlib's own subsetting, every glyph and character the text uses with the
    same widths (only the glyphs those tables pulled in, never drawn, are gone); the figure
    keeps its layout engine."""
    import contextlib

    from trialstats.figures import draw

    def figure():
        fig = F.new_figure(2.0)
        ax = fig.add_subplot()
        ax.plot([0, 1], [0, 1])
        ax.set_xlabel("Kerning AVAWAY fi (m²)")
        return fig

    fig = figure()
    engine = fig.get_layout_engine()
    lean = _embedded_fonts(F.figure_bytes(fig)["pdf"])
    assert fig.get_layout_engine() is engine
    monkeypatch.setattr(draw, "_lean_font_subsets", contextlib.nullcontext)
    full = _embedded_fonts(F.figure_bytes(figure())["pdf"])
    assert lean and len(lean) == len(full)
    assert all("GPOS" in f for f in full)  # matplotlib's own subsets keep them
    for a, b in zip(lean, full, strict=True):
        assert not {"GSUB", "GPOS", "GDEF", "MATH"} & set(a.keys())
        assert set(a.getGlyphOrder()) <= set(b.getGlyphOrder())
        cmap_a, cmap_b = a.getBestCmap(), b.getBestCmap()
        used = {ord(c) for c in "Kerning AVWY(m²)0123456789."} & set(cmap_b)
        assert {c: cmap_a.get(c) for c in used} == {c: cmap_b[c] for c in used}
        assert all(a["hmtx"][cmap_a[c]] == b["hmtx"][cmap_b[c]] for c in used)
    drawn = {chr(c) for f in lean for c in f.getBestCmap()}
    assert set("KerningAVWY(m²)") <= drawn
