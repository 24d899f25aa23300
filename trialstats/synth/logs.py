"""Trial logs along a protocol's route whose D2C, TCT and SE are chosen values.

Each trial of a tidy table (from :func:`trialstats.synth.simulate_trials`) becomes a log in the
format of ``docs/log-format.md``: ``<stem>.parquet`` (or ``.csv``) with ``t, x, y, steer,
speed`` and the sidecar ``<stem>.json``, plus ``protocol.toml`` at the top of the folder.
The mechanisms:

- *TCT*: the vehicle advances along the centreline at a constant ``ds/dt = L / TCT`` and is
  sampled at ``RATE_HZ`` from ``t = 0`` to two seconds past the finish, so ``s`` first reaches
  ``L`` at ``t = TCT``;
- *D2C*: the lateral offset is ``e(s) = A sin(2 pi m s / L)`` (``m`` a random whole number of
  waves), with ``A`` chosen so that ``integral |e| ds`` over ``[0, L]`` is the D2C;
- *SE*: the steering wheel follows the route's curvature (a steering ratio times the
  kinematic angle ``atan(wheelbase * kappa)``) plus a corrective sine, scaled so its
  time-weighted mean ``|steer|`` up to the finish is the SE;
- an *invalid* trial is driven too slowly: its TCT is stretched so the average speed is
  ``INVALID_SPEED_SHARE`` of the protocol's minimum, which the validity rules exclude.

The integrals are of the piecewise-linear signals between samples (the definition the metrics
use), so a metric computed from the logs differs from the chosen value only by the projection
of ``x, y`` back onto the dense centreline (well below 0.1 %).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from trialstats._atomic import atomic_dir
from trialstats.protocol import Protocol, copy_route_files
from trialstats.route import Route

RATE_HZ = 20.0
#: seconds logged after the finish (a real log does not stop exactly at the line)
AFTER_FINISH_S = 2.0
STEERING_RATIO = 15.0
WHEELBASE_M = 2.7
#: average speed of an invalid (too slow) trial, as a share of validity.min_avg_speed_kmh
INVALID_SPEED_SHARE = 0.7
#: a path must stay this far inside the road edge (share of the half width)
MAX_OFFSET_SHARE = 0.9


def _abs_integral(y: np.ndarray, x: np.ndarray) -> float:
    """Integral of |y| dx for y linear between samples (split exactly at sign changes).

    Written here rather than taken from trialstats.metrics so that the generated logs are
    calibrated independently of the code they are used to test.
    """
    dx = np.diff(x)
    a, b = y[:-1], y[1:]
    same = a * b >= 0
    tot = np.abs(a) + np.abs(b)
    with np.errstate(invalid="ignore", divide="ignore"):
        cross = np.where(tot > 0, (a * a + b * b) / np.where(tot > 0, tot, 1.0), 0.0)
    return float(np.sum(0.5 * dx * np.where(same, np.abs(a) + np.abs(b), cross)))


def trial_log(route: Route, d2c: float, tct: float, se: float,
              rng: np.random.Generator) -> pd.DataFrame:
    """One trial's samples ``t, x, y, steer, speed`` with these D2C (m^2), TCT (s), SE (deg).

    >>> from trialstats.protocol import load_protocol, bundled_protocol_path
    >>> route = Route.from_protocol(load_protocol(bundled_protocol_path()))
    >>> log = trial_log(route, 300.0, 90.0, 12.0, np.random.default_rng(0))
    >>> list(log.columns), float(log["t"].iloc[-1])
    (['t', 'x', 'y', 'steer', 'speed'], 92.0)
    """
    if not (d2c > 0 and tct > 0 and se > 0) or not all(map(math.isfinite, (d2c, tct, se))):
        raise ValueError(f"D2C, TCT and SE must be finite and > 0, got {d2c}, {tct}, {se}")
    L = route.length
    n_finish = max(2, math.ceil(tct * RATE_HZ))
    t = np.linspace(0.0, tct, n_finish + 1)  # the finish is a sample: s(TCT) = L exactly
    dt = t[1] - t[0]
    t = np.concatenate([t, tct + dt * np.arange(1, math.ceil(AFTER_FINISH_S / dt) + 1)])
    s = t * (L / tct)
    if not route.closed:
        s = np.minimum(s, L)
    waves = int(rng.integers(4, 10))
    shape = np.sin(2 * np.pi * waves * s / L)
    upto = t <= tct
    amplitude = d2c / _abs_integral(shape[upto], s[upto])
    if amplitude > MAX_OFFSET_SHARE * route.width_m / 2:
        raise ValueError(f"D2C {d2c:g} m^2 needs offsets of {amplitude:.2f} m, beyond "
                         f"{MAX_OFFSET_SHARE:.0%} of the half road width ({route.width_m} m)")
    e = amplitude * shape
    centre = route.point_at(s)
    heading = route.heading_at(s)
    x = centre[:, 0] - e * np.sin(heading)  # left of the driving direction is +e
    y = centre[:, 1] + e * np.cos(heading)
    kappa = route.curvature_at(s)
    steer = (STEERING_RATIO * np.degrees(np.arctan(WHEELBASE_M * kappa))
             + 0.3 * se * np.sin(2 * np.pi * t / rng.uniform(3.0, 6.0)))
    steer = steer * (se / (_abs_integral(steer[upto], t[upto]) / tct))
    # the speed a vehicle on this path has (m/s), for readers that plot or check it
    speed = np.hypot(np.gradient(x, t), np.gradient(y, t))
    return pd.DataFrame({"t": t, "x": x, "y": y, "steer": steer, "speed": speed})


def write_trial_logs(data: pd.DataFrame, *, protocol: Protocol, folder: str | Path,
                     seed: int = 0, fmt: str = "parquet") -> pd.DataFrame:
    """Write one log + sidecar per row of ``data`` and ``protocol.toml`` into ``folder``.

    ``data`` has the protocol's subject, factor and repetition columns, ``D2C``, ``TCT``,
    ``SE`` and ``valid`` (as :func:`~trialstats.synth.simulate_trials` makes it). The folder is
    built aside and moved into place (replacing an existing one). Returns the table with
    ``file`` (relative path) first and ``TCT`` as written (stretched for invalid trials).
    Seeded: same arguments, same bytes.
    """
    if fmt not in ("parquet", "csv"):
        raise ValueError(f"fmt must be 'parquet' or 'csv', not {fmt!r}")
    design = protocol.design
    route = Route.from_protocol(protocol)
    keys = [design.subject, *design.factor_names, design.repetition]
    rng = np.random.default_rng(seed)
    slow_tct = route.length / (INVALID_SPEED_SHARE * protocol.validity.min_avg_speed_kmh / 3.6)
    out = data.copy()
    files, tcts = [], []
    with atomic_dir(folder) as work:
        (work / "protocol.toml").write_text(protocol.source_text, encoding="utf-8")
        copy_route_files(protocol, work)  # the map or centreline the copy names
        for r in data.to_dict("records"):
            values = {k: r[k] for k in keys}
            stem = "_".join(str(values[k]) for k in keys[:-1]) + f"_r{values[keys[-1]]}"
            tct = float(r["TCT"]) if bool(r["valid"]) else max(float(r["TCT"]), slow_tct)
            log = trial_log(route, float(r["D2C"]), tct, float(r["SE"]), rng)
            name = f"{stem}.{fmt}"
            if fmt == "parquet":
                log.to_parquet(work / name, index=False)
            else:
                log.to_csv(work / name, index=False, lineterminator="\n", float_format="%.6f")
            sidecar = {k: (v.item() if isinstance(v, np.generic) else v)
                       for k, v in values.items()}
            (work / f"{stem}.json").write_text(json.dumps(sidecar, sort_keys=True) + "\n",
                                               encoding="utf-8")
            files.append(name)
            tcts.append(tct)
    out["TCT"] = tcts
    out.insert(0, "file", files)
    return out
