"""Trial logs: find them in a folder, read a log, its JSON sidecar and its gaze companion.

A logs folder holds one file per trial (``.csv``, ``.csv.gz`` or ``.parquet``), each with a
sidecar ``<stem>.json`` naming the participant, the repetition and the level of every factor, and
optionally a gaze stream ``<stem>.gaze.csv`` / ``<stem>.gaze.csv.gz`` / ``<stem>.gaze.parquet``.
The format is documented in ``docs/log-format.md``.

Every reader raises :class:`~trialstats.errors.InputError` with a one-line message that names the
file and, where it can, the row or column and what was expected.
"""

from __future__ import annotations

import gzip
import json
import math
import os
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trialstats.errors import InputError, UsageError
from trialstats.protocol import Level, Protocol
from trialstats.readers.spec import LogsSpec

if TYPE_CHECKING:
    import pandas as pd

# pandas is imported where a DataFrame is made: the table's workers never need it, so the
# command can import it while they run (benchmarks/bench_metrics.py)

#: suffixes of trial logs, longest first so ``.csv.gz`` wins over ``.gz``
TRIAL_SUFFIXES = (".csv.gz", ".parquet", ".csv")
#: every suffix some protocol reads as a trial or gaze file (mapped tables, ROS bags), which the
#: stem of a file leaves out: ``a.bag`` and ``a.gaze.tsv`` both belong to the stem ``a``
ANY_SUFFIXES = (".csv.gz", ".parquet", ".csv", ".tsv", ".txt", ".bag", ".mcap")
GAZE_SUFFIXES = (".parquet", ".csv.gz", ".csv", ".tsv", ".txt")
GAZE_TAG = ".gaze"
PROTOCOL_NAME = "protocol.toml"

REQUIRED_COLUMNS = ("t", "x", "y", "steer")
OPTIONAL_COLUMNS = ("speed", "throttle", "brake", "steer_applied", "roll", "rollover")
GAZE_COLUMNS = ("t", "gaze_x", "gaze_y")


def trial_suffix(path: str | Path, suffixes: tuple[str, ...] = TRIAL_SUFFIXES) -> str | None:
    """The trial-log suffix of ``path`` (``'.csv.gz'``, ``'.parquet'``, ``'.csv'``) or None.

    >>> trial_suffix("p01_r1.csv.gz"), trial_suffix("p01_r1.json")
    ('.csv.gz', None)
    """
    name = Path(path).name
    for suffix in suffixes:
        if name.endswith(suffix) and len(name) > len(suffix):
            return suffix
    return None


def trial_stem(path: str | Path) -> str:
    """The file name without its trial suffix: ``'a.csv.gz'`` -> ``'a'``.

    >>> trial_stem("logs/p01_DC_200_r1.parquet")
    'p01_DC_200_r1'
    """
    name = Path(path).name
    suffix = trial_suffix(name, ANY_SUFFIXES)
    return name[: -len(suffix)] if suffix else Path(name).stem


def is_gaze_file(path: str | Path) -> bool:
    """True for a gaze companion such as ``a.gaze.parquet`` or an export renamed to
    ``a.gaze.tsv`` (not a trial of its own)."""
    suffix = trial_suffix(path, GAZE_SUFFIXES)
    return suffix is not None and trial_stem(path).endswith(GAZE_TAG)


def sidecar_path(trial: str | Path) -> Path:
    """``<stem>.json`` beside the trial log (``<name>.json`` beside a ROS 2 bag folder)."""
    trial = Path(trial)
    if trial_suffix(trial, ANY_SUFFIXES) is None and trial.is_dir():
        return trial.with_name(trial.name + ".json")
    return trial.with_name(trial_stem(trial) + ".json")


def gaze_path(trial: str | Path) -> Path | None:
    """The gaze companion beside ``trial`` if one exists (Parquet preferred), else None."""
    trial = Path(trial)
    stem = trial_stem(trial)
    for suffix in GAZE_SUFFIXES:
        candidate = trial.with_name(f"{stem}{GAZE_TAG}{suffix}")
        if candidate.is_file():
            return candidate
    return None


