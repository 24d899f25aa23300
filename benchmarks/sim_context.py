"""How much a predictor fitted to zero-delay drives would let the road context shape PTGC's
path, per horizon, against the simulator's constant pull (``context_weight``).

The simulator's context (``trialstats.sim.guidance.shape_by_context``) moves the commands'
curvature towards the road's by ``context_weight`` times the commands' agreement, at every
horizon alike. A predictor fitted by least squares to drives learns instead, per horizon
``tau``, how far the curvature really driven ``tau`` later lies from the commands' towards the
road's. This script simulates the zero-delay DC trials of the study's design for the given
seeds (no prediction steers them), and on their 20 Hz logs, every 0.5 s, reads the commands'
curvature as the predictor does (``ptgc_curvature`` of the last commands) and the road's
curvature where each point of the path will be (within the LiDAR window), and regresses the
curvature of the road wheels' logged angle ``tau`` later:

* in a curve the commands turn into (:func:`curve_gate`): ``k_true - k_cmd = w (k_road - k_cmd)``,
  and, unconstrained, ``k_true = a k_cmd + b k_road``;
* on a straight: ``k_true - k_cmd = w (0 - k_cmd)``.

It prints the weights per horizon, the horizon ``T`` of the fusion form
``(tau / T)^2 / (1 + (tau / T)^2)`` fitted to each (least squares over 0.1-3 s, weighted by
the points), and the simulator's weight for comparison. With a delay ``d`` the vehicle tracks
the path from ``tau = d`` on, so the weight near ``d`` is what the context adds at that delay.
Usage::

    python benchmarks/sim_context.py [--seeds 0 1 2 3 4]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import minimize_scalar

from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route
from trialstats.sim.config import SimConfig
from trialstats.sim.design import schedule
from trialstats.sim.guidance import in_window, ptgc_curvature, steer_to_curvature
from trialstats.sim.prior import STRAIGHT_KAPPA
from trialstats.sim.road import RoadTable
from trialstats.sim.runner import simulate_batch

LOG_DT = 0.05  # the log's 20 Hz
EVERY = 10  # a path every 0.5 s


def curvatures(log: dict[str, np.ndarray], road: RoadTable,
               cfg: SimConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the commands' curvature, the visible road's (NaN beyond the window), the curvature
    really driven), (starts, horizons) each, for one trial's log."""
    x, y, v, steer = (np.asarray(log[k], dtype=float) for k in ("x", "y", "speed", "steer"))
    applied = np.asarray(log["steer_applied"], dtype=float)
    taus = np.arange(round(cfg.horizon_s / cfg.pred_dt_s) + 1) * cfg.pred_dt_s
    lags = np.round(taus / LOG_DT).astype(int)
    step = round(cfg.tick_s / LOG_DT)
    n_hist = max(2, round(cfg.trend_s / cfg.tick_s) + 1)
    # the heading: the centre of gravity's course less the slip angle of the logged road-wheel
    # angle (the vehicle model's kinematic bicycle), as in sim_lane_prior.py
    course_cg = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    delta = np.radians(applied / cfg.steering_ratio)
    psi = course_cg - np.arctan(cfg.cg_to_rear_m / cfg.wheelbase_m * np.tan(delta))
    lf = cfg.wheelbase_m - cfg.cg_to_rear_m
    s, _ = road.project(x, y, np.cumsum(np.concatenate([[0.0], np.hypot(np.diff(x),
                                                                         np.diff(y))])))
    first = step * (n_hist - 1) + 40  # after the start-up and a full command history
    starts = np.arange(first, len(x) - lags[-1] - 1, EVERY)
    starts = starts[v[starts] > 2.0]
    hist = steer[starts[:, None] - step * np.arange(n_hist - 1, -1, -1)[None, :]]
    k_cmd = ptgc_curvature(hist, cfg, taus)
    s_ahead = s[starts, None] + lf + v[starts, None] * taus[None, :]
    cx, cy = road.point(s_ahead)
    visible = in_window(cx, cy, x[starts], y[starts], psi[starts], cfg.lidar_window_m)
    k_road = np.where(visible, road.curvature(s_ahead), np.nan)
    k_true = steer_to_curvature(applied[starts[:, None] + lags[None, :]], cfg)
    return k_cmd, k_road, k_true


