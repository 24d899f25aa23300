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

Over a path's first round trip the vehicle still drives the paths sent before (each is tracked
from its point a round trip ahead until the next arrives), so that part of the new path takes
their curvature (:func:`in_flight_curvature`, ``in_flight_share``): the latest commands act from
a round trip on, as under DC, and not a round trip early.

The road context then bounds the path to the drivable area: every point is moved along the road
normal to at most ``width/2 - road_margin_m`` from the centreline (the LiDAR drivable area of
the paper). Neither use of the context adds a turn the commands or the intention did not ask
for.

The paths are time-stamped and kept in the world frame: point ``i`` is where the predictor
expects the front axle at ``t_seen + i * pred_dt_s``, ``t_seen`` being the time of the pose the
delayed video showed. The path travels the uplink like the commands. On the vehicle, each
arriving path loses its first ``t_d`` (its points whose time stamps are already past: the
truncation of paper Section II), is bounded to the road within the vehicle's own LiDAR window,
and is tracked from where the vehicle really is with the Stanley lateral controller (Hoffmann
et al. 2007) at 100 Hz, on the lateral and heading error between the actual front axle and the
path. "Aligned with s(t)" (paper II) is read as time alignment: the remaining time stamps start
now, the path stays where it was predicted, so the error is real and the tracking corrects the
vehicle's drift without waiting for the operator. The predicted path is that of the front axle,
where Stanley measures. Throttle and brake stay the operator's.

>>> import numpy as np
>>> kappa = np.zeros((1, 5)); xs, ys = integrate_path(np.zeros(1), np.zeros(1), np.zeros(1),
...                                                    np.full(1, 10.0), kappa, 0.1)
>>> [round(float(v), 6) for v in xs[0]]
[0.0, 1.0, 2.0, 3.0, 4.0]
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from trialstats.sim import kernels
from trialstats.sim.config import SimConfig
from trialstats.sim.gaze import LEFT, RIGHT, _screen_span, screen_to_ground
from trialstats.sim.prior import STRAIGHT_KAPPA, context_taken, offset_kept
from trialstats.sim.road import RoadTable

if TYPE_CHECKING:
    from trialstats.sim.vehicle import VehicleBatch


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


def _all_float64(*arrays: np.ndarray) -> bool:
    """Whether every argument is a float64 array (what the compiled twins compute in)."""
    return all(isinstance(a, np.ndarray) and a.dtype == np.float64 for a in arrays)


def integrate_path(x0: np.ndarray, y0: np.ndarray, psi0: np.ndarray, v: np.ndarray,
                   kappa: np.ndarray, dtau: float) -> tuple[np.ndarray, np.ndarray]:
    """Points of a path from poses (n,) with curvature (n, M) at speed v: (n, M) x and y.

    ``v``: the speed per row (n,), or per point (n, M)."""
    if (kernels.ENABLED and v.ndim == 2 and v.shape == kappa.shape
            and _all_float64(x0, y0, psi0, v, kappa)):
        n = kappa.shape[0]  # one compiled loop (the same bits): a fifth of the predictor's time
        xs, ys = np.empty(kappa.shape), np.empty(kappa.shape)
        kernels.integrate_path(kernels.rows(x0, n), kernels.rows(y0, n), kernels.rows(psi0, n),
                               np.ascontiguousarray(v, dtype=float),
                               np.ascontiguousarray(kappa, dtype=float), float(dtau), xs, ys)
        return xs, ys
    ds = v[:, :-1] * dtau if v.ndim == 2 else np.repeat((v * dtau)[:, None],
                                                          kappa.shape[1] - 1, axis=1)
    dpsi = kappa[:, :-1] * ds
    psi = psi0[:, None] + np.concatenate([np.zeros((len(x0), 1)), np.cumsum(dpsi, axis=1)],
                                         axis=1)
    mid = psi[:, :-1] + 0.5 * dpsi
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