def _visible_files(logs_dir: Path) -> list[Path]:
    """Every file under ``logs_dir`` sorted by relative POSIX path, skipping hidden ones.

    Hidden files and folders (.DS_Store, .ipynb_checkpoints, half-written .tmp files) are not
    data. os.walk rather than Path.rglob: a third of the time on a folder of thousands of logs.
    """
    found: list[tuple[str, Path]] = []
    for root, dirs, files in os.walk(logs_dir):
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        rel_root = os.path.relpath(root, logs_dir)
        prefix = "" if rel_root == "." else rel_root.replace(os.sep, "/") + "/"
        base = Path(root)
        for name in files:
            if not name.startswith("."):
                found.append((prefix + name, base / name))
    found.sort(key=lambda item: item[0])
    return [path for _, path in found]


def scan_folder(logs_dir: str | Path, logs: LogsSpec | None = None,
                ) -> tuple[list[Path], list[tuple[Path, str]]]:
    """:func:`discover_trials` and :func:`unmatched_files` from a single walk of the folder.

    ``logs`` (the protocol's ``[logs]``) says which files are trials: trialstats' own logs by
    default, mapped tables (also ``.tsv``, ``.txt``) or ROS bags (``.bag``, ``.mcap`` and ROS 2
    bag folders, each one trial). The files inside a bag folder and the manifest are no trials.
    """
    from trialstats.readers.bags import collapse_bag_folders

    logs_dir = Path(logs_dir)
    logs = logs or LogsSpec()
    files = _visible_files(logs_dir)
    if logs.manifest is not None:
        files = [p for p in files
                 if p.name != logs.manifest.name or p.resolve() != logs.manifest]
    files, bags = collapse_bag_folders(files)
    if logs_dir in bags:
        raise UsageError(f"{logs_dir}: is itself a ROS 2 bag (it has metadata.yaml); give the "
                         "folder of the bags")
    trials = _trials_of(files, logs.trial_suffixes, bags if logs.kind == "bag" else set())
    return trials, _unmatched_of(logs_dir, files, trials, bags, logs)


def _trials_of(files: list[Path], suffixes: tuple[str, ...] = TRIAL_SUFFIXES,
               bags: set[Path] | frozenset[Path] = frozenset()) -> list[Path]:
    return [p for p in files if p in bags or (
        trial_suffix(p, suffixes) is not None and not is_gaze_file(p))]


def discover_trials(logs_dir: str | Path) -> list[Path]:
    """Trial log files under ``logs_dir`` (recursively), sorted by their relative path.

    Sidecars (``.json``), gaze companions (``*.gaze.*``), ``protocol.toml`` and hidden files are
    not trials.

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> for n in ["b.csv", "a.parquet", "a.json", "a.gaze.parquet", "protocol.toml"]:
    ...     _ = (d / n).write_text("")
    >>> [p.name for p in discover_trials(d)]
    ['a.parquet', 'b.csv']
    """
    return _trials_of(_visible_files(Path(logs_dir)))


def unmatched_files(logs_dir: str | Path) -> list[tuple[Path, str]]:
    """Files under ``logs_dir`` that are neither a trial nor belong to one, with the reason.

    These are orphan sidecars and gaze companions (no trial beside them) and files of an unknown
    kind; ``protocol.toml`` at the top of the folder and hidden files are not listed.
    """
    return scan_folder(logs_dir)[1]


def _unmatched_of(logs_dir: Path, files: list[Path], trials: list[Path], bags: set[Path],
                  logs: LogsSpec) -> list[tuple[Path, str]]:
    stems = {(p.parent, p.name if p in bags else trial_stem(p)) for p in trials}
    is_trial = set(trials)
    suffixes = logs.trial_suffixes
    out = []
    for p in files:
        if p == logs_dir / PROTOCOL_NAME or p in is_trial:
            continue
        if p in bags:
            out.append((p, "a ROS 2 bag folder, but the protocol reads no bags (expected "
                           "[logs.topics] in the protocol)"))
            continue
        expected = " or ".join(f"{{stem}}{s}" for s in suffixes)
        if p.name.endswith(".json"):
            stem = p.name[: -len(".json")]
            if (p.parent, stem) not in stems:
                out.append((p, f"sidecar without a trial log (expected "
                               f"{expected.format(stem=stem)} beside it)"))
        elif is_gaze_file(p):
            stem = trial_stem(p)[: -len(GAZE_TAG)]
            if (p.parent, stem) not in stems:
                out.append((p, f"gaze file without a trial log (expected "
                               f"{expected.format(stem=stem)} beside it)"))
        elif suffixes == TRIAL_SUFFIXES:
            out.append((p, "not a trial log, sidecar or gaze file (expected .csv, .csv.gz or "
                           ".parquet with a .json sidecar)"))
        else:
            out.append((p, f"not a trial log, sidecar or gaze file (expected "
                           f"{', '.join(suffixes)} as the protocol's [logs] says)"))
    return out


