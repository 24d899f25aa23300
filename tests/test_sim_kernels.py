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
from trialstats.sim.prior import horizons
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


def _open_road() -> RoadTable:
    from trialstats.protocol import RouteSpec

    spec = RouteSpec(width_m=7.0, start=(0.0, 0.0), segments=({"straight": 100.0},),
                     closed=False)
    return RoadTable(Route.from_spec(spec))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("road", ["closed", "open"])
def test_a_non_finite_arc_length_raises_the_same_error_both_ways(monkeypatch, bad,
                                                                   road) -> None:
    """No cell of the table fits NaN or +-inf: the kernels clamped it and gave NaN coordinates
    (or, for an infinite one on an open road, the end's), the numpy code an IndexError (or
    the end); both now raise the same error, from every look-up that meets one."""
    table = ROAD if road == "closed" else _open_road()
    rng = np.random.default_rng(8)
    x, y, s = _points(rng, (6, 5))
    s[2, 3] = bad
    cfg = SimConfig()
    pose = {"x": x[:, 0], "y": y[:, 0], "psi": np.zeros(6)}
    x_nan = x.copy()
    x_nan[2, 3] = np.nan  # a NaN position: the Newton step makes its arc length NaN
    calls = [lambda: table.frame(s), lambda: table.curvature(s),
             lambda: table.project(x, y, s), lambda: table.project(x_nan, y, np.ones_like(s))]
    if road == "closed":  # the road bound (runner), a fused kernel's look-ups
        calls.append(lambda: _bound_visible(ROAD, x, y, s, pose, cfg, None))
    for call in calls:
        for enabled in (True, False):
            monkeypatch.setattr(kernels, "ENABLED", enabled)
            with np.errstate(invalid="ignore"), pytest.raises(FloatingPointError) as err:
                call()
            assert str(err.value) == kernels.NONFINITE_ARC
    monkeypatch.setattr(kernels, "ENABLED", True)
    # beside it, finite values give what they gave (the last cell of an open road's table)
    _equal(*_both(monkeypatch, lambda: table.frame(np.array([table.length, 1e6, -1e6]))))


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
    for t in (taus, horizons(taus, rng.uniform(0.0, 1.0, n), 0.5), None):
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


# -- numpy's inner loops and the fused vehicle tick --------------------------------------------
needs_loops = pytest.mark.skipif(not kernels.FUSED, reason="numpy's inner loops not found")


@needs_loops
@pytest.mark.parametrize("n", [1, 7, 8, 9, 31, 1001])
def test_numpys_inner_loops_give_the_ufuncs_bits(n) -> None:
    # what the fused loop calls for tan, arctan, arctan2 and arcsin: numpy's own loops, so the
    # same bits as the numpy calls they replace, at every length (SIMD lanes and remainder)
    rng = np.random.default_rng(n)
    x, y = rng.normal(0.0, 2.0, n), rng.normal(0.0, 2.0, n)
    unit = np.clip(x / 3.0, -1.0, 1.0)
    for k, ufunc, args in ((kernels.TAN, np.tan, (x,)), (kernels.ARCTAN, np.arctan, (x,)),
                           (kernels.ARCTAN2, np.arctan2, (x, y)),
                           (kernels.ARCSIN, np.arcsin, (unit,))):
        out = np.empty(n)
        if len(args) == 1:
            kernels.np_unary(kernels.LOOPS[k], args[0], out)
        else:
            kernels.np_binary(kernels.LOOPS[k], *args, out)
        np.testing.assert_array_equal(out.view(np.int64), ufunc(*args).view(np.int64))
    grid, other = rng.normal(0.0, 2.0, (5, 6)), rng.normal(0.0, 2.0, (5, 6))
    out = np.empty((5, 6))  # a 2-D array as one run of values (the path load's arctan2)
    kernels.np_binary(kernels.LOOPS[kernels.ARCTAN2], grid, other, out)
    np.testing.assert_array_equal(out, np.arctan2(grid, other))


@needs_loops
def test_the_inner_loops_are_not_simply_the_c_library() -> None:
    # the point of calling numpy's loops: where numpy has its own SIMD code, its bits differ
    # from the C library's (math.*) for some values, and the loops give numpy's
    import math

    x = np.random.default_rng(1).normal(0.0, 2.0, 20000)
    ours, libm = np.empty(x.size), np.array([math.atan2(v, 1.0 + v * v) for v in x])
    kernels.np_binary(kernels.LOOPS[kernels.ARCTAN2], x, 1.0 + x * x, ours)
    np.testing.assert_array_equal(ours, np.arctan2(x, 1.0 + x * x))
    if np.array_equal(np.arctan2(x, 1.0 + x * x), libm):
        pytest.skip("this numpy's arctan2 is the C library's here: nothing to tell apart")
    assert not np.array_equal(ours, libm)


