"""The batch simulation loop: many trials at once, vectorized over the batch.

:func:`simulate_batch` runs any list of trials (see :func:`trialstats.sim.design.schedule`)
together: numpy arrays over the trials, the vehicle at 100 Hz, operators, predictors and gaze at
10 Hz. Each trial draws its noise from its own seeded generator (named streams, :data:`NORMALS`
and :data:`UNIFORMS`), so a trial's result does not depend on which other trials share its
batch (or worker process); trials that have ended are dropped from the batch as it goes (every
component keeps its per-trial state in arrays it lists itself and cuts with ``take``).

One 100 Hz step (:meth:`_Batch.step`): the 20 Hz log (and the finish and rollover checks), the
downlink's packet, at 10 Hz the operator station (:meth:`_Batch.station`: the operator, the gaze
and the predicted path), then the vehicle (:meth:`_Batch.vehicle`: the uplink, the tracking of
the received path, the vehicle model).

>>> from trialstats.protocol import load_protocol, bundled_protocol_path
>>> from trialstats.sim.design import schedule
>>> proto = load_protocol(bundled_protocol_path())
>>> res = simulate_batch(proto, schedule(proto, 1, 1)[:2])  # doctest: +SKIP
>>> sorted(res[0].log)[:3]  # doctest: +SKIP
['brake', 'rollover', 'roll']
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from trialstats.errors import UsageError
from trialstats.protocol import Protocol
from trialstats.route import Route
from trialstats.sim import fused, kernels
from trialstats.sim.config import SimConfig
from trialstats.sim.design import METHODS, Trial
from trialstats.sim.gaze import LEFT, RIGHT, GazeBatch, gaze_targets
from trialstats.sim.guidance import (
    StanleyTracker,
    eptgc_curvature,
    follow_lane,
    in_flight_curvature,
    in_flight_steps,
    in_window,
    integrate_path,
    ptgc_curvature,
    road_turns_as_intended,
    shape_by_context,
    state_message,
)
from trialstats.sim.network import FifoLink
from trialstats.sim.operator import OperatorBatch, draw_participant, trial_parameters
from trialstats.sim.prior import STRAIGHT_KAPPA, drift_kept, horizons, offset_kept
from trialstats.sim.road import RoadTable
from trialstats.sim.vehicle import VehicleBatch

if TYPE_CHECKING:
    from trialstats.sim.probe import PredictionProbe

__all__ = ["NORMALS", "UNIFORMS", "TrialResult", "simulate_batch"]

#: each trial's standard normals per operator tick, by stream (name, count); the order is the
#: order of the columns drawn, so it fixes what a seed produces
NORMALS = (("operator", 3),  # perceptual noise on the near and far angle, motor noise
           ("gaze", 18),  # fixation noise: 9 samples x (x, y)
           ("uplink_jitter", 1),
           ("downlink_jitter", 10))  # one per 100 Hz step of the tick
#: each trial's uniforms per operator tick, by stream
UNIFORMS = (("gaze", 14),  # 9 sample dropouts, 4 for a glance (start, length, x, y), a blink
            ("uplink_loss", 1),
            ("downlink_loss", 10))
NOISE_BLOCK = 200  # ticks of noise drawn at a time
LAPSE_STREAM = 1  # the distractions' stream: the trial's seed, spawn key (LAPSE_STREAM,)
STATE_CLOCK_STREAM = 2  # the phase of the vehicle's state clock: spawn key (STATE_CLOCK_STREAM,)


def _columns(streams: tuple[tuple[str, int], ...]) -> dict[str, slice]:
    out, start = {}, 0
    for name, count in streams:
        out[name] = slice(start, start + count)
        start += count
    return out


class _Noise:
    """Per-trial random streams, drawn in blocks so the loop stays vectorized."""

    normal_cols = _columns(NORMALS)
    uniform_cols = _columns(UNIFORMS)

    def __init__(self, rngs: list[np.random.Generator]) -> None:
        self.rngs = rngs
        self.start = -NOISE_BLOCK
        self._n = sum(c for _, c in NORMALS)
        self._u = sum(c for _, c in UNIFORMS)
        self.normals = np.empty((0, NOISE_BLOCK, self._n))
        self.uniforms = np.empty((0, NOISE_BLOCK, self._u))

    def at(self, tick: int) -> None:
        """Make ``tick``'s draws current."""
        if tick >= self.start + NOISE_BLOCK:
            self.start = tick
            # drawn into the last block's arrays (the same values as drawing new arrays and
            # stacking them; a fresh 20 MB per block was a third of a batch's page faults)
            n = len(self.rngs)
            if len(self.normals) != n:
                self.normals = np.empty((n, NOISE_BLOCK, self._n))
                self.uniforms = np.empty((n, NOISE_BLOCK, self._u))
            for r, out in zip(self.rngs, self.normals, strict=True):
                r.standard_normal(out=out)
            for r, out in zip(self.rngs, self.uniforms, strict=True):
                r.random(out=out)
        self.k = tick - self.start

    def normal(self, stream: str) -> np.ndarray:
        """The current tick's standard normals of ``stream``: (rows, count)."""
        return self.normals[:, self.k, self.normal_cols[stream]]

    def uniform(self, stream: str) -> np.ndarray:
        """The current tick's uniforms of ``stream``: (rows, count)."""
        return self.uniforms[:, self.k, self.uniform_cols[stream]]

    def take(self, keep: np.ndarray) -> None:
        self.rngs = [self.rngs[i] for i in keep]
        if self.start >= 0:
            self.normals, self.uniforms = self.normals[keep], self.uniforms[keep]


