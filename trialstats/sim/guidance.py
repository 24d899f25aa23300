"""Predicted trajectory guidance: the PTGC and ePTGC predictors and the Stanley tracker.

Both predictors run at the operator station at 10 Hz, from the pose the delayed video shows, and
produce a path over ``horizon_s`` (longer than the delay) as a curvature profile integrated at the
seen speed:

* PTGC (paper ref. [3]): the curvature of the operator's current steering command plus its
  recent trend (measured over ``trend_s``, extrapolated for ``trend_hold_s``). A turn appears in
  the path only once the operator steers.
* ePTGC: the curvature implied by the gaze AOI and the classified intention, blended with the
  commands' curvature (weight ``command_weight``): going straight, a pure-pursuit arc to the AOI
  centre on the ground; turning, the arc concentric with the inner road edge implied by a
  tangent-point bearing theta at distance D, ``kappa = sin(theta) / D`` (Land and Lee 1994), with
  the sign of the classified turn. A misclassified intention bends the path the wrong way.

The road context then bounds the path to the drivable area: every point is moved along the road
normal to at most ``width/2 - road_margin_m`` from the centreline. It never adds a turn the
commands or the intention did not ask for; it only keeps the path on the road (the LiDAR
drivable area of the paper).

On the vehicle, each arriving trajectory loses its first ``t_d`` (the time since the pose it
starts from), the rest is aligned to the vehicle's current pose (rotated and moved so it starts
at the vehicle, along its heading), bounded again to the road the vehicle's own sensors see, and
tracked with the Stanley lateral controller (Hoffmann et al. 2007) at 100 Hz; throttle and brake
stay the operator's.

>>> import numpy as np
>>> kappa = np.zeros((1, 5)); xs, ys = integrate_path(np.zeros(1), np.zeros(1), np.zeros(1),
...                                                    np.full(1, 10.0), kappa, 0.1)
>>> [round(float(v), 6) for v in xs[0]]
[0.0, 1.0, 2.0, 3.0, 4.0]
"""

from __future__ import annotations

import numpy as np

from trialstats.route import Route
from trialstats.sim.config import SimConfig
from trialstats.sim.gaze import LEFT, RIGHT, screen_to_ground


def steer_to_curvature(steer_deg: np.ndarray, cfg: SimConfig) -> np.ndarray:
    """Path curvature (1/m) the kinematic bicycle drives with a steering-wheel angle (deg)."""
    limit = cfg.road_wheel_limit_deg
    delta = np.radians(np.clip(steer_deg / cfg.steering_ratio, -limit, limit))
    return np.tan(delta) / cfg.wheelbase_m


def integrate_path(x0: np.ndarray, y0: np.ndarray, psi0: np.ndarray, v: np.ndarray,
                   kappa: np.ndarray, dtau: float) -> tuple[np.ndarray, np.ndarray]:
    """Points of a path from poses (n,) with curvature (n, M) at speed v: (n, M) x and y."""
    ds = (v * dtau)[:, None]
    dpsi = kappa * ds
    psi = psi0[:, None] + np.concatenate([np.zeros((len(x0), 1)), np.cumsum(dpsi[:, :-1],
                                                                            axis=1)], axis=1)
    mid = psi[:, :-1] + 0.5 * dpsi[:, :-1]
    zero = np.zeros((len(x0), 1))
    xs = x0[:, None] + np.concatenate([zero, np.cumsum(ds * np.cos(mid), axis=1)], axis=1)
    ys = y0[:, None] + np.concatenate([zero, np.cumsum(ds * np.sin(mid), axis=1)], axis=1)
    return xs, ys


