"""The machine-readable results of ``analyze``: the CSV tables and summary.json.

``summary.json`` records what went in (every input file with its SHA-256, the protocol, the
software versions) and what was decided (transforms, removed subjects, counts), so a report can
be traced to its inputs. JSON and CSV are written with fixed formats (sorted records, no NaN,
``\n`` line ends, shortest round-trip floats): same inputs, same bytes.
"""

from __future__ import annotations

import hashlib
import json
import math
import platform
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from trialstats._atomic import atomic_write_text
from trialstats.inputs import GENERATOR  # what summary.json says made it (inputs.check_out)

if TYPE_CHECKING:
    from trialstats.inputs import Source
    from trialstats.protocol import Protocol


#: the run-time dependencies whose versions summary.json records (pingouin is only the tests'
#: oracle, so it is not among them)
SOFTWARE = ("numpy", "pandas", "scipy", "statsmodels", "matplotlib", "typst")


def jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if value is pd.NA or value is None:
        return None
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return value.as_posix()
    return value


def dumps(obj: Any) -> str:
    return json.dumps(jsonable(obj), indent=2, ensure_ascii=False, allow_nan=False) + "\n"


def records(df: pd.DataFrame | None) -> list[dict[str, Any]]:
    """A DataFrame as JSON-ready records (NaN -> null)."""
    if df is None or len(df) == 0:
        return []
    return [jsonable(r) for r in df.astype(object).to_dict("records")]


def sha256_file(path: Path) -> str:
    with path.open("rb") as fh:  # hashlib reads it in blocks: big logs never sit in memory
        return hashlib.file_digest(fh, "sha256").hexdigest()


def input_files(source: Source) -> list[dict[str, Any]]:
    """Every input file with its size and SHA-256 (paths relative to the input folder)."""
    if source.kind == "table":
        return [{"file": source.path.name, "bytes": source.path.stat().st_size,
                 "sha256": sha256_file(source.path)}]
    from trialstats.logs import folder_files

    out = []
    # the walk of the metrics table (symbolic links to folders followed, hidden files
    # skipped), so every row of metrics.csv is here; a file that cannot be read (a broken link,
    # no permission) is listed without a hash: its metrics row already says why
    for p in folder_files(source.path)[0]:
        entry: dict[str, Any] = {"file": p.relative_to(source.path).as_posix()}
        try:
            entry.update({"bytes": p.stat().st_size, "sha256": sha256_file(p)})
        except OSError as exc:
            entry.update({"bytes": None, "sha256": None,
                          "unreadable": exc.strerror or type(exc).__name__})
        out.append(entry)
    return out


def software_versions() -> dict[str, str]:
    from trialstats import __version__

    versions = {"trialstats": __version__, "python": platform.python_version()}
    for name in SOFTWARE:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:  # pragma: no cover - all are dependencies
            versions[name] = "not installed"
    return versions


def protocol_summary(protocol: Protocol, source: Source) -> dict[str, Any]:
    path = source.protocol_path
    try:
        shown = path.resolve().relative_to(source.path.resolve()).as_posix() \
            if source.kind == "logs" else path.name
    except ValueError:
        shown = path.name  # outside the input: the name only (no absolute paths in outputs)
    d = protocol.design
    logs = protocol.logs
    extra: dict[str, Any] = {}
    if logs.manifest is not None or logs.kind != "native":
        # what identified and read the trials is an input too (the manifest by name and hash)
        extra["logs"] = {
            "kind": logs.kind, "preset": logs.preset, "frame": logs.frame, "clock": logs.clock,
            "manifest": None if logs.manifest is None else {
                "file": logs.manifest.name, "sha256": sha256_file(logs.manifest)}}
    return {
        "file": shown,
        "sha256": sha256_file(path),
        "name": protocol.name,
        "description": protocol.description,
        "design": {"subject": d.subject, "repetition": d.repetition,
                   "factors": [{"name": f.name, "levels": list(f.levels),
                                "reference": f.reference} for f in d.factors],
                   "baseline": d.baseline},
        "validity": dict(protocol.validity.__dict__),
        "metrics": {k: _metric_entry(v) for k, v in protocol.metrics.items()},
        "analysis": dict(protocol.analysis.__dict__),
        **extra,
    }


