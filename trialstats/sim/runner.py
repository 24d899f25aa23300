"""The batch simulation loop: many trials at once, vectorized over the batch.

:func:`simulate_batch` runs any list of trials (see :func:`trialstats.sim.design.schedule`)
together: numpy arrays over the trials, the vehicle at 100 Hz, operators, predictors and gaze at
10 Hz. Each trial draws its noise from its own seeded generator, so a trial's result does not
depend on which other trials share its batch (or worker process); trials that have ended are
dropped from the batch as it goes.

>>> from trialstats.protocol import load_protocol, bundled_protocol_path
>>> from trialstats.sim.design import schedule
>>> proto = load_protocol(bundled_protocol_path())
>>> res = simulate_batch(proto, schedule(proto, 1, 1)[:2])  # doctest: +SKIP
>>> sorted(res[0].log)[:3]  # doctest: +SKIP
['brake', 'rollover', 'roll']
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from trialstats.errors import UsageError
from trialstats.protocol import Protocol
from trialstats.route import Route
from trialstats.sim.config import SimConfig
from trialstats.sim.design import METHODS, Trial
from trialstats.sim.gaze import GazeBatch, gaze_targets
from trialstats.sim.guidance import (
    StanleyTracker,
    align_to_vehicle,
    bound_to_road,
    eptgc_curvature,
    integrate_path,
    ptgc_curvature,
    shape_by_context,
)
from trialstats.sim.network import FifoLink
from trialstats.sim.operator import OperatorBatch, draw_participant, trial_parameters
from trialstats.sim.road import RoadTable
from trialstats.sim.vehicle import VehicleBatch

__all__ = ["TrialResult", "simulate_batch"]

#: standard normals and uniforms each trial draws per operator tick
#: normals: 0-2 operator, 3-20 gaze, 21 uplink jitter, 22-31 downlink jitter (one per step)
#: uniforms: 0-8 sample dropout, 9-12 glances, 13 blink, 14 uplink loss, 15-24 downlink loss
N_NORMAL, N_UNIFORM = 32, 25
NOISE_BLOCK = 200  # ticks of noise drawn at a time
LAPSE_STREAM = 1  # the distractions' stream: the trial's seed, spawn key (LAPSE_STREAM,)


class _Noise:
    """Per-trial random streams, drawn in blocks so the loop stays vectorized."""

    def __init__(self, rngs: list[np.random.Generator]) -> None:
        self.rngs = rngs
        self.start = -NOISE_BLOCK

    def at(self, tick: int) -> tuple[np.ndarray, np.ndarray]:
        if tick >= self.start + NOISE_BLOCK:
            self.start = tick
            self.normal = np.stack([r.standard_normal((NOISE_BLOCK, N_NORMAL)) for r in self.rngs])
            self.uniform = np.stack([r.random((NOISE_BLOCK, N_UNIFORM)) for r in self.rngs])
        k = tick - self.start
        return self.normal[:, k], self.uniform[:, k]


@dataclass
class TrialResult:
    trial: Trial
    log: dict[str, np.ndarray]
    gaze: dict[str, np.ndarray]
    finished: bool
    rolled_over: bool


def simulate_batch(protocol: Protocol, trials: list[Trial], cfg: SimConfig | None = None,
                   route: Route | None = None,
                   progress: Callable[[int], None] | None = None) -> list[TrialResult]:
    """Simulate ``trials`` together; returns each trial's 20 Hz log and 90 Hz gaze.

    ``progress`` is called with the number of trials that have just ended.
    """
    cfg = cfg or SimConfig.from_protocol(protocol)
    route = route or Route.from_protocol(protocol)
    n = len(trials)
    if n == 0:
        return []
    delays = np.array([t.delay_ms for t in trials]) / 1000.0
    if delays.max() + 0.3 >= cfg.horizon_s:
        raise UsageError(f"{protocol.path or '<protocol>'}: key 'simulator.horizon_s': the "
                         f"prediction horizon ({cfg.horizon_s} s) must exceed the largest delay"
                         f" ({delays.max():g} s) by more than 0.3 s")
    method = np.array([METHODS.index(t.method) for t in trials])
    guided = method > 0
    eptgc = method == 2
    rngs = [np.random.default_rng(t.seed) for t in trials]
    persons = {t.person_seed: draw_participant(np.random.default_rng(t.person_seed), cfg)
               for t in trials}
    params = [trial_parameters(r, cfg, persons[t.person_seed], t.delay_ms / 1000.0,
                               (t.order - 1) / max(t.n_trials - 1, 1))
              for r, t in zip(rngs, trials, strict=True)]
    p = {k: np.array([q[k] for q in params]) for k in params[0]}
    noise = _Noise(rngs)

    dt, every = cfg.dt_s, cfg.operator_every
    tick_s = cfg.tick_s
    d_up = delays * cfg.uplink_share
    d_down = delays - d_up
    jitter = cfg.jitter_ms / 1000.0
    slack = 4.0 * jitter + 0.3
    down = FifoLink(n, int((d_down.max() + slack) / dt) + 8,
                    {k: () for k in ("x", "y", "psi", "v", "yaw_rate", "t")})
    taus = np.arange(round(cfg.horizon_s / cfg.pred_dt_s) + 1) * cfg.pred_dt_s
    n_pts = len(taus)
    up = FifoLink(n, int((d_up.max() + slack) / tick_s) + 8,
                  {"steer": (), "throttle": (), "brake": (), "t_seen": (), "traj": (n_pts, 2)})

    x0, y0 = route.point_at(0.0)
    psi0 = float(route.heading_at(0.0))
    car = VehicleBatch(cfg, n, np.full(n, x0), np.full(n, y0), np.full(n, psi0),
                       np.full(n, cfg.start_speed))
    road = RoadTable(route)
    op = OperatorBatch(cfg, road, p)
    n_steps = round(cfg.time_limit_s / dt)
    n_ticks = n_steps // every + 1
    # distractions draw from a stream of their own, so the other streams stay as they were
    lapse_draws = np.stack([_lapse_draws(t.seed, n_ticks) for t in trials])
    eyes = GazeBatch(cfg, n, p["fix_noise"], lapse_draws)
    tracker = StanleyTracker(cfg, n, n_pts)
    n_hist = max(2, round(cfg.trend_s / tick_s) + 1)
    steer_hist = np.zeros((n, n_hist))

    n_log = n_steps // cfg.log_every + 2
    cols = ("t", "x", "y", "steer", "speed", "throttle", "brake", "steer_applied", "roll",
            "rollover")
    log = {c: np.zeros((n, n_log)) for c in cols}
    n_log_i = np.zeros(n, dtype=np.int64)
    gaze_x = np.full((n, n_ticks, cfg.gaze_per_tick), np.nan, dtype=np.float32)
    gaze_y = np.full((n, n_ticks, cfg.gaze_per_tick), np.nan, dtype=np.float32)
    n_tick_i = np.zeros(n, dtype=np.int64)

    finished = np.zeros(n, dtype=bool)
    rolled = np.zeros(n, dtype=bool)
    # per-trial state of the running batch; "ids" maps its rows to the trials. When many
    # trials have ended, the batch is compacted to the running ones (the loop's cost is per
    # row, and the slowest trial of a batch takes twice as long as the typical one).
    ids = np.arange(n)
    st = {"active": np.ones(n, dtype=bool), "s_car": np.zeros(n), "steer": np.zeros(n),
          "throttle": np.zeros(n), "brake": np.zeros(n), "steer_hist": steer_hist,
          "d_up": d_up, "d_down": d_down, "guided": guided, "eptgc": eptgc,
          "look_ahead": p["look_ahead"]}
    lf = cfg.wheelbase_m - cfg.cg_to_rear_m

    for step in range(n_steps + 1):
        t = step * dt
        m_rows = len(ids)
        active = st["active"]
        if step % cfg.log_every == 0:
            # progress along the loop, finish and rollover are decided at the 20 Hz log rate
            s_car = road.project(car.x, car.y, st["s_car"] + car.v * cfg.log_every * dt)[0]
            st["s_car"] = s_car
            rows, j = ids[active], n_log_i[ids[active]]
            for c, val in (("t", t), ("x", car.x), ("y", car.y), ("steer", op.steer),
                           ("speed", car.v), ("throttle", st["throttle"]),
                           ("brake", st["brake"]), ("steer_applied", car.sw),
                           ("roll", car.roll), ("rollover", car.rolled.astype(float))):
                log[c][rows, j] = np.broadcast_to(val, (m_rows,))[active]
            n_log_i[rows] += 1
            done = active & (s_car >= route.length + cfg.overrun_m)
            finished[ids[done]] = True
            rolled[ids[active & car.rolled]] = True
            ended = active & (done | car.rolled)
            active = active & ~ended
            st["active"] = active
            n_active = int(active.sum())
            if progress is not None and ended.any():
                progress(int(ended.sum()))
            if n_active == 0:
                break
            if n_active <= 0.7 * m_rows and step % every == 0:
                keep = np.flatnonzero(active)
                ids = ids[keep]
                for obj in (car, op, eyes, tracker, down, up, noise):
                    _take(obj, keep, m_rows)
                st = {k: v[keep] for k, v in st.items()}
                m_rows = len(ids)
                active = st["active"]
        normals, uniforms = noise.at(step // every)
        sub = step % every
        zeros = np.zeros(m_rows)
        no_loss = np.zeros(m_rows, dtype=bool)
        down.send(t, st["d_down"], jitter * normals[:, 22 + sub] if jitter else zeros,
                  uniforms[:, 15 + sub] < cfg.loss if cfg.loss else no_loss,
                  x=car.x, y=car.y, psi=car.psi, v=car.v, yaw_rate=car.yaw_rate,
                  t=np.full(m_rows, t))
        if step % every == 0:
            k = step // every
            down.receive(t)
            seen = {kk: down.latest(kk) for kk in ("x", "y", "psi", "v", "yaw_rate")}
            t_seen = down.latest("t")
            # distracted (since the last tick): the operator does not look at the screen
            steer, throttle, brake = op.tick(seen, normals, hold=eyes.distracted)
            steer = np.where(down.has_packet, steer, 0.0)
            throttle = np.where(down.has_packet, throttle, 0.0)
            op.steer = steer
            st["steer"], st["throttle"], st["brake"] = steer, throttle, brake
            hist = np.concatenate([st["steer_hist"][:, 1:], steer[:, None]], axis=1)
            if k == 0:
                hist[:] = steer[:, None]
            st["steer_hist"] = hist
            target, on_curve = gaze_targets(road, seen["x"], seen["y"], seen["psi"], seen["v"],
                                            op.s_seen, st["look_ahead"], cfg)
            gx, gy = eyes.tick(target, on_curve, normals[:, 3:3 + 2 * cfg.gaze_per_tick],
                               uniforms, partial(_may_look_away, op, seen, down.has_packet))
            rows = ids[active]
            gaze_x[rows, n_tick_i[rows]] = gx[active]
            gaze_y[rows, n_tick_i[rows]] = gy[active]
            n_tick_i[rows] += 1
            # the guided methods' predicted trajectory, from the seen pose (of the front axle)
            v_pred = np.maximum(seen["v"], 2.0)
            k_pt = ptgc_curvature(hist, cfg, taus)
            if cfg.context_weight:
                ahead = v_pred[:, None] * taus[None, :]
                k_road = road.curvature(op.s_seen[:, None] + lf + ahead)
                k_road = np.where(ahead <= cfg.lidar_range_m, k_road, np.nan)
                k_pt = shape_by_context(k_pt, k_road, cfg)
            k_ep = eptgc_curvature(eyes.aoi, eyes.intent, k_pt, cfg, eyes.on_road)
            kappa = np.where(st["eptgc"][:, None], k_ep, k_pt)
            xs, ys = integrate_path(seen["x"] + lf * np.cos(seen["psi"]),
                                    seen["y"] + lf * np.sin(seen["psi"]), seen["psi"], v_pred,
                                    kappa, cfg.pred_dt_s)
            if cfg.bound_at_operator:
                # the context (the delayed LiDAR view): keep the predicted path on the road
                xs, ys = bound_to_road(road, xs, ys,
                                       op.s_seen[:, None] + v_pred[:, None] * taus,
                                       cfg.road_margin_m)
            up_lost = uniforms[:, 14] < cfg.loss if cfg.loss else no_loss
            up.send(t, st["d_up"], jitter * normals[:, 21] if jitter else zeros, up_lost,
                    steer=steer, throttle=throttle, brake=brake, t_seen=t_seen,
                    traj=np.stack([xs, ys], axis=-1))
        guided_rows = st["guided"]
        fresh = up.receive(t) & guided_rows
        # the front axle and the direction it moves in: where the paths are aligned and tracked
        fx, fy = car.front_axle()
        wheels = car.psi + np.radians(car.sw / cfg.steering_ratio)
        if fresh.any():
            f = np.flatnonzero(fresh)
            kept = np.round((t - up.latest("t_seen")[f]) / cfg.pred_dt_s).astype(np.int64)
            path = align_to_vehicle(up.latest("traj")[f], kept, fx[f], fy[f], wheels[f])
            along = np.concatenate([np.zeros((len(f), 1)), np.cumsum(np.hypot(
                *np.moveaxis(np.diff(path, axis=1), -1, 0)), axis=1)], axis=1)
            bx, by = bound_to_road(road, path[..., 0], path[..., 1],
                                   st["s_car"][f, None] + along, cfg.road_margin_m)
            tracker.load(f, np.stack([bx, by], axis=-1))
        sw_guided = tracker.steer(fx, fy, wheels, car.v)
        sw_cmd = np.where(guided_rows, sw_guided, up.latest("steer"))
        sw_cmd = np.where(up.has_packet, sw_cmd, 0.0)
        car.step(sw_cmd, up.latest("throttle"), up.latest("brake"), active)
    else:  # no break: the time limit ends the trials still running (each counted once)
        if progress is not None:
            progress(int(st["active"].sum()))
    results = []
    for i, tr in enumerate(trials):
        m = int(n_log_i[i])
        trial_log = {c: log[c][i, :m].copy() for c in cols}
        g = int(n_tick_i[i]) * cfg.gaze_per_tick
        tg = (np.arange(g) / (cfg.gaze_per_tick / tick_s))
        results.append(TrialResult(tr, trial_log, {"t": tg, "gaze_x": gaze_x[i].ravel()[:g],
                                                   "gaze_y": gaze_y[i].ravel()[:g]},
                                   bool(finished[i]), bool(rolled[i])))
    return results


def _may_look_away(op: OperatorBatch, seen: dict[str, np.ndarray], has_view: np.ndarray,
                   rows: np.ndarray, seconds: np.ndarray) -> np.ndarray:
    """The operator's judgement on the delayed view; before its first frame, nothing to judge."""
    return op.may_look_away(rows, seen, seconds) & has_view[rows]


def _lapse_draws(seed: int, n_ticks: int) -> np.ndarray:
    """A trial's (uniform, standard normal) per tick for distractions (seeded from the trial)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(LAPSE_STREAM,)))
    return np.stack([rng.random(n_ticks), rng.standard_normal(n_ticks)], axis=-1)


def _take(obj: object, keep: np.ndarray, n: int) -> None:
    """Keep only the batch rows ``keep`` of every per-trial array held by ``obj``."""
    for name, value in list(vars(obj).items()):
        if isinstance(value, np.ndarray) and value.ndim and value.shape[0] == n:
            setattr(obj, name, value[keep])
        elif isinstance(value, dict):
            setattr(obj, name, {k: v[keep] if isinstance(v, np.ndarray) and v.ndim
                                and v.shape[0] == n else v for k, v in value.items()})
        elif isinstance(value, tuple) and value and all(
                isinstance(v, np.ndarray) and v.shape[:1] == (n,) for v in value):
            setattr(obj, name, tuple(v[keep] for v in value))
        elif isinstance(value, list) and len(value) == n:
            setattr(obj, name, [value[int(i)] for i in keep])
    if hasattr(obj, "rebatch"):
        obj.rebatch(len(keep))