def state_message(states: np.ndarray, age: np.ndarray,
                  tick_s: float) -> tuple[np.ndarray, ...]:
    """The vehicle state the predictor gets: (x, y, psi, v, yaw rate) of the newest message.

    ``states`` (n, k >= 4, 4): the state (x, y, psi, v) the station's video showed at its last
    k ticks, oldest first; ``age`` (n,): how old the newest state message is at a tick (s, at
    most ``tick_s``: the vehicle sends one per tick on its own clock). The messages are
    placed between the ticks' states (over 0.1 s the state is all but linear), and the yaw
    rate at the newest is the second-order backward difference of the last three messages'
    headings (exact on a heading that changes at a steady rate of change): the paper's
    predictor has position, speed and heading, not the steering angle (Section III-A).

    >>> import numpy as np
    >>> t = np.arange(4) * 0.1                      # a circle: 10 m/s, 0.5 rad/s
    >>> st = np.stack([20 * np.sin(0.5 * t), 20 * (1 - np.cos(0.5 * t)), 0.5 * t,
    ...                np.full(4, 10.0)], axis=-1)[None]
    >>> x, y, psi, v, r = state_message(st, np.array([0.05]), 0.1)
    >>> round(float(psi[0]), 4), round(float(r[0]), 4)
    (0.125, 0.5)
    """
    if (kernels.ENABLED and states.ndim == 3 and states.shape[1] >= 4 and states.shape[2] == 4
            and _all_float64(states, age)):
        n = states.shape[0]  # one compiled loop, the same bits (about twenty numpy calls)
        out = tuple(np.empty(n) for _ in range(5))
        kernels.state_message(np.ascontiguousarray(states, dtype=float), kernels.rows(age, n),
                              float(tick_s), *out)
        return out
    d_psi = (np.diff(states[..., 2], axis=1) + np.pi) % (2.0 * np.pi) - np.pi
    lin = states.copy()
    lin[:, 1:, 2] = states[:, :1, 2] + np.cumsum(d_psi, axis=1)
    w = (1.0 - age / tick_s)[:, None, None]
    msg = lin[:, :-1] + w * (lin[:, 1:] - lin[:, :-1])  # the messages, oldest first
    x, y, psi, v = (msg[:, -1, i] for i in range(4))
    yaw_rate = (3.0 * psi - 4.0 * msg[:, -2, 2] + msg[:, -3, 2]) / (2.0 * tick_s)
    return x, y, psi, v, yaw_rate


def ptgc_curvature(steer_hist: np.ndarray, cfg: SimConfig, taus: np.ndarray) -> np.ndarray:
    """PTGC: the intended curvature read from the recent commands, over the horizon (n, M).

    ``steer_hist`` (n, k): the last k commands (deg), oldest first, one per 0.1 s tick. The
    intention is their least-squares line over the window, evaluated at its newest end and
    extrapolated for ``trend_hold_s`` (0: the window's mean). Built from past commands, the
    prediction lags the operator and smooths a fast oversteer (paper IV-D).
    """
    n = steer_hist.shape[1]
    tt = (np.arange(n) - 0.5 * (n - 1)) * cfg.tick_s
    if kernels.ENABLED and steer_hist.ndim == 2 and _all_float64(steer_hist, taus):
        trend = cfg.trend_hold_s > 0 and n > 1  # one compiled loop, the same bits
        out = np.empty((len(steer_hist), len(taus)))
        kernels.ptgc_curvature(np.ascontiguousarray(steer_hist), cfg.steering_ratio,
                               cfg.road_wheel_limit_deg, cfg.wheelbase_m, tt,
                               float((tt * tt).sum()) if trend else 1.0,
                               tt[-1] + np.minimum(taus, cfg.trend_hold_s), trend,
                               max_curvature(cfg), out)
        return out
    k_hist = steer_to_curvature(steer_hist, cfg)
    mean = k_hist.mean(axis=1)
    if cfg.trend_hold_s > 0 and n > 1:
        rate = (k_hist * tt[None, :]).sum(axis=1) / float((tt * tt).sum())
        ahead = tt[-1] + np.minimum(taus, cfg.trend_hold_s)
        kappa = mean[:, None] + rate[:, None] * ahead[None, :]
    else:
        kappa = np.repeat(mean[:, None], len(taus), axis=1)
    return np.clip(kappa, -max_curvature(cfg), max_curvature(cfg))