# -- reading tables ----------------------------------------------------------------------------
#: a file's columns by name: Arrow arrays (Parquet) or pandas Series (CSV)
RawColumns = dict[str, Any]


def _read_columns(path: Path) -> RawColumns:
    """Read a CSV, gzipped CSV or Parquet file into columns, with one-line errors.

    Parquet stays in Arrow until a column is needed: converting the whole table to pandas
    costs as much as reading it, and the metrics only need numpy arrays (bench_metrics.py).
    """
    suffix = trial_suffix(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if size == 0:
        raise InputError(f"{path}: empty file")
    if suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        try:
            # ParquetFile.read skips the dataset layer of pq.read_table, which costs more than
            # the read itself on files of a few thousand rows; threads only add overhead there,
            # and the table's process pool keeps every core busy (benchmarks/bench_metrics.py)
            table = pq.ParquetFile(path).read(use_threads=False)
        except (pa.ArrowException, OSError) as exc:
            raise InputError(f"{path}: not a valid Parquet file ({first_line(exc)})") from None
        return {str(name): table.column(i) for i, name in enumerate(table.column_names)}
    import pandas as pd

    try:
        if suffix == ".csv.gz":
            with gzip.open(path, "rb") as fh:
                data = fh.read()
            if not data.strip():
                raise InputError(f"{path}: empty file (nothing inside the gzip stream)")
            import io

            df = pd.read_csv(io.BytesIO(data), engine="c")
        else:
            df = pd.read_csv(path, engine="c")
    except (gzip.BadGzipFile, EOFError, zlib.error) as exc:
        raise InputError(f"{path}: not a valid gzip file ({first_line(exc)})") from None
    except pd.errors.EmptyDataError:
        raise InputError(f"{path}: empty file (no header line)") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or first_line(exc)}") from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{path}: not a valid CSV file ({first_line(exc)})") from None
    return {str(name): df[name] for name in df.columns}


