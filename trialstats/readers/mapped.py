"""Mapped tables: CSV/TSV/text/Parquet logs with their own column names, units and frame.

``[logs.columns]`` names the source column of each trial column and its unit conversion
(value = raw x scale + offset); ``[logs] frame`` turns an engine's axes into trialstats'
right-handed, z-up ground plane; ``delimiter``, ``decimal``, ``skip_lines``, ``comment``,
``header``/``names`` describe the text. Presets for CARLA (the client recipe), OpenDS and BeamNG
are in :data:`trialstats.readers.spec.PRESETS`; docs/log-format.md documents them.

>>> import tempfile, pathlib
>>> from trialstats.readers.spec import parse_logs
>>> spec = parse_logs({"delimiter": ";", "decimal": ",", "frame": "unreal", "columns": {
...     "t": {"column": "ms", "scale": 0.001}, "x": {"column": "X"}, "y": {"column": "Y"},
...     "steer": {"column": "wheel", "scale": 450}}}, "p.toml", pathlib.Path("."))
>>> p = pathlib.Path(tempfile.mkdtemp()) / "a.csv"
>>> _ = p.write_text("ms;X;Y;wheel\\n0;1,5;2;0,1\\n50;2,5;2;-0,1\\n")
>>> cols = read_mapped_columns(p, spec)
>>> [cols[c].to_pylist() for c in ("t", "x", "y", "steer")]
[[0.0, 0.05], [1.5, 2.5], [-2.0, -2.0], [45.0, -45.0]]
"""

from __future__ import annotations

import gzip
import io
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from trialstats.errors import InputError
from trialstats.readers.spec import LogsSpec


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _read_frame(path: Path, spec: LogsSpec) -> Any:
    """The file as a DataFrame of its raw columns (text kept where it is not a number)."""
    import pandas as pd

    name = path.name
    try:
        if path.stat().st_size == 0:
            raise InputError(f"{path}: empty file")
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if name.endswith(".parquet"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        try:
            return pq.ParquetFile(path).read(use_threads=False).to_pandas()
        except (pa.ArrowException, OSError) as exc:
            raise InputError(f"{path}: not a valid Parquet file ({_first_line(exc)})") from None
    delimiter = spec.delimiter or ("\t" if name.endswith((".tsv", ".tsv.gz")) else ",")
    try:
        source: Any = path
        if name.endswith(".gz"):
            with gzip.open(path, "rb") as fh:
                source = io.BytesIO(fh.read())
        return pd.read_csv(
            source, sep=delimiter, decimal=spec.decimal, skiprows=spec.skip_lines,
            comment=spec.comment, header=0 if spec.header else None,
            names=list(spec.names) if spec.names else None, engine="c",
            skipinitialspace=True)
    except (gzip.BadGzipFile, EOFError, zlib.error) as exc:
        raise InputError(f"{path}: not a valid gzip file ({_first_line(exc)})") from None
    except pd.errors.EmptyDataError:
        raise InputError(f"{path}: no data after skipping {spec.skip_lines} line(s)") from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError, OSError) as exc:
        raise InputError(f"{path}: not a valid delimited text file ({_first_line(exc)})") \
            from None


def _numeric(df: Any, column: str, path: Path, what: str) -> np.ndarray:
    import pandas as pd

    values = df[column]
    if values.dtype == bool:
        return values.to_numpy(dtype=float)
    if values.dtype == object or str(values.dtype) in ("str", "string"):
        lowered = values.astype("string").str.strip().str.lower()
        # logged booleans (a rollover flag written as true/false) are numbers 1 and 0
        if lowered.dropna().isin(["true", "false"]).all() and lowered.notna().any():
            return lowered.map({"true": 1.0, "false": 0.0}).to_numpy(dtype=float,
                                                                    na_value=np.nan)
    num = pd.to_numeric(values, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    bad = np.isnan(num) & values.notna().to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{path}: data row {i + 1}: column '{column}' ({what}): expected a "
                         f"number, got {values.iloc[i]!r}")
    return num


def row_names(path: Path, spec: LogsSpec) -> int | str | None:
    """How errors name a mapped file's rows: the line of the first data row where it is known
    (the header is line ``skip_lines + 1``), "data row" (1-based) where comment lines make it
    unknown, None (0-based "row") for Parquet.

    >>> from trialstats.readers.spec import LogsSpec
    >>> row_names(Path("a.txt"), LogsSpec(skip_lines=4, header=False, names=("t",)))
    5
    """
    if path.name.endswith(".parquet"):
        return None
    if spec.comment is not None:
        return "data row"
    return spec.skip_lines + (2 if spec.header else 1)


def read_mapped_columns(path: str | Path, spec: LogsSpec) -> dict[str, Any]:
    """The trial columns of a mapped table as Arrow arrays, in trialstats' units and frame.

    Raises :class:`~trialstats.errors.InputError` naming the file, and for a missing source
    column the protocol key that maps it and the columns the file has.
    """
    import pyarrow as pa

    path = Path(path)
    df = _read_frame(path, spec)
    df.columns = [str(c).strip() for c in df.columns]
    out: dict[str, np.ndarray] = {}
    for name, cmap in spec.columns.items():
        if cmap.column not in df.columns:
            have = ", ".join(map(repr, df.columns[:20])) + (" ..." if len(df.columns) > 20
                                                            else "")
            raise InputError(f"{path}: no column '{cmap.column}' (mapped to '{name}' by "
                             f"logs.columns.{name}); the file has {have}")
        raw = _numeric(df, cmap.column, path, f"logs.columns.{name}")
        out[name] = raw * cmap.scale + cmap.offset if (cmap.scale, cmap.offset) != (1, 0) \
            else raw
    # engine axes -> right-handed ground plane (spec.FRAMES)
    if spec.frame == "unreal":
        out["y"] = -out["y"]
    elif spec.frame == "unity":
        out["y"] = out.pop("z")
    elif spec.frame == "opengl":
        out["y"] = -out.pop("z")
    out.pop("z", None)
    return {k: pa.array(v, type=pa.float64()) for k, v in out.items()}