def shape_by_context(k_commands: np.ndarray, k_road: np.ndarray, taus: np.ndarray,
                     cfg: SimConfig) -> np.ndarray:
    """PTGC's context: the commands' curvature pulled towards the road's where they agree (n, M).

    ``k_road`` is the centreline's curvature where each predicted point will be (the LiDAR
    view, within its window ``lidar_window_m``; NaN beyond it), ``taus`` (M,) the points'
    horizons, or (n, M) per path (:func:`~trialstats.sim.prior.horizons`). The predictor,
    like one fitted to zero-delay drives that stay on the road (``benchmarks/sim_context.py``),
    trusts the commands for the next few tenths of a second and the road ever more after: a
    point ``tau`` ahead moves from the commands' curvature towards the road's by
    :func:`~trialstats.sim.prior.context_taken` (``context_curve_s``) in a curve the commands
    are turning into (commands of a radius under 500 m, the road's way), and towards straight
    by ``context_straight_s``'s share where the road is straight.
    So the context shapes a turn the commands have begun (its radius, its exit) but never
    starts one: with straight commands before a curve, or commands turning against it, the
    path is the commands'.

    >>> cfg = SimConfig(context_curve_s=1.0)
    >>> k = shape_by_context(np.full((1, 3), 0.05), np.full((1, 3), 0.1),
    ...                      np.array([0.0, 1.0, 3.0]), cfg)
    >>> [round(float(v), 3) for v in k[0]]
    [0.05, 0.075, 0.095]
    """
    shape = np.shape(k_commands)
    w_curve = np.broadcast_to(context_taken(taus, cfg.context_curve_s), shape)
    w_straight = np.broadcast_to(context_taken(taus, cfg.context_straight_s), shape)
    if (kernels.ENABLED and k_commands.ndim == 2 and k_commands.shape == k_road.shape
            and _all_float64(k_commands, k_road)):
        out = np.empty(k_commands.shape)  # one compiled loop, the same bits
        kernels.shape_by_context(np.ascontiguousarray(k_commands), np.ascontiguousarray(k_road),
                                 np.ascontiguousarray(w_curve, dtype=float),
                                 np.ascontiguousarray(w_straight, dtype=float), STRAIGHT_KAPPA,
                                 out)
        return out
    straight = np.abs(k_road) < STRAIGHT_KAPPA  # NaN (beyond the window): neither
    turning = ((np.abs(k_road) >= STRAIGHT_KAPPA) & (k_commands * k_road > 0)
               & (np.abs(k_commands) >= STRAIGHT_KAPPA))
    return np.where(turning, k_commands + w_curve * (np.nan_to_num(k_road) - k_commands),
                    np.where(straight, (1.0 - w_straight) * k_commands, k_commands))


