"""``analyze``: a logs folder (or a metrics table) in, every result and the PDF report out.

The stages are the library's: :func:`trialstats.table.metrics_table` (or a metrics CSV read by
:func:`read_metrics_csv`), :func:`trialstats.stats.run_analysis` on the valid trials, the figures
of :mod:`trialstats.figures` and the report of :mod:`trialstats.report`. The output folder is
built beside its destination and moved into place only when everything succeeded
(:func:`trialstats._atomic.atomic_dir`); the input and the output folder are checked first
(:mod:`trialstats.inputs`). The outputs and their columns: ``docs/report.md``.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trialstats._atomic import atomic_dir, atomic_write_text
from trialstats.errors import InputError
from trialstats.inputs import Source, check_out, resolve_input
from trialstats.logs import check_csv_text, excerpt, first_line
from trialstats.protocol import Protocol, all_numeric, load_protocol

#: reasons a trial can be excluded for, in the order the accounting lists them
#: (``missing``: a metrics CSV row without a value of some metric and without a ``valid`` column)
EXCLUSION_REASONS = ("offroad", "rollover", "slow", "unfinished", "implausible", "missing",
                     "error")


# -- a metrics table given as CSV -------------------------------------------------------------
def _line(path: Path, i: int) -> int:
    from trialstats.logs import csv_line

    return csv_line(path, i)  # the header is line 1; blank lines count, as in an editor


def read_metrics_csv(path: str | Path, protocol: Protocol) -> pd.DataFrame:
    """Read a metrics table (as ``trialstats metrics`` writes it, or a hand-made one).

    Required: the subject, repetition and factor columns and one column per metric of the
    protocol. Optional: ``file`` (else ``<name>:<line>``), ``valid`` and ``exclusion``; without
    ``valid`` the protocol's validity rules are applied where their columns exist, and a row
    lacking a metric value is excluded as ``missing``. Levels are matched to the protocol's
    (``"200"`` and ``200.0`` are the level ``200``); anything else is an
    :class:`~trialstats.errors.InputError` naming the line and the column.
    """
    from trialstats.logs import match_level

    path = Path(path)
    check_csv_text(path)  # binary junk: stop before parsing it
    try:
        raw = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(f"{path}: cannot read as CSV: {first_line(exc)}") from None
    design = protocol.design
    metrics = list(protocol.metrics)
    keys = [design.subject, *design.factor_names, design.repetition]
    missing = [c for c in [*keys, *metrics] if c not in raw.columns]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)} (expected the subject, "
                         f"repetition, factor and metric columns: {', '.join(keys + metrics)})")
    n = len(raw)
    if n == 0:
        raise InputError(f"{path}: no data rows")
    out: dict[str, Any] = {}
    if "file" in raw.columns:
        out["file"] = raw["file"].astype("str")
    else:
        from trialstats.logs import csv_lines

        out["file"] = pd.Series([f"{path.name}:{line}" for line in csv_lines(path, n)],
                                dtype="str")
    given_valid = _bool_column(raw["valid"], path, "valid") if "valid" in raw.columns else None
    # a row already marked invalid (e.g. an unreadable file, exclusion 'error') may lack keys
    may_lack = (~given_valid.fillna(False).to_numpy(bool) if given_valid is not None
                else np.zeros(n, dtype=bool))
    for key in keys:
        col = raw[key].str.strip()
        empty = (col == "").to_numpy()
        if (empty & ~may_lack).any():
            i = int(np.flatnonzero(empty & ~may_lack)[0])
            raise InputError(f"{path}: line {_line(path, i)}, column '{key}': empty value")
        if key in design.factor_names:
            allowed = design.allowed_levels(key)
            values: list[Any] = []
            for i, v in enumerate(col):
                if empty[i]:
                    values.append(None)
                    continue
                level = match_level(v, allowed)
                if level is None:
                    raise InputError(f"{path}: line {_line(path, i)}, column '{key}': "
                                     f"{excerpt(v)} is not a level (expected one of "
                                     f"{', '.join(map(str, allowed))})")
                values.append(level)
            present = [v for v in values if v is not None]
            dtype = ("Int64" if all(isinstance(v, int) for v in present) else
                     "Float64" if all_numeric(present) else "str")
            out[key] = pd.Series(values, dtype=dtype)
        elif key == design.repetition:
            nums = pd.to_numeric(col.where(~empty, None), errors="coerce")
            if (nums.notna() | empty).all() and (nums.dropna() == nums.dropna().round()).all():
                out[key] = nums.astype("Int64")
            else:
                out[key] = col.where(~empty, None).astype("str")
        else:
            out[key] = col.where(~empty, None).astype("str")
    optional_numeric = ["avg_speed_kmh", "max_offroad_s"]
    for name in [*metrics, *[c for c in optional_numeric if c in raw.columns]]:
        text = raw[name].str.strip()
        nums = pd.to_numeric(text.where(text != "", None), errors="coerce")
        bad = nums.isna() & (text != "") & ~text.str.lower().isin(["nan", "na"])
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise InputError(f"{path}: line {_line(path, i)}, column '{name}': "
                             f"{excerpt(text.iloc[i])} is not a number")
        out[name] = nums.astype(float)
    if "rollover" in raw.columns:
        out["rollover"] = _bool_column(raw["rollover"], path, "rollover", allow_empty=True)
    table = pd.DataFrame(out)
    if given_valid is not None:
        # a trial marked valid must have a finite value of every metric (the statistics
        # would take NaN for a missing cell and fail on inf)
        for name in metrics:
            bad = given_valid.fillna(False).to_numpy(bool) & ~np.isfinite(table[name])
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise InputError(f"{path}: line {_line(path, i)}, column '{name}': "
                                 f"{excerpt(raw[name].iloc[i])} in a valid trial, expected a "
                                 "finite number")
        table["valid"] = given_valid.astype(bool)
        excl = raw["exclusion"] if "exclusion" in raw.columns else pd.Series([""] * n)
        table["exclusion"] = excl.astype("str").to_numpy()
        msg = raw["message"] if "message" in raw.columns else pd.Series([""] * n)
        table["message"] = msg.astype("str").to_numpy()
    else:
        # an 'implausible' (or 'error') row keeps its reason: its samples are not in the table
        for col in ("exclusion", "message"):
            if col in raw.columns:
                table[col] = raw[col].astype("str").to_numpy()
        table = _derive_validity(table, protocol, metrics)
    return table


def _bool_column(col: pd.Series, path: Path, name: str, allow_empty: bool = False) -> pd.Series:
    truth = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
    values = []
    for i, v in enumerate(col.str.strip().str.lower()):
        if v == "" and allow_empty:
            values.append(pd.NA)
        elif v in truth:
            values.append(truth[v])
        else:
            raise InputError(f"{path}: line {_line(path, i)}, column '{name}': {excerpt(v)} "
                             "is not true/false")
    return pd.Series(values, dtype="boolean")


def _derive_validity(table: pd.DataFrame, protocol: Protocol, metrics: list[str]) -> pd.DataFrame:
    from trialstats.validity import apply_validity

    has_rules = any(c in table.columns for c in ("avg_speed_kmh", "max_offroad_s", "rollover"))
    if has_rules:
        table = apply_validity(table, protocol.validity)
    else:
        table["valid"] = True
        table["exclusion"] = ""
        table["message"] = ""
    infinite = np.isinf(table[metrics].to_numpy(float)).any(axis=1) & table["valid"]
    if infinite.any():
        from trialstats.plausibility import mark_implausible, non_finite_metric

        for i in np.flatnonzero(infinite.to_numpy()):
            row = table.loc[i, ["valid", "exclusion", "message"]].to_dict()
            mark_implausible(row, non_finite_metric(table.loc[i], metrics) or "")
            table.loc[i, ["valid", "exclusion", "message"]] = [row["valid"], row["exclusion"],
                                                               row["message"]]
    lacking = table[metrics].isna().any(axis=1) & table["valid"]
    if lacking.any():
        names = table.loc[lacking, metrics].isna()
        table.loc[lacking, "valid"] = False
        table.loc[lacking, "exclusion"] = "missing"
        table.loc[lacking, "message"] = [
            "no value of " + ", ".join(m for m in metrics if row[m]) for _, row in names.iterrows()
        ]
    return table


# -- the run ----------------------------------------------------------------------------------
@dataclass
class AnalyzeResult:
    """What :func:`analyze` wrote, and the objects it wrote it from."""

    out: Path
    table: pd.DataFrame
    analysis: Any
    summary: dict[str, Any]
    #: the data the report was typeset from (every number in report.pdf comes from here)
    report_data: dict[str, Any] = field(default_factory=dict)
    outputs: list[str] = field(default_factory=list)
    #: why the statistics could not run (the report then has the accounting only), or None
    error: str | None = None

    def describe(self) -> str:
        c = self.summary["counts"]
        return (f"{self.out}: {c['files']} files, {c['valid']} valid, {c['excluded']} excluded "
                f"({c['by_reason'].get('error', 0)} unreadable); wrote {len(self.outputs)} files "
                "incl. report.pdf")


def _say(show: bool, text: str) -> None:
    if show:
        sys.stderr.write(f"trialstats analyze: {text}\n")
        sys.stderr.flush()


def analyze(input_path: str | Path, protocol: str | Path | None = None,
            out: str | Path = "reports", jobs: int | None = None,
            show_progress: bool = False) -> AnalyzeResult:
    """Run the whole analysis of a logs folder or metrics CSV and write every output to ``out``.

    ``protocol`` defaults to ``INPUT/protocol.toml`` for a logs folder and is required for a
    CSV. Bad trial files do not stop the run: they are listed in the accounting with their
    messages. When the data cannot support the statistics (no valid trial, fewer than two
    subjects with every cell), metrics.csv, summary.json, the route figure and a report of the
    data accounting are still written and ``error`` of the result says why. Same inputs give
    byte-identical outputs.
    """
    from trialstats.report import build_report_data, make_figures, render_pdf
    from trialstats.report.outputs import build_summary, dumps, write_tables

    source = resolve_input(input_path, protocol)
    out = Path(out)
    check_out(out, source)
    proto = load_protocol(source.protocol_path)
    if source.kind == "logs":
        from trialstats.table import metrics_table

        _say(show_progress, f"reading the trial logs in {source.path}")
        table = metrics_table(source.path, proto, jobs=jobs, show_progress=show_progress)
        if table.empty:
            raise InputError(f"{source.path}: no trial logs found (.csv, .csv.gz or .parquet "
                             "with a sidecar .json)")
    else:
        table = read_metrics_csv(source.path, proto)
    counts = accounting(table, proto)
    _say(show_progress, f"{counts['files']} files, {counts['valid']} valid; statistics")
    analysis, error = _statistics(table, proto, counts)
    samples = sample_trials(table, proto, source) if source.kind == "logs" else None
    with atomic_dir(out) as work:
        _say(show_progress, "figures")
        figures = make_figures(analysis, proto, samples, work / "figures")
        outputs = write_tables(work, table, analysis)
        summary = build_summary(source, proto, table, analysis, counts, figures, error)
        atomic_write_text(work / "summary.json", dumps(summary))
        _say(show_progress, "report")
        data = build_report_data(proto, table, analysis, counts, figures, samples, summary,
                                 error=error)
        (work / "report.pdf").write_bytes(render_pdf(data, work))
        outputs = sorted([*outputs, "summary.json", "report.pdf",
                          *[f"figures/{p.name}" for p in sorted((work / "figures").iterdir())]])
    return AnalyzeResult(out, table, analysis, summary, data, outputs,
                         f"{source.path}: {error}" if error else None)


def protocol_analysis(valid: pd.DataFrame, protocol: Protocol) -> Any:
    """``run_analysis`` of valid trials with every setting the protocol makes (the analysis
    ``trialstats analyze`` runs): its factors and their levels, baseline, metrics, alpha, p
    adjustment, aggregate and homogeneity test. Returns the ``AnalysisResult``. A metric
    value that is not finite, and any other error in the data, is an InputError naming the
    file."""
    design, an = protocol.design, protocol.analysis
    reference = design.factor(an.method_factor).reference if an.method_factor else None
    _check_finite(valid, list(protocol.metrics))
    try:
        return _run(valid, protocol, reference)
    except InputError as exc:  # name the file of "data row N", not only its position
        raise InputError(_name_row(str(exc), valid)) from None


def _check_finite(valid: pd.DataFrame, metrics: list[str]) -> None:
    """The statistics take finite values only: a valid trial's NaN would silently become a
    missing cell and an inf one change every mean; refuse them naming the file."""
    for name in metrics:
        if name not in valid.columns:
            continue
        values = pd.to_numeric(valid[name], errors="coerce").to_numpy(float)
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            where = str(valid["file"].iloc[i]) if "file" in valid.columns else f"data row {i + 1}"
            raise InputError(f"{where}: {name} = {values[i]:g} in a valid trial, expected a "
                             "finite number")


def _name_row(message: str, table: pd.DataFrame) -> str:
    import re

    match = re.search(r"data row (\d+)", message)
    if match is None or "file" not in table.columns:
        return message
    i = int(match.group(1)) - 1
    if not 0 <= i < len(table):
        return message
    return message.replace(match.group(0), f"{match.group(0)} (file {table['file'].iloc[i]})")


def _run(valid: pd.DataFrame, protocol: Protocol, reference: Any) -> Any:
    from trialstats.stats import run_analysis

    design, an = protocol.design, protocol.analysis
    return run_analysis(
        # the protocol's Factors: its levels, so a level without valid trials shows up as
        # missing cells instead of silently leaving the design
        _ordered(valid, protocol), subject=design.subject, within=list(design.factors),
        metrics=dict(protocol.metrics), baseline=design.baseline, method=an.method_factor,
        delay=an.delay_factor, alpha=an.alpha, p_adjust=an.p_adjust, aggregate=an.aggregate,
        reference=reference, homogeneity=an.homogeneity,
    )


def _statistics(table: pd.DataFrame, protocol: Protocol,
                counts: Mapping[str, Any]) -> tuple[Any, str | None]:
    """``run_analysis`` on the valid trials, or None and why it cannot run (too few complete
    subjects and the like: data problems, which the report's accounting then explains)."""
    valid = table[table["valid"].astype(bool)].reset_index(drop=True)
    excluded = ", ".join(f"{r} {n}" for r, n in counts["by_reason"].items() if n)
    why = f"{counts['valid']} of {counts['files']} trials valid; excluded: {excluded or 'none'}"
    if valid.empty:
        return None, f"no valid trials to analyze ({why})"
    try:
        analysis = protocol_analysis(valid, protocol)
    except InputError as exc:
        return None, f"cannot run the analysis: {exc} ({why})"
    return analysis, None


# -- data accounting --------------------------------------------------------------------------
def design_cells(protocol: Protocol) -> list[dict[str, Any]]:
    """Every cell of the design in display order (factorial first, then the baseline)."""
    import itertools

    design = protocol.design
    names = design.factor_names
    cells = [dict(zip(names, combo, strict=True))
             for combo in itertools.product(*(f.levels for f in design.factors))]
    if design.baseline is not None and dict(design.baseline) not in cells:
        cells.append({n: design.baseline[n] for n in names})
    return cells


def _reasons(exclusion: object) -> list[str]:
    text = "" if exclusion is None or (isinstance(exclusion, float) and math.isnan(exclusion)) \
        else str(exclusion)
    return [r for r in text.split(";") if r]


def accounting(table: pd.DataFrame, protocol: Protocol) -> dict[str, Any]:
    """Counts of the data: files, valid, excluded by each rule, valid trials per cell.

    A trial excluded for several reasons counts once under each of them.

    >>> import pandas as pd
    >>> from trialstats.protocol import load_protocol, bundled_protocol_path
    >>> p = load_protocol(bundled_protocol_path())
    >>> t = pd.DataFrame({"file": ["a", "b", "c"], "participant": ["P1", "P1", None],
    ...                   "method": ["DC", "DC", None], "delay_ms": [0, 200, None],
    ...                   "valid": [True, False, False],
    ...                   "exclusion": ["", "offroad;slow", "error"], "message": ["", "x", "y"]})
    >>> c = accounting(t, p)
    >>> c["files"], c["valid"], c["by_reason"]
    (3, 1, {'offroad': 1, 'rollover': 0, 'slow': 1, 'unfinished': 0, 'implausible': 0,
     'error': 1})
    """
    design = protocol.design
    valid = table["valid"].astype(bool).to_numpy()
    found: dict[str, int] = {}
    excluded_files = []
    for row, ok in zip(table.itertuples(index=False), valid, strict=True):
        reasons = _reasons(getattr(row, "exclusion", ""))
        for r in reasons:
            found[r] = found.get(r, 0) + 1
        if not ok:
            excluded_files.append({"file": str(row.file), "exclusion": ";".join(reasons),
                                   "message": str(getattr(row, "message", "") or "")})
    cells = []
    names = design.factor_names
    for cell in design_cells(protocol):
        hit = np.ones(len(table), dtype=bool)
        for n in names:
            hit &= (table[n] == cell[n]).fillna(False).to_numpy(dtype=bool)
        cells.append({**cell, "files": int(hit.sum()), "valid": int((hit & valid).sum())})
    subjects = table[design.subject].dropna().astype(str).unique().tolist()
    # a factorial level without any valid trial drops out of the analysis: say so
    missing_levels = {f.name: [lv for lv in f.levels
                               if not ((table[f.name] == lv).fillna(False).to_numpy(bool)
                                       & valid).any()]
                      for f in design.factors}
    # every reason in the documented order ('missing', only a metrics CSV's, when it occurs),
    # then any reason the list does not know
    by_reason = {r: found.get(r, 0) for r in EXCLUSION_REASONS if r != "missing" or r in found}
    by_reason.update({r: n for r, n in found.items() if r not in by_reason})
    return {
        "missing_levels": {k: v for k, v in missing_levels.items() if v},
        "files": len(table),
        "valid": int(valid.sum()),
        "excluded": int((~valid).sum()),
        "by_reason": by_reason,
        "cells": cells,
        "subjects": sorted(subjects),
        "excluded_files": excluded_files,
    }


# -- sample trials for Figs. 4 and 8 ----------------------------------------------------------
@dataclass(frozen=True)
class SampleTrial:
    """One trial's path and steering, projected onto the route."""

    label: str
    file: str
    x: np.ndarray
    y: np.ndarray
    s: np.ndarray
    steer: np.ndarray


@dataclass(frozen=True)
class Samples:
    subject: str
    delay: Any
    trials: list[SampleTrial]
    route: Any


def _by_size(levels: Sequence[Any], reverse: bool = False) -> list[Any]:
    """Numeric levels sorted (largest first with ``reverse``); others in the protocol's order
    (reversed with ``reverse``)."""
    if all_numeric(levels):
        return sorted(levels, reverse=reverse)
    return list(reversed(levels)) if reverse else list(levels)


def large_delay(levels: Sequence[Any]) -> Any:
    """The "large delay" of Fig. 8: the level three quarters of the way up the sorted levels
    (800 ms of 200-1000 ms, the study's case)."""
    ordered = _by_size(levels)
    return ordered[round(0.75 * (len(ordered) - 1))]


def sample_trials(table: pd.DataFrame, protocol: Protocol, source: Source) -> Samples | None:
    """One participant's valid trials of every method at a large delay (Figs. 4 and 8).

    The delay is :func:`large_delay` (then the others, largest first, if no participant has a
    valid trial of every method there); the participant is the first, in sorted order, with a
    valid trial of every method at that delay; of several repetitions the first is taken. None
    when the protocol has no method and delay factors or no participant qualifies.
    """
    from trialstats.logs import read_log
    from trialstats.route import Route

    method, delay = protocol.analysis.method_factor, protocol.analysis.delay_factor
    if method is None or delay is None:
        return None
    design = protocol.design
    methods = list(design.factor(method).levels)
    levels = list(design.factor(delay).levels)
    first = large_delay(levels)
    order = [first, *_by_size([lv for lv in levels if lv != first], reverse=True)]
    ok = table[table["valid"].astype(bool)]
    for d in order:
        at = ok[ok[delay] == d]
        for subject in sorted(at[design.subject].astype(str).unique()):
            rows = at[at[design.subject].astype(str) == subject]
            picked = []
            for m in methods:
                mine = rows[rows[method] == m].sort_values([design.repetition, "file"])
                if mine.empty:
                    break
                picked.append((m, str(mine["file"].iloc[0])))
            if len(picked) != len(methods):
                continue
            route = Route.from_protocol(protocol)
            trials = []
            for m, rel in picked:
                log = read_log(source.path / rel)
                x, y = log["x"].to_numpy(float), log["y"].to_numpy(float)
                s, _ = route.project_path(x, y)
                keep = s <= route.length  # up to the finish
                trials.append(SampleTrial(str(m), rel, x[keep], y[keep], s[keep],
                                          log["steer"].to_numpy(float)[keep]))
            return Samples(subject, d, trials, route)
    return None


def _ordered(table: pd.DataFrame, protocol: Protocol) -> pd.DataFrame:
    """The factor columns as categoricals in the protocol's level order (the statistics keep
    a categorical's order), so tables and figures list levels as the protocol does."""
    out = table.copy()
    for f in protocol.design.factors:
        levels = list(protocol.design.allowed_levels(f.name))
        present = [v for v in levels if (out[f.name] == v).any()]
        out[f.name] = pd.Categorical(out[f.name].astype(object), categories=present)
    return out
