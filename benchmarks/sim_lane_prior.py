"""The lane prior's horizons ``prior_offset_s`` and ``prior_drift_s`` measured on zero-delay
drives, as a predictor trained on such drives would learn them (paper III-B: its training data
were simulator drives).

A predictor fitted by least squares to drives learns, per horizon ``tau``, the regression of
the offset from the centreline really reached ``tau`` later on two parts of the offset the
commands' path predicts: its start's offset ``e_0`` and the change the path adds to it,
``e(tau) - e_0``. The guidance keeps ``offset_kept(tau) * e_0 + drift_kept(tau) * (e - e_0)``
(``trialstats.sim.prior``), ``1 / (1 + (tau / T_o)^4)`` and ``exp(-tau / T_d)``.

This script simulates the zero-delay DC trials of the study's design for the given seeds (no
prediction steers them: the operator drives directly), and on their 20 Hz logs, every 0.5 s of
every lap, builds the commands' path as the predictor does (``ptgc_curvature`` of the last
commands, ``shape_by_context`` with the road in the LiDAR window, integrated from the front
axle at the logged speed), projects it and the front axle's position ``tau`` later onto the
centreline, and, over the points where the prior acts (shown by the LiDAR window on a
straight), prints the two least-squares coefficients per horizon, the horizons ``T_o`` and
``T_d`` of the two forms fitted to them (least squares over 0.1-3 s), and the forms' values.
Usage::

    python benchmarks/sim_lane_prior.py [--seeds 0 1 2 3 4]
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
from scipy.optimize import minimize_scalar

from trialstats.protocol import Protocol, bundled_protocol_path, load_protocol
from trialstats.route import Route
from trialstats.sim.config import SimConfig
from trialstats.sim.design import Trial, schedule
from trialstats.sim.guidance import (
    in_window,
    integrate_path,
    ptgc_curvature,
    shape_by_context,
)
from trialstats.sim.prior import STRAIGHT_KAPPA, drift_kept, offset_kept
from trialstats.sim.road import RoadTable
from trialstats.sim.runner import simulate_batch

LOG_DT = 0.05  # the log's 20 Hz
EVERY = 10  # a path every 0.5 s


def drive_frame(log: dict[str, np.ndarray], road: RoadTable,
                cfg: SimConfig) -> dict[str, np.ndarray]:
    """One trial's log as the predictor sees it every 0.5 s (after the start-up, above 2 m/s):
    the log's ``x, y, v`` and the heading ``psi``; the horizons ``taus`` and their log lags
    ``lags``; the ``starts`` (log rows); per start and horizon the commands' curvature
    ``k_cmd``, the arc length ``s_ahead`` of the centreline the path will be at and the road's
    curvature there ``k_road`` (NaN beyond the LiDAR window). Also used by sim_context.py."""
    x, y, v, steer = (np.asarray(log[k], dtype=float) for k in ("x", "y", "speed", "steer"))
    taus = np.arange(round(cfg.horizon_s / cfg.pred_dt_s) + 1) * cfg.pred_dt_s
    lags = np.round(taus / LOG_DT).astype(int)
    step = round(cfg.tick_s / LOG_DT)
    n_hist = max(2, round(cfg.trend_s / cfg.tick_s) + 1)
    # the log has no heading: the centre of gravity moves at the slip angle beta off it (the
    # vehicle model's kinematic slip), beta from the road wheels' logged angle
    course_cg = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    delta = np.radians(np.asarray(log["steer_applied"], dtype=float) / cfg.steering_ratio)
    psi = course_cg - np.arctan(cfg.cg_to_rear_m / cfg.wheelbase_m * np.tan(delta))
    lf = cfg.wheelbase_m - cfg.cg_to_rear_m
    s, _ = road.project(x, y, np.cumsum(np.concatenate([[0.0], np.hypot(np.diff(x),
                                                                         np.diff(y))])))
    first = step * (n_hist - 1) + 40  # after the start-up and a full command history
    starts = np.arange(first, len(x) - lags[-1] - 1, EVERY)
    starts = starts[v[starts] > 2.0]
    hist = steer[starts[:, None] - step * np.arange(n_hist - 1, -1, -1)[None, :]]
    s_ahead = s[starts, None] + lf + v[starts, None] * taus[None, :]
    cx, cy = road.point(s_ahead)
    visible = in_window(cx, cy, x[starts], y[starts], psi[starts], cfg.lidar_window_m)
    return {"x": x, "y": y, "v": v, "psi": psi, "s": s, "taus": taus, "lags": lags,
            "starts": starts, "k_cmd": ptgc_curvature(hist, cfg, taus), "s_ahead": s_ahead,
            "k_road": np.where(visible, road.curvature(s_ahead), np.nan)}


def commands_path(f: dict[str, np.ndarray], road: RoadTable,
                  cfg: SimConfig) -> dict[str, np.ndarray]:
    """The commands' path from every start of a :func:`drive_frame`, as the predictor builds it
    (``shape_by_context`` with the road in the LiDAR window, integrated from the front axle
    along the direction it moves in, at the logged speed): its points ``px, py`` and their
    arc length ``s_path`` and offset ``e_path`` on the centreline (starts, horizons), and the
    front axle's offset ``e_front`` at every log row. Also used by sim_intention_mode.py."""
    x, y, v, psi, starts = f["x"], f["y"], f["v"], f["psi"], f["starts"]
    lf = cfg.wheelbase_m - cfg.cg_to_rear_m
    fx, fy = x + lf * np.cos(psi), y + lf * np.sin(psi)
    _, e_front = road.project(fx, fy, f["s"] + lf)
    kappa = shape_by_context(f["k_cmd"], f["k_road"], f["taus"], cfg)
    yaw_rate = np.gradient(psi, LOG_DT)[starts]
    course = psi[starts] + np.arctan(cfg.wheelbase_m * yaw_rate / np.maximum(v[starts], 1.0))
    px, py = integrate_path(fx[starts], fy[starts], course, v[starts], kappa, cfg.pred_dt_s)
    s_path, e_path = road.project(px, py, f["s_ahead"])
    return {"px": px, "py": py, "s_path": s_path, "e_path": e_path, "e_front": e_front}