@dataclass
class TrialResult:
    trial: Trial
    log: dict[str, np.ndarray]
    gaze: dict[str, np.ndarray]
    finished: bool
    rolled_over: bool


@dataclass
class _Rows:
    """The runner's own per-trial state of the running batch (one row per running trial)."""

    ids: np.ndarray  # the rows' trials (indices into the batch's trial list)
    active: np.ndarray
    s_car: np.ndarray  # arc length reached (at the log rate)
    throttle: np.ndarray
    brake: np.ndarray
    steer_hist: np.ndarray  # (rows, k) the last commands, for PTGC's trend
    d_up: np.ndarray
    d_down: np.ndarray
    guided: np.ndarray
    eptgc: np.ndarray
    look_ahead: np.ndarray
    # the predicted path drawn at the operator station (guided methods) and whether it left
    # the operator's band about the centreline
    shown: np.ndarray
    departs: np.ndarray
    # the predictor's input: the vehicle's state messages (x, y, psi, v) as the station held
    # them at its last four ticks, and how old the newest message is at a tick (the vehicle's
    # 10 Hz state clock against the station's; fixed per trial)
    states: np.ndarray
    state_age: np.ndarray
    # the curvature of the paths the station sent at its last ticks, each at its point a
    # round trip ahead (what the vehicle drives of it), newest first; and per path point how
    # many ticks before a new path the one driven there was sent, and the point a round trip
    # ahead (in_flight_steps: fixed per trial)
    sent_kappa: np.ndarray
    flight_ago: np.ndarray
    flight_at: np.ndarray
    # the horizons the predictor reads its context and lane prior at (prior.horizons, from the
    # round trip and ``predictor_delay_share``; fixed per trial)
    horizons: np.ndarray

    def take(self, keep: np.ndarray) -> _Rows:
        return _Rows(**{f.name: getattr(self, f.name)[keep] for f in dataclasses.fields(self)})


LOG_COLUMNS = ("t", "x", "y", "steer", "speed", "throttle", "brake", "steer_applied", "roll",
               "rollover")