def in_flight_steps(taus: np.ndarray, round_trip: np.ndarray, tick_s: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """For :func:`in_flight_curvature`: per row, how many ticks before the new path the one
    the vehicle will be driving at each of its points was sent (n, M; 0 from the round trip
    on: the new path itself), and the index of the point a round trip ahead (n,). They depend
    only on the rows' round trips, so a batch computes them once.

    >>> ago, at = in_flight_steps(np.arange(6) * 0.1, np.array([0.3]), 0.1)
    >>> ago.tolist(), at.tolist()
    ([[3, 2, 1, 0, 0, 0]], [3])
    """
    ago = np.rint((round_trip[:, None] - taus[None, :]) / tick_s).astype(np.intp)
    at_trip = np.rint(round_trip / (taus[1] - taus[0])).astype(np.intp)
    return np.maximum(ago, 0), np.minimum(at_trip, len(taus) - 1)


def in_flight_curvature(kappa: np.ndarray, sent: np.ndarray, ago: np.ndarray,
                        at_trip: np.ndarray, share: float) -> tuple[np.ndarray, np.ndarray]:
    """The path's first round trip from the paths already sent: a Smith predictor (n, M).

    The vehicle tracks each path from its point a round trip ahead on (the truncation),
    until the next one arrives a tick later. So over the first round trip of a new path,
    which starts at the pose the video showed, the vehicle drives the paths the station sent
    before, each at its own point a round trip ahead, and the latest commands act only from
    there on. The station knows what it sent: the point ``tau`` ahead (below the round trip)
    takes the curvature of the path sent ``ago`` ticks before (``round((round_trip - tau) /
    tick_s)``, :func:`in_flight_steps`), moved from the new path's by ``share`` (1: the paths
    sent; 0: the latest commands from the seen pose on). Without this, a path applies the
    operator's latest command, already early by the operator's own anticipation of the
    delay, a round trip early again (docs/simulator.md, "The paths in flight").

    ``kappa`` (n, M): the new paths' curvature; ``sent`` (n, K): the curvature each earlier
    path had at its point a round trip ahead, newest first (zeros before the first: no path
    yet, the wheels straight); ``ago`` and ``at_trip`` from :func:`in_flight_steps` (the
    round trip is the link's nominal one: with jitter the truncation point varies about it).
    Returns the curvature to integrate and ``sent`` with the new paths' entry in front.

    >>> ago, at = in_flight_steps(np.arange(6) * 0.1, np.array([0.3]), 0.1)
    >>> k, sent2 = in_flight_curvature(np.full((1, 6), 0.05), np.array([[0.01, 0.02, 0.03,
    ...                                0.04]]), ago, at, 1.0)
    >>> [round(float(v), 3) for v in k[0]], [round(float(v), 3) for v in sent2[0]]
    ([0.03, 0.02, 0.01, 0.05, 0.05, 0.05], [0.05, 0.01, 0.02, 0.03])
    """
    past = ago >= 1
    if share > 0 and sent.shape[1]:
        earlier = np.take_along_axis(sent, np.minimum(ago - 1, sent.shape[1] - 1) * past, axis=1)
        # (1 - share) * kappa + share * earlier is exactly ``earlier`` at share 1
        blended = earlier if share == 1.0 else (1.0 - share) * kappa + share * earlier
        kappa = np.where(past, blended, kappa)
    newest = kappa[np.arange(len(kappa)), at_trip]
    return kappa, np.concatenate([newest[:, None], sent[:, :-1]], axis=1)


def eptgc_curvature(aoi: np.ndarray, intent: np.ndarray, k_commands: np.ndarray,
                    cfg: SimConfig, on_road: np.ndarray | None = None,
                    k_road: np.ndarray | None = None,
                    fits: np.ndarray | None = None) -> np.ndarray:
    """ePTGC: the PTGC path while the intention is "straight", a gaze arc in turns (n, M).

    In a turn the AOI centre is read as the tangent point of the inner edge; the aim point lies
    ``tp_offset_m`` beside it across the line of sight, away from the inside of the turn (the
    path a driver takes past a tangent point; Land and Lee 1994), and the path is the
    pure-pursuit arc to it, blended with the commands' curvature (``command_weight``).
    ``k_commands`` is the PTGC curvature profile (n, M); where the AOI is not on the road
    (``on_road`` False: a glance above the horizon) the path is the PTGC one. ``fits``:
    :func:`road_turns_as_intended` of ``intent`` and ``k_road``, if already known.
    """
    compiled = (k_road is not None and kernels.ENABLED and k_commands.ndim == 2
                and k_commands.shape == k_road.shape and aoi.ndim == 2
                and _all_float64(k_commands, k_road, aoi))
    if compiled:  # the gaze arc and the paths in two compiled loops, the same bits
        k_gaze = np.empty(len(aoi))
        tx, ty = _screen_span(cfg)
        kernels.eptgc_gaze_arc(np.ascontiguousarray(aoi), kernels.rows(intent, len(aoi),
                                                                       np.int64),
                               LEFT, tx, ty, cfg.camera_height_m, cfg.tp_offset_m,
                               cfg.tp_tighten, k_gaze)
    else:
        k_gaze = _gaze_arc(aoi, intent, cfg)
    w = cfg.command_weight
    turning = (intent == LEFT) | (intent == RIGHT)
    if on_road is not None:
        turning &= on_road
    if compiled:
        if fits is None:
            fits = road_turns_as_intended(intent, k_road)
        out = np.empty(k_commands.shape)
        kernels.eptgc_blend(k_gaze, kernels.rows(fits, len(k_gaze), bool),
                            kernels.rows(turning, len(k_gaze), bool),
                            np.ascontiguousarray(k_commands), np.ascontiguousarray(k_road),
                            w, out)
        return out
    k_int = np.repeat(k_gaze[:, None], k_commands.shape[1], axis=1)
    if k_road is not None:
        # intention + context (the MT module's mode for the intended manoeuvre): where the
        # visible road has a curve the way the intention says, the path takes the road's
        # shape (the straight before the curve, the curve, its exit); otherwise the gaze arc
        # (a wrong intention bends the path where the road does not)
        if fits is None:
            fits = road_turns_as_intended(intent, k_road)
        # beyond the visible road, what the commands say
        k_int = np.where(fits[:, None], np.where(np.isnan(k_road), k_commands, k_road), k_int)
    blended = (1.0 - w) * k_int + w * k_commands
    return np.where(turning[:, None], blended, k_commands)


def _gaze_arc(aoi: np.ndarray, intent: np.ndarray, cfg: SimConfig) -> np.ndarray:
    """:func:`eptgc_curvature`'s gaze arc per row (the numpy code of
    :func:`~trialstats.sim.kernels.eptgc_gaze_arc`)."""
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
    return (1.0 - cfg.tp_tighten) * k_beside + cfg.tp_tighten * k_tight


def road_turns_as_intended(intent: np.ndarray, k_road: np.ndarray) -> np.ndarray:
    """Whether the visible road (curvature ``k_road`` (n, M), NaN beyond the LiDAR window) has a
    curve the way a "left" or "right" intention says (n,)."""
    if (kernels.ENABLED and k_road.ndim == 2 and len(intent) == len(k_road)
            and _all_float64(k_road) and np.asarray(intent).dtype.kind in "iu"):
        out = np.empty(len(k_road), dtype=bool)  # one compiled loop, the same answer
        kernels.road_turns_as_intended(np.ascontiguousarray(intent, dtype=np.int64),
                                       np.ascontiguousarray(k_road), LEFT, STRAIGHT_KAPPA, out)
        return out
    k = np.nan_to_num(k_road) * np.where(intent == LEFT, 1.0, -1.0)[:, None]
    return (k > STRAIGHT_KAPPA).any(axis=1)  # NaN (not visible) is 0 here: no curve


def follow_lane(road: RoadTable, xs: np.ndarray, ys: np.ndarray, s_ahead: np.ndarray,
                visible: np.ndarray, taus: np.ndarray, cfg: SimConfig) -> tuple[np.ndarray, ...]:
    """ePTGC's path in a turn the visible road makes: the intended manoeuvre's mode (n, M).

    The mode of the multimodal module for a turn the road ahead makes is a path that follows
    the lane through it: within the LiDAR window, at each point's arc length ``s_ahead``, the
    centreline moved along its normal by the start's offset, kept by the lane prior
    (:func:`offset_kept`; ``prior_offset_s`` 0: all of it), so the path is aligned with the
    road, not only shaped like it (a road
    curvature integrated from a heading that is off the road's keeps the heading error and
    drifts off the lane). Blended with the commands' path (``xs, ys``) by ``command_weight``;
    beyond the window the commands' path. ``taus``: the points' horizons, (M,) or (n, M).

    >>> from trialstats.route import Route
    >>> from trialstats.protocol import load_protocol, bundled_protocol_path
    >>> road = RoadTable(Route.from_protocol(load_protocol(bundled_protocol_path())))
    >>> cfg = SimConfig(command_weight=0.0, prior_offset_s=1.0)
    >>> xs, ys = np.array([[0.0, 5.0, 10.0]]), np.array([[1.0, 2.0, 3.0]])  # 1 m left, veering
    >>> vis, taus = np.ones((1, 3), bool), np.array([0.0, 1.0, 100.0])
    >>> bx, by = follow_lane(road, xs, ys, xs, vis, taus, cfg)
    >>> [round(float(v), 3) for v in by[0]]
    [1.0, 0.5, 0.0]
    """
    _, e0 = road.project(xs[:, 0], ys[:, 0], s_ahead[:, 0], iterations=4)
    kept = np.broadcast_to(offset_kept(taus, cfg.prior_offset_s), np.shape(xs))
    if (kernels.ENABLED and xs.ndim == 2 and xs.shape == ys.shape == s_ahead.shape
            == visible.shape and _all_float64(xs, ys, s_ahead)):
        ox, oy = np.empty(xs.shape), np.empty(xs.shape)  # one compiled loop, the same bits
        kernels.follow_lane(np.ascontiguousarray(xs), np.ascontiguousarray(ys),
                            np.ascontiguousarray(s_ahead),
                            np.ascontiguousarray(visible, dtype=bool), e0,
                            np.ascontiguousarray(kept, dtype=float),
                            cfg.command_weight, road.x, road.y, road.cos_h, road.sin_h,
                            road.step, road.n, road.closed, ox, oy)
        return ox, oy
    cx, cy, c, sn, _ = road.frame(s_ahead)
    e_lane = e0[:, None] * kept
    w = cfg.command_weight
    lx = (1.0 - w) * (cx - sn * e_lane) + w * xs
    ly = (1.0 - w) * (cy + c * e_lane) + w * ys
    return np.where(visible, lx, xs), np.where(visible, ly, ys)


def in_window(xs: np.ndarray, ys: np.ndarray, x: np.ndarray, y: np.ndarray, psi: np.ndarray,
              side: float) -> np.ndarray:
    """Whether path points (n, M) lie in the LiDAR's square window (``side`` m) about poses (n,).

    >>> import numpy as np
    >>> in_window(np.array([[0.0, 15.0, 17.0]]), np.zeros((1, 3)), np.zeros(1), np.zeros(1),
    ...           np.zeros(1), 32.0).tolist()
    [[True, True, False]]
    """
    half = 0.5 * side
    if kernels.ENABLED and xs.ndim == 2:
        xb, yb = np.broadcast_arrays(np.asarray(xs, dtype=float), np.asarray(ys, dtype=float))
        out = np.empty(xb.shape, dtype=bool)
        n = xb.shape[0]
        kernels.in_window(np.ascontiguousarray(xb), np.ascontiguousarray(yb),
                          kernels.rows(x, n), kernels.rows(y, n), kernels.rows(psi, n), half,
                          out)
        return out
    dx, dy = xs - x[:, None], ys - y[:, None]
    c, s_ = np.cos(psi)[:, None], np.sin(psi)[:, None]
    return (np.abs(dx * c + dy * s_) <= half) & (np.abs(-dx * s_ + dy * c) <= half)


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
        # the curvature's feed-forward, asin(L * kappa): per segment, so once per path
        self.ff = np.zeros(shape)
        self.j = np.zeros(n, dtype=np.int64)  # current segment
        self._base = np.arange(n) * (m - 1)

    #: the per-trial state arrays (what :meth:`take` keeps)
    STATE = ("ax", "ay", "ux", "uy", "length", "heading", "kappa", "ff", "j")

    def take(self, keep: np.ndarray) -> None:
        """Keep only the batch rows ``keep`` (the runner drops trials that have ended)."""
        for name in self.STATE:
            setattr(self, name, getattr(self, name)[keep])
        self._base = np.arange(len(keep)) * (self.m - 1)

    def load(self, rows: np.ndarray, paths: np.ndarray, first: np.ndarray) -> None:
        """New world-frame trajectories for ``rows``; tracking restarts at segment ``first``.

        ``first`` is the truncation: the segment that holds the path's time stamp "now" (the
        first ``t_d`` of the path is already past). The path is not moved: Stanley measures the
        vehicle's real error against it."""
        self.load_xy(rows, paths[..., 0], paths[..., 1], first)

    def load_xy(self, rows: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                first: np.ndarray) -> None:
        """:meth:`load` with the paths' x and y apart, (rows, m) each."""
        if kernels.ENABLED:
            xs, ys = np.ascontiguousarray(xs, dtype=float), np.ascontiguousarray(ys, dtype=float)
            shape = (len(rows), self.m - 1)
            dx, dy, seg = np.empty(shape), np.empty(shape), np.empty(shape)
            kernels.path_segments(xs, ys, dx, dy, seg)
            lk = np.empty(shape)
            kernels.path_load(np.ascontiguousarray(rows, dtype=np.int64), xs, ys, dx, dy, seg,
                              np.arctan2(dy, dx), np.ascontiguousarray(first, dtype=np.int64),
                              max_curvature(self.cfg), self.cfg.wheelbase_m, self.ax, self.ay,
                              self.ux, self.uy, self.length, self.heading, self.kappa, self.j,
                              lk)
            self.ff[rows] = np.arcsin(lk)
            return
        paths = np.stack([xs, ys], axis=-1)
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
        self.ff[rows] = np.arcsin(np.clip(self.cfg.wheelbase_m * k, -1.0, 1.0))
        # one segment back: the vehicle may lag the time stamp (it then catches up, one
        # segment per step at most, in :meth:`steer`)
        self.j[rows] = np.clip(first - 1, 0, self.m - 2)

    def steer_vehicle(self, car: VehicleBatch) -> np.ndarray:
        """:meth:`steer` from the vehicles' front axles, along the direction each moves in
        (heading plus road-wheel angle); with numba, worked out inside the compiled loop."""
        if not kernels.ENABLED:
            fx, fy = car.front_axle()
            wheels = car.psi + np.radians(car.sw / self.cfg.steering_ratio)
            return self._steer_numpy(fx, fy, wheels, car.v)
        partial, at2 = self.errors(car)
        out = np.empty(len(partial))
        kernels.stanley_command(partial, at2, self.cfg.steering_ratio, out)
        return out

    def errors(self, car: VehicleBatch) -> tuple[np.ndarray, np.ndarray]:
        """With numba: the step's feed-forward plus heading error, and the arctan2 term
        (rad); the wheel angle is ``degrees(sum) * steering_ratio``."""
        cfg = self.cfg
        n = len(self.j)
        num, den, partial = np.empty(n), np.empty(n), np.empty(n)
        kernels.stanley_vehicle_errors(car.x, car.y, car.psi, car.sw, car.v,
                                       cfg.wheelbase_m - cfg.cg_to_rear_m, cfg.steering_ratio,
                                       self.j, self.ax, self.ay, self.ux, self.uy, self.length,
                                       self.heading, self.kappa, self.ff, cfg.stanley_k,
                                       cfg.stanley_soft, self.m - 2, num, den, partial)
        return partial, np.arctan2(num, den)

    def steer(self, px: np.ndarray, py: np.ndarray, wheels: np.ndarray,
              v: np.ndarray) -> np.ndarray:
        """Steering-wheel command (deg) towards the current paths for front axles (px, py).

        ``wheels``: the direction the front axle moves in (heading plus road-wheel angle).
        With numba, two compiled loops around numpy's ``arctan2`` (the same bits).
        """
        if not kernels.ENABLED:
            return self._steer_numpy(px, py, wheels, v)
        cfg = self.cfg
        n = len(self.j)
        num, den, partial = np.empty(n), np.empty(n), np.empty(n)
        kernels.stanley_errors(kernels.rows(px, n), kernels.rows(py, n),
                               kernels.rows(wheels, n), kernels.rows(v, n), self.j, self.ax,
                               self.ay, self.ux, self.uy, self.length, self.heading, self.kappa,
                               self.ff,
                               cfg.stanley_k, cfg.stanley_soft, self.m - 2, num, den, partial)
        out = np.empty(n)
        kernels.stanley_command(partial, np.arctan2(num, den), cfg.steering_ratio, out)
        return out

    def _steer_numpy(self, px: np.ndarray, py: np.ndarray, wheels: np.ndarray,
                     v: np.ndarray) -> np.ndarray:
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
        delta = (self.ff.ravel()[flat] + heading_err
                 + np.arctan2(cfg.stanley_k * e, cfg.stanley_soft + v))
        # the front axle passed the segment's end: use the next one from the next step on
        self.j = np.minimum(self.j + (along > self.length.ravel()[flat]), self.m - 2)
        return np.degrees(delta) * cfg.steering_ratio
