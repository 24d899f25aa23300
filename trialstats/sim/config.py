"""Simulator parameters: documented defaults, overridable in the protocol's ``[simulator]`` table.

Every parameter is a plain number with a default here; ``docs/simulator.md`` gives its source or
rationale. A protocol may override any of them::

    [simulator]
    rollover_roll_deg = 5.0
    jitter_ms = 20.0

Unknown keys and values of the wrong type are one-line :class:`~trialstats.errors.UsageError`
messages naming the protocol file and the key.

>>> from trialstats.protocol import parse_protocol, load_protocol, bundled_protocol_path
>>> cfg = SimConfig.from_protocol(load_protocol(bundled_protocol_path()))
>>> cfg.wheelbase_m, cfg.dt_s
(2.8, 0.01)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

from trialstats.errors import UsageError
from trialstats.protocol import Protocol


@dataclass(frozen=True)
class SimConfig:
    """All parameters of the simulator (SI units unless the name says otherwise)."""

    # -- time --------------------------------------------------------------------------------
    # fixed rates (not configurable: the log format and the noise streams depend on them)
    dt_s: ClassVar[float] = 0.01  # vehicle integration step (100 Hz)
    log_every: ClassVar[int] = 5  # log every 5th step: 20 Hz
    operator_every: ClassVar[int] = 10  # operator, predictor, AOI at 10 Hz (the study's rate)
    gaze_per_tick: ClassVar[int] = 9  # 9 gaze samples per 0.1 s: the eye tracker's 90 Hz
    time_limit_s: float = 150.0  # unfinished by then (slower than 15 km/h: invalid anyway)
    overrun_m: float = 5.0  # keep driving this far past the finish line
    start_speed: float = 0.0  # at rest at the route start

    # -- vehicle (bicycle model) ---------------------------------------------------------------
    wheelbase_m: float = 2.8
    cg_to_rear_m: float = 1.4
    half_width_m: float = 0.9  # half the vehicle's width (its body leaves the road before its CG)
    steering_ratio: float = 15.0  # steering-wheel degrees per road-wheel degree
    road_wheel_limit_deg: float = 30.0
    actuator_tau_s: float = 0.1  # first-order lag of the steering actuator
    actuator_rate_deg_s: float = 720.0  # steering-wheel degrees per second
    accel_max: float = 3.0  # full throttle (m/s^2)
    brake_max: float = 8.0  # full brake (m/s^2)
    drag_coeff: float = 4.0e-4  # aerodynamic drag per unit mass (1/m): a = -c v^2
    rolling_decel: float = 0.15  # rolling resistance (m/s^2)
    friction_acc: float = 8.5  # the tyres' limit of lateral acceleration (m/s^2, mu = 0.87)
    # the yaw response: the yaw rate follows v cos(beta) tan(delta) / (L + K v^2) (K: the
    # understeer gradient, rad of road-wheel angle per m/s^2 of lateral acceleration) with a
    # first-order lag (0: the kinematic bicycle)
    understeer_gradient: float = 0.003
    yaw_lag_s: float = 0.12
    roll_gain_deg: float = 0.6  # steady body roll per m/s^2 of lateral acceleration
    roll_freq_hz: float = 1.0  # natural frequency of the body roll
    roll_damping: float = 0.3  # damping ratio of the body roll
    rollover_roll_deg: float = 7.0  # roll beyond which the vehicle rolls over

    # -- network -----------------------------------------------------------------------------
    uplink_share: float = 0.5  # share of the round-trip delay on the uplink
    jitter_ms: float = 0.0  # sd of per-packet extra delay (the study's FIFO had none)
    loss: float = 0.0  # probability that a packet is lost

    # -- operator: population means of the random effects ------------------------------------
    near_dist_m: float = 4.0  # near point (Salvucci & Gray 2004)
    far_time_s: float = 1.4  # far point as a time headway
    preview_per_delay: float = 0.5  # far headway + c * perceived delay (near: + c/2 * delay)
    k_far: float = 5.0  # steering-wheel rad per rad of far-angle change
    k_near: float = 3.5  # steering-wheel rad per rad of near-angle change
    k_int: float = 0.3  # steering-wheel rad per rad*s of near angle
    gain_sd: float = 0.15  # log-sd of a participant's gain factor
    perc_noise_deg: float = 0.25  # perceptual noise on the near and far angles
    motor_noise_deg: float = 3.0  # per-tick steering noise (steering-wheel degrees)
    delay_softening: float = 0.5  # gains x 1 / (1 + c * perceived delay in s)
    guided_softening: float = 1.0  # ... under guidance: for this share of the perceived delay
    delay_perception_sd: float = 0.25  # log-sd of the perceived delay around the true one
    prediction_skill: float = 0.5  # share of the delay a participant extrapolates internally
    prediction_cap_s: float = 0.8  # ... at most this far ahead
    v_pref: float = 13.0  # preferred speed on straights (m/s)
    v_pref_sd: float = 0.08  # log-sd across participants
    lat_acc_comfort: float = 3.0  # lateral acceleration chosen in curves (m/s^2)
    speed_delay_slowing: float = 0.15  # speed x 1 / (1 + c * perceived delay in s)
    speed_preview_m: float = 50.0  # curvature ahead considered for speed choice ...
    decel_comfort: float = 2.0  # ... reached by braking at most this hard (m/s^2)
    caution: float = 0.45  # speed x 1 / (1 + c * recent mean |lateral error seen| in m)
    effort_caution: float = 0.008  # speed x 1 / (1 + c * steering rate beyond the usual, deg/s)
    effort_ref_deg_s: float = 45.0  # the usual steering rate (DC at 0 ms: about 42 deg/s)
    caution_tau_s: float = 3.0  # memory of those impressions
    gain_speed_ref: float = 8.0  # above this speed the gains fall as 1/v (crossover model)
    speed_gain: float = 0.3  # throttle per m/s of speed error
    learning: float = 0.25  # noise x (1 - learning * order) and skill x (1 + ...)

    # -- gaze --------------------------------------------------------------------------------
    camera_height_m: float = 1.4
    camera_hfov_deg: float = 120.0
    camera_vfov_deg: float = 60.0
    look_ahead_s: float = 1.5  # guiding fixations 1-2 s ahead (participant mean)
    look_ahead_sd_s: float = 0.25
    fixation_noise: float = 0.008  # normalized screen units (about 0.8 deg)
    glance_prob: float = 0.03  # per 0.1 s: start a glance away from the road
    blink_prob: float = 0.015  # per 0.1 s: a blink (all samples of the tick missing)
    dropout_prob: float = 0.01  # per sample: a lost track
    lapse_per_min: float = 10.0  # urges to look away (eyes off the screen, hands still) ...
    lapse_median_s: float = 1.5  # ... for a log-normal time: median ...
    lapse_sd: float = 0.5  # ... and log-sd; acted on only if the car, as seen, would stay on
    lapse_margin_s: float = 0.0  # ... the road and brakeable for the time away and this margin
    aoi_window_s: float = 0.3  # gaze samples per AOI fit

    # -- guidance (PTGC / ePTGC, Stanley) ----------------------------------------------------
    horizon_s: float = 3.0  # prediction horizon; must exceed the largest delay
    pred_dt_s: float = 0.1  # spacing of the predicted trajectory's points
    pedal_hold_s: float = 1.0  # predicted speed: the pedals' acceleration held this long
    state_period_s: float = 0.1  # the vehicle's state messages (x, y, v, heading) to the
    # predictor, on the vehicle's clock: the newest is up to this old at a station tick (at
    # most the tick; 0: the exact state of the video frame)
    trend_s: float = 0.3  # PTGC: commands' trend measured over this window ...
    trend_hold_s: float = 0.1  # ... and extrapolated for this long
    # over a path's first round trip, the share of the curvature taken from the paths already
    # sent (what the vehicle drives then; 1: the station's Smith predictor, 0: the latest
    # commands from the seen pose on)
    in_flight_share: float = 1.0
    context_curve_s: float = 0.89
    context_straight_s: float = 1.11
    lidar_window_m: float = 32.0  # the LiDAR's square window around the vehicle (side, m):
    # the road known to the context (shaping and the drivable-area bound) lies within it
    road_margin_m: float = 1.0  # predicted path kept this far inside the road edges
    # the context's lane prior (a least-squares fit to zero-delay drives, measured by
    # benchmarks/sim_lane_prior.py): a path point tau ahead keeps 1 / (1 + (tau / T)^2) of the
    # path start's offset from the centreline, T = prior_offset_s, and of the offset the
    # commands' path adds to it, T = prior_drift_s (0: all of it)
    prior_offset_s: float = 3.34
    prior_drift_s: float = 1.15
    # the share of the round trip the predictor counts its horizons from (the context's and the
    # lane prior's shares, and so the supervising operator's): 0, from the seen pose (fitted to
    # zero-delay drives); 1, from where the latest command acts (fitted at the trial's delay)
    predictor_delay_share: float = 0.0
    intention_deg: float = 15.0  # ePTGC: AOI bearing beyond which a turn is classified
    intention_sd_max: float = 0.06  # ... AOI sd x above which the last class is kept
    tp_offset_m: float = 3.5  # ePTGC: the path passes a tangent point this far out (half road)
    tp_tighten: float = 0.5  # ePTGC: 0 the aim-point arc, 1 the tighter of it and sin(th)/D
    command_weight: float = 0.8  # ePTGC: share of the commands' curvature in the path
    # guided operator: the compensatory steering is relaxed (to the share of the commands' drift
    # the vehicle follows at the delay perceived) while the predicted path stays within this
    # of the centreline
    supervision_band_m: float = 0.75
    stanley_k: float = 1.5  # Stanley gain (Hoffmann et al. 2007)
    stanley_soft: float = 1.0  # softening speed (m/s)

    @classmethod
    def from_protocol(cls, protocol: Protocol) -> SimConfig:
        """Defaults overridden by the protocol's ``[simulator]`` table (validated)."""
        return cls.from_mapping(protocol.simulator, str(protocol.path or "<protocol>"))

    @classmethod
    def from_mapping(cls, raw: dict[str, Any], where: str = "<simulator>") -> SimConfig:
        """Defaults overridden by ``raw``; unknown keys and bad values are UsageErrors."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, Any] = {}
        for key, value in raw.items():
            if key not in fields:
                raise UsageError(f"{where}: unknown key 'simulator.{key}' (see docs/simulator.md"
                                 " for the known ones)")
            default = getattr(cls, key)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                    value):
                raise UsageError(f"{where}: key 'simulator.{key}': expected a number")
            if isinstance(default, int) and not float(value).is_integer():
                raise UsageError(f"{where}: key 'simulator.{key}': expected an integer")
            if value < 0:
                raise UsageError(f"{where}: key 'simulator.{key}': expected a number >= 0")
            values[key] = type(default)(value)
        cfg = cls(**values)
        cfg._check(where)
        return cfg

    def _check(self, where: str) -> None:
        positive = ("time_limit_s", "wheelbase_m", "steering_ratio", "road_wheel_limit_deg",
                    "actuator_tau_s", "horizon_s", "pred_dt_s", "friction_acc",
                    "rollover_roll_deg", "roll_freq_hz", "camera_height_m", "lidar_window_m")
        for key in positive:
            if getattr(self, key) <= 0:
                raise UsageError(f"{where}: key 'simulator.{key}': expected a number > 0")
        for key, upper in (("uplink_share", 1.0), ("loss", 0.9), ("state_period_s", 0.1),
                           ("in_flight_share", 1.0), ("predictor_delay_share", 1.0)):
            if not 0 <= getattr(self, key) <= upper:
                raise UsageError(f"{where}: key 'simulator.{key}': expected a number in "
                                 f"[0, {upper:g}]")
        # sizes and magnitudes no experiment has, which would exhaust the memory (the arrays
        # of predicted points and of the log are allocated up front) or overflow to inf
        for key, upper, what in (
                ("time_limit_s", 3600.0, "s: an hour per trial"),
                ("accel_max", 100.0, "m/s^2: 10 g"), ("brake_max", 100.0, "m/s^2: 10 g"),
                ("friction_acc", 100.0, "m/s^2: 10 g"), ("start_speed", 100.0, "m/s"),
                ("v_pref", 100.0, "m/s")):
            if getattr(self, key) > upper:
                raise UsageError(f"{where}: key 'simulator.{key}': expected at most {upper:g} "
                                 f"({what})")
        if self.horizon_s / self.pred_dt_s > 1000:
            raise UsageError(f"{where}: keys 'simulator.horizon_s' / 'simulator.pred_dt_s': "
                             "expected at most 1000 predicted points per path, got "
                             f"{self.horizon_s / self.pred_dt_s:.0f}")
        if not 0 < self.cg_to_rear_m < self.wheelbase_m:
            raise UsageError(f"{where}: key 'simulator.cg_to_rear_m': expected a number "
                             "between 0 and the wheelbase")
        if not 0 < self.camera_hfov_deg < 170 or not 0 < self.camera_vfov_deg < 170:
            raise UsageError(f"{where}: key 'simulator.camera_hfov_deg'/'camera_vfov_deg': "
                             "expected an angle in (0, 170)")

    @property
    def tick_s(self) -> float:
        """Duration of one operator tick (0.1 s)."""
        return self.dt_s * self.operator_every
