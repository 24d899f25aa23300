"""The simulator's compiled kernels against the numpy code they replace: the same bits.

Every kernel of :mod:`trialstats.sim.kernels` is a drop-in for a numpy function; with numba
switched off (``kernels.ENABLED = False``) the callers run their numpy code. The numpy code is
the reference here (it is what the simulator ran before the kernels, and what runs without
numba); equality is exact, not approximate: the seeded files must not depend on whether
numba is installed.
"""

from __future__ import annotations

import numpy as np
import pytest

from trialstats.protocol import bundled_protocol_path, load_protocol
from trialstats.route import Route
from trialstats.sim import kernels
from trialstats.sim.config import SimConfig
from trialstats.sim.design import schedule
from trialstats.sim.guidance import StanleyTracker, in_window
from trialstats.sim.network import FifoLink
from trialstats.sim.road import RoadTable
from trialstats.sim.runner import _bound_visible, simulate_batch
from trialstats.sim.vehicle import VehicleBatch
from trialstats.sim.writer import trial_files

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba is not installed")

PROTO = load_protocol(bundled_protocol_path())
ROAD = RoadTable(Route.from_protocol(PROTO))


def _both(monkeypatch, func):
    """``func()`` with the kernels, then with the numpy code."""
    monkeypatch.setattr(kernels, "ENABLED", True)
    fast = func()
    monkeypatch.setattr(kernels, "ENABLED", False)
    slow = func()
    monkeypatch.setattr(kernels, "ENABLED", True)
    return fast, slow


