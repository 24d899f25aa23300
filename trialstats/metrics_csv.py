"""The metrics table given as CSV: :func:`read_metrics_csv` reads what ``trialstats metrics``
writes (:func:`trialstats.table.table_to_csv`), or a hand-made table, back into the tidy table
the statistics take, checking every line and column.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trialstats.errors import InputError
from trialstats.logs import check_csv_text, excerpt, first_line
from trialstats.protocol import Protocol, all_numeric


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
