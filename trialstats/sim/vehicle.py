"""The vehicle: a bicycle model with a lagged steering actuator, vectorized over trials.

State per trial: position of the centre of gravity ``x, y`` (m), heading ``psi`` (rad), speed
``v`` (m/s), the steering-wheel angle that reached the actuator ``sw`` (deg) and the body roll
(deg). The centre of gravity moves at the kinematic slip angle off the heading; the yaw rate
follows the bicycle's steady yaw rate with understeer, ``v cos(beta) tan(delta) / (L + K v^2)``
(``understeer_gradient`` K; Gillespie 1992), through a first-order lag (``yaw_lag_s``: the yaw
response of a car's tyres and inertia; 0 gives the kinematic bicycle). The tyres limit the
lateral acceleration to ``friction_acc`` (beyond it the vehicle slides wide of the path); the
body rolls as a damped second-order system driven by the lateral
acceleration, so a quick steering reversal near the roll resonance overshoots (the fishhook
manoeuvre of rollover tests), and a roll beyond ``rollover_roll_deg`` is a rollover. One call
of :meth:`VehicleBatch.step` advances every trial by ``dt`` (with numba, as two compiled loops
around numpy's ``tan`` and ``arctan``: :mod:`trialstats.sim.kernels`, the same bits).

>>> import numpy as np
>>> from trialstats.sim.config import SimConfig
>>> car = VehicleBatch(SimConfig(), n=1, x=np.zeros(1), y=np.zeros(1), psi=np.zeros(1),
...                    v=np.full(1, 10.0))
>>> for _ in range(100):
...     car.step(sw_cmd=np.zeros(1), throttle=np.zeros(1), brake=np.zeros(1),
...              active=np.ones(1, bool))
>>> round(float(car.x[0]), 1), round(float(car.y[0]), 6)   # 1 s straight, slowing a little
(9.9, 0.0)
"""

from __future__ import annotations

import math

import numpy as np

from trialstats.sim import kernels
from trialstats.sim.config import SimConfig