def _stepped(trials, cfg, fused_on: bool, one_at_a_time: bool, monkeypatch) -> list:
    """A batch run for its whole time limit, by ticks (``advance``) or by single steps, with
    or without the fused tick: the vehicles' state and the logs."""
    from trialstats.sim import runner

    monkeypatch.setattr(kernels, "FUSED", fused_on)
    batch = runner._Batch(PROTO, trials, cfg, Route.from_protocol(PROTO), None)
    step = 0
    while 0 <= step <= batch.n_steps:
        if one_at_a_time:
            step = step + 1 if batch.step(step, None) else -1
        else:
            step = batch.advance(step, None)
    monkeypatch.setattr(kernels, "FUSED", True)
    return [*(getattr(batch.car, name) for name in VehicleBatch.STATE), batch._log_store,
            batch.n_log, batch.tracker.j, batch.tracker.ff, batch.up.good, batch.down.good]


@needs_loops
@pytest.mark.parametrize("extra", [{}, {"jitter_ms": 25.0, "loss": 0.1,
                                       "rollover_roll_deg": 3.0}])
def test_the_fused_tick_is_the_split_kernels_bits(monkeypatch, extra) -> None:
    # the fused call against the kernels it fuses (called one by one with numpy's calls
    # between them), by ticks and by single steps (_Batch.step: a tick cut short); with
    # jitter and loss the downlink's reordering and losses, and trials that roll over (and
    # stop logging) in the middle of a tick
    import dataclasses

    cfg = dataclasses.replace(SimConfig.from_protocol(PROTO), time_limit_s=20.0, **extra)
    trials = schedule(PROTO, 1, 1, seed=5)
    split = _stepped(trials, cfg, False, False, monkeypatch)
    _equal(_stepped(trials, cfg, True, False, monkeypatch), split)
    _equal(_stepped(trials, cfg, True, True, monkeypatch), split)
    assert split[VehicleBatch.STATE.index("rolled")].any() == bool(extra)


@needs_loops
def test_gaze_targets_are_the_numpy_bits(monkeypatch) -> None:
    # poses along the whole loop (straights and curves, both directions of turn), some off
    # the road and turned away (no tangent point in front), slow and fast
    from trialstats.sim.gaze import gaze_targets

    rng = np.random.default_rng(12)
    n = 400
    s = rng.uniform(-20.0, ROAD.length + 20.0, n)
    x, y = ROAD.point(s)
    _, _, c, sn, _ = ROAD.frame(s)
    psi = np.arctan2(sn, c) + rng.normal(0.0, 0.3, n) + np.pi * (rng.random(n) < 0.05)
    v, ahead = rng.uniform(0.0, 20.0, n), rng.uniform(0.8, 2.5, n)
    args = (ROAD, x + rng.normal(0, 1.5, n), y + rng.normal(0, 1.5, n), psi, v, s, ahead,
            SimConfig())
    fast, slow = _both(monkeypatch, lambda: gaze_targets(*args))
    _equal([*fast[0], fast[1]], [*slow[0], slow[1]])
    assert 0 < fast[1].sum() < n  # tangent points and look-ahead points both


def _eyes(cfg: SimConfig, n: int, ticks: int, cut: int) -> list[np.ndarray]:
    """A batch of eyes over many ticks: random targets, curves, noise (lost samples, blinks,
    glances, distractions the operators sometimes allow), the batch cut to half its rows."""
    from trialstats.sim.gaze import GazeBatch

    rng = np.random.default_rng(13)
    draws = np.stack([rng.random((n, ticks)) * 0.2, rng.standard_normal((n, ticks))], axis=-1)
    eyes = GazeBatch(cfg, n, rng.uniform(0.005, 0.03, n), draws)
    out = []
    for k in range(ticks):
        rows = len(eyes.intent)
        target = (rng.uniform(0.2, 0.8, rows), rng.uniform(0.45, 0.9, rows))
        normals = rng.standard_normal((rows, 4, 18))[:, 1]  # a strided view, as the runner's
        uniforms = rng.random((rows, 3, 14))[:, 2]
        gx, gy = eyes.tick(target, rng.random(rows) < 0.3, normals, uniforms,
                           lambda r, secs: rng.random(len(r)) < 0.5 + 0.0 * secs)
        out += [gx, gy, eyes.aoi.copy(), eyes.intent.copy(), eyes.candidate.copy(),
                eyes.on_road.copy(), eyes.distracted.copy(), eyes.glance_left.copy(),
                eyes.lapse_left.copy(), eyes.hist_x.copy()]
        if k == cut:
            eyes.take(np.arange(0, rows, 2))
    return out