def _is_arrow(values: Any) -> bool:
    return type(values).__module__.startswith("pyarrow")


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (messages in the table are one line)."""
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _row_name(path: Path, i: int, rows: int | str | None = None) -> str:
    # CSV rows are named by their line in the file (the header is line 1); Parquet files and
    # in-memory frames (validate_log) by their 0-based index, as pandas shows them. Other
    # readers say where their first data row is (an int: its line) or "data row" (1-based rows
    # of a text whose comment lines make line numbers unknown)
    if isinstance(rows, int):
        return f"line {rows + i}"
    if rows == "data row":
        return f"data row {i + 1}"
    if path.name.endswith((".csv", ".csv.gz")):
        return f"line {i + 2}"
    return f"row {i}"


def _float_column(values: Any, col: str, path: Path, allow_missing: bool,
                  rows: int | str | None = None) -> np.ndarray:
    num = None
    if _is_arrow(values):
        import pyarrow as pa

        t = values.type
        numeric = pa.types.is_floating(t) or pa.types.is_integer(t)
        if numeric and values.null_count == 0:
            # no copy for float64; numpy's astype is cheaper than an Arrow cast
            num = np.asarray(values.to_numpy(), dtype=np.float64)
        elif numeric or pa.types.is_boolean(t):
            num = values.cast(pa.float64()).to_numpy()  # nulls become NaN
        else:
            values = values.to_pandas()
    if num is None:
        import pandas as pd

        if values.dtype == bool:
            values = values.astype(float)
        num = pd.to_numeric(values, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
        bad_text = np.isnan(num) & values.notna().to_numpy()
        if bad_text.any():
            i = int(np.flatnonzero(bad_text)[0])
            raise InputError(f"{path}: {_row_name(path, i, rows)}: column '{col}': expected a "
                             f"number, got {values.iloc[i]!r}")
    if np.isfinite(num).all():
        return num
    bad = np.isinf(num) if allow_missing else ~np.isfinite(num)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        what = "missing" if np.isnan(num[i]) else "not finite"
        raise InputError(f"{path}: {_row_name(path, i, rows)}: column '{col}': value {what}, "
                         "expected a finite number")
    return num


def read_log_arrays(path: str | Path, raw: RawColumns | None = None, *,
                    rows: int | str | None = None) -> dict[str, np.ndarray]:
    """The known columns of a trial log, validated, as float64 arrays (see :func:`read_log`).

    Required ``t``, ``x``, ``y``, ``steer``: finite numbers, ``t`` strictly increasing, at
    least two rows (``rows``: how a reader of another format names them in errors, see
    ``_row_name``). Optional ``speed``, ``throttle``, ``brake``, ``steer_applied``, ``roll``,
    ``rollover`` (0 or 1) may have missing values (NaN). Other columns are not returned.

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "trial.csv"
    >>> _ = p.write_text("t,x,y,steer,note\\n0,0,0,1.5,a\\n0.05,0.4,0,2,b\\n")
    >>> sorted(read_log_arrays(p))
    ['steer', 't', 'x', 'y']
    """
    path = Path(path)
    if raw is None:
        if trial_suffix(path) is None:  # trialstats' own format; other sources pass ``raw``
            raise InputError(f"{path}: not a trial log (expected .csv, .csv.gz or .parquet)")
        raw = _read_columns(path)
    missing = [c for c in REQUIRED_COLUMNS if c not in raw]
    if missing:
        have = ", ".join(raw) or "none"
        raise InputError(f"{path}: missing required column '{missing[0]}' "
                         f"(required: {', '.join(REQUIRED_COLUMNS)}; found: {have})")
    n = len(raw["t"])
    if n < 2:
        raise InputError(f"{path}: {n} data rows, expected at least 2")
    out = {col: _float_column(raw[col], col, path, allow_missing=False, rows=rows)
           for col in REQUIRED_COLUMNS}
    for col in OPTIONAL_COLUMNS:
        if col in raw:
            out[col] = _float_column(raw[col], col, path, allow_missing=True, rows=rows)
    t = out["t"]
    back = t[1:] <= t[:-1]
    if back.any():
        i = int(np.flatnonzero(back)[0]) + 1
        how = "repeats" if t[i] == t[i - 1] else "goes back"
        raise InputError(f"{path}: {_row_name(path, i, rows)}: t {how} ({t[i]:g} after "
                         f"{t[i - 1]:g}), expected strictly increasing time")
    if "rollover" in out:
        r = out["rollover"]
        bad = (r != 0) & (r != 1) & ~np.isnan(r)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{path}: {_row_name(path, i, rows)}: column 'rollover': "
                             f"expected 0 or 1, got {r[i]:g}")
    return out


def validate_log(df: pd.DataFrame, path: str | Path = "<log>") -> pd.DataFrame:
    """Check a trial log given as a DataFrame; return it with the known columns as float64
    (known columns first, other columns after, unchanged). Raises as :func:`read_log`; a bad
    row is named by its 0-based index.

    >>> import pandas as pd
    >>> df = pd.DataFrame({"t": [0.0, 0.1, 0.2], "x": [0.0, 1.0, None], "y": 0.0, "steer": 1.0})
    >>> validate_log(df, "mine")
    Traceback (most recent call last):
    trialstats.errors.InputError: mine: row 2: column 'x': value missing, expected a finite number
    """
    import pandas as pd

    raw = {str(c): df[c] for c in df.columns}
    out: dict[str, Any] = dict(read_log_arrays(path, raw))
    for col in raw:
        if col not in out:
            out[col] = raw[col].to_numpy()
    return pd.DataFrame(out)


def read_log(path: str | Path) -> pd.DataFrame:
    """Read and validate one trial log (``.csv``, ``.csv.gz`` or ``.parquet``).

    Returns a DataFrame with float64 columns ``t, x, y, steer``, whichever optional columns
    the file has, then any other columns as they are. Raises
    :class:`~trialstats.errors.InputError` naming the file and the problem (a missing column,
    the line where ``t`` goes back, not valid gzip/Parquet/CSV, an empty file).

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "trial.csv"
    >>> _ = p.write_text("t,x,y,steer\\n0,0,0,1.5\\n0.05,0.4,0,2\\n")
    >>> read_log(p)
          t    x    y  steer
    0  0.00  0.0  0.0    1.5
    1  0.05  0.4  0.0    2.0
    """
    path = Path(path)
    if trial_suffix(path) is None:
        raise InputError(f"{path}: not a trial log (expected .csv, .csv.gz or .parquet)")
    import pandas as pd

    raw = _read_columns(path)
    out: dict[str, Any] = dict(read_log_arrays(path, raw))
    for col, values in raw.items():
        if col not in out:
            out[col] = (values.to_pandas() if _is_arrow(values) else values).to_numpy()
    return pd.DataFrame(out)


# -- sidecars ----------------------------------------------------------------------------------
def match_level(value: Any, levels: tuple[Level, ...]) -> Level | None:
    """The protocol level that ``value`` (a JSON number or string) stands for, or None.

    Numbers match numbers by value and strings by text: ``"200"``, ``200`` and ``200.0`` all
    match the level ``200``; ``"dc"`` does not match ``"DC"``.

    >>> match_level("400", (200, 400)), match_level(400.0, (200, 400)), match_level("x", ("y",))
    (400, 400, None)
    """
    if isinstance(value, bool) or value is None:
        return None
    for level in levels:
        if isinstance(level, str):
            if isinstance(value, str) and value.strip() == level:
                return level
            if not isinstance(value, str) and str(value) == level:
                return level
        else:
            num = value
            if isinstance(value, str):
                try:
                    num = float(value.strip())
                except ValueError:
                    continue
            if isinstance(num, int | float) and math.isfinite(num) and num == level:
                return level
    return None


def _as_int(value: Any) -> int | None:
    """``2``, ``2.0`` and ``"2"`` -> 2; anything else (``True``, ``2.5``, ``"b"``) -> None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    try:
        as_float = float(value.strip()) if isinstance(value, str) else float(value)
    except (TypeError, ValueError):
        return None
    return int(as_float) if math.isfinite(as_float) and as_float.is_integer() else None