class VehicleBatch:
    """``n`` vehicles integrated together (explicit Euler at ``cfg.dt_s``)."""

    def __init__(self, cfg: SimConfig, n: int, x: np.ndarray, y: np.ndarray, psi: np.ndarray,
                 v: np.ndarray) -> None:
        self.cfg = cfg
        self.x, self.y, self.psi, self.v = (np.array(a, dtype=float) for a in (x, y, psi, v))
        self.sw = np.zeros(n)  # steering-wheel degrees at the actuator (steer_applied)
        self.ay = np.zeros(n)
        self.roll = np.zeros(n)  # deg, > 0 to the right (outward in a left turn)
        self.roll_rate = np.zeros(n)
        self.yaw_rate = np.zeros(n)
        self.rolled = np.zeros(n, dtype=bool)
        self._lr_over_l = cfg.cg_to_rear_m / cfg.wheelbase_m
        self._sw_limit = cfg.road_wheel_limit_deg * cfg.steering_ratio
        self._rate = cfg.actuator_rate_deg_s * cfg.dt_s
        self._lag = 1.0 - math.exp(-cfg.dt_s / cfg.actuator_tau_s)
        self._w = 2.0 * math.pi * cfg.roll_freq_hz
        # the share of the gap to the steady yaw rate closed per step (an exact first-order
        # lag, as the actuator's); 1 without a lag
        self._yaw_lag = 1.0 - math.exp(-cfg.dt_s / cfg.yaw_lag_s) if cfg.yaw_lag_s > 0 else 1.0

    #: the per-trial state arrays (what :meth:`take` keeps)
    STATE = ("x", "y", "psi", "v", "sw", "ay", "roll", "roll_rate", "yaw_rate", "rolled")

    def take(self, keep: np.ndarray) -> None:
        """Keep only the batch rows ``keep`` (the runner drops trials that have ended)."""
        for name in self.STATE:
            setattr(self, name, getattr(self, name)[keep])

    def front_axle(self) -> tuple[np.ndarray, np.ndarray]:
        lf = self.cfg.wheelbase_m - self.cfg.cg_to_rear_m
        return self.x + lf * np.cos(self.psi), self.y + lf * np.sin(self.psi)

    def step(self, sw_cmd: np.ndarray, throttle: np.ndarray, brake: np.ndarray,
             active: np.ndarray) -> None:
        """Advance every trial by one step; set ``rolled`` where an active one rolls over."""
        if not kernels.ENABLED:
            self._step_numpy(sw_cmd, throttle, brake, active)
            return
        n = len(self.x)
        sw_new, delta = np.empty(n), np.empty(n)
        kernels.vehicle_actuate(kernels.rows(sw_cmd, n), self.sw,
                                self._sw_limit, self._lag, self._rate, self.cfg.steering_ratio,
                                sw_new, delta)
        self.integrate(sw_new, delta, throttle, brake, active)

    def integrate(self, sw_new: np.ndarray, delta: np.ndarray, throttle: np.ndarray,
                  brake: np.ndarray, active: np.ndarray) -> None:
        """:meth:`step` after the actuator (numba only): the actuator's new angle ``sw_new``
        (deg of the wheel) and the road wheels' ``delta`` (rad) given."""
        cfg, n = self.cfg, len(self.x)
        # tan and arctan stay numpy's (its SIMD code differs from the C library's in the last
        # bit on some CPUs; the kernels module says why that matters)
        tan_d = np.tan(delta)
        beta = np.arctan(self._lr_over_l * tan_d)
        kernels.vehicle_integrate(self.x, self.y, self.psi, self.v, self.sw, self.ay, self.roll,
                                  self.roll_rate, self.yaw_rate, self.rolled, sw_new, tan_d,
                                  beta, kernels.rows(throttle, n), kernels.rows(brake, n),
                                  kernels.rows(active, n, bool), cfg.accel_max,
                                  cfg.brake_max, cfg.drag_coeff, cfg.rolling_decel, cfg.dt_s,
                                  cfg.wheelbase_m, cfg.understeer_gradient, self._yaw_lag,
                                  cfg.yaw_lag_s > 0, cfg.friction_acc, self._w,
                                  cfg.roll_damping, cfg.roll_gain_deg, cfg.rollover_roll_deg)

    def _step_numpy(self, sw_cmd: np.ndarray, throttle: np.ndarray, brake: np.ndarray,
                    active: np.ndarray) -> None:
        cfg, dt = self.cfg, self.cfg.dt_s
        # actuator: first-order lag with a rate limit, then the road-wheel limit
        target = np.clip(sw_cmd, -self._sw_limit, self._sw_limit)
        dsw = np.clip((target - self.sw) * self._lag, -self._rate, self._rate)
        sw = self.sw + dsw
        delta = np.radians(sw / cfg.steering_ratio)
        # longitudinal: throttle, brake, drag and rolling resistance; no reversing
        v = self.v
        acc = (cfg.accel_max * throttle - cfg.brake_max * brake - cfg.drag_coeff * v * v
               - cfg.rolling_decel * (v > 0))
        v_new = np.maximum(v + acc * dt, 0.0)
        # kinematic bicycle about the centre of gravity (slip angle beta)
        tan_d = np.tan(delta)
        beta = np.arctan(self._lr_over_l * tan_d)
        # the steady yaw rate of the bicycle with understeer, reached with the yaw lag
        steady = v * np.cos(beta) * tan_d / (cfg.wheelbase_m + cfg.understeer_gradient * v * v)
        yaw_rate = (steady if cfg.yaw_lag_s <= 0
                    else self.yaw_rate + (steady - self.yaw_rate) * self._yaw_lag)
        # the tyres' limit: no more lateral acceleration than friction gives (the car slides)
        cap = cfg.friction_acc / np.maximum(v, 0.1)
        yaw_rate = np.clip(yaw_rate, -cap, cap)
        ay = v * yaw_rate
        x = self.x + v * np.cos(self.psi + beta) * dt
        y = self.y + v * np.sin(self.psi + beta) * dt
        psi = self.psi + yaw_rate * dt
        # roll: a damped oscillator driven by the lateral acceleration (semi-implicit Euler)
        w, z = self._w, cfg.roll_damping
        acc_roll = w * w * (cfg.roll_gain_deg * ay - self.roll) - 2.0 * z * w * self.roll_rate
        self.roll_rate = self.roll_rate + acc_roll * dt
        self.roll = self.roll + self.roll_rate * dt
        # trials that have ended keep moving (cheaper than masking); nobody logs them
        self.sw, self.v, self.x, self.y, self.psi = sw, v_new, x, y, psi
        self.yaw_rate, self.ay = yaw_rate, ay
        self.rolled |= active & (np.abs(self.roll) > cfg.rollover_roll_deg)
