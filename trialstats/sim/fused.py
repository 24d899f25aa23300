"""The vehicle's 100 Hz steps between two operator ticks as one compiled call (numba).

Between two 10 Hz ticks of the operator station, :class:`~trialstats.sim.runner._Batch` runs
ten vehicle steps -- the downlink's packet, the uplink's, a received path loaded into the
tracker, Stanley, the actuator, the vehicle model -- and a 20 Hz log sample. Each is a handful
of small kernel calls and numpy calls (``tan``, ``arctan``, ``arctan2``, ``arcsin``: numpy's
bits, :mod:`trialstats.sim.kernels`), and at a few hundred rows the cost of a step was mostly
the calls. :func:`vehicle_tick` runs them all in one call of
:func:`~trialstats.sim.kernels.vehicle_tick`, which calls numpy's own inner loops for those
four functions (:func:`~trialstats.sim.kernels.ufunc_loops`), so the results are the same bits
as the runner's code (``tests/test_sim_kernels.py`` compares them). Used where
:data:`~trialstats.sim.kernels.FUSED` is True; the runner's own code otherwise.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from trialstats.sim import kernels
from trialstats.sim.guidance import max_curvature

if TYPE_CHECKING:
    from trialstats.sim.runner import _Batch

#: the downlink's fields in the order the compiled call writes them (the runner's send)
DOWNLINK_FIELDS = ("x", "y", "psi", "v", "yaw_rate", "sw", "t")


class TickParams(NamedTuple):
    """A batch's constants for :func:`~trialstats.sim.kernels.vehicle_tick` (one argument)."""

    dt: float
    log_every: int
    operator_every: int
    pred_dt: float
    finish_s: float
    jitter: float
    loss: float
    jitter_col: int
    loss_col: int
    n_pts: int
    traj_x: int
    traj_y: int
    f_t_seen: int
    f_steer: int
    f_throttle: int
    f_brake: int
    lidar_half: float
    lim: float
    road_step: float
    road_n: int
    road_closed: bool
    lf: float
    ratio: float
    k_gain: float
    soft: float
    last_segment: int
    k_max: float
    wheelbase: float
    sw_limit: float
    lag: float
    rate: float
    lr_over_l: float
    accel_max: float
    brake_max: float
    drag: float
    rolling: float
    understeer: float
    yaw_lag: float
    lagged: bool
    friction: float
    roll_w: float
    roll_z: float
    roll_gain: float
    rollover: float


def params(batch: _Batch) -> TickParams:
    """The constants of ``batch``, computed as the runner's code computes them."""
    cfg, road, car, up = batch.cfg, batch.road, batch.car, batch.up
    return TickParams(
        dt=cfg.dt_s, log_every=cfg.log_every, operator_every=cfg.operator_every,
        pred_dt=cfg.pred_dt_s, finish_s=batch.route.length + cfg.overrun_m,
        jitter=batch.jitter, loss=cfg.loss,
        jitter_col=batch.noise.normal_cols["downlink_jitter"].start,
        loss_col=batch.noise.uniform_cols["downlink_loss"].start,
        n_pts=batch.tracker.m, traj_x=up.vector_offset("traj_x"),
        traj_y=up.vector_offset("traj_y"), f_t_seen=up.scalar_index("t_seen"),
        f_steer=up.scalar_index("steer"), f_throttle=up.scalar_index("throttle"),
        f_brake=up.scalar_index("brake"), lidar_half=0.5 * cfg.lidar_window_m,
        lim=0.5 * road.width_m - cfg.road_margin_m, road_step=road.step, road_n=road.n,
        road_closed=bool(road.closed), lf=cfg.wheelbase_m - cfg.cg_to_rear_m,
        ratio=cfg.steering_ratio, k_gain=cfg.stanley_k, soft=cfg.stanley_soft,
        last_segment=batch.tracker.m - 2, k_max=max_curvature(cfg), wheelbase=cfg.wheelbase_m,
        sw_limit=car._sw_limit, lag=car._lag, rate=car._rate, lr_over_l=car._lr_over_l,
        accel_max=cfg.accel_max, brake_max=cfg.brake_max, drag=cfg.drag_coeff,
        rolling=cfg.rolling_decel, understeer=cfg.understeer_gradient, yaw_lag=car._yaw_lag,
        lagged=cfg.yaw_lag_s > 0, friction=cfg.friction_acc, roll_w=car._w,
        roll_z=cfg.roll_damping, roll_gain=cfg.roll_gain_deg, rollover=cfg.rollover_roll_deg)


