"""Predicted trajectory guidance: the PTGC and ePTGC predictors and the Stanley tracker.

Both predictors run at the operator station at 10 Hz, from the pose the delayed video shows, and
produce a path over ``horizon_s`` (longer than the delay) as a curvature profile integrated at the
seen speed:

* PTGC (paper ref. [3]): the curvature of the operator's current steering command plus its
  recent trend (measured over ``trend_s``, extrapolated for ``trend_hold_s``), shaped by the
  road context (:func:`shape_by_context`: pulled towards the road's curvature where the
  commands agree with the road ahead). A turn appears in the path only once the operator
  steers.
* ePTGC: while the classified intention is "straight", the PTGC path; while it is "left" or
  "right", a pure-pursuit arc to an aim point beside the AOI centre (read as the tangent point
  of the inner edge), blended with the commands' curvature (weight ``command_weight``). The
  turn starts when the gaze does, before the operator steers; a misclassified intention bends
  the path the wrong way, or too early, or not at all.

The road context then bounds the path to the drivable area: every point is moved along the road
normal to at most ``width/2 - road_margin_m`` from the centreline (the LiDAR drivable area of
the paper). Neither use of the context adds a turn the commands or the intention did not ask
for.

On the vehicle, each arriving trajectory loses its first ``t_d`` (the time since the pose it
starts from); the rest is aligned to the vehicle's pose (moved to start at its front axle,
along its heading), bounded to the road the vehicle's own sensors see, and tracked with the
Stanley lateral controller (Hoffmann et al. 2007) at 100 Hz. The predicted path is that of the
front axle, where Stanley measures. Throttle and brake stay the operator's.

>>> import numpy as np
>>> kappa = np.zeros((1, 5)); xs, ys = integrate_path(np.zeros(1), np.zeros(1), np.zeros(1),
...                                                    np.full(1, 10.0), kappa, 0.1)
>>> [round(float(v), 6) for v in xs[0]]
[0.0, 1.0, 2.0, 3.0, 4.0]
"""

from __future__ import annotations

import numpy as np

from trialstats.sim.config import SimConfig
from trialstats.sim.gaze import LEFT, RIGHT, screen_to_ground
from trialstats.sim.road import RoadTable


def steer_to_curvature(steer_deg: np.ndarray, cfg: SimConfig) -> np.ndarray:
    """Curvature (1/m) of the front axle's path with a steering-wheel angle (deg): sin(d) / L.

    (The front axle moves along its wheels, on a circle of radius L / sin(delta) about the
    instantaneous centre; the predicted paths are front-axle paths, tracked where Stanley
    measures.)
    """
    limit = cfg.road_wheel_limit_deg
    delta = np.radians(np.clip(steer_deg / cfg.steering_ratio, -limit, limit))
    return np.sin(delta) / cfg.wheelbase_m


def max_curvature(cfg: SimConfig) -> float:
    """The tightest front-axle curvature the road wheels can steer (1/m): sin(limit) / L."""
    return float(np.sin(np.radians(cfg.road_wheel_limit_deg)) / cfg.wheelbase_m)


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