def curve_gate(k_cmd: np.ndarray, k_road: np.ndarray) -> np.ndarray:
    """A visible curve (radius under 500 m) that the commands turn into (radius under 500 m,
    the same way)."""
    return ((np.abs(k_road) >= STRAIGHT_KAPPA) & (k_cmd * k_road > 0)
            & (np.abs(k_cmd) >= STRAIGHT_KAPPA))


def fusion(taus: np.ndarray, horizon: float) -> np.ndarray:
    q = taus / horizon
    return q * q / (1.0 + q * q)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    args = parser.parse_args()
    proto = load_protocol(bundled_protocol_path())
    cfg = SimConfig.from_protocol(proto)
    route = Route.from_protocol(proto)
    road = RoadTable(route)
    parts: list[tuple[np.ndarray, ...]] = []
    for seed in args.seeds:
        trials = [t for t in schedule(proto, seed=seed) if t.delay_ms == 0]
        parts += [curvatures(res.log, road, cfg) for res in simulate_batch(proto, trials, cfg,
                                                                            route)]
    k_cmd, k_road, k_true = (np.concatenate([p[i] for p in parts]) for i in range(3))
    taus = np.arange(k_cmd.shape[1]) * cfg.pred_dt_s
    curve = curve_gate(k_cmd, k_road)
    straight = np.abs(k_road) < STRAIGHT_KAPPA  # NaN (not visible) is neither
    w = np.full((len(taus), 2), np.nan)
    ab = np.full((len(taus), 2), np.nan)
    for i in range(1, len(taus)):
        for col, (mask, target) in enumerate(((curve[:, i], k_road[:, i]),
                                              (straight[:, i], np.zeros(len(taus))[0]))):
            gap = np.where(mask, target, 0.0)[mask] - k_cmd[mask, i]
            w[i, col] = float((gap * (k_true[mask, i] - k_cmd[mask, i])).sum()
                              / (gap * gap).sum())
        m = curve[:, i]
        ab[i] = np.linalg.lstsq(np.stack([k_cmd[m, i], k_road[m, i]], axis=1), k_true[m, i],
                                rcond=None)[0]
    use = taus > 0
    points = np.stack([curve.sum(axis=0), straight.sum(axis=0)], axis=1)
    horizons = []
    for col in (0, 1):
        def loss(t: float, col: int = col) -> float:
            return float((points[use, col] * (fusion(taus[use], t) - w[use, col]) ** 2).sum())

        horizons.append(float(minimize_scalar(loss, bounds=(0.1, 10.0), method="bounded").x))
    print(f"zero-delay DC trials of seeds {args.seeds}: {len(k_cmd)} paths")
    print(f"simulator: context_weight {cfg.context_weight:g} in a curve once the commands ask "
          f"1/{cfg.context_commit:g} of it, {cfg.context_weight * cfg.context_straight:g} on a "
          "straight, at every horizon")
    print("tau s   curve: w   form    a      b      points   straight: w   form    points")
    form_c, form_s = fusion(taus, horizons[0]), fusion(taus, horizons[1])
    for i in range(2, len(taus), 2):
        print(f"{taus[i]:5.1f}   {w[i, 0]:8.3f} {form_c[i]:6.3f} {ab[i, 0]:6.3f} {ab[i, 1]:6.3f}"
              f"   {points[i, 0]:6d}   {w[i, 1]:11.3f} {form_s[i]:6.3f}   {points[i, 1]:6d}")
    print(f"fusion-form horizons (0.1-{taus[-1]:.0f} s, weighted by the points): curve "
          f"{horizons[0]:.2f} s, straight {horizons[1]:.2f} s; largest deviation "
          f"{np.abs(form_c - w[:, 0])[use].max():.3f}, {np.abs(form_s - w[:, 1])[use].max():.3f}")


if __name__ == "__main__":
    main()
