"""How much a predictor fitted to zero-delay drives lets the road context shape PTGC's path, per
horizon: the measurement behind ``context_curve_s`` and ``context_straight_s``.

The simulator's context (``trialstats.sim.guidance.shape_by_context``) moves the commands'
curvature at a point ``tau`` ahead towards the road's by ``context_taken(tau)``
(``trialstats.sim.prior``). A predictor fitted by least squares to drives learns that weight
per horizon: how far the curvature really steered ``tau`` later lies from the commands'
towards the road's. This script simulates the zero-delay DC trials of the study's design for
the given seeds (no prediction steers them), and on their 20 Hz logs, every 0.5 s, reads the
commands' curvature as the predictor does (``ptgc_curvature`` of the last commands) and the
road's curvature where each point of the path will be (within the LiDAR window), and regresses
the curvature of the road wheels' logged angle ``tau`` later (what the operator will be
steering then, in the commands' own measure):

* in a curve the commands turn into (:func:`curve_gate`): ``k_true - k_cmd = w (k_road - k_cmd)``,
  and, unconstrained, ``k_true = a k_cmd + b k_road``;
* on a straight: ``k_true - k_cmd = w (0 - k_cmd)``.

It prints the weights per horizon and the horizon ``T`` of the fusion form
``(tau / T)^2 / (1 + (tau / T)^2)`` fitted to each (least squares over 0.1-3 s, weighted by
the points): the defaults. With a delay ``d`` the vehicle tracks the path from ``tau = d`` on,
so the weight near ``d`` is what the context adds at that delay.
Usage::

    python benchmarks/sim_context.py [--seeds 0 1 2 3 4] [--target wheels|course]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import minimize_scalar
from sim_lane_prior import (  # this folder: the same frames as the prior's
    drive_frame,
    zero_delay_study,
    zero_delay_trials,
)

from trialstats.sim.config import SimConfig
from trialstats.sim.guidance import steer_to_curvature
from trialstats.sim.prior import STRAIGHT_KAPPA
from trialstats.sim.road import RoadTable
from trialstats.sim.runner import simulate_batch


def curvatures(log: dict[str, np.ndarray], road: RoadTable, cfg: SimConfig,
               target: str = "wheels") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the commands' curvature, the visible road's (NaN beyond the window), the curvature
    ``tau`` later), (starts, horizons) each, for one trial's log. ``target``: ``wheels``, the
    curvature of the road wheels' logged angle (what the operator will be steering then, the
    commands' own measure; the default); ``course``, the front axle's course per metre from
    the simulated log's unrounded positions (the path driven, with the vehicle's understeer
    and yaw lag, and the steering rate's share of the front axle's turning)."""
    f = drive_frame(log, road, cfg)
    rows = f["starts"][:, None] + f["lags"][None, :]
    if target == "wheels":
        applied = np.asarray(log["steer_applied"], dtype=float)
        return f["k_cmd"], f["k_road"], steer_to_curvature(applied[rows], cfg)
    lf = cfg.wheelbase_m - cfg.cg_to_rear_m
    fx, fy = f["x"] + lf * np.cos(f["psi"]), f["y"] + lf * np.sin(f["psi"])
    dfx, dfy = np.gradient(fx), np.gradient(fy)
    k_course = np.gradient(np.unwrap(np.arctan2(dfy, dfx))) / np.maximum(np.hypot(dfx, dfy),
                                                                         1e-6)
    return f["k_cmd"], f["k_road"], k_course[rows]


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
    parser.add_argument("--target", choices=("wheels", "course"), default="wheels",
                        help="what the drives did tau later (see curvatures)")
    args = parser.parse_args()
    proto, cfg, route, road = zero_delay_study()
    parts: list[tuple[np.ndarray, ...]] = []
    for seed in args.seeds:
        results = simulate_batch(proto, zero_delay_trials(proto, seed), cfg, route)
        parts += [curvatures(res.log, road, cfg, args.target) for res in results]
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
    print(f"simulator: context_curve_s {cfg.context_curve_s:g} s, context_straight_s "
          f"{cfg.context_straight_s:g} s")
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