def _rows(batch: _Batch) -> tuple:
    r = batch.rows
    return (r.ids, r.active, r.s_car, r.throttle, r.brake, batch.op.steer, r.guided, r.d_down)


def _outputs(batch: _Batch) -> tuple:
    return (batch._log_store, batch.n_log, batch.finished, batch.rolled)


def _road(batch: _Batch) -> tuple:
    road = batch.road
    return (road.x, road.y, road.cos_h, road.sin_h, road.kappa)


def log_sample(batch: _Batch, p: TickParams, step: int) -> tuple[int, int]:
    """_Batch._log's sample at ``step`` in one compiled call
    (:func:`~trialstats.sim.kernels.log_sample`): how many trials ended, how many run on."""
    car = batch.car
    return kernels.log_sample(step * p.dt, p, tuple(getattr(car, name) for name in car.STATE),
                              _rows(batch), _outputs(batch), _road(batch))


def _check_capacity(overflow: bool) -> None:
    """The compiled links' answer to a queue that filled up (``network.FifoLink.send``'s)."""
    if overflow:
        raise RuntimeError("FifoLink capacity exceeded: raise it (a bug, not a user error)")


def _downlink(down) -> tuple:
    return (down.arrival, down.lost, down.next, down.last_arrival, down.sbuf, down.sent,
            down.field_indices(DOWNLINK_FIELDS))


def downlink_send(batch: _Batch, p: TickParams, step: int) -> None:
    """_Batch.advance's downlink packet at ``step`` (the vehicle's state, the step's jitter and
    loss draws) in one compiled call (:func:`~trialstats.sim.kernels.downlink_send`)."""
    car, down, noise = batch.car, batch.down, batch.noise
    down._due, down.sent, overflow = kernels.downlink_send(
        step, p, tuple(getattr(car, name) for name in car.STATE), _downlink(down), down.sent,
        down._due, batch.rows.d_down, (noise.normals, noise.uniforms, noise.k))
    _check_capacity(overflow)


def uplink_send(batch: _Batch, p: TickParams, t: float, steer: np.ndarray,
                throttle: np.ndarray, brake: np.ndarray, t_seen: np.ndarray, xs: np.ndarray,
                ys: np.ndarray) -> None:
    """_Batch.station's uplink packet at ``t`` (the commands, the frame's time, the predicted
    path; the tick's jitter and loss draws) in one compiled call
    (:func:`~trialstats.sim.kernels.uplink_send`)."""
    up, noise, n = batch.up, batch.noise, len(batch.rows.ids)
    up._due, up.sent, overflow = kernels.uplink_send(
        t, p, (up.arrival, up.lost, up.next, up.last_arrival, up.sbuf, up.vbuf), up.sent,
        up._due, batch.rows.d_up, (noise.normals, noise.uniforms, noise.k),
        noise.normal_cols["uplink_jitter"].start, noise.uniform_cols["uplink_loss"].start,
        kernels.rows(steer, n), kernels.rows(throttle, n), kernels.rows(brake, n),
        kernels.rows(t_seen, n), np.ascontiguousarray(xs, dtype=float),
        np.ascontiguousarray(ys, dtype=float))
    _check_capacity(overflow)


def vehicle_tick(batch: _Batch, p: TickParams, s0: int, n_sub: int) -> tuple[int, int]:
    """Run ``n_sub`` steps of ``batch`` from step ``s0`` (within one operator tick; step
    ``s0``'s log, downlink packet and station already done). Returns the step at which every
    trial had ended (-1: none) and how many trials ended."""
    car, trk, up, down, noise = batch.car, batch.tracker, batch.up, batch.down, batch.noise
    ended_at, n_ended, up._due, down._due, down.sent, overflow = kernels.vehicle_tick(
        s0, n_sub, p, kernels.LOOPS,
        tuple(getattr(car, name) for name in car.STATE),
        tuple(getattr(trk, name) for name in trk.STATE),
        (up.arrival, up.lost, up.next, up.good, up.sbuf, up.scur, up.vbuf, up.vcur, up.sent),
        up._due,
        _downlink(down), down._due,
        _rows(batch), (noise.normals, noise.uniforms, noise.k), _outputs(batch), _road(batch))
    _check_capacity(overflow)
    return ended_at, n_ended