def bound_to_road(route: Route, xs: np.ndarray, ys: np.ndarray, s_guess: np.ndarray,
                  margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Move path points along the road normal into ``|e| <= width/2 - margin``.

    ``s_guess`` (same shape) starts a few Newton steps of the projection onto the centreline;
    the route is smooth at the scale of a step, so this is much cheaper than a windowed search.
    """
    s = s_guess.copy()
    for _ in range(4):
        c = route.point_at(s)
        h = route.heading_at(s)
        k = route.curvature_at(s)
        dx, dy = xs - c[..., 0], ys - c[..., 1]
        along = dx * np.cos(h) + dy * np.sin(h)
        e = -dx * np.sin(h) + dy * np.cos(h)
        s = s + np.clip(along / np.maximum(1.0 - k * e, 0.2), -20.0, 20.0)
    c = route.point_at(s)
    h = route.heading_at(s)
    dx, dy = xs - c[..., 0], ys - c[..., 1]
    e = -dx * np.sin(h) + dy * np.cos(h)
    lim = 0.5 * route.width_m - margin
    out = np.abs(e) > lim
    e_cl = np.clip(e, -lim, lim)
    bx = np.where(out, c[..., 0] - np.sin(h) * e_cl, xs)
    by = np.where(out, c[..., 1] + np.cos(h) * e_cl, ys)
    return bx, by


def ptgc_curvature(steer_hist: np.ndarray, cfg: SimConfig, taus: np.ndarray) -> np.ndarray:
    """PTGC: the commands' curvature and its trend over the horizon (n, M).

    ``steer_hist`` (n, k): the last k commands (deg), oldest first, one per 0.1 s tick.
    """
    k_now = steer_to_curvature(steer_hist[:, -1], cfg)
    k_then = steer_to_curvature(steer_hist[:, 0], cfg)
    span = (steer_hist.shape[1] - 1) * cfg.tick_s
    rate = (k_now - k_then) / span if span > 0 else np.zeros_like(k_now)
    k_max = steer_to_curvature(np.array(cfg.road_wheel_limit_deg * cfg.steering_ratio), cfg)
    kappa = k_now[:, None] + rate[:, None] * np.minimum(taus, cfg.trend_hold_s)[None, :]
    return np.clip(kappa, -k_max, k_max)


def eptgc_curvature(aoi: np.ndarray, intent: np.ndarray, steer_now: np.ndarray,
                    cfg: SimConfig, n_points: int) -> np.ndarray:
    """ePTGC: curvature from the AOI (mean x, mean y, ...) and the intention, blended (n, M)."""
    X, Y = screen_to_ground(aoi[:, 0], aoi[:, 1], cfg)
    D2 = X * X + Y * Y
    pursuit = 2.0 * Y / D2  # arc through the AOI centre
    sin_theta = np.abs(Y) / np.sqrt(D2)
    turn = sin_theta / np.sqrt(D2)  # concentric with the inner edge (tangent point)
    k_gaze = np.where(intent == LEFT, turn, np.where(intent == RIGHT, -turn, pursuit))
    w = cfg.command_weight
    kappa = (1.0 - w) * k_gaze + w * steer_to_curvature(steer_now, cfg)
    return np.repeat(kappa[:, None], n_points, axis=1)


def align_to_vehicle(traj: np.ndarray, first_kept: np.ndarray, x: np.ndarray, y: np.ndarray,
                     psi: np.ndarray) -> np.ndarray:
    """Drop each path's first ``first_kept`` points and move the rest onto the vehicle's pose.

    The kept part is rotated about its first point so its heading there becomes ``psi`` and
    translated so that point becomes ``(x, y)``; the dropped tail of the array is filled by
    continuing the last segment, so every row keeps ``M`` points.
    """
    n, m, _ = traj.shape
    j0 = np.clip(first_kept, 0, m - 2)
    idx = np.minimum(j0[:, None] + np.arange(m)[None, :], m - 1)
    rows = np.arange(n)[:, None]
    kept = traj[rows, idx]
    beyond = (j0[:, None] + np.arange(m)[None, :]) - (m - 1)
    last = traj[:, -1] - traj[:, -2]
    kept = kept + np.maximum(beyond, 0)[..., None] * last[:, None, :]
    d0 = kept[:, 1] - kept[:, 0]
    rot = psi - np.arctan2(d0[:, 1], d0[:, 0])
    c, s_ = np.cos(rot)[:, None], np.sin(rot)[:, None]
    rx, ry = kept[..., 0] - kept[:, :1, 0], kept[..., 1] - kept[:, :1, 1]
    return np.stack([x[:, None] + c * rx - s_ * ry, y[:, None] + s_ * rx + c * ry], axis=-1)


class StanleyTracker:
    """Tracks each trial's newest trajectory from its front axle (Hoffmann et al. 2007)."""

    def __init__(self, cfg: SimConfig, n: int, m: int) -> None:
        self.cfg = cfg
        self.path = np.zeros((n, m, 2))
        self.path[:, :, 0] = np.arange(m)[None, :]  # a placeholder straight line along +x
        self.j = np.zeros(n, dtype=np.int64)  # current segment
        self._rows = np.arange(n)

    def load(self, rows: np.ndarray, paths: np.ndarray) -> None:
        """New (aligned) trajectories for ``rows``; tracking restarts at their first segment."""
        self.path[rows] = paths
        self.j[rows] = 0

    def steer(self, px: np.ndarray, py: np.ndarray, psi: np.ndarray, v: np.ndarray,
              window: int = 4) -> np.ndarray:
        """Steering-wheel command (deg) towards the current paths for front axles (px, py)."""
        cfg, traj = self.cfg, self.path
        m = traj.shape[1]
        idx = np.clip(self.j[:, None] + np.arange(window)[None, :], 0, m - 2)
        r = self._rows[:, None]
        a = traj[r, idx]
        b = traj[r, idx + 1]
        d = b - a
        L2 = np.maximum((d ** 2).sum(axis=-1), 1e-9)
        wx, wy = px[:, None] - a[..., 0], py[:, None] - a[..., 1]
        u = np.clip((wx * d[..., 0] + wy * d[..., 1]) / L2, 0.0, 1.0)
        ex, ey = wx - u * d[..., 0], wy - u * d[..., 1]
        dist2 = ex * ex + ey * ey
        best = np.argmin(dist2, axis=1)
        self.j = idx[self._rows, best]
        db = d[self._rows, best]
        seg_heading = np.arctan2(db[:, 1], db[:, 0])
        norm = np.sqrt(L2[self._rows, best])
        # signed distance to the segment's line: > 0 when the path lies to the vehicle's left
        e = -(db[:, 0] * wy[self._rows, best] - db[:, 1] * wx[self._rows, best]) / norm
        heading_err = (seg_heading - psi + np.pi) % (2.0 * np.pi) - np.pi
        delta = heading_err + np.arctan2(cfg.stanley_k * e, cfg.stanley_soft + v)
        return np.degrees(delta) * cfg.steering_ratio
