"""From a tidy table (one row per trial) to one value per subject x cell, listwise complete.

Repetitions of a subject in a cell are combined (mean, or median); a subject missing any cell
of the design is removed from that variable's analysis, and the result says who and why.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from trialstats.errors import EXCERPT_CHARS, InputError, UsageError
from trialstats.options import AGGREGATES, check_option


@dataclass(frozen=True)
class Aggregated:
    """One dependent variable, aggregated per subject x cell and restricted to complete subjects.

    ``Y`` has shape (n_subjects, k1, k2, ...) in the order of ``subjects`` and ``levels``;
    ``means`` is the same as a tidy frame (subject, factors, value, n_trials).
    ``cell_counts`` has every subject seen (kept or not) x every cell, with the number of rows
    that went into each value (0 where the cell is missing) and ``complete``.
    ``removed`` lists the removed subjects with the reason (columns subject, reason).
    """

    dv: str
    subject: str
    within: list[str]
    levels: dict[str, list[Any]]
    subjects: list[Any]
    Y: np.ndarray
    means: pd.DataFrame
    cell_counts: pd.DataFrame
    removed: pd.DataFrame

    @property
    def cells(self) -> list[tuple[Any, ...]]:
        """The cells in the order of ``Y``'s flattened factor axes (last factor fastest)."""
        return list(itertools.product(*(self.levels[f] for f in self.within)))


def check_columns(data: pd.DataFrame, columns: Sequence[str], what: str = "table") -> None:
    """Raise a UsageError naming the first missing column and the available ones."""
    for col in columns:
        if col not in data.columns:
            have = ", ".join(map(str, data.columns))
            if len(have) > EXCERPT_CHARS:  # a junk header: quote a short excerpt of it
                have = f"{have[:EXCERPT_CHARS]}... ({len(data.columns)} columns)"
            raise UsageError(f"{what}: no column '{col}' (columns: {have})")


def level_order(values: pd.Series) -> list[Any]:
    """The levels of a factor column: category order for a categorical, else sorted.

    Sorting (instead of order of appearance) makes every result independent of row order.

    >>> level_order(pd.Series([600, 200, 400, 200]))
    [200, 400, 600]
    """
    if isinstance(values.dtype, pd.CategoricalDtype):
        present = set(values.dropna().unique())
        return [c for c in values.cat.categories if c in present]
    uniq = [_plain(v) for v in pd.unique(values.dropna())]
    try:
        return sorted(uniq)
    except TypeError:  # mixed types: order by text, deterministic all the same
        return sorted(uniq, key=lambda v: (type(v).__name__, str(v)))


def _plain(v: Any) -> Any:
    """numpy scalars -> Python scalars, so levels print as 400 and not np.int64(400)."""
    return v.item() if isinstance(v, np.generic) else v


def describe_cell(within: Sequence[str], cell: Sequence[Any]) -> str:
    """``method=PTGC, delay_ms=400``."""
    return ", ".join(f"{f}={v}" for f, v in zip(within, cell, strict=True))


def numeric_column(data: pd.DataFrame, col: str, what: str = "table") -> pd.Series:
    """The column as float; a value that is present but not a finite number is an InputError.

    >>> numeric_column(pd.DataFrame({"y": [1.0, float("inf")]}), "y")
    Traceback (most recent call last):
    trialstats.errors.InputError: table: column 'y', data row 2: expected a finite number, got inf
    """
    raw = data[col]
    values = pd.to_numeric(raw, errors="coerce").astype(float)
    # an empty cell is a missing value; text, inf and -inf are not values one can average
    bad = (values.isna() & raw.notna()) | np.isinf(values)
    if bad.any():
        pos = int(np.flatnonzero(bad.to_numpy())[0])
        got = raw.iloc[pos]
        got = _plain(got) if isinstance(got, np.generic) else got
        raise InputError(f"{what}: column '{col}', data row {pos + 1}: expected a finite "
                         f"number, got {got!r}")
    return values


def _check_keys(data: pd.DataFrame, keys: Sequence[str], what: str) -> None:
    for col in keys:
        missing = data[col].isna().to_numpy()
        if missing.any():
            pos = int(np.flatnonzero(missing)[0])
            raise InputError(f"{what}: column '{col}', data row {pos + 1}: empty; every row "
                             f"needs a {col}")