def bound_to_road(road: RoadTable, xs: np.ndarray, ys: np.ndarray, s_guess: np.ndarray,
                  margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Move path points along the road normal into ``|e| <= width/2 - margin``.

    ``s_guess`` (same shape) starts the projection onto the centreline (the arc length the
    path has covered from a known point).
    """
    s, e = road.project(xs, ys, s_guess, iterations=4)
    cx, cy, c, sn, _ = road.frame(s)
    lim = 0.5 * road.width_m - margin
    out = np.abs(e) > lim
    e_cl = np.clip(e, -lim, lim)
    return np.where(out, cx - sn * e_cl, xs), np.where(out, cy + c * e_cl, ys)


def ptgc_curvature(steer_hist: np.ndarray, cfg: SimConfig, taus: np.ndarray) -> np.ndarray:
    """PTGC: the intended curvature read from the recent commands, over the horizon (n, M).

    ``steer_hist`` (n, k): the last k commands (deg), oldest first, one per 0.1 s tick. The
    intention is their least-squares line over the window, evaluated at its newest end and
    extrapolated for ``trend_hold_s`` (0: the window's mean). Built from past commands, the
    prediction lags the operator and smooths a fast oversteer (paper IV-D).
    """
    k_hist = steer_to_curvature(steer_hist, cfg)
    n = k_hist.shape[1]
    tt = (np.arange(n) - 0.5 * (n - 1)) * cfg.tick_s
    mean = k_hist.mean(axis=1)
    if cfg.trend_hold_s > 0 and n > 1:
        rate = (k_hist * tt[None, :]).sum(axis=1) / float((tt * tt).sum())
        ahead = tt[-1] + np.minimum(taus, cfg.trend_hold_s)
        kappa = mean[:, None] + rate[:, None] * ahead[None, :]
    else:
        kappa = np.repeat(mean[:, None], len(taus), axis=1)
    return np.clip(kappa, -max_curvature(cfg), max_curvature(cfg))


def shape_by_context(k_commands: np.ndarray, k_road: np.ndarray, cfg: SimConfig) -> np.ndarray:
    """PTGC's context: the commands' curvature pulled towards the road's where they agree (n, M).

    ``k_road`` is the centreline's curvature where each predicted point will be (the LiDAR
    view, within ``lidar_range_m``; NaN beyond it). The predictor, like one trained on drives
    that stay on the road, expects the path to follow the road the commands head into: at
    each point the commands' curvature moves towards the road's by ``context_weight`` times
    their agreement, ``clip(context_commit * k_commands / k_road, 0, 1)``. So the context
    shapes a turn the commands have begun (its start, its exit, its radius) but never starts
    one: with straight commands before a curve, or commands turning against it, the path is
    the commands'. Where the road is straight (|k_road| below 1/500 m) the context agrees with
    any command and pulls the path towards straight.
    """
    w = cfg.context_weight
    if w == 0:
        return k_commands
    straight = np.abs(k_road) < 2e-3
    with np.errstate(divide="ignore", invalid="ignore"):
        agree = np.clip(cfg.context_commit * k_commands / k_road, 0.0, 1.0)
    agree = np.where(straight, cfg.context_straight, agree)
    agree = np.where(np.isnan(k_road), 0.0, agree)
    k_target = np.where(straight, 0.0, np.nan_to_num(k_road))
    return k_commands + w * agree * (k_target - k_commands)


def eptgc_curvature(aoi: np.ndarray, intent: np.ndarray, k_commands: np.ndarray,
                    cfg: SimConfig, on_road: np.ndarray | None = None) -> np.ndarray:
    """ePTGC: the PTGC path while the intention is "straight", a gaze arc in turns (n, M).

    In a turn the AOI centre is read as the tangent point of the inner edge; the aim point lies
    ``tp_offset_m`` beside it across the line of sight, away from the inside of the turn (the
    path a driver takes past a tangent point; Land and Lee 1994), and the path is the
    pure-pursuit arc to it, blended with the commands' curvature (``command_weight``).
    ``k_commands`` is the PTGC curvature profile (n, M); where the AOI is not on the road
    (``on_road`` False: a glance above the horizon) the path is the PTGC one.
    """
    X, Y = screen_to_ground(aoi[:, 0], aoi[:, 1], cfg)
    D = np.sqrt(X * X + Y * Y)
    side = np.where(intent == LEFT, -1.0, 1.0)
    ax = np.maximum(X - side * cfg.tp_offset_m * Y / D, 1.0)  # left normal of the sight: (-Y, X)
    ay = Y + side * cfg.tp_offset_m * X / D
    k_beside = 2.0 * ay / (ax * ax + ay * ay)
    # past the apex the aim point drifts off the centreline; the tangent-point relation of
    # Land and Lee (1994), kappa = sin(theta) / D (the arc concentric with the inner edge),
    # holds there: move towards the tighter of the two by ``tp_tighten``
    k_concentric = -side * np.abs(Y) / (D * D)
    k_tight = np.where(np.abs(k_concentric) > np.abs(k_beside), k_concentric, k_beside)
    k_gaze = (1.0 - cfg.tp_tighten) * k_beside + cfg.tp_tighten * k_tight
    w = cfg.command_weight
    turning = (intent == LEFT) | (intent == RIGHT)
    if on_road is not None:
        turning &= on_road
    blended = (1.0 - w) * k_gaze[:, None] + w * k_commands
    return np.where(turning[:, None], blended, k_commands)


def align_to_vehicle(traj: np.ndarray, first_kept: np.ndarray, x: np.ndarray, y: np.ndarray,
                     psi: np.ndarray) -> np.ndarray:
    """Drop each path's first ``first_kept`` points and move the rest onto the vehicle's pose.

    The time alignment drops the ``t_d`` already past; the spatial alignment rotates the rest
    about its first point so its heading there becomes ``psi`` and translates that point to
    ``(x, y)``: the front axle and the direction it moves in (heading plus road-wheel angle),
    where Stanley measures. The dropped points are replaced at the
    end by continuing the last segment, so every row keeps ``M`` points.

    Why rigid: a path left where it was predicted pulls the vehicle back onto a course
    dead-reckoned from a pose ``t_d`` old, and one only translated makes the vehicle re-trace
    the heading it had ``t_d`` ago; both turn the delay into a heading oscillation on the
    vehicle (we tried). Aligned, the path carries the predicted *shape* of the motion from now.
    """
    n, m, _ = traj.shape
    j0 = np.clip(first_kept, 0, m - 2)
    k = j0[:, None] + np.arange(m)[None, :]
    kept = traj[np.arange(n)[:, None], np.minimum(k, m - 1)]
    last = traj[:, -1] - traj[:, -2]
    kept = kept + np.maximum(k - (m - 1), 0)[..., None] * last[:, None, :]
    # the path's tangent at its first point (not its first chord, which already points half
    # the first segment's turn further): a chord aligned with the wheels would turn the whole
    # path by that half-turn and the vehicle would steer too little (12 % at 10 m/s)
    d0, d1 = kept[:, 1] - kept[:, 0], kept[:, 2] - kept[:, 1]
    h0 = np.arctan2(d0[:, 1], d0[:, 0])
    turn = (np.arctan2(d1[:, 1], d1[:, 0]) - h0 + np.pi) % (2.0 * np.pi) - np.pi
    rot = psi - (h0 - 0.5 * turn)
    c, s_ = np.cos(rot)[:, None], np.sin(rot)[:, None]
    rx, ry = kept[..., 0] - kept[:, :1, 0], kept[..., 1] - kept[:, :1, 1]
    return np.stack([x[:, None] + c * rx - s_ * ry, y[:, None] + s_ * rx + c * ry], axis=-1)


class StanleyTracker:
    """Tracks each trial's newest trajectory from its front axle (Hoffmann et al. 2007).

    The Stanley law on the current path segment, with the path's curvature as a feed-forward
    and the heading error taken against the direction the front axle moves in (heading plus
    road-wheel angle ``delta_now``), so that the two do not count the same turn twice::

        delta = asin(L * kappa) + (psi_path - psi - delta_now) + atan(k * e / (k_soft + v))

    On a circle with the front axle on the path, the last two terms vanish.
    """

    def __init__(self, cfg: SimConfig, n: int, m: int) -> None:
        self.cfg = cfg
        self.m = m
        shape = (n, m - 1)
        # per segment: start point, unit direction, length, heading, curvature
        self.ax, self.ay = np.zeros(shape), np.zeros(shape)
        self.ux, self.uy = np.ones(shape), np.zeros(shape)
        self.length = np.ones(shape)
        self.heading = np.zeros(shape)
        self.kappa = np.zeros(shape)
        self.j = np.zeros(n, dtype=np.int64)  # current segment
        self._base = np.arange(n) * (m - 1)

    def rebatch(self, n: int) -> None:
        """After the batch was cut to ``n`` rows (see runner)."""
        self._base = np.arange(n) * (self.m - 1)

    def load(self, rows: np.ndarray, paths: np.ndarray) -> None:
        """New (aligned) trajectories for ``rows``; tracking restarts at their first segment."""
        d = np.diff(paths, axis=1)
        seg = np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-6)
        h = np.unwrap(np.arctan2(d[..., 1], d[..., 0]), axis=1)
        k = np.zeros(h.shape)
        k[:, 1:] = np.diff(h, axis=1) / (0.5 * (seg[:, 1:] + seg[:, :-1]))
        k[:, 0] = k[:, 1]
        # a 3-tap mean: where the road bound clips the path it has kinks, whose one-segment
        # curvature would jerk the wheel; and no more than the road wheels can steer
        k[:, 1:-1] = (k[:, :-2] + k[:, 1:-1] + k[:, 2:]) / 3.0
        k = np.clip(k, -max_curvature(self.cfg), max_curvature(self.cfg))
        self.ax[rows], self.ay[rows] = paths[:, :-1, 0], paths[:, :-1, 1]
        self.ux[rows], self.uy[rows] = d[..., 0] / seg, d[..., 1] / seg
        self.length[rows] = seg
        self.heading[rows] = h
        self.kappa[rows] = k
        self.j[rows] = 0

    def steer(self, px: np.ndarray, py: np.ndarray, wheels: np.ndarray,
              v: np.ndarray) -> np.ndarray:
        """Steering-wheel command (deg) towards the current paths for front axles (px, py).

        ``wheels``: the direction the front axle moves in (heading plus road-wheel angle).
        """
        cfg = self.cfg
        flat = self._base + self.j
        wx = px - self.ax.ravel()[flat]
        wy = py - self.ay.ravel()[flat]
        ux, uy = self.ux.ravel()[flat], self.uy.ravel()[flat]
        along = wx * ux + wy * uy
        # signed distance to the segment's line: > 0 when the path lies to the vehicle's left
        e = wx * uy - wy * ux
        # Stanley's heading error is against the path's tangent at the nearest point; on a
        # polyline of a curved path that is the chord's heading turned by the curvature times
        # the distance from the segment's middle (the chord's heading alone is off by up to
        # half the segment's turn; with paths re-aligned every 0.1 s, the vehicle then steered
        # about 12 % too little and the operator made up for it)
        kappa, seg = self.kappa.ravel()[flat], self.length.ravel()[flat]
        tangent = self.heading.ravel()[flat] + kappa * (np.clip(along, 0.0, seg) - 0.5 * seg)
        heading_err = (tangent - wheels + np.pi) % (2.0 * np.pi) - np.pi
        ff = np.arcsin(np.clip(cfg.wheelbase_m * kappa, -1.0, 1.0))
        delta = ff + heading_err + np.arctan2(cfg.stanley_k * e, cfg.stanley_soft + v)
        # the front axle passed the segment's end: use the next one from the next step on
        self.j = np.minimum(self.j + (along > self.length.ravel()[flat]), self.m - 2)
        return np.degrees(delta) * cfg.steering_ratio
