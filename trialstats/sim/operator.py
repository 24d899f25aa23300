"""The human operator: random effects per participant, noise per trial, two-point steering.

Each participant gets parameters drawn from population distributions (:func:`draw_participant`);
each trial adds its own noise and the effects of practice (trial order) and of the delay the
operator perceives (:func:`trial_parameters`). At 10 Hz the operator looks at the *delayed*
downlink only, extrapolates it a little by an internal model of the vehicle (a human's partial
delay compensation), and

* steers by the two-point visual control model of Salvucci and Gray (2004)::

      d(phi) = k_far * d(theta_far) + k_near * d(theta_near) + k_int * theta_near * dt

  with perceptual noise on the angles and motor noise on the wheel, gains softened as the
  perceived delay grows;
* chooses a speed it can brake down from, comfortably, to every curve ahead (a comfortable
  lateral acceleration in each), slower as the perceived delay grows, after the vehicle has
  seemed hard to keep on the centreline, and while the operator has had to steer harder than
  usual (task-difficulty homeostasis); throttle and brake follow the speed error;
* while distracted (eyes off the screen, see :class:`~trialstats.sim.gaze.GazeBatch`) holds
  the wheel and the pedals where they were, and on looking back reacts to how far the scene
  has moved meanwhile.

>>> import numpy as np
>>> p = draw_participant(np.random.default_rng(1), SimConfig())
>>> sorted(p)[:3]
['fix_noise', 'gain', 'lat_acc']
"""

from __future__ import annotations

import numpy as np

from trialstats.sim import kernels
from trialstats.sim.config import SimConfig
from trialstats.sim.prior import STRAIGHT_KAPPA, drift_kept
from trialstats.sim.road import RoadTable


def draw_participant(rng: np.random.Generator, cfg: SimConfig) -> dict[str, float]:
    """One participant's random effects (multiplicative, log-normal around the means)."""
    def ln(sd: float) -> float:
        return float(np.exp(rng.normal(0.0, sd)))

    return {
        "gain": ln(cfg.gain_sd),
        "look_ahead": float(np.clip(rng.normal(cfg.look_ahead_s, cfg.look_ahead_sd_s), 1.0, 2.0)),
        "v_pref": cfg.v_pref * ln(cfg.v_pref_sd),
        "lat_acc": cfg.lat_acc_comfort * ln(0.1),
        "skill": float(np.clip(cfg.prediction_skill * ln(0.3), 0.0, 0.8)),
        "softening": cfg.delay_softening * ln(0.25),
        "slowing": cfg.speed_delay_slowing * ln(0.25),
        "noise": ln(0.2),
        "fix_noise": cfg.fixation_noise * ln(0.2),
    }


def trial_parameters(rng: np.random.Generator, cfg: SimConfig, person: dict[str, float],
                     delay_s: float, practice: float, guided: bool = False) -> dict[str, float]:
    """A trial's operator parameters; ``practice`` runs from 0 (first trial) to 1 (last).

    ``guided``: a PTGC or ePTGC trial, whose gains are softened for ``guided_softening`` of
    the perceived delay (1: as under DC)."""
    perceived = delay_s * float(np.exp(rng.normal(0.0, cfg.delay_perception_sd)))
    learn = cfg.learning * practice
    adapted = cfg.guided_softening * perceived if guided else perceived
    soften = 1.0 / (1.0 + person["softening"] * adapted)
    return {
        "perceived_delay": perceived,
        "gain": person["gain"] * soften * float(np.exp(rng.normal(0.0, 0.05))),
        "noise": person["noise"] * (1.0 - learn),
        "skill": min(person["skill"] * (1.0 + learn), 0.9),
        "v_pref": person["v_pref"] * float(np.exp(rng.normal(0.0, 0.03))) * (1.0 + 0.2 * learn)
        / (1.0 + person["slowing"] * perceived),
        "lat_acc": person["lat_acc"] * (1.0 + 0.2 * learn),
        "look_ahead": person["look_ahead"],
        "fix_noise": person["fix_noise"],
    }


