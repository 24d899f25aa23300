"""Synthetic trial logs for the tests: paths laid out relative to a route's centreline.

Every log here is built from closed-form geometry (a point at arc length ``s`` and offset ``e``
along the centreline normal), so the tests know the answer without running trialstats' metrics.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trialstats.route import Route


def offset_points(route: Route, s: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points at arc length ``s`` and signed lateral offset ``e`` (left positive)."""
    p = route.point_at(s)
    h = route.heading_at(s)
    return p[:, 0] - np.sin(h) * e, p[:, 1] + np.cos(h) * e


def lap_log(route: Route, speed_mps: float = 10.0, rate_hz: float = 20.0,
            offset: Callable[[np.ndarray], np.ndarray] | float = 0.0, extra_s: float = 5.0,
            steer: Callable[[np.ndarray], np.ndarray] | float = 0.0,
            t0: float = 0.0) -> pd.DataFrame:
    """One lap at constant speed along the centreline (``s`` grows by ``speed_mps / rate_hz``
    per sample), ``offset(s)`` to the left, going ``extra_s`` metres past the finish."""
    n = int(np.floor((route.length + extra_s) / speed_mps * rate_hz)) + 1
    t = t0 + np.arange(n) / rate_hz
    s = (t - t0) * speed_mps
    e = offset(s) if callable(offset) else np.full(n, float(offset))
    x, y = offset_points(route, s, e)
    st = steer(t) if callable(steer) else np.full(n, float(steer))
    return pd.DataFrame({"t": t, "x": x, "y": y, "steer": st, "speed": np.full(n, speed_mps)})


def sidecar(participant: Any = "P01", method: Any = "DC", delay_ms: Any = 200,
            repetition: Any = 1, **extra: Any) -> dict[str, Any]:
    return {"participant": participant, "method": method, "delay_ms": delay_ms,
            "repetition": repetition, **extra}


def write_trial(folder: Path, stem: str, log: pd.DataFrame, meta: dict[str, Any] | None,
                fmt: str = "parquet") -> Path:
    """Write ``<stem>.<fmt>`` and (unless ``meta`` is None) ``<stem>.json`` into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{stem}.{fmt}"
    if fmt == "parquet":
        log.to_parquet(path, index=False)
    elif fmt == "csv":
        log.to_csv(path, index=False)
    elif fmt == "csv.gz":
        log.to_csv(path, index=False, compression="gzip")
    else:
        raise ValueError(fmt)
    if meta is not None:
        (folder / f"{stem}.json").write_text(json.dumps(meta))
    return path
