"""The tidy metrics table: one row per file of a logs folder (the output of ``trialstats metrics``).

Columns, in this order (docs/architecture.md): ``file`` (path relative to the logs folder, POSIX
separators), the subject key, the factor names (protocol order), the repetition key, extra sidecar
keys (sorted), ``D2C``, ``TCT``, ``SE``, ``avg_speed_kmh``, ``max_offroad_s``, ``rollover``,
``valid``, ``exclusion``, ``message``. Rows are sorted by ``file``. Nothing is lost: a trial that
cannot be analyzed, an orphan sidecar or gaze file and a file of unknown kind each get a row with
``exclusion = "error"`` and a one-line ``message``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trialstats._pool import stop_pool
from trialstats._progress import progress
from trialstats.errors import InputError
from trialstats.logs import (
    first_line,
    gaze_path,
    id_text,
    read_gaze_arrays,
    read_log_arrays,
    read_sidecar,
    row_name,
    scan_folder,
    sidecar_path,
    trial_stem,
)
from trialstats.measures.plan import PENDING, MeasurePlan, add_note
from trialstats.metrics import METRIC_COLUMNS, base_metrics, cut_trial
from trialstats.plausibility import check_trial
from trialstats.protocol import Protocol, all_numeric
from trialstats.route import Route

if TYPE_CHECKING:
    import pandas as pd

TAIL_COLUMNS = (*METRIC_COLUMNS, "valid", "exclusion", "message")
#: the columns of the study's validity rules, after the protocol's measures
RULE_COLUMNS = ("avg_speed_kmh", "max_offroad_s", "rollover")


def tail_columns(protocol: Protocol) -> tuple[str, ...]:
    """The metric and validity columns of the table: ``D2C, TCT, SE``, the protocol's other
    measures' columns (protocol order), ``avg_speed_kmh, max_offroad_s, rollover, valid,
    exclusion, message`` (the study's protocol: exactly ``TAIL_COLUMNS``)."""
    study = [c for c in METRIC_COLUMNS if c not in RULE_COLUMNS]
    extra = [c for spec in protocol.metrics.values() for c in spec.columns() if c not in study]
    return (*study, *extra, *RULE_COLUMNS, "valid", "exclusion", "message")


#: the metrics every valid trial has as finite numbers (trialstats.plausibility)
BASE_FINITE = ("D2C", "TCT", "SE", "avg_speed_kmh", "max_offroad_s")
#: extra sidecar keys with these names are written as ``sidecar_<key>``
RESERVED_COLUMNS = frozenset({"file", *TAIL_COLUMNS})
#: below this many trial files the work is done in this process (a pool costs more than it saves)
PARALLEL_MIN_FILES = 64


def _relative_message(message: str, full: Path, rel: str) -> str:
    # messages name files relative to the logs folder, so the table does not depend on how the
    # folder was spelled on the command line (same inputs -> byte-identical outputs)
    sidecar = sidecar_path(full)
    return message.replace(str(full), rel).replace(str(sidecar), sidecar_path(rel).as_posix())


def analyze_files(paths: Sequence[Path], logs_dir: Path, protocol: Protocol,
                  route: Route) -> list[dict[str, Any]]:
    """Rows of the table for the trial logs ``paths``, in order (never raises for a bad file).

    The logs are read first and projected onto the route together
    (:meth:`Route.project_paths`), then each gets its metrics.
    """
    rows: list[dict[str, Any]] = []
    errors: list[list[str]] = []
    logs: list[dict[str, np.ndarray] | None] = []
    reserved = RESERVED_COLUMNS | set(tail_columns(protocol))
    for path in paths:
        row: dict[str, Any] = {"file": path.relative_to(logs_dir).as_posix()}
        errs: list[str] = []
        try:
            for key, value in read_sidecar(sidecar_path(path), protocol).items():
                # an extra sidecar key named like a column of the table keeps its value
                row[f"sidecar_{key}" if key in reserved else key] = value
        except InputError as exc:
            errs.append(str(exc))
        log = None
        try:
            log = read_log_arrays(path)  # numpy, not pandas: this runs for every trial
        except InputError as exc:
            errs.append(str(exc))
        except Exception as exc:  # a file no check foresaw must not stop a run of thousands
            errs.append(_unforeseen(path, exc))
        rows.append(row)
        errors.append(errs)
        logs.append(log if not errs else None)
    todo = [k for k, log in enumerate(logs) if log is not None]
    # hostile values (coordinates near the float limit) overflow on the way: the plausibility
    # stage turns what that gives into a reason, not a warning on stderr
    with np.errstate(all="ignore"):
        try:
            readable = [(log["x"], log["y"]) for log in logs if log is not None]
            projected = dict(zip(todo, route.project_paths(readable), strict=True))
        except Exception:  # find the file that fails by projecting them one at a time
            projected = {}
            for k in todo:
                log = logs[k]
                assert log is not None
                try:
                    projected[k] = route.project_path(log["x"], log["y"])
                except Exception as exc:
                    errors[k].append(_unforeseen(paths[k], exc))
    plan = MeasurePlan.from_protocol(protocol, route)
    for k, (s, e) in projected.items():
        log = logs[k]
        assert log is not None  # projected holds the readable logs only
        try:
            with np.errstate(all="ignore"):  # as above
                cut = cut_trial(log["t"], log["x"], log["y"], s, e, log["steer"], route,
                                rollover=log.get("rollover"), roll=log.get("roll"))
                rows[k].update(base_metrics(cut, route, protocol.validity))
            gaze, problem = _gaze(paths[k]) if plan.needs_gaze else (None, None)
            values, notes, pending = plan.trial_values(cut, route, gaze, problem)
            rows[k].update(values)
            for note in notes:
                add_note(rows[k], note)
            if pending:
                rows[k][PENDING] = pending
            # every base metric of a valid trial must be finite (a registered measure may be
            # missing for a reason of its own, which its note says)
            check_trial(rows[k], log["t"], log["x"], log["y"], e, protocol.validity,
                        [c for c in BASE_FINITE if c in rows[k]], partial(row_name, paths[k]))
        except Exception as exc:
            errors[k].append(_unforeseen(paths[k], exc))
    for path, row, errs in zip(paths, rows, errors, strict=True):
        if errs:
            row.update({"valid": False, "exclusion": "error",
                        "message": _relative_message("; ".join(errs), path, row["file"])})
    return rows


def _gaze(path: Path) -> tuple[dict[str, np.ndarray] | None, str | None]:
    """The trial's gaze companion as arrays, or None and why (a one-line note)."""
    companion = gaze_path(path)
    if companion is None:
        return None, f"no gaze companion ({trial_stem(path)}.gaze.csv or .gaze.parquet)"
    try:
        return read_gaze_arrays(companion), None
    except InputError as exc:
        return None, str(exc).replace(str(companion), companion.name)


def _unforeseen(path: Path, exc: Exception) -> str:
    return f"{path}: cannot analyze ({type(exc).__name__}: {first_line(exc)})"


# -- parallel work: each worker builds the route once ------------------------------------------
_WORKER: tuple[Path, Protocol, Route] | None = None


def _init_worker(logs_dir: Path, protocol: Protocol, route: Route) -> None:
    global _WORKER
    _WORKER = (logs_dir, protocol, route)


def _analyze_chunk(paths: Sequence[Path]) -> list[dict[str, Any]]:
    assert _WORKER is not None
    logs_dir, protocol, route = _WORKER
    return analyze_files(paths, logs_dir, protocol, route)


def _default_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _rows(trials: list[Path], logs_dir: Path, protocol: Protocol, jobs: int | None,
          show_progress: bool) -> Iterator[list[dict[str, Any]]]:
    jobs = _default_jobs() if jobs is None else jobs
    # built here, so a bad route or region is a usage error before any worker starts
    route = Route.from_protocol(protocol)
    MeasurePlan.from_protocol(protocol, route)
    if jobs <= 1 or len(trials) < PARALLEL_MIN_FILES:
        chunks = [trials[i:i + 16] for i in range(0, len(trials), 16)]
        items: Any = (analyze_files(c, logs_dir, protocol, route) for c in chunks)
        yield from (progress(items, len(chunks), "metrics") if show_progress else items)
        return
    # several chunks per worker balance the load; map() keeps the input order, so the result
    # does not depend on the number of workers
    size = max(1, math.ceil(len(trials) / (jobs * 32)))
    chunks = [trials[i:i + size] for i in range(0, len(trials), size)]
    import multiprocessing as mp

    # fork (where there is one) starts workers without importing everything again; what they
    # all need is imported once here rather than in each of them
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    if ctx is not None:
        import pyarrow.parquet  # noqa: F401
    pool = ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker,
                               initargs=(logs_dir, protocol, route))
    try:
        results = pool.map(_analyze_chunk, chunks)
        # while the workers start, import what the table itself needs (they do not need it)
        import pandas  # noqa: F401

        yield from (progress(results, len(chunks), "metrics") if show_progress else results)
    except BaseException:  # interrupted (Ctrl-C, SIGTERM) or failed
        stop_pool(pool)
        raise
    pool.shutdown()