def path_offsets(log: dict[str, np.ndarray], road: RoadTable,
                 cfg: SimConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the commands' path's offsets, the offsets really reached, whether the prior acts on
    the point: the LiDAR window shows it on a straight), (starts, horizons) each, for one
    trial's log."""
    f = drive_frame(log, road, cfg)
    x, y, psi, starts = f["x"], f["y"], f["psi"], f["starts"]
    p = commands_path(f, road, cfg)
    # as in the simulator (runner._bound_visible): up to the first point out of the window or
    # in a curve
    prior = np.logical_and.accumulate(
        in_window(p["px"], p["py"], x[starts], y[starts], psi[starts], cfg.lidar_window_m)
        & (np.abs(road.curvature(p["s_path"])) < STRAIGHT_KAPPA), axis=1)
    return p["e_path"], p["e_front"][starts[:, None] + f["lags"][None, :]], prior


def zero_delay_study() -> tuple[Protocol, SimConfig, Route, RoadTable]:
    """The bundled protocol, its simulator settings, route and road table (the zero-delay
    DC trials of a seed: :func:`zero_delay_trials`). Also used by sim_context.py and
    sim_intention_mode.py."""
    proto = load_protocol(bundled_protocol_path())
    route = Route.from_protocol(proto)
    return proto, SimConfig.from_protocol(proto), route, RoadTable(route)


def zero_delay_trials(proto: Protocol, seed: int) -> list[Trial]:
    """The zero-delay trials (DC: no prediction steers them) of the study's design."""
    return [t for t in schedule(proto, seed=seed) if t.delay_ms == 0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    args = parser.parse_args()
    proto, cfg, route, road = zero_delay_study()
    paths, truths, masks = [], [], []
    n_trials = 0
    for seed in args.seeds:
        for res in simulate_batch(proto, zero_delay_trials(proto, seed), cfg, route):
            e_path, e_true, prior = path_offsets(res.log, road, cfg)
            paths.append(e_path)
            truths.append(e_true)
            masks.append(prior)
            n_trials += 1
    e_path, e_true, prior = np.concatenate(paths), np.concatenate(truths), np.concatenate(masks)
    taus = np.arange(e_path.shape[1]) * cfg.pred_dt_s
    coef = np.full((len(taus), 2), np.nan)
    for i in range(1, len(taus)):
        m = prior[:, i]
        e0, drift = e_path[m, 0], e_path[m, i] - e_path[m, 0]
        coef[i] = np.linalg.lstsq(np.stack([e0, drift], axis=1), e_true[m, i], rcond=None)[0]
    use = taus > 0

    weight = prior.sum(axis=0)[use]  # the points behind each coefficient

    def fit(form: Callable[[np.ndarray, float], np.ndarray], col: int) -> float:
        def loss(t: float) -> float:
            return float((weight * (form(taus[use], t) - coef[use, col]) ** 2).sum())

        return float(minimize_scalar(loss, bounds=(0.1, 10.0), method="bounded").x)

    t_o, t_d = fit(offset_kept, 0), fit(drift_kept, 1)
    print(f"zero-delay DC trials: {n_trials} (seeds {args.seeds}); paths: {len(e_path)}")
    print("tau s   offset: coefficient  form    drift: coefficient  form    points")
    form_o, form_d = offset_kept(taus, t_o), drift_kept(taus, t_d)
    for i in range(2, len(taus), 2):
        print(f"{taus[i]:5.1f}          {coef[i, 0]:6.3f}  {form_o[i]:6.3f}"
              f"            {coef[i, 1]:6.3f}  {form_d[i]:6.3f}    {prior[:, i].sum()}")
    print(f"least-squares horizons (0.1-{taus[-1]:.0f} s, weighted by the points): "
          f"prior_offset_s = {t_o:.2f} s, prior_drift_s = {t_d:.2f} s; largest deviation of "
          f"the forms from the coefficients: {np.abs(form_o - coef[:, 0])[use].max():.3f}, "
          f"{np.abs(form_d - coef[:, 1])[use].max():.3f}")


if __name__ == "__main__":
    main()