@needs_loops
def test_the_gaze_tick_and_the_aoi_fit_are_the_numpy_bits(monkeypatch) -> None:
    cfg = SimConfig()
    fast, slow = _both(monkeypatch, lambda: _eyes(cfg, 40, 120, 60))
    _equal(fast, slow)
    intents = np.concatenate(fast[3::10])
    assert {-1, 0, 1} <= set(intents.tolist())  # every class was told
    assert np.concatenate(fast[6::10]).any()  # and some distractions were allowed


@pytest.mark.parametrize("n", [1, 5, 7, 8, 9, 16, 27, 100, 129, 300])
def test_the_row_sum_is_numpys_pairwise_sum(n) -> None:
    rng = np.random.default_rng(n)
    a = rng.normal(0.0, 1.0, (50, n)) * 10.0 ** rng.integers(-4, 5, (50, n))
    got = np.array([kernels._row_sum(row) for row in a])
    np.testing.assert_array_equal(got, a.sum(axis=1))


@needs_loops
def test_a_loop_that_does_not_give_the_ufuncs_bits_is_refused(monkeypatch) -> None:
    # the check at import: a wrong address (here arctan's loop offered as tan's) fails it, and
    # then no loop is used (kernels.FUSED would be False: the numpy calls between kernels)
    real = kernels._float64_loop
    monkeypatch.setattr(kernels, "_float64_loop",
                        lambda ufunc: real(np.arctan) if ufunc is np.tan else real(ufunc))
    assert kernels.ufunc_loops() is None
    monkeypatch.setattr(kernels, "_float64_loop", lambda ufunc: None)
    assert kernels.ufunc_loops() is None
    monkeypatch.setattr(kernels, "_float64_loop", real)
    assert kernels.ufunc_loops() is not None


def test_no_writable_cache_folder_is_said_once(monkeypatch) -> None:
    # numba raises RuntimeError when it finds no folder to cache in: the kernel is compiled
    # in memory (and still works), and one warning says why every run compiles again
    real = kernels.numba.njit

    def njit(*args, **kw):
        if kw.get("cache"):
            raise RuntimeError("cannot cache function: no locator available")
        return real(*args, **kw)

    monkeypatch.setattr(kernels.numba, "njit", njit)
    monkeypatch.setattr(kernels, "_UNCACHED", [])

    def twice(a):
        return 2.0 * a

    def thrice(a):
        return 3.0 * a

    with pytest.warns(RuntimeWarning, match="NUMBA_CACHE_DIR") as record:
        f, g = kernels._jit(twice), kernels._jit(thrice)
    assert len(record) == 1
    assert f(1.5) == 3.0 and g(1.5) == 4.5
    assert kernels._UNCACHED == ["twice", "thrice"]


@pytest.mark.parametrize("k", [4, 6])
def test_the_state_message_is_the_numpy_bits(monkeypatch, k) -> None:
    from trialstats.sim.guidance import state_message

    rng = np.random.default_rng(11)
    n = 300
    states = np.stack([rng.normal(0, 200, (n, k)), rng.normal(0, 200, (n, k)),
                       rng.uniform(-np.pi, np.pi, (n, k)), rng.uniform(0, 30, (n, k))], axis=-1)
    # headings across the +-pi seam, standing still, a signed zero, a repeated state
    states[:50, :, 2] = np.pi - 0.01 + 0.02 * (np.arange(k) % 2)
    states[50:60, :, 2] = -0.0
    states[60:70] = states[60:70, :1]
    age = rng.uniform(0.0, 0.1, n)
    age[:5] = 0.1
    fast, slow = _both(monkeypatch, lambda: state_message(states, age, 0.1))
    _equal(fast, slow)