def _json_scalar(value: Any) -> Any:
    # extra sidecar keys become table cells: keep scalars, write anything nested as JSON text
    if value is None or isinstance(value, str | int | float | bool):
        return value
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def read_sidecar(path: str | Path, protocol: Protocol) -> dict[str, Any]:
    """Read a trial's JSON sidecar and match its keys to the protocol's design.

    Returns ``{subject, factor names..., repetition, extra keys...}`` with each factor's value
    replaced by the protocol's own level (so ``"200"`` becomes ``200``); the baseline
    condition's levels count as the protocol's. Raises :class:`~trialstats.errors.InputError`
    for a missing or unreadable sidecar, a missing key or a level the protocol does not have.

    >>> import json, tempfile, pathlib
    >>> from trialstats.protocol import load_protocol, bundled_protocol_path
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "t.json"
    >>> _ = p.write_text(json.dumps({"participant": "P01", "method": "DC", "delay_ms": "0",
    ...                              "repetition": 2, "note": "wet"}))
    >>> read_sidecar(p, load_protocol(bundled_protocol_path()))
    {'participant': 'P01', 'method': 'DC', 'delay_ms': 0, 'repetition': 2, 'note': 'wet'}
    """
    path = Path(path)
    design = protocol.design
    try:
        raw = json.loads(path.read_bytes().decode("utf-8-sig"))  # a BOM from Notepad is fine
    except FileNotFoundError:
        raise InputError(f"{path}: no sidecar (expected a JSON object with the keys "
                         f"{design.subject}, {', '.join(design.factor_names)}, "
                         f"{design.repetition})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: sidecar is not valid JSON (line {exc.lineno}: "
                         f"{exc.msg})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read sidecar: {first_line(exc)}") from None
    if not isinstance(raw, dict):
        raise InputError(f"{path}: sidecar must be a JSON object, got {type(raw).__name__}")
    return match_sidecar(raw, protocol, path)


