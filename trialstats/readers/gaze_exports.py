"""Gaze exports as gaze companions: Tobii Pro Lab TSV and Pupil Labs CSV, in trialstats'
normalised screen coordinates (0-1 from the left and from the top); invalid samples are gaps.

Formats (``[logs.gaze] format``; column names as the exporters write them):

- ``tobii``: a Tobii Pro Lab data export (tab-separated; comma decimals with ``decimal = ","``).
  ``Recording timestamp`` (its unit from the header suffix ``[ms]``/``[μs]``/``[us]``, else
  ``time_unit``, default µs), ``Gaze point X``/``Gaze point Y`` in pixels (with or without a unit
  suffix such as ``[DACS px]``) divided by ``screen_px``; a sample is valid when ``Validity left``
  or ``Validity right`` is ``Valid`` (when the export has them). Rows of other sensors (``Sensor``
  not ``Eye Tracker``: mouse, events) are dropped, and of rows sharing a timestamp the first kept.
- ``pupil_scene``: a Pupil Cloud / Neon ``gaze.csv`` (``timestamp [ns]``, ``gaze x [px]``, ``gaze
  y [px]`` in the scene camera image, divided by ``screen_px``; ``worn`` = 0 is a gap).
- ``pupil_surface``: the ``gaze.csv`` of a Marker Mapper (surface) enrichment
  (``gaze position on surface x/y [normalized]``, ``gaze detected on surface``; ``origin`` says
  where the export puts (0, 0)).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trialstats.errors import InputError
from trialstats.readers.spec import TIME_UNITS, GazeSpec

if TYPE_CHECKING:
    import pandas as pd

_UNIT = re.compile(r"\[\s*(ms|μs|µs|us|ns|s)\s*\]")


def _find(df: pd.DataFrame, base: str, path: Path, fmt: str) -> str:
    """The column named ``base`` or ``base [unit]`` (exports add unit suffixes)."""
    for col in df.columns:
        name = str(col).strip()
        if name == base or (name.startswith(base + " ") and name[len(base) + 1:].startswith(
                ("[", "("))):
            return col
    have = ", ".join(map(repr, list(df.columns)[:12]))
    raise InputError(f"{path}: no column '{base}' (logs.gaze.format = '{fmt}'); the file has "
                     f"{have}")


def _numbers(values: Any, path: Path, col: str, decimal: str = ".") -> np.ndarray:
    import pandas as pd

    if decimal == ",":  # read as text (validity columns are words): the locale's comma here
        values = values.str.replace(",", ".", regex=False)
    num = np.array(pd.to_numeric(values, errors="coerce").to_numpy(dtype=float,
                                                                    na_value=np.nan))
    text = values.astype("string").str.strip()
    bad = np.isnan(num) & text.notna().to_numpy() & (text != "").fillna(False).to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{path}: data row {i + 1}: column '{col}': expected a number, got "
                         f"{values.iloc[i]!r}")
    return num


def _read(path: Path, sep: str) -> pd.DataFrame:
    import pandas as pd

    try:
        return pd.read_csv(path, sep=sep, dtype=str, keep_default_na=False,
                           encoding="utf-8-sig", engine="c")
    except pd.errors.EmptyDataError:
        raise InputError(f"{path}: empty file") from None
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, ValueError) as exc:
        raise InputError(f"{path}: not a valid gaze export ({exc})") from None


def _bool(values: Any) -> np.ndarray:
    text = values.astype("string").str.strip().str.lower()
    return text.isin(["true", "1", "1.0", "yes"]).to_numpy()


def read_gaze_export(path: str | Path, spec: GazeSpec) -> pd.DataFrame:
    """A gaze export as the columns of a gaze companion (``t``, ``gaze_x``, ``gaze_y``).

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.gaze.tsv"
    >>> _ = p.write_text("Recording timestamp [ms]\\tSensor\\tGaze point X\\tGaze point Y\\t"
    ...                  "Validity left\\tValidity right\\n"
    ...                  "10,5\\tEye Tracker\\t960\\t270\\tValid\\tInvalid\\n"
    ...                  "18,5\\tEye Tracker\\t\\t\\tInvalid\\tInvalid\\n")
    >>> read_gaze_export(p, GazeSpec("tobii", (1920.0, 1080.0), decimal=","))
            t  gaze_x  gaze_y
    0  0.0105     0.5    0.25
    1  0.0185     NaN     NaN
    """
    import pandas as pd

    path = Path(path)
    fmt = spec.format
    if fmt == "tobii":
        df = _read(path, "\t")
        if "Sensor" in df.columns:
            df = df[df["Sensor"].str.strip() == "Eye Tracker"]
        tcol = _find(df, "Recording timestamp", path, fmt)
        m = _UNIT.search(str(tcol))
        unit = m.group(1).replace("μ", "u").replace("µ", "u") if m else (spec.time_unit or "us")
        raw_t = _numbers(df[tcol], path, tcol, spec.decimal)
        gx, gy = (_find(df, f"Gaze point {a}", path, fmt) for a in "XY")
        w, h = spec.screen_px or (1.0, 1.0)
        x = _numbers(df[gx], path, gx, spec.decimal) / w
        y = _numbers(df[gy], path, gy, spec.decimal) / h
        vcols = [c for c in ("Validity left", "Validity right") if c in df.columns]
        if vcols:
            valid = np.zeros(len(df), dtype=bool)
            for c in vcols:
                valid |= (df[c].str.strip() == "Valid").to_numpy()
            x[~valid] = np.nan
            y[~valid] = np.nan
    elif fmt in ("pupil_scene", "pupil_surface"):
        df = _read(path, ",")
        tcol = _find(df, "timestamp", path, fmt)
        m = _UNIT.search(str(tcol))
        unit = m.group(1) if m else (spec.time_unit or "ns")
        raw_t = _numbers(df[tcol], path, tcol, spec.decimal)
        if fmt == "pupil_scene":
            gx, gy = (_find(df, f"gaze {a} [px]", path, fmt) for a in "xy")
            w, h = spec.screen_px or (1.0, 1.0)
            x = _numbers(df[gx], path, gx, spec.decimal) / w
            y = _numbers(df[gy], path, gy, spec.decimal) / h
            if "worn" in df.columns:
                off = ~_bool(df["worn"])
                x[off] = np.nan
                y[off] = np.nan
        else:
            gx, gy = (_find(df, f"gaze position on surface {a}", path, fmt) for a in "xy")
            x = _numbers(df[gx], path, gx, spec.decimal)
            y = _numbers(df[gy], path, gy, spec.decimal)
            if spec.origin == "bottom-left":
                y = 1.0 - y
            det = _find(df, "gaze detected on surface", path, fmt)
            off = ~_bool(df[det])
            x[off] = np.nan
            y[off] = np.nan
    else:
        raise ValueError(fmt)
    if np.isnan(raw_t).any():
        i = int(np.flatnonzero(np.isnan(raw_t))[0])
        raise InputError(f"{path}: data row {i + 1}: column '{tcol}': timestamp missing")
    t = raw_t * TIME_UNITS[unit] + spec.time_offset_s
    # exports repeat a timestamp for events written between samples: keep the first sample
    keep = np.concatenate([[True], t[1:] != t[:-1]]) if t.size else np.zeros(0, bool)
    return pd.DataFrame({"t": t[keep], "gaze_x": x[keep], "gaze_y": y[keep]})