@pytest.mark.parametrize("m", [1, 2, 31])
def test_the_integrated_path_is_the_numpy_bits(monkeypatch, m) -> None:
    from trialstats.sim.guidance import integrate_path

    rng = np.random.default_rng(12)
    n = 200
    x0, y0 = rng.normal(0, 300, n), rng.normal(0, 300, n)
    psi0 = rng.uniform(-4.0, 4.0, n)
    psi0[:3] = -0.0
    v = rng.uniform(2.0, 25.0, (n, m))
    kappa = rng.normal(0, 0.05, (n, m))
    kappa[:10] = 0.0
    fast, slow = _both(monkeypatch, lambda: integrate_path(x0, y0, psi0, v, kappa, 0.1))
    _equal(fast, slow)
    # a speed per row (n,), and float32 input: the numpy code both ways
    _equal(*_both(monkeypatch, lambda: integrate_path(x0, y0, psi0, v[:, 0], kappa, 0.1)))
    _equal(*_both(monkeypatch, lambda: integrate_path(x0, y0, psi0, v.astype(np.float32),
                                                      kappa, 0.1)))


def test_the_allowed_speed_is_the_numpy_bits(monkeypatch) -> None:
    from trialstats.sim.operator import OperatorBatch

    cfg = SimConfig.from_protocol(PROTO)
    rng = np.random.default_rng(13)
    n = 250
    op = OperatorBatch(cfg, ROAD, {"gain": np.ones(n)})
    s = rng.uniform(-50.0, ROAD.length + 50.0, n)  # across the loop's seam both ways
    lat = rng.uniform(1.0, 5.0, n)
    lat[:3] = [0.0, np.nan, np.inf]  # a standstill limit, NaN and inf propagate as in numpy
    fast, slow = _both(monkeypatch, lambda: (op.allowed_speed(s, lat),))
    _equal(fast, slow)
    assert np.isnan(fast[0][1]) and np.isfinite(fast[0][3:]).all()


@pytest.mark.parametrize("k", [1, 2, 4, 9, 17])
@pytest.mark.parametrize("hold", [0.0, 0.4])
def test_ptgc_s_curvature_is_the_numpy_bits(monkeypatch, k, hold) -> None:
    import dataclasses

    from trialstats.sim.guidance import ptgc_curvature

    cfg = dataclasses.replace(SimConfig.from_protocol(PROTO), trend_hold_s=hold)
    rng = np.random.default_rng(14)
    hist = rng.normal(0.0, 60.0, (150, k))
    hist[:5] = 400.0  # beyond the road wheels' limit: clipped
    hist[5:8] = -0.0
    taus = np.arange(31) * cfg.pred_dt_s
    _equal(*_both(monkeypatch, lambda: (ptgc_curvature(hist, cfg, taus),)))


def _curvatures(rng, shape):
    """Curvatures about the straight/curve threshold, NaN beyond the LiDAR window."""
    from trialstats.sim.prior import STRAIGHT_KAPPA

    k = rng.choice([-1.0, 1.0], shape) * rng.uniform(0.0, 4.0 * STRAIGHT_KAPPA, shape)
    k[rng.random(shape) < 0.2] = np.nan
    k[0, :3] = [STRAIGHT_KAPPA, -STRAIGHT_KAPPA, -0.0]
    return k


def test_the_context_and_the_intention_s_paths_are_the_numpy_bits(monkeypatch) -> None:
    from trialstats.sim.gaze import LEFT, RIGHT, STRAIGHT
    from trialstats.sim.guidance import (
        eptgc_curvature,
        road_turns_as_intended,
        shape_by_context,
    )

    cfg = SimConfig.from_protocol(PROTO)
    rng = np.random.default_rng(15)
    n, m = 160, 31
    taus = np.arange(m) * cfg.pred_dt_s
    k_cmd, k_road = _curvatures(rng, (n, m)), _curvatures(rng, (n, m))
    k_cmd[1, :4] = np.nan
    k_road[2, :2] = [np.inf, -np.inf]  # (nan_to_num's largest floats)
    k_road[100:] *= 0.2  # rows about straight, some not turning
    intent = rng.choice([STRAIGHT, LEFT, RIGHT], n)
    aoi = rng.uniform(0.2, 0.8, (n, 4))
    on_road = rng.random(n) > 0.2
    _equal(*_both(monkeypatch, lambda: (shape_by_context(k_cmd, k_road, taus, cfg),)))
    per_path = horizons(taus, rng.uniform(0.0, 1.0, n), 1.0)  # predictor_delay_share
    _equal(*_both(monkeypatch, lambda: (shape_by_context(k_cmd, k_road, per_path, cfg),)))
    fast, slow = _both(monkeypatch, lambda: (road_turns_as_intended(intent, k_road),))
    _equal(fast, slow)
    assert 0 < fast[0].sum() < n  # both answers occur
    for extra in ({}, {"on_road": on_road, "k_road": k_road},
                  {"on_road": on_road, "k_road": k_road, "fits": fast[0]},
                  {"k_road": k_road}):
        _equal(*_both(monkeypatch, lambda extra=extra: (eptgc_curvature(aoi, intent, k_cmd, cfg,
                                                                        **extra),)))