def _equal(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert np.asarray(x).dtype == np.asarray(y).dtype


def _points(rng, shape, spread=2.0):
    """Points near the road, arc lengths that wrap the closed loop at both ends."""
    s = rng.uniform(-30.0, ROAD.length + 30.0, shape)
    x, y = ROAD.point(s)
    return (x + rng.normal(0, spread, shape), y + rng.normal(0, spread, shape),
            s + rng.normal(0, 3.0, shape))


def test_the_route_is_a_closed_loop() -> None:
    # the wrap-around branch of the kernels' cell look-up is exercised below only if so
    assert ROAD.closed


@pytest.mark.parametrize("shape", [(7,), (40, 31), (1, 16)])
def test_road_lookups_and_projection_are_the_numpy_bits(monkeypatch, shape) -> None:
    rng = np.random.default_rng(3)
    x, y, s = _points(rng, shape)
    s[0] = -0.0  # a signed zero, and a point exactly at the start of the grid
    for func in (lambda: ROAD.frame(s), lambda: (ROAD.curvature(s),),
                 lambda: ROAD.project(x, y, s), lambda: ROAD.project(x, y, s, iterations=4)):
        _equal(*_both(monkeypatch, func))


def test_projection_broadcasts_like_numpy(monkeypatch) -> None:
    rng = np.random.default_rng(4)
    x, y, s = _points(rng, (5, 1))
    dist = np.linspace(0.0, 20.0, 16)[None, :]
    _equal(*_both(monkeypatch, lambda: ROAD.project(x + dist, y, s + dist)))


def test_in_window_and_the_road_bound_are_the_numpy_bits(monkeypatch) -> None:
    rng = np.random.default_rng(5)
    n, m = 30, 31
    xs, ys, s = _points(rng, (n, m), spread=4.0)  # some points off the drivable area
    pose = {"x": xs[:, 0] + rng.normal(0, 5, n), "y": ys[:, 0] + rng.normal(0, 5, n),
            "psi": rng.uniform(-np.pi, np.pi, n)}
    cfg = SimConfig()
    taus = np.arange(m) * cfg.pred_dt_s
    _equal(*_both(monkeypatch, lambda: (in_window(xs, ys, pose["x"], pose["y"], pose["psi"],
                                                  cfg.lidar_window_m),)))
    for t in (taus, None):
        fast, slow = _both(monkeypatch, lambda t=t: _bound_visible(ROAD, xs, ys, s, pose, cfg, t))
        _equal(fast, slow)
        assert (fast[2] > 0).any() and (fast[2] == 0).any()  # both branches were taken


def test_the_lane_prior_s_held_shift_is_the_numpy_bits(monkeypatch) -> None:
    # structured paths the random ones above rarely make: straight paths from the first
    # straight into the 11 m curve at 80 m (the prior, then its shift held from the curve on,
    # then the drivable-area bound once the path leaves the road), and poses whose window
    # misses the path's first points (held from the start: no shift at all)
    cfg = SimConfig()
    n, m = 12, 31
    start = np.linspace(30.0, 70.0, n)
    x0, y0 = ROAD.point(start)
    psi = np.zeros(n)  # the first straight runs along +x
    along = np.arange(m) * 2.0
    side = np.linspace(-1.5, 1.5, n)[:, None] + 0.03 * np.arange(m)[None, :]
    xs = x0[:, None] + along[None, :]
    ys = y0[:, None] + side
    s = start[:, None] + along[None, :]
    taus = np.arange(m) * cfg.pred_dt_s
    pose = {"x": x0.copy(), "y": y0.copy(), "psi": psi}
    pose["x"][-3:] += 40.0  # these windows begin beyond the paths' first points
    fast, slow = _both(monkeypatch, lambda: _bound_visible(ROAD, xs, ys, s, pose, cfg, taus))
    _equal(fast, slow)
    _, e_after = ROAD.project(fast[0], fast[1], s)
    lim = 0.5 * ROAD.width_m - cfg.road_margin_m
    assert (np.abs(e_after) > lim - 1e-6).any()  # the bound took some points
    shift = np.hypot(fast[0] - xs, fast[1] - ys)
    assert (shift[-3:, 0] == 0.0).all()  # first point out of the window: nothing moved there


def _drive(cfg: SimConfig, n: int, steps: int) -> list[np.ndarray]:
    """A few vehicles steered hard and pedalled at random: the friction cap, the actuator's
    rate limit, braking to a stop and a rollover all happen."""
    rng = np.random.default_rng(6)
    car = VehicleBatch(cfg, n, np.zeros(n), np.zeros(n), rng.uniform(-3, 3, n),
                       rng.uniform(0, 25, n))
    active = np.ones(n, dtype=bool)
    stopped = np.zeros(n, dtype=bool)
    for k in range(steps):
        sw = 500.0 * np.sin(0.05 * k + np.arange(n)) * (k % 70 < 35)
        braking = k % 90 > 60
        car.step(sw, rng.uniform(0, 1, n) * (not braking), rng.uniform(0, 1, n) * braking,
                 active)
        stopped |= car.v == 0
    return [*(getattr(car, name) for name in VehicleBatch.STATE), stopped]


def test_vehicle_steps_are_the_numpy_bits(monkeypatch) -> None:
    cfg = SimConfig()
    fast, slow = _both(monkeypatch, lambda: _drive(cfg, 9, 400))
    _equal(fast, slow)
    assert fast[VehicleBatch.STATE.index("rolled")].any()
    assert fast[-1].any()  # some stopped on the brake


def _drive_scalar_pedals(cfg: SimConfig, n: int, steps: int) -> list[np.ndarray]:
    """The same vehicle step with the pedals and the activity as scalars (numpy broadcasts)."""
    car = VehicleBatch(cfg, n, np.zeros(n), np.zeros(n), np.zeros(n), np.linspace(5, 15, n))
    for k in range(steps):
        car.step(100.0 * np.sin(0.05 * k + np.arange(n)), 0.5, 0.0, True)
    return [getattr(car, name) for name in VehicleBatch.STATE]


def test_vehicle_steps_with_scalar_pedals_are_the_numpy_bits(monkeypatch) -> None:
    fast, slow = _both(monkeypatch, lambda: _drive_scalar_pedals(SimConfig(), 4, 50))
    _equal(fast, slow)


def _track(cfg: SimConfig, n: int) -> list[np.ndarray]:
    """Trackers following curved paths from vehicles that start off them."""
    rng = np.random.default_rng(7)
    m = 31
    tracker = StanleyTracker(cfg, n, m)
    car = VehicleBatch(cfg, n, rng.normal(0, 1, n), rng.normal(0, 1, n), np.zeros(n),
                       np.full(n, 8.0))
    out = []
    for k in range(60):
        if k % 10 == 0:
            turn = rng.uniform(-0.3, 0.3, n)[:, None] * np.arange(m)[None, :] * 0.1
            ds = 0.8 * np.cumsum(np.ones((n, m)), axis=1)
            psi = car.psi[:, None] + np.cumsum(turn, axis=1) * 0.1
            paths = np.stack([car.x[:, None] + ds * np.cos(psi),
                              car.y[:, None] + ds * np.sin(psi)], axis=-1)
            tracker.load(np.arange(n), paths, rng.integers(0, 5, n))
        sw = tracker.steer_vehicle(car)
        out.append(sw)
        car.step(sw, np.full(n, 0.2), np.zeros(n), np.ones(n, dtype=bool))
    return [*out, tracker.j]


def test_stanley_steps_are_the_numpy_bits(monkeypatch) -> None:
    fast, slow = _both(monkeypatch, lambda: _track(SimConfig(), 6))
    _equal(fast, slow)


def _queue(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(8)
    link = FifoLink(n, 64, {"a": (), "b": (), "v": (3, 2)})
    got = []
    for k in range(200):
        t = 0.01 * k
        link.send(t, np.full(n, 0.2), 0.03 * rng.standard_normal(n) if k % 2 else None,
                  rng.random(n) < 0.2, a=rng.normal(size=n), b=t,
                  v=rng.normal(size=(n, 3, 2)))
        if k % 3 == 0:
            got += [link.receive(t + 0.005), link.latest("a").copy(), link.latest("b").copy(),
                    link.latest("v").copy(), link.good.copy()]
    return got


def test_fifo_queues_are_the_numpy_bits(monkeypatch) -> None:
    fast, slow = _both(monkeypatch, lambda: _queue(5))
    _equal(fast, slow)


def _study(path, n: int) -> list[np.ndarray]:
    proto = load_protocol(path)
    trials = schedule(proto, 2, 1, seed=11)[:n]
    out = []
    for res in simulate_batch(proto, trials):
        out += [*res.log.values(), *res.gaze.values()]
        out += [np.frombuffer(data, dtype=np.uint8) for _, data in trial_files(res)]
    return out


@pytest.mark.parametrize("extra", ["", "jitter_ms = 25.0\nloss = 0.1\n"])
def test_a_simulated_batch_is_the_same_with_and_without_numba(monkeypatch, tmp_path,
                                                              extra) -> None:
    # every method and delay for 20 s of driving (a batch that shrinks as trials roll over at
    # the low rollover threshold), and with network jitter and loss: the same arrays and the
    # same file bytes
    path = tmp_path / "p.toml"
    path.write_text(bundled_protocol_path().read_text()
                    + f"\n[simulator]\ntime_limit_s = 20.0\nrollover_roll_deg = 3.0\n{extra}")
    fast, slow = _both(monkeypatch, lambda: _study(path, 16))
    _equal(fast, slow)


def test_scalar_and_broadcast_arguments_are_broadcast_as_numpy_does() -> None:
    """The kernels read their arguments row by row without bounds checks: a scalar or a
    broadcastable array is broadcast first (numpy's code would), a wrong shape is an error."""
    from trialstats.sim.kernels import rows

    assert rows(2.0, 3).tolist() == [2.0, 2.0, 2.0]
    assert rows(np.array([[1.0, 2.0]])[0], 2).tolist() == [1.0, 2.0]
    with pytest.raises(ValueError):
        rows(np.zeros(2), 3)


def test_in_window_broadcasts_its_path_arrays_like_the_numpy_code(monkeypatch) -> None:
    xs = np.array([[1.0], [30.0]])  # (2, 1) against ys (2, 5)
    ys = np.linspace(-20.0, 20.0, 10).reshape(2, 5)
    pose = np.zeros(2), np.zeros(2), np.array([0.0, 0.3])
    compiled, plain = _both(monkeypatch, lambda: in_window(xs, ys, *pose, 32.0))
    assert compiled.shape == plain.shape == (2, 5)
    assert compiled.tolist() == plain.tolist()