def match_sidecar(raw: Mapping[str, Any], protocol: Protocol,
                  path: str | Path = "<sidecar>") -> dict[str, Any]:
    """Validate a parsed sidecar object against the protocol (see :func:`read_sidecar`)."""
    design = protocol.design
    for key in (design.subject, *design.factor_names, design.repetition):
        if key not in raw:
            raise InputError(f"{path}: missing key '{key}'")
    subject = raw[design.subject]
    if isinstance(subject, bool) or not isinstance(subject, str | int) or subject == "":
        raise InputError(f"{path}: key '{design.subject}': expected a non-empty string or an "
                         f"integer, got {subject!r}")
    out: dict[str, Any] = {design.subject: subject}
    for name in design.factor_names:
        levels = design.allowed_levels(name)
        level = match_level(raw[name], levels)
        if level is None:
            raise InputError(f"{path}: key '{name}': level {raw[name]!r} is not in the "
                             f"protocol (expected one of {list(levels)})")
        out[name] = level
    rep = raw[design.repetition]
    rep_int = _as_int(rep)
    if rep_int is None:
        raise InputError(f"{path}: key '{design.repetition}': expected an integer, got {rep!r}")
    out[design.repetition] = rep_int
    for key in sorted(k for k in raw if k not in out):
        out[key] = _json_scalar(raw[key])
    return out


# -- gaze --------------------------------------------------------------------------------------
def read_gaze(path: str | Path, *, protocol: Protocol | None = None) -> pd.DataFrame:
    """Read a gaze companion (``t``, ``gaze_x``, ``gaze_y``; normalized screen coordinates).

    ``t`` must be finite and strictly increasing; gaze coordinates may be missing (a blink or a
    lost track). Raises :class:`~trialstats.errors.InputError` naming the file and the problem.
    With a ``protocol`` whose ``[logs.gaze] format`` names an export (Tobii Pro Lab, Pupil Labs),
    the file is read as that export and converted (trialstats.readers.gaze_exports).

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "trial.gaze.csv"
    >>> _ = p.write_text("t,gaze_x,gaze_y\\n0.0,0.51,0.48\\n0.011,,\\n")
    >>> read_gaze(p)
           t  gaze_x  gaze_y
    0  0.000    0.51    0.48
    1  0.011     NaN     NaN
    """
    import pandas as pd

    return pd.DataFrame(read_gaze_arrays(path, protocol=protocol))


def read_gaze_arrays(path: str | Path, *, protocol: Protocol | None = None,
                     ) -> dict[str, np.ndarray]:
    """:func:`read_gaze` as float64 arrays ``t``, ``gaze_x``, ``gaze_y`` (no pandas: the
    table's worker processes read every companion for the gaze measures)."""
    path = Path(path)
    if protocol is not None and protocol.logs.gaze.format != "native":
        from trialstats.readers.gaze_exports import read_gaze_export

        gaze = read_gaze_export(path, protocol.logs.gaze)
        raw = {c: gaze[c] for c in GAZE_COLUMNS}
    elif trial_suffix(path) is None:
        raise InputError(f"{path}: not a gaze file (expected .gaze.csv, .gaze.csv.gz or "
                         ".gaze.parquet)")
    else:
        raw = _read_columns(path)
    for col in GAZE_COLUMNS:
        if col not in raw:
            raise InputError(f"{path}: missing required column '{col}' (required: "
                             f"{', '.join(GAZE_COLUMNS)})")
    if len(raw["t"]) < 1:
        raise InputError(f"{path}: no data rows")
    out = {"t": _float_column(raw["t"], "t", path, allow_missing=False)}
    for col in GAZE_COLUMNS[1:]:
        out[col] = _float_column(raw[col], col, path, allow_missing=True)
    t = out["t"]
    back = t[1:] <= t[:-1]
    if back.any():
        i = int(np.flatnonzero(back)[0]) + 1
        raise InputError(f"{path}: {_row_name(path, i)}: t goes back or repeats "
                         f"({t[i]:g} after {t[i - 1]:g}), expected strictly increasing time")
    return out
