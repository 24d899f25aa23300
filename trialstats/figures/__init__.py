"""Every figure of trialstats, in one place.

- :mod:`trialstats.figures.draw`: the builders (comparison, interaction, overall score, route,
  steering), the style, :func:`figure_bytes` and :func:`save_figure` (PDF + PNG, fixed
  metadata: same bytes);
- :mod:`trialstats.figures.report`: which results go into which figure of the report
  (:func:`make_figures`, drawn by worker processes with :class:`FigureDrawer`);
- :mod:`trialstats.figures.power`: the power curves of ``trialstats power``.

Each builder returns a :class:`matplotlib.figure.Figure` with its own Agg canvas; nothing here
calls ``matplotlib.use`` or pyplot, so importing trialstats never changes a user's backend.
"""

from __future__ import annotations

from trialstats.figures.draw import (
    MARKERS,
    PALETTE,
    PNG_DPI,
    ROUTE_WIDTH_IN,
    STYLE,
    WIDTH_IN,
    BaselinePoint,
    color_of,
    comparison_figure,
    figure_bytes,
    interaction_figure,
    new_figure,
    overall_score_figure,
    route_figure,
    save_figure,
    stars,
    steering_figure,
    write_figure,
)
from trialstats.figures.power import power_figure
from trialstats.figures.report import UNITS, axis_label, make_figures

__all__ = ["MARKERS", "PALETTE", "PNG_DPI", "ROUTE_WIDTH_IN", "STYLE", "UNITS", "WIDTH_IN",
           "BaselinePoint", "axis_label", "color_of", "comparison_figure", "figure_bytes",
           "interaction_figure", "make_figures", "new_figure", "overall_score_figure",
           "power_figure", "route_figure", "save_figure", "stars", "steering_figure",
           "write_figure"]
