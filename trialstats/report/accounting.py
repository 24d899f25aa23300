"""What the report needs from the trial table besides the statistics: the data accounting
(:func:`accounting`: files, valid, excluded by reason, valid trials per cell) and the sample
trials of the route and steering figures (:func:`sample_trials`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trialstats.options import EXCLUSION_REASONS
from trialstats.protocol import Protocol, all_numeric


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
    by_reason: dict[str, int] = {r: found.get(r, 0) for r in EXCLUSION_REASONS
                                 if r != "missing" or r in found}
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


def sample_trials(table: pd.DataFrame, protocol: Protocol, logs_dir: Path) -> Samples | None:
    """One participant's valid trials of every method at a large delay (Figs. 4 and 8), read
    from ``logs_dir`` (the folder the table's ``file`` paths are relative to).

    The delay is :func:`large_delay` (then the others, largest first, if no participant has a
    valid trial of every method there); the participant is the first, in sorted order, with a
    valid trial of every method at that delay; of several repetitions the first is taken. None
    when the protocol has no method and delay factors or no participant qualifies.
    """
    from trialstats.readers import read_trial_arrays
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
                # read as the metrics were: the protocol's [logs] says how (bags, tables)
                log = read_trial_arrays(Path(logs_dir) / rel, protocol=protocol)
                x, y = log["x"], log["y"]
                s, _ = route.project_path(x, y)
                keep = s <= route.length  # up to the finish
                trials.append(SampleTrial(str(m), rel, x[keep], y[keep], s[keep],
                                          log["steer"][keep]))
            return Samples(subject, d, trials, route)
    return None
