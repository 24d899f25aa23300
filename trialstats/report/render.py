"""Typeset the report: the bundled Typst template, the report data as JSON, the ``typst`` package.

The template (``report.typ``) reads every number and text from ``sys.inputs.data`` and only lays
it out; figures are read relative to ``root`` (the output folder). Only the fonts embedded in
Typst are used, and the document has no date, so the same data give byte-identical PDFs on any
machine.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

TEMPLATE = Path(__file__).with_name("report.typ")


def _compile(data: dict[str, Any], root: Path, fmt: str, ppi: float | None = None) -> Any:
    import typst

    payload = json.dumps(data, ensure_ascii=False, allow_nan=False)
    kwargs: dict[str, Any] = {"format": fmt}
    if ppi is not None:
        kwargs["ppi"] = ppi
    compiler = typst.Compiler(TEMPLATE.read_bytes(), root=str(root), ignore_system_fonts=True,
                              sys_inputs={"data": payload})
    return compiler.compile(**kwargs)


def render_pdf(data: dict[str, Any], root: str | Path) -> bytes:
    """The report as PDF bytes; ``root`` is the folder the figure paths are relative to."""
    return _compile(data, Path(root), "pdf")


def render_pngs(data: dict[str, Any], root: str | Path, ppi: float = 100.0) -> list[bytes]:
    """Every page as a PNG (for looking at the layout); one bytes object per page."""
    pages = _compile(data, Path(root), "png", ppi)
    return pages if isinstance(pages, list) else [pages]
