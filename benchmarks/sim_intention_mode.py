"""How much a predictor fitted to zero-delay drives would let ePTGC's intended-manoeuvre mode (the
lane through the turn the gaze announces) move the commands' path, per horizon.

ePTGC's multimodal module (paper Section III) predicts, for an intention of "left" or "right",
the path of that manoeuvre. In the simulator that mode is the lane through the visible turn
(``trialstats.sim.guidance.follow_lane``), blended with the commands' path by a constant
``command_weight`` (0.8, chosen on calibration seeds). A predictor fitted by least squares to
drives would learn the mode's share per horizon instead: how far the offset from the
centreline really reached ``tau`` later lies from PTGC's path towards the lane mode's. That
share, put in the simulator in place of the constant, made ePTGC too strong (the seventh pass
in docs/dev/simulator-calibration.md), so the simulator does not use it; this script is the
measurement behind that account.

It simulates the zero-delay DC trials of the study's design for the given seeds (no
prediction steers them), records the intention classifier's class at every 10 Hz tick (the
classifier runs on every operator's gaze), and on the 20 Hz logs, every 0.5 s, wherever the
class is "left" or "right", the gaze is on the road and the visible road turns that way (the
gate of the simulator's mode), builds PTGC's path as the predictor does (``ptgc_curvature`` of
the last commands, ``shape_by_context``, integrated from the front axle), the lane mode's
offsets (the start's offset kept by the lane prior, ``offset_kept``) and the front axle's
offset ``tau`` later; over the points the LiDAR window shows it prints per horizon the
least-squares weight ``W`` of ``e_true - e_ptgc = W (e_lane - e_ptgc)``, the unconstrained
coefficients of ``e_true = a e_ptgc + b e_lane``, and the horizon ``T`` of the fusion form
``(tau / T)^2 / (1 + (tau / T)^2)`` fitted to ``W`` (least squares over 0.1-3 s, weighted by
the points). Usage::

    python benchmarks/sim_intention_mode.py [--seeds 0 1 2 3 4]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import minimize_scalar
from sim_context import fusion  # this folder: the same form as the context's
from sim_lane_prior import (
    LOG_DT,
    commands_path,
    drive_frame,
    zero_delay_study,
    zero_delay_trials,
)

from trialstats.route import Route
from trialstats.sim import runner
from trialstats.sim.config import SimConfig
from trialstats.sim.gaze import LEFT, RIGHT
from trialstats.sim.guidance import road_turns_as_intended
from trialstats.sim.prior import offset_kept
from trialstats.sim.road import RoadTable


def simulate_with_classes(proto, trials, cfg: SimConfig, route: Route):
    """The trials simulated together, and per trial the classifier's class and whether the
    gaze was on the road at each 10 Hz tick (the values the predictor used at that tick)."""
    n_ticks = int(cfg.time_limit_s / cfg.tick_s) + 2
    intent = np.zeros((len(trials), n_ticks), dtype=np.int64)
    on_road = np.zeros((len(trials), n_ticks), dtype=bool)
    original = runner._Batch.station

    def spy(self, k, t):  # after the tick: the class the tick's prediction used
        original(self, k, t)
        act = self.rows.active
        intent[self.rows.ids[act], k] = self.eyes.intent[act]
        on_road[self.rows.ids[act], k] = self.eyes.on_road[act]

    runner._Batch.station = spy
    try:
        results = runner.simulate_batch(proto, trials, cfg, route)
    finally:
        runner._Batch.station = original
    return results, intent, on_road


def mode_offsets(log, road: RoadTable, cfg: SimConfig, intent: np.ndarray,
                 on_road: np.ndarray) -> tuple[np.ndarray, ...]:
    """(PTGC's path's offsets, the lane mode's, the offsets really reached, whether the point is
    in the mode: the gate holds at the start and the LiDAR window shows the point), (starts,
    horizons) each, for one trial's log and its classes per tick."""
    f = drive_frame(log, road, cfg)
    starts, taus = f["starts"], f["taus"]
    p = commands_path(f, road, cfg)
    px, py, e_path, e_front = p["px"], p["py"], p["e_path"], p["e_front"]
    ticks = starts * round(LOG_DT / cfg.dt_s) // cfg.operator_every
    cls, seen_road = intent[ticks], on_road[ticks]
    turn = ((cls == LEFT) | (cls == RIGHT)) & seen_road
    turn &= road_turns_as_intended(cls, f["k_road"])
    # the lane mode: the path start's offset from the centreline, kept by the lane prior
    _, e0 = road.project(px[:, 0], py[:, 0], f["s_ahead"][:, 0])
    e_lane = e0[:, None] * offset_kept(taus, cfg.prior_offset_s)[None, :]
    in_mode = turn[:, None] & ~np.isnan(f["k_road"])
    return e_path, e_lane, e_front[starts[:, None] + f["lags"][None, :]], in_mode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    args = parser.parse_args()
    proto, cfg, route, road = zero_delay_study()
    parts: list[tuple[np.ndarray, ...]] = []
    for seed in args.seeds:
        results, intent, on_road = simulate_with_classes(proto, zero_delay_trials(proto, seed),
                                                         cfg, route)
        parts += [mode_offsets(res.log, road, cfg, intent[i], on_road[i])
                  for i, res in enumerate(results)]
    e_pt, e_lane, e_true, mode = (np.concatenate([p[i] for p in parts]) for i in range(4))
    taus = np.arange(e_pt.shape[1]) * cfg.pred_dt_s
    w = np.full(len(taus), np.nan)
    ab = np.full((len(taus), 2), np.nan)
    for i in range(1, len(taus)):
        m = mode[:, i]
        gap = e_lane[m, i] - e_pt[m, i]
        w[i] = float((gap * (e_true[m, i] - e_pt[m, i])).sum() / (gap * gap).sum())
        ab[i] = np.linalg.lstsq(np.stack([e_pt[m, i], e_lane[m, i]], axis=1), e_true[m, i],
                                rcond=None)[0]
    use = taus > 0
    points = mode.sum(axis=0)

    def loss(t: float) -> float:
        return float((points[use] * (fusion(taus[use], t) - w[use]) ** 2).sum())

    horizon = float(minimize_scalar(loss, bounds=(0.1, 10.0), method="bounded").x)
    form = fusion(taus, horizon)
    print(f"zero-delay DC trials of seeds {args.seeds}: {len(e_pt)} paths, "
          f"{int(mode[:, 1].sum())} in the intended-manoeuvre mode")
    print("tau s   W       form    a       b       points")
    for i in range(2, len(taus), 2):
        print(f"{taus[i]:5.1f}   {w[i]:6.3f}  {form[i]:6.3f}  {ab[i, 0]:6.3f}  {ab[i, 1]:6.3f}"
              f"  {points[i]:6d}")
    print(f"fusion-form horizon (0.1-{taus[-1]:.0f} s, weighted by the points): "
          f"{horizon:.2f} s; largest deviation {np.abs(form - w)[use].max():.3f} (the simulator: "
          f"the mode's share of the positions, a constant {1 - cfg.command_weight:g})")


if __name__ == "__main__":
    main()