def metrics_table(logs_dir: str | Path, *, protocol: Protocol, jobs: int | None = None,
                  show_progress: bool = False) -> pd.DataFrame:
    """The metrics of every trial under ``logs_dir``, one row per file found.

    ``jobs`` worker processes (default: all cores for folders of at least
    ``PARALLEL_MIN_FILES`` trials, else this process); the table does not depend on it.

    >>> import tempfile
    >>> from trialstats.protocol import load_protocol, bundled_protocol_path
    >>> proto = load_protocol(bundled_protocol_path())
    >>> metrics_table(tempfile.mkdtemp(), protocol=proto).columns[:4]
    Index(['file', 'participant', 'method', 'delay_ms'], dtype='str')
    """
    logs_dir = Path(logs_dir)
    trials, unmatched = scan_folder(logs_dir)
    # the route's own files (map, centreline CSV) may sit beside the protocol in the folder
    route_files = {p.resolve() for p in protocol.route.input_files}
    trials = [p for p in trials if p.resolve() not in route_files]
    unmatched = [(p, why) for p, why in unmatched if p.resolve() not in route_files]
    trials, shared = _split_shared_stems(trials)
    rows: list[dict[str, Any]] = []
    for chunk in _rows(trials, logs_dir, protocol, jobs, show_progress):
        rows.extend(chunk)
    # measures that need other trials (steering entropy's baseline alpha): a second pass
    MeasurePlan.from_protocol(protocol, Route.from_protocol(protocol)).finish_rows(rows)
    for path, reason in [*unmatched, *shared]:
        rel = path.relative_to(logs_dir).as_posix()
        rows.append({"file": rel, "valid": False, "exclusion": "error",
                     "message": f"{rel}: {reason}"})
    _mark_duplicate_trials(rows, protocol)
    rows.sort(key=lambda r: r["file"])
    return _to_frame(rows, protocol)


