"""The predictor's error against the path actually driven (paper Section III-C, Tables II-III).

A :class:`PredictionProbe` passed to :func:`~trialstats.sim.runner.simulate_batch` records, at
every ``every``-th operator tick, each guided trial's predicted front-axle path (time-stamped
from the pose the delayed view showed) and, at every tick, where each vehicle's front axle
really is. :meth:`PredictionProbe.errors` then measures the paper's metrics on those records:
FDE, the distance between prediction and the path driven at the horizon, and ADE, its mean over
the horizon (points every ``pred_dt_s`` from the first after the start), at 1, 2 and 3 s, and
the shares of 3-s FDEs above 1-4 m (Table III). It changes nothing in the simulation.

>>> probe = PredictionProbe(every=5)
>>> probe.errors().empty
True
"""

from __future__ import annotations

import numpy as np
import pandas as pd

#: the paper's Table II: (FDE, ADE) in m at 1, 2 and 3 s; PTGC's predictor is the commands-and-
#: context model (C-model), ePTGC's the eye-movement model (E+C-model)
PAPER_TABLE_II = {
    "PTGC": {1: (0.57, 0.43), 2: (1.2, 0.7), 3: (2.33, 1.1)},
    "ePTGC": {1: (0.45, 0.37), 2: (0.78, 0.51), 3: (1.38, 0.73)},
}
#: the paper's Table III: share of 3-s FDEs above 1, 2, 3, 4 m (E+C-model)
PAPER_TABLE_III_EPTGC = {1: 0.309, 2: 0.089, 3: 0.026, 4: 0.011}


class PredictionProbe:
    """Records predicted paths and the driven front-axle path of a batch's trials."""

    def __init__(self, every: int = 5, tick_s: float = 0.1, pred_dt_s: float = 0.1) -> None:
        self.every, self.tick_s, self.pred_dt_s = every, tick_s, pred_dt_s
        self._axle: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self._paths: list[tuple[np.ndarray, ...]] = []

    def record(self, k: int, ids: np.ndarray, guided: np.ndarray, eptgc: np.ndarray, t: float,
               fx: np.ndarray, fy: np.ndarray, t_seen: np.ndarray, xs: np.ndarray,
               ys: np.ndarray) -> None:
        """Tick ``k`` (time ``t``): front axles (fx, fy) of rows ``ids``; and, every
        ``every``-th tick, the paths (xs, ys) predicted for the rows where ``guided``."""
        self._axle.append((k, ids.copy(), fx.copy(), fy.copy()))
        if k % self.every == 0 and guided.any():
            g = np.flatnonzero(guided)
            self._paths.append((ids[g], eptgc[g], t_seen[g].copy(), xs[g].astype(np.float32),
                                ys[g].astype(np.float32)))

    def _driven(self) -> tuple[np.ndarray, np.ndarray]:
        n = 1 + max(int(ids.max()) for _, ids, _, _ in self._axle)
        ticks = 1 + max(k for k, *_ in self._axle)
        pos = np.full((n, ticks, 2), np.nan)
        for k, ids, fx, fy in self._axle:
            pos[ids, k, 0], pos[ids, k, 1] = fx, fy
        return pos, np.arange(ticks) * self.tick_s

    def errors(self, horizons: tuple[int, ...] = (1, 2, 3)) -> pd.DataFrame:
        """Per method (PTGC, ePTGC) and horizon (s): FDE and ADE (m), the number of paths, the
        mean error at the first predicted point (``first``, 0.1 s), the mean size of the final
        error's components along and across the path driven (``along``, ``across``), and at
        the longest horizon the shares of FDE above 1-4 m (columns ``gt1m`` ... ``gt4m``)."""
        if not self._paths:
            return pd.DataFrame()
        pos, times = self._driven()
        ids = np.concatenate([p[0] for p in self._paths])
        ep = np.concatenate([p[1] for p in self._paths])
        t0 = np.concatenate([p[2] for p in self._paths])
        xs = np.concatenate([p[3] for p in self._paths])
        ys = np.concatenate([p[4] for p in self._paths])
        n_pts = xs.shape[1]
        taus = np.arange(n_pts) * self.pred_dt_s
        # the path driven at the paths' time stamps (front axle, linear between ticks)
        u = (t0[:, None] + taus[None, :]) / self.tick_s
        i0 = np.floor(u).astype(np.int64)
        ok = i0 + 1 < len(times)
        i0c = np.minimum(i0, len(times) - 2)
        f = (u - i0c)[..., None]
        rows = ids[:, None]
        truth = (1 - f) * pos[rows, i0c] + f * pos[rows, i0c + 1]
        dist = np.hypot(xs - truth[..., 0], ys - truth[..., 1])
        dist = np.where(ok, dist, np.nan)
        # the error's components along the path driven (its direction at each time stamp)
        # and across it: where a prediction goes wrong, in its speed or in its course
        tang = np.gradient(truth, axis=1)
        tang /= np.maximum(np.hypot(tang[..., 0], tang[..., 1]), 1e-9)[..., None]
        along = (xs - truth[..., 0]) * tang[..., 0] + (ys - truth[..., 1]) * tang[..., 1]
        across = (xs - truth[..., 0]) * tang[..., 1] - (ys - truth[..., 1]) * tang[..., 0]
        out = []
        for name, mask in (("PTGC", ~ep), ("ePTGC", ep)):
            for h in horizons:
                j = round(h / self.pred_dt_s)
                if j >= n_pts:
                    continue
                d = dist[mask, 1:j + 1]
                keep = np.isfinite(d).all(axis=1)
                d = d[keep]
                sel = np.flatnonzero(mask)[keep]
                row = {"method": name, "horizon_s": h, "FDE": float(d[:, -1].mean()),
                       "ADE": float(d.mean()), "paths": int(keep.sum()),
                       "along": float(np.nanmean(np.abs(along[sel, j]))),
                       "across": float(np.nanmean(np.abs(across[sel, j]))),
                       "first": float(d[:, 0].mean())}
                if h == max(horizons):
                    for m in (1, 2, 3, 4):
                        row[f"gt{m}m"] = float((d[:, -1] > m).mean())
                out.append(row)
        return pd.DataFrame(out)