class _Batch:
    """Every component of a batch of trials, and one 100 Hz step of them all."""

    def __init__(self, protocol: Protocol, trials: list[Trial], cfg: SimConfig, route: Route,
                 probe: PredictionProbe | None) -> None:
        n = len(trials)
        self.cfg, self.route, self.trials, self.probe = cfg, route, trials, probe
        delays = np.array([t.delay_ms for t in trials]) / 1000.0
        if delays.max() + 0.3 >= cfg.horizon_s:
            raise UsageError(f"{protocol.path or '<protocol>'}: key 'simulator.horizon_s': the "
                             f"prediction horizon ({cfg.horizon_s} s) must exceed the largest "
                             f"delay ({delays.max():g} s) by more than 0.3 s")
        method = np.array([METHODS.index(t.method) for t in trials])
        rngs = [np.random.default_rng(t.seed) for t in trials]
        persons = {t.person_seed: draw_participant(np.random.default_rng(t.person_seed), cfg)
                   for t in trials}
        # (guided as for the rows below: a method after DC)
        params = [trial_parameters(r, cfg, persons[t.person_seed], t.delay_ms / 1000.0,
                                   (t.order - 1) / max(t.n_trials - 1, 1), bool(m > 0))
                  for r, t, m in zip(rngs, trials, method, strict=True)]
        p = {k: np.array([q[k] for q in params]) for k in params[0]}
        self.noise = _Noise(rngs)
        dt = cfg.dt_s
        d_up = delays * cfg.uplink_share
        d_down = delays - d_up
        self.jitter = cfg.jitter_ms / 1000.0
        slack = 4.0 * self.jitter + 0.3
        self.down = FifoLink(n, int((d_down.max() + slack) / dt) + 8,
                             {k: () for k in ("x", "y", "psi", "v", "yaw_rate", "sw", "t")})
        self.taus = np.arange(round(cfg.horizon_s / cfg.pred_dt_s) + 1) * cfg.pred_dt_s
        n_pts = len(self.taus)
        self.up = FifoLink(n, int((d_up.max() + slack) / cfg.tick_s) + 8,
                           {"steer": (), "throttle": (), "brake": (), "t_seen": (),
                            "traj_x": (n_pts,), "traj_y": (n_pts,)})
        x0, y0 = route.point_at(0.0)
        psi0 = float(route.heading_at(0.0))
        self.car = VehicleBatch(cfg, n, np.full(n, x0), np.full(n, y0), np.full(n, psi0),
                                np.full(n, cfg.start_speed))
        self.road = RoadTable(route)
        self.op = OperatorBatch(cfg, self.road, p)
        self.n_steps = round(cfg.time_limit_s / dt)
        n_ticks = self.n_steps // cfg.operator_every + 1
        # distractions draw from a stream of their own, so the other streams stay as they were
        lapse_draws = np.stack([_lapse_draws(t.seed, n_ticks) for t in trials])
        self.eyes = GazeBatch(cfg, n, p["fix_noise"], lapse_draws)
        self.tracker = StanleyTracker(cfg, n, n_pts)
        n_hist = max(2, round(cfg.trend_s / cfg.tick_s) + 1)
        zeros = np.zeros(n)
        flight_ago, flight_at = in_flight_steps(self.taus, d_up + d_down, cfg.tick_s)
        self.rows = _Rows(ids=np.arange(n), active=np.ones(n, dtype=bool), s_car=zeros.copy(),
                          throttle=zeros.copy(), brake=zeros.copy(),
                          steer_hist=np.zeros((n, n_hist)), d_up=d_up, d_down=d_down,
                          guided=method > 0, eptgc=method == 2, look_ahead=p["look_ahead"],
                          shown=np.zeros(n, dtype=bool), departs=np.zeros(n, dtype=bool),
                          states=np.zeros((n, 4, 4)),
                          state_age=cfg.state_period_s * np.array([_state_phase(t.seed)
                                                                   for t in trials]),
                          # as many sent paths as the longest round trip spans
                          sent_kappa=np.zeros((n, max(1, int(flight_ago.max())))),
                          flight_ago=flight_ago, flight_at=flight_at,
                          horizons=horizons(self.taus, d_up + d_down,
                                            cfg.predictor_delay_share))
        self.lf = cfg.wheelbase_m - cfg.cg_to_rear_m
        # the outputs, indexed by trial
        n_log = self.n_steps // cfg.log_every + 2
        # (sample, trial, column): one array, so the compiled log writes a sample's columns
        # side by side in one call, and the running trials' samples (all at the same index)
        # lie together in memory (trial-major, each write was a page of its own); ``log[c]``
        # and the gaze arrays are (trial, ...) views of such sample-major stores
        self._log_store = np.zeros((n_log, n, len(LOG_COLUMNS)))
        self.log = {c: self._log_store[:, :, i].T for i, c in enumerate(LOG_COLUMNS)}
        self.n_log = np.zeros(n, dtype=np.int64)
        # (uninitialised: a trial's first n_tick ticks are all written before results() reads
        # them, and a store filled up front touched all its pages, most trials ending early)
        self.gaze_x = np.empty((n_ticks, n, cfg.gaze_per_tick),
                               dtype=np.float32).transpose(1, 0, 2)
        self.gaze_y = np.empty((n_ticks, n, cfg.gaze_per_tick),
                               dtype=np.float32).transpose(1, 0, 2)
        self.n_tick = np.zeros(n, dtype=np.int64)
        self.finished = np.zeros(n, dtype=bool)
        self.rolled = np.zeros(n, dtype=bool)
        # with numba: the steps between two ticks in one compiled call (trialstats.sim.fused)
        self._tick = fused.params(self) if kernels.ENABLED and kernels.FUSED else None

    # -- the batch's rows ----------------------------------------------------------------------
    def take(self, keep: np.ndarray) -> None:
        """Keep only the running rows ``keep`` in every component (the loop's cost is per row,
        and the slowest trial of a batch takes twice as long as the typical one)."""
        for part in (self.car, self.op, self.eyes, self.tracker, self.down, self.up,
                     self.noise):
            part.take(keep)
        self.rows = self.rows.take(keep)

    # -- one step ------------------------------------------------------------------------------
    def step(self, step: int, progress: Callable[[int], None] | None) -> bool:
        """Advance the batch by one 100 Hz step; False once every trial has ended."""
        return self.advance(step, progress, stop=step + 1) >= 0

    def advance(self, step: int, progress: Callable[[int], None] | None,
                stop: int | None = None) -> int:
        """Advance the batch from ``step`` up to the next operator tick (or ``stop``, at most
        the time limit); returns the next step, or -1 once every trial has ended.

        With numba (:data:`~trialstats.sim.kernels.FUSED`) the vehicle's steps run as one
        compiled call (:mod:`trialstats.sim.fused`: the same operations); else one step."""
        cfg = self.cfg
        if step % cfg.log_every == 0 and not self._log(step, progress):
            return -1
        self.noise.at(step // cfg.operator_every)
        t = step * cfg.dt_s
        r, car = self.rows, self.car
        sub = step % cfg.operator_every
        if self._tick is not None:  # the same packet in one compiled call
            fused.downlink_send(self, self._tick, step)
        else:
            # (no jitter, no loss: None and False, which the queue takes as zeros for every row)
            jitter = (self.jitter * self.noise.normal("downlink_jitter")[:, sub] if self.jitter
                      else None)
            lost = self.noise.uniform("downlink_loss")[:, sub] < cfg.loss if cfg.loss else False
            self.down.send(t, r.d_down, jitter, lost, x=car.x, y=car.y, psi=car.psi, v=car.v,
                           yaw_rate=car.yaw_rate, sw=car.sw, t=t)
        if step % cfg.operator_every == 0:
            self.station(step // cfg.operator_every, t)
        if self._tick is None:
            self.vehicle(t)
            return step + 1
        end = min((step // cfg.operator_every + 1) * cfg.operator_every, self.n_steps + 1,
                  stop if stop is not None else self.n_steps + 1)
        ended_at, n_ended = fused.vehicle_tick(self, self._tick, step, end - step)
        if progress is not None and n_ended:
            progress(n_ended)
        return -1 if ended_at >= 0 else end

    def _log(self, step: int, progress: Callable[[int], None] | None) -> bool:
        """The 20 Hz log; progress along the loop, finish and rollover are decided here."""
        cfg, r, car, road = self.cfg, self.rows, self.car, self.road
        m_rows = len(r.ids)
        if self._tick is not None:  # in one compiled call (the same operations)
            n_ended, n_active = fused.log_sample(self, self._tick, step)
            if progress is not None and n_ended:
                progress(n_ended)
            if n_active == 0:
                return False
            if n_active <= 0.7 * m_rows and step % cfg.operator_every == 0:
                self.take(np.flatnonzero(r.active))
            return True
        t = step * cfg.dt_s
        r.s_car = road.project(car.x, car.y, r.s_car + car.v * cfg.log_every * cfg.dt_s)[0]
        act = r.active
        if kernels.ENABLED:
            kernels.log_rows(self._log_store, r.ids, act, self.n_log, t, car.x, car.y,
                             self.op.steer, car.v, r.throttle, r.brake, car.sw, car.roll,
                             car.rolled)
        else:
            rows, j = r.ids[act], self.n_log[r.ids[act]]
            for c, val in (("t", t), ("x", car.x), ("y", car.y), ("steer", self.op.steer),
                           ("speed", car.v), ("throttle", r.throttle), ("brake", r.brake),
                           ("steer_applied", car.sw), ("roll", car.roll),
                           ("rollover", car.rolled.astype(float))):
                self.log[c][rows, j] = np.broadcast_to(val, (m_rows,))[act]
            self.n_log[rows] += 1
        done = act & (r.s_car >= self.route.length + cfg.overrun_m)
        self.finished[r.ids[done]] = True
        self.rolled[r.ids[act & car.rolled]] = True
        ended = act & (done | car.rolled)
        r.active = act & ~ended
        if progress is not None and ended.any():
            progress(int(ended.sum()))
        n_active = int(r.active.sum())
        if n_active == 0:
            return False
        if n_active <= 0.7 * m_rows and step % cfg.operator_every == 0:
            self.take(np.flatnonzero(r.active))
        return True

    def station(self, k: int, t: float) -> None:
        """The operator station at 10 Hz: the delayed view, the operator, the gaze, the
        predicted path (guided methods), and the uplink's packet."""
        cfg, r, road, op, eyes = self.cfg, self.rows, self.road, self.op, self.eyes
        down = self.down
        down.receive(t)
        seen = {kk: down.latest(kk) for kk in ("x", "y", "psi", "v", "yaw_rate", "sw")}
        t_seen = down.latest("t")
        display = {"shown": r.shown, "departs": r.departs}
        # distracted (since the last tick): the operator does not look at the screen
        steer, throttle, brake = op.tick(seen, self.noise.normal("operator"),
                                         hold=eyes.distracted, display=display)
        steer = np.where(down.has_packet, steer, 0.0)
        throttle = np.where(down.has_packet, throttle, 0.0)
        op.steer = steer
        r.throttle, r.brake = throttle, brake
        hist = np.concatenate([r.steer_hist[:, 1:], steer[:, None]], axis=1)
        if k == 0:
            hist[:] = steer[:, None]
        r.steer_hist = hist
        target, on_curve = gaze_targets(road, seen["x"], seen["y"], seen["psi"], seen["v"],
                                        op.s_seen, r.look_ahead, cfg)
        gx, gy = eyes.tick(target, on_curve, self.noise.normal("gaze"),
                           self.noise.uniform("gaze"),
                           partial(_may_look_away, op, seen, down.has_packet))
        rows = r.ids[r.active]
        self.gaze_x[rows, self.n_tick[rows]] = gx[r.active]
        self.gaze_y[rows, self.n_tick[rows]] = gy[r.active]
        self.n_tick[rows] += 1
        xs, ys = self.predict(seen, hist, t_seen)
        if self.probe is not None:
            fx, fy = self.car.front_axle()
            self.probe.record(k, r.ids, r.guided & r.active & down.has_packet, r.eptgc,
                              t, fx, fy, t_seen, xs, ys)
        if self._tick is not None:  # the same packet in one compiled call
            fused.uplink_send(self, self._tick, t, steer, throttle, brake, t_seen, xs, ys)
            return
        lost = self.noise.uniform("uplink_loss")[:, 0] < cfg.loss if cfg.loss else False
        jitter = self.jitter * self.noise.normal("uplink_jitter")[:, 0] if self.jitter else None
        self.up.send(t, r.d_up, jitter, lost, steer=steer, throttle=throttle, brake=brake,
                     t_seen=t_seen, traj_x=xs, traj_y=ys)

    def predict(self, seen: dict[str, np.ndarray], hist: np.ndarray,
                t_seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The guided methods' predicted front-axle path from the delayed view, in the world
        frame, its points time-stamped ``t_seen + taus``; also what the station draws of it.

        The predictor's vehicle state is the paper's (Section III-A): position, speed and
        heading, no steering angle or yaw rate, from the vehicle's state messages
        (``state_period_s``, on the vehicle's clock): the newest is ``state_age`` older than
        the video frame of ``t_seen``, and the predictor, whose inputs are aligned by their
        10 Hz step, takes it as the state at ``t_seen``. The direction the front axle moves
        in comes from the messages' headings (their yaw rate; :func:`state_message`)."""
        cfg, r, road, op, eyes, taus = self.cfg, self.rows, self.road, self.op, self.eyes, \
            self.taus
        now = np.stack([seen["x"], seen["y"], seen["psi"], seen["v"]], axis=-1)
        fresh = ~(r.states.any(axis=(1, 2)))  # before the first view: no history yet
        r.states = np.concatenate([r.states[:, 1:], now[:, None]], axis=1)
        r.states[fresh] = now[fresh, None]
        n = len(r.guided)
        xs_all, ys_all = np.zeros((n, len(taus))), np.zeros((n, len(taus)))
        r.departs = np.zeros(n, dtype=bool)
        r.shown = r.guided & self.down.has_packet
        # only the guided rows: a DC trial's path is never drawn nor tracked, and predicting
        # takes no random draws, so leaving DC's rows out changes no output
        g = np.flatnonzero(r.guided)
        if not len(g):
            return xs_all, ys_all
        seen = {key: value[g] for key, value in seen.items()}
        hist, age, eptgc = hist[g], r.state_age[g], r.eptgc[g]
        intent, aoi, on_road = eyes.intent[g], eyes.aoi[g], eyes.on_road[g]
        x0, y0, psi0, v0, yaw_rate = state_message(r.states[g], age, cfg.tick_s)
        # the speed: the seen speed changed by the pedals' acceleration (the commands just
        # sent), held for ``pedal_hold_s``
        acc = cfg.accel_max * r.throttle[g] - cfg.brake_max * r.brake[g] - cfg.rolling_decel
        held = np.minimum(taus, cfg.pedal_hold_s)[None, :]
        v_pts = np.maximum(v0[:, None] + acc[:, None] * held, 2.0)
        k_pt = ptgc_curvature(hist, cfg, taus)
        ahead = np.concatenate([np.zeros((len(acc), 1)),
                                np.cumsum(v_pts[:, :-1] * cfg.pred_dt_s, axis=1)], axis=1)
        s_ahead = (op.s_seen[g] - seen["v"] * age)[:, None] + self.lf + ahead
        # the road the (delayed) LiDAR view shows: its window about the seen pose
        cx, cy = road.point(s_ahead)
        visible = in_window(cx, cy, x0, y0, psi0, cfg.lidar_window_m)
        k_road = np.where(visible, road.curvature(s_ahead), np.nan)
        hz = r.horizons[g]  # where the context and the lane prior are read
        k_pt = shape_by_context(k_pt, k_road, hz, cfg)
        fits = road_turns_as_intended(intent, k_road)
        k_ep = eptgc_curvature(aoi, intent, k_pt, cfg, on_road, k_road, fits)
        kappa = np.where(eptgc[:, None], k_ep, k_pt)
        # over the first round trip the vehicle drives the paths already sent
        kappa, r.sent_kappa[g] = in_flight_curvature(kappa, r.sent_kappa[g], r.flight_ago[g],
                                                     r.flight_at[g], cfg.in_flight_share)
        # from the front axle, along the direction it moves in: the heading plus the road
        # wheels' angle that turns the vehicle at the messages' yaw rate (kinematic bicycle)
        course = psi0 + np.arctan(cfg.wheelbase_m * yaw_rate / np.maximum(v0, 1.0))
        xs, ys = integrate_path(x0 + self.lf * np.cos(psi0), y0 + self.lf * np.sin(psi0),
                                course, v_pts, kappa, cfg.pred_dt_s)
        # ePTGC in a turn the visible road makes: the intended manoeuvre's lane-following mode
        mode = eptgc & on_road & ((intent == LEFT) | (intent == RIGHT)) & fits
        if mode.any():
            m = np.flatnonzero(mode)
            xs[m], ys[m] = follow_lane(road, xs[m], ys[m], s_ahead[m], visible[m], hz[m], cfg)
        # the context: the lane prior, and the drivable area the delayed LiDAR view shows
        pose = {"x": x0, "y": y0, "psi": psi0}
        bx, by, off = _bound_visible(road, xs, ys, s_ahead, pose, cfg, hz)
        # what the station draws over the video: whether the path leaves the operator's band
        # where the vehicle will drive it (from the perceived delay on; the part before it is
        # past by the time a command arrives)
        ahead_of_delay = taus[None, :] >= op.p["perceived_delay"][g][:, None]
        r.departs[g] = (np.where(ahead_of_delay, off, 0.0) > cfg.supervision_band_m).any(axis=1)
        xs_all[g], ys_all[g] = bx, by
        return xs_all, ys_all

    def vehicle(self, t: float) -> None:
        """The vehicle at 100 Hz: the uplink's newest packet; guided, the received path,
        truncated by its time stamps and tracked from the real pose; then the vehicle model."""
        cfg, r, car, up = self.cfg, self.rows, self.car, self.up
        fresh = up.receive(t) & r.guided
        if fresh.any():
            f = np.flatnonzero(fresh)
            path_x, path_y = up.latest("traj_x")[f], up.latest("traj_y")[f]
            # truncation: the first t_d of the path (time stamps before now) is past
            first = np.floor((t - up.latest("t_seen")[f]) / cfg.pred_dt_s + 1e-9)
            first = first.astype(np.int64)
            along = np.concatenate([np.zeros((len(f), 1)), np.cumsum(np.hypot(
                np.diff(path_x, axis=1), np.diff(path_y, axis=1)), axis=1)], axis=1)
            # the vehicle's own LiDAR: the drivable area within its window, now
            s_guess = (r.s_car[f, None] + along
                       - np.take_along_axis(along, np.minimum(first, along.shape[1] - 1)[:, None],
                                            axis=1))
            pose = {"x": car.x[f], "y": car.y[f], "psi": car.psi[f]}
            bx, by, _ = _bound_visible(self.road, path_x, path_y, s_guess, pose, cfg)
            self.tracker.load_xy(f, bx, by, first)
        if kernels.ENABLED:  # the same in fewer calls: the command and the actuator fused
            partial, at2 = self.tracker.errors(car)
            n = len(r.ids)
            sw_new, delta = np.empty(n), np.empty(n)
            kernels.vehicle_command(partial, at2, cfg.steering_ratio, r.guided, up.good,
                                    up.latest("steer"), car.sw, car._sw_limit, car._lag,
                                    car._rate, sw_new, delta)
            car.integrate(sw_new, delta, up.latest("throttle"), up.latest("brake"), r.active)
            return
        # tracked from the front axle, along the direction it moves in
        sw_guided = self.tracker.steer_vehicle(car)
        sw_cmd = np.where(r.guided, sw_guided, up.latest("steer"))
        sw_cmd = np.where(up.has_packet, sw_cmd, 0.0)
        car.step(sw_cmd, up.latest("throttle"), up.latest("brake"), r.active)

    def results(self) -> list[TrialResult]:
        cfg = self.cfg
        out = []
        for i, tr in enumerate(self.trials):
            m = int(self.n_log[i])
            # one copy of the trial's samples, column-major: each column a contiguous row
            cols = np.ascontiguousarray(self._log_store[:m, i, :].T)
            trial_log = dict(zip(LOG_COLUMNS, cols, strict=True))
            k = int(self.n_tick[i])
            g = k * cfg.gaze_per_tick
            tg = np.arange(g) / (cfg.gaze_per_tick / cfg.tick_s)
            out.append(TrialResult(tr, trial_log, {"t": tg,
                                                   "gaze_x": self.gaze_x[i, :k].ravel(),
                                                   "gaze_y": self.gaze_y[i, :k].ravel()},
                                   bool(self.finished[i]), bool(self.rolled[i])))
        return out


def simulate_batch(protocol: Protocol, trials: list[Trial], cfg: SimConfig | None = None,
                   route: Route | None = None,
                   progress: Callable[[int], None] | None = None,
                   probe: PredictionProbe | None = None,
                   clock: Callable[[int], None] | None = None) -> list[TrialResult]:
    """Simulate ``trials`` together; returns each trial's 20 Hz log and 90 Hz gaze.

    ``progress`` is called with the number of trials that have just ended; ``clock`` with 1
    for every whole second of simulated time the batch has run, and once more with the
    seconds left when it ends before the time limit, so its calls sum to
    :func:`batch_seconds` (a progress bar that moves during the run). ``probe`` (a
    :class:`~trialstats.sim.probe.PredictionProbe`) records the predicted paths and the path
    driven, for measuring the predictor's error; it changes nothing in the simulation.
    """
    cfg = cfg or SimConfig.from_protocol(protocol)
    route = route or Route.from_protocol(protocol)
    if not trials:
        return []
    batch = _Batch(protocol, trials, cfg, route, probe)
    per_second, seconds, told = round(1.0 / cfg.dt_s), batch_seconds(cfg), 0
    step = 0
    while step <= batch.n_steps:
        # the whole seconds before this step (each once)
        while clock is not None and told < min(step // per_second, seconds):
            clock(1)
            told += 1
        step = batch.advance(step, progress)
        if step < 0:
            break
    else:  # no break: the time limit ends the trials still running (each counted once)
        if progress is not None:
            progress(int(batch.rows.active.sum()))
    if clock is not None and told < seconds:
        clock(seconds - told)
    return batch.results()


def batch_seconds(cfg: SimConfig) -> int:
    """The whole seconds of simulated time a batch reports to ``clock`` (the time limit)."""
    return math.ceil(cfg.time_limit_s)


def _bound_visible(road: RoadTable, xs: np.ndarray, ys: np.ndarray, s_guess: np.ndarray,
                   pose: dict[str, np.ndarray], cfg: SimConfig,
                   taus: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The road context on paths (n, M): with ``taus``, first the lane prior
    (:mod:`trialstats.sim.prior`: ``prior_offset_s``, ``prior_drift_s``; each point's offset
    from the centreline becomes ``offset_kept * e_0 + drift_kept * (e - e_0)``, ``e_0`` the
    path start's) on
    the points the LiDAR window about ``pose`` shows on a straight, the other points moved as
    the last such point was; then the points within the window moved into the drivable area
    (``|e| <= width/2 - road_margin_m``, along the road normal). Also returns each point's
    distance from the centreline after the prior and before the bound, where visible (0
    elsewhere).

    One projection onto the centreline serves both (the inner loop's costliest step).
    """
    s, e = road.project(xs, ys, s_guess, iterations=4)
    lane = taus is not None and (cfg.prior_offset_s > 0 or cfg.prior_drift_s > 0)
    # the shares per path and point (taus: (M,) or per path (n, M), prior.horizons)
    kept = (np.broadcast_to(offset_kept(taus, cfg.prior_offset_s), e.shape) if lane
            else np.zeros((0, 0)))
    kept_drift = (np.broadcast_to(drift_kept(taus, cfg.prior_drift_s), e.shape) if lane
                  else np.zeros((0, 0)))
    if kernels.ENABLED:  # the rest in one compiled loop (the same bits)
        out_x, out_y, off = np.empty(e.shape), np.empty(e.shape), np.empty(e.shape)
        kernels.bound_visible(np.ascontiguousarray(xs), np.ascontiguousarray(ys), s, e,
                              np.ascontiguousarray(kept), np.ascontiguousarray(kept_drift),
                              np.ascontiguousarray(pose["x"]), np.ascontiguousarray(pose["y"]),
                              np.ascontiguousarray(pose["psi"]), 0.5 * cfg.lidar_window_m,
                              0.5 * road.width_m - cfg.road_margin_m, road.x, road.y,
                              road.cos_h, road.sin_h, road.kappa, STRAIGHT_KAPPA, road.step,
                              road.n, road.closed, out_x,
                              out_y, off)
        return out_x, out_y, off
    cx, cy, c, sn, k_road = road.frame(s)
    visible = in_window(xs, ys, pose["x"], pose["y"], pose["psi"], cfg.lidar_window_m)
    px, py = xs, ys
    if lane:
        # the prior up to the first point out of the window or in a curve; from there on the
        # points move as the last point before it did (none: not at all), so the prior never
        # starts a turn and uses no road the LiDAR does not show
        straight = np.logical_and.accumulate(visible & (np.abs(k_road) < STRAIGHT_KAPPA),
                                             axis=1)
        e_kept = kept * e[:, :1] + kept_drift * (e - e[:, :1])
        at_x, at_y = cx - sn * e_kept, cy + c * e_kept
        cols = np.arange(e.shape[1])[None, :]
        last = np.maximum.accumulate(np.where(straight, cols, -1), axis=1)
        since = np.maximum(last, 0)
        shift_x = np.where(last >= 0, np.take_along_axis(at_x - xs, since, axis=1), 0.0)
        shift_y = np.where(last >= 0, np.take_along_axis(at_y - ys, since, axis=1), 0.0)
        px = np.where(straight, at_x, xs + shift_x)
        py = np.where(straight, at_y, ys + shift_y)
        e = np.where(straight, e_kept, e + (-sn * shift_x + c * shift_y))
    lim = 0.5 * road.width_m - cfg.road_margin_m
    out = visible & (np.abs(e) > lim)
    e_b = np.clip(e, -lim, lim)
    return (np.where(out, cx - sn * e_b, px), np.where(out, cy + c * e_b, py),
            np.where(visible, np.abs(e), 0.0))


def _may_look_away(op: OperatorBatch, seen: dict[str, np.ndarray], has_view: np.ndarray,
                   rows: np.ndarray, seconds: np.ndarray) -> np.ndarray:
    """The operator's judgement on the delayed view; before its first frame, nothing to judge."""
    return op.may_look_away(rows, seen, seconds) & has_view[rows]


def _state_phase(seed: int) -> float:
    """A trial's phase of the vehicle's state clock against the station's, in (0, 1] periods:
    how old the newest state message is when the station's tick reads it (seeded from the
    trial, a stream of its own)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(STATE_CLOCK_STREAM,)))
    return 1.0 - float(rng.random())


def _lapse_draws(seed: int, n_ticks: int) -> np.ndarray:
    """A trial's (uniform, standard normal) per tick for distractions (seeded from the trial)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(LAPSE_STREAM,)))
    return np.stack([rng.random(n_ticks), rng.standard_normal(n_ticks)], axis=-1)