def stays_on_road(road: RoadTable, cfg: SimConfig, pose: dict[str, np.ndarray], s: np.ndarray,
                  wheel: np.ndarray, acc: np.ndarray,
                  horizon: np.ndarray) -> tuple[np.ndarray, ...]:
    """Where a vehicle at ``pose`` (x, y, psi, v; ``s`` its arc length) with the wheel held at
    ``wheel`` degrees and the pedals at an acceleration ``acc`` (m/s^2) keeps its whole width on
    the road for ``horizon`` seconds (a time to line crossing longer than the horizon, Godthelp
    1984). Returns (stays, arc length reached, speed reached).

    The course is the vehicle model's (:class:`~trialstats.sim.vehicle.VehicleBatch`) once its
    yaw rate has settled: the centre of gravity moves at the slip angle beta off the heading,
    on a circle of curvature cos(beta) tan(delta) / (L + K v^2) (K the understeer gradient);
    a braking vehicle stops and stays.
    """
    tau = np.linspace(0.0, 1.0, 16)[None, :] * horizon[:, None]
    v, acc = pose["v"][:, None], acc[:, None]
    stop = np.where(acc < 0.0, v / np.maximum(-acc, 1e-9), np.inf)
    t = np.minimum(tau, stop)
    dist = v * t + 0.5 * acc * t * t
    tan_d = np.tan(np.radians(wheel / cfg.steering_ratio))[:, None]
    beta = np.arctan(cfg.cg_to_rear_m / cfg.wheelbase_m * tan_d)
    kappa = np.cos(beta) * tan_d / (cfg.wheelbase_m + cfg.understeer_gradient * v * v)
    # points of the arc: the chord 2 sin(a) / kappa = d sin(a) / a, at the course + a
    a = 0.5 * kappa * dist
    chord = dist * np.sinc(a / np.pi)
    course = pose["psi"][:, None] + beta
    x = pose["x"][:, None] + chord * np.cos(course + a)
    y = pose["y"][:, None] + chord * np.sin(course + a)
    s_on, e = road.project(x, y, s[:, None] + dist)
    stays = (np.abs(e) <= 0.5 * road.width_m - cfg.half_width_m).all(axis=1)
    return stays, s_on[:, -1], np.maximum(v[:, 0] + acc[:, 0] * t[:, -1], 0.0)