def test_eptgc_s_lane_mode_is_the_numpy_bits(monkeypatch) -> None:
    from trialstats.sim.guidance import follow_lane

    cfg = SimConfig.from_protocol(PROTO)
    rng = np.random.default_rng(16)
    xs, ys, s = _points(rng, (90, 31))
    visible = rng.random((90, 31)) > 0.3
    taus = np.arange(31) * cfg.pred_dt_s
    _equal(*_both(monkeypatch, lambda: follow_lane(ROAD, xs, ys, s, visible, taus, cfg)))
    per_path = horizons(taus, rng.uniform(0.0, 1.0, 90), 1.0)  # predictor_delay_share
    _equal(*_both(monkeypatch, lambda: follow_lane(ROAD, xs, ys, s, visible, per_path, cfg)))
    # a diverged arc length where the window shows nothing raises the same error both ways
    s[3, 30], visible[3, 30] = np.nan, False
    for enabled in (True, False):
        monkeypatch.setattr(kernels, "ENABLED", enabled)
        with pytest.raises(FloatingPointError, match="non-finite arc length"):
            follow_lane(ROAD, xs, ys, s, visible, taus, cfg)


@pytest.mark.parametrize(("drift_s", "share"), [(1.15, 0.0), (0.0, 0.0), (1.15, 0.7)])
def test_the_operator_s_tick_is_the_numpy_bits(monkeypatch, drift_s, share) -> None:
    """Five ticks of OperatorBatch.tick, compiled and numpy, from the same start: the commands
    and every state array the same bits (the first tick has no angles yet, some operators look
    away, the station draws a path for some)."""
    import dataclasses

    from trialstats.sim.operator import OperatorBatch, draw_participant, trial_parameters

    if not kernels.FUSED:
        pytest.skip("numpy's inner loops are not callable here: the tick stays numpy's")
    cfg = dataclasses.replace(SimConfig.from_protocol(PROTO), prior_drift_s=drift_s,
                              predictor_delay_share=share)
    rng = np.random.default_rng(17)
    n = 120
    person = draw_participant(np.random.default_rng(1), cfg)
    params = [trial_parameters(np.random.default_rng(i), cfg, person, 0.2 * (i % 6), 0.5)
              for i in range(n)]
    p = {k: np.array([q[k] for q in params]) for k in params[0]}
    s0 = rng.uniform(0.0, ROAD.length, n)
    x0, y0 = ROAD.point(s0)
    x0, y0 = x0 + rng.normal(0, 1.0, n), y0 + rng.normal(0, 1.0, n)
    psi0 = rng.uniform(-np.pi, np.pi, n)
    views = [{"x": x0 + 1.5 * k, "y": y0, "psi": psi0 + 0.01 * k,
              "v": rng.uniform(0.0, 20.0, n), "yaw_rate": rng.normal(0, 0.2, n)}
             for k in range(5)]
    noises = [rng.standard_normal((n, 3)) for _ in range(5)]
    holds = [None] + [rng.random(n) < 0.2 for _ in range(4)]
    displays = [None, None] + [{"shown": rng.random(n) < 0.6, "departs": rng.random(n) < 0.2}
                               for _ in range(3)]

    def run():
        op = OperatorBatch(cfg, ROAD, p)
        op.s_seen = s0.copy()
        out = []
        for seen, noise, hold, display in zip(views, noises, holds, displays, strict=True):
            out += list(op.tick(seen, noise, hold=hold, display=display))
            out += [getattr(op, name) for name in OperatorBatch.STATE] + list(op.pedals)
        return out

    fast, slow = _both(monkeypatch, run)
    _equal(fast, slow)
    assert np.isfinite(fast[-1]).all() and (fast[0] != 0).any()