def _metric_entry(spec: Any) -> dict[str, Any]:
    """A metric as summary.json states it: name, transform, direction, weight, and the measure,
    its parameters and region where they are not the defaults."""
    out = {k: getattr(spec, k) for k in ("name", "transform", "direction", "weight")}
    if spec.metric is not None:
        out["metric"] = spec.metric
    if spec.params:
        out["params"] = {k: list(v) if isinstance(v, tuple) else v
                         for k, v in spec.params.items()}
    if spec.roi != "all":
        out["roi"] = list(spec.roi) if isinstance(spec.roi, tuple) else spec.roi
    if spec.roi_length_m is not None:
        out["roi_length_m"] = spec.roi_length_m
    return out


#: the tables written as CSV, and the AnalysisResult field each comes from
CSV_OUTPUTS = {"anova.csv": "anova", "pairwise.csv": "pairwise", "scores.csv": "scores",
               "descriptives.csv": "descriptives", "assumptions.csv": "assumptions"}


def frame_to_csv(df: pd.DataFrame) -> str:
    """CSV text in metrics.csv's format (:func:`trialstats.table.table_to_csv`), categorical
    factor columns written as their levels."""
    from trialstats.table import table_to_csv

    out = df.copy()
    for col in out.columns:
        if isinstance(out[col].dtype, pd.CategoricalDtype):
            out[col] = out[col].astype(object)
    return table_to_csv(out)


#: the mixed model's tables (``[analysis] model = "lmm"`` or ``"both"``), from LMMAnalysis
LMM_OUTPUTS = {"lmm.csv": "anova", "lmm_emmeans.csv": "emmeans",
               "lmm_pairwise.csv": "pairwise"}


def write_tables(work: Path, table: pd.DataFrame, analysis: Any, lmm: Any = None) -> list[str]:
    """metrics.csv (as ``trialstats metrics`` writes it) and the analysis tables."""
    from trialstats.table import table_to_csv

    atomic_write_text(work / "metrics.csv", table_to_csv(table))
    if analysis is None:
        return ["metrics.csv"]
    for name, attr in CSV_OUTPUTS.items():
        atomic_write_text(work / name, frame_to_csv(getattr(analysis, attr)))
    if lmm is None:
        return ["metrics.csv", *CSV_OUTPUTS]
    for name, attr in LMM_OUTPUTS.items():
        atomic_write_text(work / name, frame_to_csv(getattr(lmm, attr)))
    return ["metrics.csv", *CSV_OUTPUTS, *LMM_OUTPUTS]


def lmm_summary(lmm: Any) -> dict[str, Any] | None:
    """summary.json's ``lmm``: the structure asked for and, per metric, what was fitted, the
    random-effect variances, the notes (simplifications) or the error."""
    if lmm is None:
        return None
    return {"random": lmm.random, "random_slopes": list(lmm.random_slopes), "ddf": lmm.ddf,
            "fits": jsonable(lmm.fits), "agreement": records(lmm.agreement)}


def build_summary(source: Source, protocol: Protocol, table: pd.DataFrame, analysis: Any,
                  counts: Mapping[str, Any], figures: Sequence[Mapping[str, Any]],
                  error: str | None = None, lmm: Any = None) -> dict[str, Any]:
    """summary.json: inputs with SHA-256, protocol, software, decisions, removals, counts."""
    return {
        "generator": GENERATOR,
        "analysis_error": error,
        "software": software_versions(),
        "input": {"kind": source.kind, "name": source.path.resolve().name},
        "inputs": input_files(source),
        "protocol": protocol_summary(protocol, source),
        "counts": {k: v for k, v in counts.items() if k != "excluded_files"},
        "excluded_files": counts["excluded_files"],
        "transforms": records(analysis.transforms) if analysis is not None else [],
        "removed": records(analysis.removed) if analysis is not None else [],
        "lmm": lmm_summary(lmm),
        "figures": [{"stem": f["stem"], "files": [f"figures/{f['stem']}.pdf",
                                                   f"figures/{f['stem']}.png"],
                     "caption": f["caption"]} for f in figures],
    }