def to_vehicle_frame(px: np.ndarray, py: np.ndarray, x: np.ndarray, y: np.ndarray,
                     psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points -> (forward X, left Y) in the frame of a pose; broadcasts over points."""
    dx, dy = px - x, py - y
    c, s = np.cos(psi), np.sin(psi)
    return dx * c + dy * s, -dx * s + dy * c


class OperatorBatch:
    """The operators of a batch of trials: their memory between 10 Hz ticks."""

    def __init__(self, cfg: SimConfig, road: RoadTable, params: dict[str, np.ndarray]) -> None:
        self.cfg, self.road, self.p = cfg, road, params
        n = len(params["gain"])
        self.steer = np.zeros(n)  # steering-wheel degrees
        self.theta_near = np.full(n, np.nan)
        self.theta_far = np.full(n, np.nan)
        self.s_seen = np.zeros(n)
        self.s_pred = np.zeros(n)
        self.worry = np.zeros(n)  # leaky mean of the lateral error seen (m)
        self.effort = np.zeros(n)  # leaky mean of the operator's steering rate (deg/s)
        self.pedals = (np.zeros(n), np.zeros(n))  # last throttle and brake
        self.sw_limit = cfg.road_wheel_limit_deg * cfg.steering_ratio

    #: the per-trial state arrays (what :meth:`take` keeps; ``p`` and ``pedals`` besides)
    STATE = ("steer", "theta_near", "theta_far", "s_seen", "s_pred", "worry", "effort")

    def take(self, keep: np.ndarray) -> None:
        """Keep only the batch rows ``keep`` (the runner drops trials that have ended)."""
        for name in self.STATE:
            setattr(self, name, getattr(self, name)[keep])
        self.p = {k: v[keep] for k, v in self.p.items()}
        self.pedals = (self.pedals[0][keep], self.pedals[1][keep])

    def preview_distances(self) -> np.ndarray:
        """The distances ahead (m) at which :meth:`allowed_speed` reads the road's curvature."""
        return np.linspace(0.0, self.cfg.speed_preview_m, 21)

    def allowed_speed(self, s: np.ndarray, lat_acc: np.ndarray) -> np.ndarray:
        """The speed at arc length ``s`` from which the operator can brake comfortably
        (``decel_comfort``) to every curve in the next ``speed_preview_m`` (``lat_acc`` in
        each): v^2 = v_curve^2 + 2 a d."""
        cfg = self.cfg
        d = self.preview_distances()
        if kernels.ENABLED and s.ndim == 1 and s.dtype == lat_acc.dtype == np.float64:
            road, n = self.road, len(s)  # one compiled loop, the same bits
            out = np.empty(n)
            kernels.allowed_speed(np.ascontiguousarray(s), kernels.rows(lat_acc, n), d,
                                  2.0 * cfg.decel_comfort, road.kappa, road.step, road.n,
                                  road.closed, out)
            return out
        kappa = np.abs(self.road.curvature(s[:, None] + d[None, :]))
        v_curve2 = lat_acc[:, None] / np.maximum(kappa, 1e-4)
        return np.sqrt(v_curve2 + 2.0 * cfg.decel_comfort * d[None, :]).min(axis=1)

    def may_look_away(self, rows: np.ndarray, seen: dict[str, np.ndarray],
                      seconds: np.ndarray) -> np.ndarray:
        """Whether the operators of ``rows`` judge, from the delayed view ``seen``, that wheel
        and pedals may stay as they are for ``seconds``: the vehicle keeps its width on the road
        (:func:`stays_on_road`) and ends no faster than it could brake from, comfortably, for
        the curves ahead (:meth:`allowed_speed`)."""
        cfg = self.cfg
        throttle, brake = self.pedals
        acc = cfg.accel_max * throttle[rows] - cfg.brake_max * brake[rows]
        pose = {k: seen[k][rows] for k in ("x", "y", "psi", "v")}
        stays, s_end, v_end = stays_on_road(self.road, cfg, pose, self.s_seen[rows],
                                            self.steer[rows], acc, seconds)
        return stays & (v_end <= self.allowed_speed(s_end, self.p["lat_acc"][rows]))

    def supervise(self, shown: np.ndarray, departs: np.ndarray,
                  s_ahead: np.ndarray) -> np.ndarray:
        """The share of the compensatory (near-point) steering an operator keeps (n,).

        Under guidance the vehicle keeps its own path, so the operator's task changes from
        closing the lateral loop to supervising it (Sheridan 1992): the guidance (far-point,
        anticipatory) level of the two-level steering model (Donges 1978) stays, while the
        compensatory level is relaxed as long as the predicted path stays within
        ``supervision_band_m`` of the centreline, and returns in full when it departs
        (satisficing: correcting only outside a band of acceptable states, Goodrich and Boer
        1998). It is relaxed to the operator's authority over where the vehicle goes: the
        vehicle follows the path from the delay on, and on a straight the lane prior keeps only
        :func:`~trialstats.sim.prior.drift_kept` of what the commands add there, so a
        correction moves the vehicle that much; a driver sharing control lowers their own
        compensatory effort by the share the automation takes (Abbink et al. 2012). Where the
        road at ``s_ahead`` (where the vehicle will be when the command takes effect: the seen
        arc length plus the perceived delay's travel) curves, the prior does not act and the
        operator keeps it all. With the delay the operator perceives: about 0.97 kept at
        200 ms, 0.57 at 1 s.
        """
        # (the prior's horizon counts from where the command acts, ``predictor_delay_share``)
        kept = drift_kept((1.0 - self.cfg.predictor_delay_share) * self.p["perceived_delay"],
                          self.cfg.prior_drift_s)
        straight = np.abs(self.road.curvature(s_ahead)) < STRAIGHT_KAPPA
        return np.where(shown & ~departs & straight, kept, 1.0)

    def _tick_compiled(self, x: np.ndarray, y: np.ndarray, psi: np.ndarray, v: np.ndarray,
                       yr: np.ndarray, noise: np.ndarray, hold: np.ndarray | None,
                       display: dict[str, np.ndarray] | None) -> tuple[np.ndarray, ...]:
        """:meth:`tick` as one compiled call (:func:`~trialstats.sim.kernels.operator_tick`:
        the same operations, numpy's own arctan2); the state arrays are replaced by updated
        copies, as the numpy code replaces them."""
        cfg, p, road = self.cfg, self.p, self.road
        n = len(x)
        state = tuple(np.array(a, dtype=float) for a in (
            self.steer, self.theta_near, self.theta_far, self.s_seen, self.s_pred, self.worry,
            self.effort, self.pedals[0], self.pedals[1]))
        looked = np.ones(n, dtype=bool) if hold is None else ~kernels.rows(hold, n, bool)
        no = np.zeros(n, dtype=bool)
        shown = no if display is None else kernels.rows(display["shown"], n, bool)
        departs = no if display is None else kernels.rows(display["departs"], n, bool)
        consts = (cfg.tick_s, cfg.prediction_cap_s, cfg.prior_drift_s,
                  1.0 - cfg.predictor_delay_share, STRAIGHT_KAPPA,
                  cfg.preview_per_delay, cfg.near_dist_m, cfg.far_time_s,
                  float(np.radians(cfg.perc_noise_deg)), cfg.k_far, cfg.k_near, cfg.k_int,
                  cfg.gain_speed_ref, cfg.motor_noise_deg, float(self.sw_limit),
                  cfg.tick_s / cfg.caution_tau_s, cfg.effort_ref_deg_s, cfg.caution,
                  cfg.effort_caution, cfg.speed_gain, 2.0 * cfg.decel_comfort)
        params = tuple(kernels.rows(p[k], n) for k in ("skill", "perceived_delay", "noise",
                                                       "gain", "lat_acc", "v_pref"))
        tables = (road.x, road.y, road.cos_h, road.sin_h, road.kappa, road.step, road.n,
                  road.closed, self.preview_distances())
        kernels.operator_tick(kernels.LOOPS, *(kernels.rows(a, n) for a in (x, y, psi, v, yr)),
                              np.ascontiguousarray(noise), looked, shown, departs,
                              display is not None, state, params, consts, tables)
        (self.steer, self.theta_near, self.theta_far, self.s_seen, self.s_pred, self.worry,
         self.effort) = state[:7]
        self.pedals = (state[7], state[8])
        return self.steer.copy(), self.pedals[0], self.pedals[1]

    def tick(self, seen: dict[str, np.ndarray], noise: np.ndarray,
             hold: np.ndarray | None = None,
             display: dict[str, np.ndarray] | None = None) -> tuple[np.ndarray, ...]:
        """One 10 Hz decision from the delayed view ``seen`` (x, y, psi, v, yaw_rate).

        ``noise``: standard normals, columns 0-2 used here; ``hold``: True where the operator is
        not looking (wheel, pedals and impressions stay as they were). ``display``: under
        guidance, where the operator station draws a predicted path over the video
        (``shown``) and whether it leaves the operator's band about the centreline
        (``departs``); see :meth:`supervise`. Returns steer (deg), throttle, brake.
        """
        cfg, p, road = self.cfg, self.p, self.road
        x, y, psi, v, yr = (seen[k] for k in ("x", "y", "psi", "v", "yaw_rate"))
        if kernels.ENABLED and kernels.FUSED and len(x) and all(
                a.dtype == np.float64 for a in (x, y, psi, v, yr, noise)):
            return self._tick_compiled(x, y, psi, v, yr, noise, hold, display)
        self.s_seen, e_seen = road.project(x, y, self.s_seen + v * cfg.tick_s)
        # internal model: extrapolate the seen pose by part of the perceived delay
        tau = np.minimum(p["skill"] * p["perceived_delay"], cfg.prediction_cap_s)
        psi_p = psi + yr * tau
        xp = x + v * tau * np.cos(psi + 0.5 * yr * tau)
        yp = y + v * tau * np.sin(psi + 0.5 * yr * tau)
        compensatory = np.ones(len(x))
        if display is not None:
            compensatory = self.supervise(display["shown"], display["departs"],
                                          self.s_seen + v * p["perceived_delay"])
        self.s_pred, _ = road.project(xp, yp, self.s_seen + v * tau)
        # two-point visual control (Salvucci and Gray 2004)
        # with delay the operator looks further ahead (a longer preview offsets part of the lag)
        lag = p["perceived_delay"] * cfg.preview_per_delay
        near = road.point(self.s_pred + cfg.near_dist_m + 0.5 * v * lag)
        far = road.point(self.s_pred + np.maximum(v * (cfg.far_time_s + lag), 10.0))
        nx, ny = to_vehicle_frame(near[0], near[1], xp, yp, psi_p)
        fx, fy = to_vehicle_frame(far[0], far[1], xp, yp, psi_p)
        perc = np.radians(cfg.perc_noise_deg) * p["noise"]
        th_near = np.arctan2(ny, nx) + perc * noise[:, 0]
        th_far = np.arctan2(fy, fx) + perc * noise[:, 1]
        first = np.isnan(self.theta_near)
        d_near = np.where(first, 0.0, th_near - self.theta_near)
        d_far = np.where(first, 0.0, th_far - self.theta_far)
        # the angles last seen are what a look back is compared with
        looked = np.ones(len(x), dtype=bool) if hold is None else ~hold
        self.theta_near = np.where(looked, th_near, self.theta_near)
        self.theta_far = np.where(looked, th_far, self.theta_far)
        dt = cfg.tick_s
        # crossover model: operators keep the loop's crossover frequency, so gain ~ 1 / speed
        gain = p["gain"] * cfg.gain_speed_ref / np.maximum(v, cfg.gain_speed_ref)
        d_phi = gain * (cfg.k_far * d_far
                        + compensatory * (cfg.k_near * d_near + cfg.k_int * th_near * dt))
        steer = self.steer + np.degrees(d_phi) + cfg.motor_noise_deg * p["noise"] * noise[:, 2]
        steer = np.clip(steer, -self.sw_limit, self.sw_limit)
        steer = np.where(looked, steer, self.steer)
        rate = np.abs(steer - self.steer) / dt
        self.steer = steer
        # speed: slow enough to brake comfortably to every curve ahead (v^2 = vc^2 + 2 a d),
        # slower after the vehicle has seemed hard to keep on the centreline or to steer, and
        # with delay
        v_allow = self.allowed_speed(self.s_pred, p["lat_acc"])
        a = dt / cfg.caution_tau_s
        a = np.where(looked, a, 0.0)
        self.worry = (1.0 - a) * self.worry + a * np.abs(e_seen)
        self.effort = (1.0 - a) * self.effort + a * rate
        # task-difficulty homeostasis (Fuller 2005): steering harder than usual to keep the
        # vehicle on the road reads as a task too hard for the speed
        strain = np.maximum(self.effort - cfg.effort_ref_deg_s, 0.0)
        v_des = np.minimum(p["v_pref"], v_allow) / (1.0 + cfg.caution * self.worry
                                                    + cfg.effort_caution * strain)
        u = cfg.speed_gain * (v_des - v)  # v: the delayed speedometer's speed
        throttle = np.where(looked, np.clip(u, 0.0, 1.0), self.pedals[0])
        brake = np.where(looked, np.clip(-0.6 * u, 0.0, 1.0), self.pedals[1])
        self.pedals = (throttle, brake)
        return self.steer.copy(), throttle, brake