def _split_shared_stems(trials: list[Path]) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Trials that share a stem (``a.csv`` and ``a.parquet``) share a sidecar: which one is the
    trial cannot be told, so neither is analyzed."""
    by_stem: dict[tuple[Path, str], list[Path]] = {}
    for p in trials:
        by_stem.setdefault((p.parent, trial_stem(p)), []).append(p)
    keep, shared = [], []
    for p in trials:
        group = by_stem[(p.parent, trial_stem(p))]
        if len(group) == 1:
            keep.append(p)
        else:
            names = ", ".join(q.name for q in group)
            shared.append((p, f"several trial logs share the sidecar {trial_stem(p)}.json "
                              f"({names}); keep one"))
    return keep, shared


def _mark_duplicate_trials(rows: list[dict[str, Any]], protocol: Protocol) -> None:
    """Two analyzed files claiming the same participant, condition and repetition would be
    counted twice: both become errors naming the other."""
    design = protocol.design
    keys = [design.subject, *design.factor_names, design.repetition]
    seen: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for row in rows:
        if row.get("exclusion") != "error":
            # compared as the table writes them: 1 and "1" are one participant
            seen.setdefault(tuple(id_text(row[k]) for k in keys), []).append(row)
    for group in seen.values():
        if len(group) < 2:
            continue
        for row in group:
            names = [r["file"] for r in group if r is not row]
            others = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3
                                             else "")
            what = ", ".join(f"{k}={row[k]}" for k in keys)
            row.update({"valid": False, "exclusion": "error",
                        "message": f"{row['file']}: the same trial ({what}) as {others}"})


def _design_dtype(values: list[Any]) -> Any:
    present = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return "Int64"
    if present and all_numeric(present):
        return "Float64"
    return "str"


def _to_frame(rows: list[dict[str, Any]], protocol: Protocol) -> pd.DataFrame:
    import pandas as pd

    design = protocol.design
    keys = [design.subject, *design.factor_names, design.repetition]
    tail = tail_columns(protocol)
    extra = sorted({k for r in rows for k in r} - {"file", *keys, *tail})
    columns = ["file", *keys, *extra, *tail]
    numeric = {c for c in tail if c not in ("rollover", "valid", "exclusion", "message")}
    data: dict[str, Any] = {}
    for col in columns:
        values = [r.get(col) for r in rows]
        if col in numeric:
            data[col] = pd.Series(np.array([np.nan if v is None else v for v in values],
                                           dtype=float))
        elif col == "rollover":
            data[col] = pd.Series(values, dtype="boolean")
        elif col == "valid":
            data[col] = pd.Series(values, dtype=bool)
        elif col in ("file", "exclusion", "message"):
            data[col] = pd.Series([v or "" for v in values], dtype="str")
        elif col in keys:
            dtype = _design_dtype(values)
            if dtype == "str":
                values = [None if v is None else id_text(v) for v in values]
            data[col] = pd.Series(values, dtype=dtype)
        else:
            data[col] = pd.Series(values, dtype=object).infer_objects()
    return pd.DataFrame(data, columns=columns)


def table_to_csv(table: pd.DataFrame) -> str:
    """The table as CSV text (``\\n`` line ends, floats in shortest round-trip form).

    >>> import pandas as pd
    >>> table_to_csv(pd.DataFrame({"file": ["a.csv"], "D2C": [1 / 3], "valid": [True]}))
    'file,D2C,valid\\na.csv,0.3333333333333333,True\\n'
    """
    return table.to_csv(index=False, lineterminator="\n")
