"""Gaze at 90 Hz on the delayed front camera, its 10 Hz area of interest and intention classifier.

Screen coordinates are normalized: ``gaze_x`` 0 (left) to 1 (right), ``gaze_y`` 0 (top) to
1 (bottom), the horizon at ``gaze_y = 0.5``; the camera is a pinhole at the operator's eye height
with the configured fields of view, looking along the vehicle's heading *as the delayed video
shows it*.

Targets (per 0.1 s tick): a guiding fixation on the road centre 1-2 s ahead (Land and Lee 1994;
Lappi 2014), or, when a curve lies within that preview, the tangent point of its inner edge
(Land and Lee 1994). Between ticks the eye pursues the moving target; a change of target is a
saccade that lands within about 30 ms. Occasional glances leave the road; fixation noise is
Gaussian; blinks lose whole ticks and the tracker loses single samples (NaN). Now and then the
operator is distracted: the eyes leave the screen (the tracker reports nothing) for a
log-normally distributed time, and the operator, who cannot see the road, holds the wheel and the
pedals (:attr:`GazeBatch.distracted`; see :class:`~trialstats.sim.operator.OperatorBatch`).

The area of interest (AOI) is a bivariate Gaussian fitted to the last ``aoi_window_s`` of valid
samples at 10 Hz (mean x, mean y, sd x, sd y; paper Section II). The intention classifier turns it
into straight / left / right from the AOI's bearing; it knows nothing of the route, so glances,
noise and a drift off the centreline make it err.

>>> import numpy as np
>>> gx, gy = project_to_screen(np.array([20.0]), np.array([2.0]), SimConfig())
>>> round(float(gx[0]), 3), round(float(gy[0]), 3)
(0.471, 0.561)
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from trialstats.sim import kernels
from trialstats.sim.config import SimConfig
from trialstats.sim.operator import to_vehicle_frame
from trialstats.sim.road import RoadTable

STRAIGHT, LEFT, RIGHT = 0, 1, -1
CURVE_KAPPA = 1.0 / 150.0  # curvature above which the road counts as a curve (1/m)
HORIZON_MARGIN = 0.01  # AOI centres less than this below the horizon are not on the road


def _screen_span(cfg: SimConfig) -> tuple[float, float]:
    """Width and height of the screen at unit distance from the pinhole (2 tan(fov / 2))."""
    return (2.0 * math.tan(math.radians(cfg.camera_hfov_deg) / 2.0),
            2.0 * math.tan(math.radians(cfg.camera_vfov_deg) / 2.0))


def project_to_screen(X: np.ndarray, Y: np.ndarray, cfg: SimConfig) -> tuple[np.ndarray, ...]:
    """Ground point (forward X, left Y, m) -> normalized screen coordinates (x right, y down)."""
    X = np.maximum(X, 1.0)
    tx, ty = _screen_span(cfg)
    gx = 0.5 - (Y / X) / tx
    gy = 0.5 + (cfg.camera_height_m / X) / ty
    return np.clip(gx, 0.0, 1.0), np.clip(gy, 0.0, 1.0)


def screen_to_ground(gx: np.ndarray, gy: np.ndarray, cfg: SimConfig) -> tuple[np.ndarray, ...]:
    """Inverse of :func:`project_to_screen` on the ground plane (distance capped at 60 m)."""
    tx, ty = _screen_span(cfg)
    below = np.maximum((gy - 0.5) * ty, cfg.camera_height_m / 60.0)
    X = cfg.camera_height_m / below
    return X, X * (0.5 - gx) * tx


def gaze_targets(road: RoadTable, x: np.ndarray, y: np.ndarray, psi: np.ndarray, v: np.ndarray,
                 s: np.ndarray, look_ahead: np.ndarray, cfg: SimConfig) -> tuple[np.ndarray, ...]:
    """Where each operator looks in the delayed image: ((gx, gy), looking at a tangent point)."""
    if kernels.ENABLED and kernels.FUSED:  # one compiled loop (the same bits)
        return _gaze_targets_compiled(road, x, y, psi, v, s, look_ahead, cfg)
    preview = np.maximum(v * look_ahead, 6.0)
    reach = preview * 1.3 + 5.0
    # a curve within the preview (or the one being driven): look at its tangent point
    u = np.linspace(0.0, 1.0, 12)[None, :]
    k_ahead = road.curvature(s[:, None] + u * reach[:, None])
    in_curve = np.abs(k_ahead) > CURVE_KAPPA
    has_curve = in_curve.any(axis=1)
    first = np.argmax(in_curve, axis=1)
    side = np.sign(k_ahead[np.arange(len(s)), first])
    # the tangent point: the inner-edge point whose bearing is the least towards the inside
    # (nearer edge points lie further inside, those beyond it are hidden behind it)
    # (looked for within the preview, where the operator's attention is)
    s_edge = s[:, None] + np.linspace(0.05, 1.0, 40)[None, :] * reach[:, None]
    cx, cy, ch, sh, _ = road.frame(s_edge)
    half = 0.5 * road.width_m
    ex = cx - sh * half * side[:, None]
    ey = cy + ch * half * side[:, None]
    X, Y = to_vehicle_frame(ex, ey, x[:, None], y[:, None], psi[:, None])
    bearing = np.where(X > 2.0, side[:, None] * np.arctan2(Y, X), np.inf)
    j = np.argmin(bearing, axis=1)
    rows = np.arange(len(s))
    tp_ok = has_curve & np.isfinite(bearing[rows, j])
    g = road.point(s + preview)
    gX, gY = to_vehicle_frame(g[0], g[1], x, y, psi)
    tX = np.where(tp_ok, X[rows, j], gX)
    tY = np.where(tp_ok, Y[rows, j], gY)
    return project_to_screen(tX, tY, cfg), tp_ok


def _gaze_targets_compiled(road: RoadTable, x: np.ndarray, y: np.ndarray, psi: np.ndarray,
                           v: np.ndarray, s: np.ndarray, look_ahead: np.ndarray,
                           cfg: SimConfig) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """:func:`gaze_targets` as one compiled loop (:func:`trialstats.sim.kernels.gaze_targets`:
    the same operations, numpy's arctan2)."""
    n = len(s)
    gx, gy, tp_ok = np.empty(n), np.empty(n), np.empty(n, dtype=bool)
    span_x, span_y = _screen_span(cfg)
    kernels.gaze_targets(kernels.LOOPS, *(kernels.rows(a, n) for a in (x, y, psi, v, s,
                                                                        look_ahead)),
                         _CURVE_GRID, _EDGE_GRID, 0.5 * road.width_m, CURVE_KAPPA,
                         cfg.camera_height_m, span_x, span_y, road.x, road.y, road.cos_h,
                         road.sin_h, road.kappa, road.step, road.n, road.closed, gx, gy, tp_ok)
    return (gx, gy), tp_ok


# gaze_targets' two grids along the reach (the numpy code's linspace calls)
_CURVE_GRID = np.linspace(0.0, 1.0, 12)
_EDGE_GRID = np.linspace(0.05, 1.0, 40)
_NONE = np.zeros(0)  # the compiled tick's "no previous target"


class GazeBatch:
    """Eye movements of a batch of operators and the ePTGC intention classifier."""

    def __init__(self, cfg: SimConfig, n: int, fix_noise: np.ndarray,
                 lapse_draws: np.ndarray | None = None) -> None:
        """``lapse_draws``: (n, ticks, 2) per trial: a uniform (does an urge to look away come
        at this tick?) and a standard normal (its log-duration), from a stream of their own."""
        self.cfg = cfg
        self.m = cfg.gaze_per_tick
        self.window = max(self.m, round(cfg.aoi_window_s * 90.0))
        self.hist_x = np.full((n, self.window), np.nan)
        self.hist_y = np.full((n, self.window), np.nan)
        self.prev = None  # last tick's target (gx, gy)
        self.glance_left = np.zeros(n, dtype=np.int64)
        self.glance_at = np.zeros((n, 2))
        self.lapse_draws = lapse_draws if lapse_draws is not None else np.ones((n, 1, 2))
        self.lapse_left = np.zeros(n, dtype=np.int64)  # ticks of distraction still to come
        self.distracted = np.zeros(n, dtype=bool)
        self.k = 0  # ticks so far
        self.fix_noise = fix_noise
        self.intent = np.zeros(n, dtype=np.int64)
        self.candidate = np.zeros(n, dtype=np.int64)
        self.on_road = np.ones(n, dtype=bool)
        self.aoi = np.tile([0.5, 0.56, 0.0, 0.0], (n, 1))  # mean x, mean y, sd x, sd y
        ramp = np.minimum(1.0, (np.arange(self.m) + 1.0) / 3.0)  # saccade lands in ~30 ms
        self.ramp = ramp[None, :]

    #: the per-trial state arrays (what :meth:`take` keeps)
    STATE = ("hist_x", "hist_y", "glance_left", "glance_at", "lapse_draws", "lapse_left",
             "distracted", "fix_noise", "intent", "candidate", "on_road", "aoi")

    def take(self, keep: np.ndarray) -> None:
        """Keep only the batch rows ``keep`` (the runner drops trials that have ended)."""
        for name in self.STATE:
            setattr(self, name, getattr(self, name)[keep])
        if self.prev is not None:
            self.prev = (self.prev[0][keep], self.prev[1][keep])

    def tick(self, target: tuple[np.ndarray, np.ndarray], on_curve: np.ndarray,
             normals: np.ndarray, uniforms: np.ndarray,
             may_look_away: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
             ) -> tuple[np.ndarray, np.ndarray]:
        """The tick's 9 samples per trial (NaN when lost); also refits the AOI and the intent.

        ``on_curve``: looking at a tangent point; drivers rarely look away in curves, so no
        glance starts then (Land and Lee 1994: most fixations in a curve are near the TP).

        ``normals``: (n, >= 2*m) standard normals; ``uniforms``: (n, >= m + 5) in [0, 1);
        ``may_look_away(rows, seconds)``: whether the operators of ``rows`` judge it safe to
        leave wheel and pedals as they are for that long
        (:meth:`~trialstats.sim.operator.OperatorBatch.may_look_away`); without it, no
        distractions.
        """
        if kernels.ENABLED and kernels.FUSED:  # two compiled loops (the same bits)
            return self._tick_compiled(target, on_curve, normals, uniforms, may_look_away)
        cfg, m = self.cfg, self.m
        tx, ty = target
        # glances away from the road: a few ticks on a random spot of the upper screen
        start = (self.glance_left == 0) & ~on_curve & (uniforms[:, m] < cfg.glance_prob)
        self.glance_left = np.where(start, 2 + (uniforms[:, m + 1] * 4).astype(np.int64),
                                    np.maximum(self.glance_left - 1, 0))
        self.glance_at = np.where(start[:, None],
                                  np.column_stack([0.1 + 0.8 * uniforms[:, m + 2],
                                                   0.15 + 0.3 * uniforms[:, m + 3]]),
                                  self.glance_at)
        glancing = self.glance_left > 0
        # distractions are self-paced (Senders et al. 1967; Godthelp 1988): an urge to look away
        # is acted on only where the road asks little (no tangent point, no glance) and the
        # operator judges it safe to leave wheel and pedals for the time away; their durations
        # are log-normal (Wierwille 1993)
        draws = self.lapse_draws[:, min(self.k, self.lapse_draws.shape[1] - 1)]
        self.k += 1
        away = cfg.lapse_median_s * np.exp(cfg.lapse_sd * draws[:, 1])
        ticks = np.maximum(np.round(away / cfg.tick_s), 1).astype(np.int64)
        p_lapse = cfg.lapse_per_min * cfg.tick_s / 60.0
        begin = (self.lapse_left == 0) & ~on_curve & ~glancing & (draws[:, 0] < p_lapse)
        if begin.any() and may_look_away is not None:
            r = np.flatnonzero(begin)
            # the hands stay until the operator's first tick after the eyes are back
            begin[r] = may_look_away(r, (ticks[r] + 1) * cfg.tick_s + cfg.lapse_margin_s)
        else:
            begin[:] = False
        self.lapse_left = np.where(begin, ticks, np.maximum(self.lapse_left - 1, 0))
        self.distracted = self.lapse_left > 0
        tx = np.where(glancing, self.glance_at[:, 0], tx)
        ty = np.where(glancing, self.glance_at[:, 1], ty)
        px, py = (tx, ty) if self.prev is None else self.prev
        self.prev = (tx, ty)
        gx = px[:, None] + (tx - px)[:, None] * self.ramp
        gy = py[:, None] + (ty - py)[:, None] * self.ramp
        sd = self.fix_noise[:, None]
        gx = gx + sd * normals[:, :m]
        gy = gy + sd * normals[:, m:2 * m]
        lost = ((uniforms[:, :m] < cfg.dropout_prob)
                | ((uniforms[:, m + 4] < cfg.blink_prob) | self.distracted)[:, None])
        gx = np.where(lost, np.nan, np.clip(gx, 0.0, 1.0))
        gy = np.where(lost, np.nan, np.clip(gy, 0.0, 1.0))
        self.hist_x = np.concatenate([self.hist_x[:, m:], gx], axis=1)
        self.hist_y = np.concatenate([self.hist_y[:, m:], gy], axis=1)
        self._fit_aoi()
        return gx, gy

    def _tick_compiled(self, target: tuple[np.ndarray, np.ndarray], on_curve: np.ndarray,
                       normals: np.ndarray, uniforms: np.ndarray,
                       may_look_away: Callable[[np.ndarray, np.ndarray], np.ndarray] | None,
                       ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`tick` and :meth:`_fit_aoi` as two compiled loops around the operators'
        judgement (:mod:`trialstats.sim.kernels`: the same operations)."""
        cfg, m = self.cfg, self.m
        n = len(self.glance_left)
        tx, ty = (kernels.rows(a, n) for a in target)
        on_curve = kernels.rows(on_curve, n, bool)
        # the noise and the draws as contiguous copies (small): the runner's are views, which
        # numpy flags contiguous when the batch has one row, and each layout is compiled apart
        normals, uniforms = np.ascontiguousarray(normals), np.ascontiguousarray(uniforms)
        draws = np.ascontiguousarray(
            self.lapse_draws[:, min(self.k, self.lapse_draws.shape[1] - 1)])
        self.k += 1
        left, at = np.empty(n, dtype=np.int64), np.empty((n, 2))
        glancing, begin = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        ticks = np.empty(n, dtype=np.int64)
        kernels.gaze_glances(kernels.LOOPS, self.glance_left, self.glance_at, self.lapse_left,
                             on_curve, uniforms, draws, m, cfg.glance_prob, cfg.lapse_median_s,
                             cfg.lapse_sd, cfg.tick_s, cfg.lapse_per_min * cfg.tick_s / 60.0,
                             left, at, glancing, begin, ticks)
        self.glance_left, self.glance_at = left, at
        if begin.any() and may_look_away is not None:
            r = np.flatnonzero(begin)
            begin[r] = may_look_away(r, (ticks[r] + 1) * cfg.tick_s + cfg.lapse_margin_s)
        else:
            begin[:] = False
        px, py = self.prev if self.prev is not None else (_NONE, _NONE)
        out = [np.empty(n, dtype=np.int64), np.empty(n, dtype=bool), np.empty(n), np.empty(n),
               np.empty((n, m)), np.empty((n, m)), np.empty(self.hist_x.shape),
               np.empty(self.hist_y.shape), np.empty((n, 4)), np.empty(n, dtype=bool),
               np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)]
        kernels.gaze_samples(kernels.LOOPS, begin, ticks, self.lapse_left, glancing, at, tx, ty,
                             px, py, self.ramp[0], self.fix_noise, normals, uniforms,
                             cfg.dropout_prob, cfg.blink_prob, self.hist_x, self.hist_y,
                             self.aoi, self.intent, self.candidate, _screen_span(cfg)[0],
                             math.radians(cfg.intention_deg), 0.5 + HORIZON_MARGIN,
                             cfg.intention_sd_max, *out)
        (self.lapse_left, self.distracted, ntx, nty, gx, gy, self.hist_x, self.hist_y,
         self.aoi, self.on_road, self.intent, self.candidate) = out
        self.prev = (ntx, nty)
        return gx, gy

    def _fit_aoi(self) -> None:
        ok = np.isfinite(self.hist_x)
        cnt = ok.sum(axis=1)
        has = cnt >= 3
        c = np.maximum(cnt, 1)
        hx = np.where(ok, self.hist_x, 0.0)
        hy = np.where(ok, self.hist_y, 0.0)
        mx, my = hx.sum(axis=1) / c, hy.sum(axis=1) / c
        sx = np.sqrt(np.where(ok, (hx - mx[:, None]) ** 2, 0.0).sum(axis=1) / c)
        sy = np.sqrt(np.where(ok, (hy - my[:, None]) ** 2, 0.0).sum(axis=1) / c)
        fit = np.column_stack([mx, my, sx, sy])
        self.aoi = np.where(has[:, None], fit, self.aoi)
        # the classifier: bearing of the AOI centre; a scattered AOI keeps the last class
        bearing = self.aoi_bearing()
        thr = math.radians(self.cfg.intention_deg)
        cls = np.where(bearing > thr, LEFT, np.where(bearing < -thr, RIGHT, STRAIGHT))
        # a fit above the horizon is no road fixation (a glance at the scenery): keep the class
        self.on_road = self.aoi[:, 1] > 0.5 + HORIZON_MARGIN
        steady = has & self.on_road & (self.aoi[:, 2] <= self.cfg.intention_sd_max)
        # a new class must be seen in two fits running (0.2 s) before it replaces the old one,
        # as a classifier over a history of AOIs would smooth a single odd fit away
        cls = np.where(steady, cls, self.intent)
        agree = cls == self.candidate
        self.candidate = cls
        self.intent = np.where(agree, cls, self.intent)

    def aoi_bearing(self) -> np.ndarray:
        """Bearing of the AOI centre (rad, left positive) in the delayed camera."""
        return np.arctan((0.5 - self.aoi[:, 0]) * _screen_span(self.cfg)[0])