def aggregate_cells(
    data: pd.DataFrame,
    *,
    dv: str,
    subject: str,
    within: Sequence[str],
    aggregate: str = "mean",
    levels: Mapping[str, Sequence[Any]] | None = None,
    what: str = "table",
) -> Aggregated:
    """Aggregate ``dv`` per subject x cell and keep the subjects that have every cell.

    Rows with an empty ``dv`` are not counted (a cell with none left is missing). ``levels``
    fixes the level order of some factors (default: :func:`level_order`). ``what`` names the
    table in error messages. Fewer than two complete subjects is an InputError.

    >>> df = pd.DataFrame({"s": [1, 1, 1, 2, 2, 3], "f": ["a", "a", "b", "a", "b", "a"],
    ...                    "y": [1.0, 3.0, 5.0, 2.0, 4.0, 9.0]})
    >>> agg = aggregate_cells(df, dv="y", subject="s", within=["f"])
    >>> agg.Y.tolist(), agg.removed.to_dict("records")
    ([[2.0, 5.0], [2.0, 4.0]], [{'subject': 3, 'reason': 'y: missing 1 of 2 cells: f=b'}])
    """
    within = list(within)
    check_option("aggregate", aggregate, AGGREGATES)
    if not within:
        raise UsageError("within: expected at least one factor")
    if len(set(within)) != len(within) or subject in within or dv in within or dv == subject:
        raise UsageError(f"subject '{subject}', factors {within} and dv '{dv}' must be distinct")
    check_columns(data, [subject, *within, dv], what)
    _check_keys(data, [subject, *within], what)
    values = numeric_column(data, dv, what)
    frame = data[[subject, *within]].copy()
    frame["_y"] = values.to_numpy()

    order = {f: list((levels or {}).get(f) or level_order(frame[f])) for f in within}
    for f in within:
        if len(order[f]) < 2:
            raise InputError(f"{what}: factor '{f}' has {len(order[f])} level(s) "
                             f"{order[f]}; a within factor needs at least two")
    all_subjects = level_order(frame[subject])
    cells = list(itertools.product(*(order[f] for f in within)))
    K = len(cells)

    present = frame.dropna(subset=["_y"])
    grouped = present.groupby([subject, *within], sort=False, observed=True)["_y"]
    stats = grouped.agg([aggregate, "size"])
    stats.columns = ["value", "n_trials"]
    full_index = pd.MultiIndex.from_tuples(
        [(s, *c) for s in all_subjects for c in cells], names=[subject, *within])
    stats = stats.reindex(full_index)
    stats["n_trials"] = stats["n_trials"].fillna(0).astype(int)

    counts = stats["n_trials"].to_numpy().reshape(len(all_subjects), K)
    complete = (counts > 0).all(axis=1)
    removed = []
    for i in np.flatnonzero(~complete):
        gaps = [describe_cell(within, cells[j]) for j in np.flatnonzero(counts[i] == 0)]
        shown = "; ".join(gaps[:3]) + (f"; and {len(gaps) - 3} more" if len(gaps) > 3 else "")
        removed.append({"subject": all_subjects[i],
                        "reason": f"{dv}: missing {len(gaps)} of {K} cells: {shown}"})
    removed_df = pd.DataFrame(removed, columns=["subject", "reason"])
    kept = [s for s, ok in zip(all_subjects, complete, strict=True) if ok]
    if len(kept) < 2:
        # name the cells nobody has (e.g. a design level without any valid trial)
        empty = [describe_cell(within, cells[j]) for j in np.flatnonzero((counts == 0).all(0))]
        nobody = (f"; no subject has a value in {'; '.join(empty[:3])}"
                  + (f"; and {len(empty) - 3} more cells" if len(empty) > 3 else "")
                  if empty else "")
        raise InputError(
            f"{what}: {dv}: {len(kept)} subject(s) have a value in every one of the {K} cells "
            f"of {' x '.join(within)} ({len(all_subjects)} subjects seen); need at least 2"
            f"{nobody}")

    cell_counts = stats[["n_trials"]].reset_index()
    cell_counts["complete"] = np.repeat(complete, K)
    Y = stats["value"].to_numpy().reshape(len(all_subjects), *(len(order[f]) for f in within))
    Y = Y[complete]
    means = stats.reset_index()
    means = means[np.repeat(complete, K)].rename(columns={"value": dv}).reset_index(drop=True)
    return Aggregated(dv, subject, within, order, kept, Y, means,
                      cell_counts.reset_index(drop=True), removed_df)
