"""Compiled (numba) drop-ins for the simulator's innermost loops, bit-identical to the numpy code.

The batch loop (:mod:`trialstats.sim.runner`) advances a few hundred trials at 100 Hz; at that
size a numpy call costs a few microseconds whatever it computes, and a step made of some fifty
of them is mostly call overhead. These kernels fuse the hottest ones -- the projection onto
the road table (:class:`~trialstats.sim.road.RoadTable`), the vehicle model
(:class:`~trialstats.sim.vehicle.VehicleBatch`), the Stanley tracker's step
(:class:`~trialstats.sim.guidance.StanleyTracker`), the FIFO queues
(:class:`~trialstats.sim.network.FifoLink`), the gaze (:mod:`trialstats.sim.gaze`), the
predictor's state message, curvatures and path integration (:mod:`trialstats.sim.guidance`:
``state_message``, ``ptgc_curvature``, ``shape_by_context``, ``road_turns_as_intended``,
``eptgc_curvature``, ``follow_lane``, ``integrate_path``), the operator's tick
(:meth:`~trialstats.sim.operator.OperatorBatch.tick`, with numpy's own ``arctan2``; its speed
limit ``allowed_speed`` also alone) -- into one loop each over the trials, and the vehicle's
ten steps between two operator ticks into one call (:func:`vehicle_tick`, used by
:mod:`trialstats.sim.fused`).

Each kernel does the same IEEE arithmetic in the same order as the numpy code it replaces, so
the seeded outputs are the same bytes with or without numba (``tests/test_sim_kernels.py``
compares every kernel with its numpy twin, and whole simulated studies file by file). Two
rules keep it so:

* no transcendental function whose numpy result can differ in the last bit from the C
  library's: numpy has its own SIMD code for ``tan``, ``arctan``, ``arcsin``, ``arctan2``,
  ``exp`` and ``log`` on CPUs with AVX-512, so those are either numpy calls between two
  kernels, or, in the larger kernels (:func:`vehicle_tick`, the gaze's), calls of numpy's own
  inner loop of the ufunc through its address (:func:`ufunc_loops`, :data:`FUSED`); ``sin``,
  ``cos``, ``sqrt``, ``hypot`` and ``%`` agree and are used inside;
* sums as numpy sums: its pairwise summation (:func:`_row_sum`);
* no fused multiply-add or reordering: numba compiles without fast-math, and the error
  model is numpy's (a division by zero gives inf or nan, as in numpy).

numba is optional (``pip install 'trialstats[fast]'``). Without it, or with the environment
variable ``TRIALSTATS_NUMBA`` set to ``0``, ``false``, ``no`` or ``off``, :data:`ENABLED` is
False and the callers run their numpy code: the same files, slower. A numba that is installed
but fails to load (e.g. llvmlite's library) gives a warning and the same fallback. The compiled
code is cached on disk (``cache=True``: beside this file, or numba's per-user cache folder where
the package folder is read-only), so only the first run on a machine pays the compilation
(15-25 s of CPU); with no writable cache folder at all, a warning says that every run pays it.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from trialstats import _numba

numba: Any = _numba.load("the simulator")

#: whether the compiled kernels are in use (tests switch it off to run the numpy code)
ENABLED = numba is not None

def rows(a: Any, n: int, dtype: Any = float) -> np.ndarray:
    """``a`` as a contiguous ``(n,)`` array for a kernel that reads it row by row.

    A scalar or a broadcastable array is broadcast as numpy's code would; a shape that does not
    broadcast is numpy's ValueError (a kernel, which does not check bounds, would read past it).

    >>> rows(0.5, 3).tolist(), rows([True], 2, bool).tolist()
    ([0.5, 0.5, 0.5], [True, True])
    """
    a = np.ascontiguousarray(a, dtype=dtype)
    if a.shape != (n,):
        a = np.ascontiguousarray(np.broadcast_to(a, (n,)))
    return a


DEG2RAD = math.pi / 180.0  # numpy's radians(x) is x * (pi / 180), bit for bit
RAD2DEG = 180.0 / math.pi  # and degrees(x) is x * (180 / pi)


_UNCACHED: list[str] = []  # the kernels compiled without a disk cache (warned once)


def _jit(func):
    if numba is None:  # pragma: no cover
        return func
    compiled = _numba.njit_cached(numba, func)
    if compiled is None:
        # no writable cache folder anywhere: compile in memory, at every run; say so once,
        # since it costs every run the first run's compilation
        if not _UNCACHED:
            warnings.warn("trialstats: numba finds no writable folder to cache the simulator's "
                          "compiled kernels in, so every run compiles them again (15-25 s of "
                          "CPU); set NUMBA_CACHE_DIR to a writable folder", RuntimeWarning,
                          stacklevel=2)
        _UNCACHED.append(func.__name__)
        return numba.njit(nogil=True, error_model="numpy")(func)
    return compiled


@_jit
def _clip(a, lo, hi):
    """numpy's clip for one float: NaN stays NaN, a bound only where ``a`` is beyond it (so
    ``-0.0`` clipped to ``[0, 1]`` stays ``-0.0``, as in numpy)."""
    if a != a:
        return a
    a = a if a >= lo else lo
    return a if a <= hi else hi


@_jit
def _maximum(a, b):
    """numpy's maximum for floats: NaN propagates."""
    return a if (a >= b or a != a) else b


# -- the road table -----------------------------------------------------------------------------
#: what the road table's look-ups raise (as FloatingPointError) for an arc length that is NaN
#: or infinite, compiled or numpy (RoadTable._index) alike
NONFINITE_ARC = ("the simulator looked up a non-finite arc length (NaN or infinite) on the "
                 "road: a simulated trial's state diverged")


@_jit
def _road_cell(s, step, n, closed):
    """RoadTable._index for one arc length: the cell and the fraction within it."""
    u = s / step
    # NaN or +-inf (u - u is NaN for both, 0 for any finite u: one test): no cell of the table
    # is right. numpy's look-up raises for it (RoadTable._index, the same error); clamping it
    # here instead, as before, gave NaN coordinates the numpy code never gives
    if u - u != 0.0:
        raise FloatingPointError(NONFINITE_ARC)
    if closed:
        if not 0.0 < u < n - 1:  # (inside the table the modulo is u itself, exactly)
            u = np.mod(u, n - 1)
    else:
        u = _clip(u, 0.0, n - 1 - 1e-9)
    i = int(u)
    # a guard numpy does not need (it raises on such an index): the modulo of a tiny negative
    # number rounding up to n - 1 stays inside the table
    if i < 0:
        i = 0
    elif i > n - 2:
        i = n - 2
    return i, u - i


@_jit
def road_frame(s, rx, ry, rc, rs, rk, step, n, closed, ox, oy, oc, osn, ok):
    """RoadTable.frame over a flat array ``s``, into the output arrays."""
    for p in range(s.size):
        i, f = _road_cell(s[p], step, n, closed)
        ox[p] = rx[i] + f * (rx[i + 1] - rx[i])
        oy[p] = ry[i] + f * (ry[i + 1] - ry[i])
        oc[p] = rc[i]
        osn[p] = rs[i]
        ok[p] = rk[i]


@_jit
def road_curvature(s, rk, step, n, closed, out):
    for p in range(s.size):
        i, _ = _road_cell(s[p], step, n, closed)
        out[p] = rk[i]


@_jit
def allowed_speed(s, lat_acc, d, two_decel, rk, step, n, closed, out):
    """OperatorBatch.allowed_speed: per row, the least over the preview points ``d`` of
    sqrt(lat_acc / max(|curvature|, 1e-4) + two_decel * d) (NaN propagates, as in numpy's
    min)."""
    for r in range(s.size):
        low = math.nan
        for q in range(d.size):
            i, _ = _road_cell(s[r] + d[q], step, n, closed)
            val = math.sqrt(lat_acc[r] / _maximum(abs(rk[i]), 1e-4) + two_decel * d[q])
            if q == 0 or (low == low and (val < low or val != val)):
                low = val
        out[r] = low


@_jit
def road_project(x, y, s0, iterations, rx, ry, rc, rs, rk, step, n, closed, s_out, e_out):
    """RoadTable.project over flat arrays: Newton steps on the along-track offset.

    (Points in the inner loop: their chains of dependent operations interleave.)"""
    for p in range(x.size):
        s_out[p] = s0[p]
    for _ in range(iterations):
        for p in range(x.size):
            s = s_out[p]
            i, f = _road_cell(s, step, n, closed)
            cx = rx[i] + f * (rx[i + 1] - rx[i])
            cy = ry[i] + f * (ry[i + 1] - ry[i])
            c, sn, k = rc[i], rs[i], rk[i]
            dx, dy = x[p] - cx, y[p] - cy
            along = dx * c + dy * sn
            e = dy * c - dx * sn
            s_out[p] = s + _clip(along / _maximum(1.0 - k * e, 0.2), -20.0, 20.0)
    for p in range(x.size):
        i, f = _road_cell(s_out[p], step, n, closed)
        cx = rx[i] + f * (rx[i + 1] - rx[i])
        cy = ry[i] + f * (ry[i + 1] - ry[i])
        e_out[p] = (y[p] - cy) * rc[i] - (x[p] - cx) * rs[i]


@_jit
def in_window(xs, ys, x, y, psi, half, out):
    """guidance.in_window: path points (n, M) inside the square window about poses (n,)."""
    for r in range(xs.shape[0]):
        c, s_ = math.cos(psi[r]), math.sin(psi[r])
        for q in range(xs.shape[1]):
            dx, dy = xs[r, q] - x[r], ys[r, q] - y[r]
            out[r, q] = abs(dx * c + dy * s_) <= half and abs(-dx * s_ + dy * c) <= half


@_jit
def state_message(states, age, tick_s, x, y, psi, v, yaw_rate):
    """guidance.state_message: the newest state message (x, y, psi, v) of each row of
    ``states`` (n, k >= 4, 4) and its yaw rate, from the messages' unwrapped headings (numpy's
    ``%`` and its sequential ``cumsum``, in the same operations)."""
    k = states.shape[1]
    two_pi = 2.0 * np.pi
    lin = np.empty(k)
    for r in range(states.shape[0]):
        h0 = states[r, 0, 2]
        lin[0] = h0
        acc = 0.0
        for j in range(1, k):
            d = np.mod(states[r, j, 2] - states[r, j - 1, 2] + np.pi, two_pi) - np.pi
            acc = d if j == 1 else acc + d
            lin[j] = h0 + acc
        w = 1.0 - age[r] / tick_s
        x[r] = states[r, k - 2, 0] + w * (states[r, k - 1, 0] - states[r, k - 2, 0])
        y[r] = states[r, k - 2, 1] + w * (states[r, k - 1, 1] - states[r, k - 2, 1])
        v[r] = states[r, k - 2, 3] + w * (states[r, k - 1, 3] - states[r, k - 2, 3])
        m1 = lin[k - 2] + w * (lin[k - 1] - lin[k - 2])
        m2 = lin[k - 3] + w * (lin[k - 2] - lin[k - 3])
        m3 = lin[k - 4] + w * (lin[k - 3] - lin[k - 4])
        psi[r] = m1
        yaw_rate[r] = (3.0 * m1 - 4.0 * m2 + m3) / (2.0 * tick_s)


@_jit
def integrate_path(x0, y0, psi0, v, kappa, dtau, xs, ys):
    """guidance.integrate_path with a speed per point (n, M): the midpoint headings' cosines
    and sines summed along each row as numpy's ``cumsum`` sums them (from the first term)."""
    m = kappa.shape[1]
    for r in range(kappa.shape[0]):
        xs[r, 0] = x0[r] + 0.0  # (numpy adds the leading zero of its concatenated sums)
        ys[r, 0] = y0[r] + 0.0
        c_psi, c_x, c_y = 0.0, 0.0, 0.0
        for j in range(m - 1):
            ds = v[r, j] * dtau
            d_psi = kappa[r, j] * ds
            mid = (psi0[r] + (0.0 if j == 0 else c_psi)) + 0.5 * d_psi
            c_psi = d_psi if j == 0 else c_psi + d_psi
            tx, ty = ds * math.cos(mid), ds * math.sin(mid)
            c_x = tx if j == 0 else c_x + tx
            c_y = ty if j == 0 else c_y + ty
            xs[r, j + 1] = x0[r] + c_x
            ys[r, j + 1] = y0[r] + c_y


@_jit
def _nan_to_num(a):
    """numpy's nan_to_num for one float: NaN 0, +-inf the largest finite float of its sign."""
    if a != a:
        return 0.0
    if a == math.inf:
        return 1.7976931348623157e308
    if a == -math.inf:
        return -1.7976931348623157e308
    return a


@_jit
def ptgc_curvature(hist, ratio, limit, wheelbase, tt, tt2, ahead, trend, k_max, out):
    """guidance.ptgc_curvature: per row of the commands ``hist`` (n, k, deg), their curvature
    (steer_to_curvature), its mean (numpy's sum / k) and, with ``trend``, its least-squares
    rate (sum of curvature x ``tt`` / ``tt2``) extrapolated to ``ahead`` (M,); clipped to
    ``k_max``. ``out`` (n, M)."""
    k = hist.shape[1]
    kh, prod = np.empty(k), np.empty(k)
    for r in range(hist.shape[0]):
        for i in range(k):
            kh[i] = math.sin(_clip(hist[r, i] / ratio, -limit, limit) * DEG2RAD) / wheelbase
        mean = _row_sum(kh) / k
        if trend:
            for i in range(k):
                prod[i] = kh[i] * tt[i]
            rate = _row_sum(prod) / tt2
            for q in range(out.shape[1]):
                out[r, q] = _clip(mean + rate * ahead[q], -k_max, k_max)
        else:
            for q in range(out.shape[1]):
                out[r, q] = _clip(mean, -k_max, k_max)


@_jit
def shape_by_context(kc, kr, w_curve, w_straight, straight_kappa, out):
    """guidance.shape_by_context: the commands' curvature ``kc`` pulled towards the road's
    ``kr`` (NaN: not visible) by ``w_curve`` in a curve they turn into, towards straight by
    ``w_straight`` on a straight (both per path and point, (n, M))."""
    for r in range(kc.shape[0]):
        for q in range(kc.shape[1]):
            c, k = kc[r, q], kr[r, q]
            if abs(k) >= straight_kappa and c * k > 0 and abs(c) >= straight_kappa:
                out[r, q] = c + w_curve[r, q] * (_nan_to_num(k) - c)
            elif abs(k) < straight_kappa:
                out[r, q] = (1.0 - w_straight[r, q]) * c
            else:
                out[r, q] = c


@_jit
def road_turns_as_intended(intent, kr, left, straight_kappa, out):
    """guidance.road_turns_as_intended: whether a row's visible road curvature (NaN: 0) has a
    point beyond ``straight_kappa`` the way its intention says (``left``: positive)."""
    for r in range(kr.shape[0]):
        sign = 1.0 if intent[r] == left else -1.0
        hit = False
        for q in range(kr.shape[1]):
            if _nan_to_num(kr[r, q]) * sign > straight_kappa:
                hit = True
                break
        out[r] = hit


@_jit
def eptgc_gaze_arc(aoi, intent, left, tx, ty, cam_h, tp, tighten, out):
    """guidance.eptgc_curvature's gaze arc per row: the AOI centre on the ground
    (gaze.screen_to_ground), the aim point beside it, the tighter of the pure-pursuit and the
    concentric arc by ``tighten`` (the same operations, in the same order)."""
    for r in range(aoi.shape[0]):
        below = _maximum((aoi[r, 1] - 0.5) * ty, cam_h / 60.0)
        gx = cam_h / below
        gy = gx * (0.5 - aoi[r, 0]) * tx
        d = math.sqrt(gx * gx + gy * gy)
        side = -1.0 if intent[r] == left else 1.0
        ax = _maximum(gx - side * tp * gy / d, 1.0)
        ay = gy + side * tp * gx / d
        k_beside = 2.0 * ay / (ax * ax + ay * ay)
        k_conc = -side * abs(gy) / (d * d)
        k_tight = k_conc if abs(k_conc) > abs(k_beside) else k_beside
        out[r] = (1.0 - tighten) * k_beside + tighten * k_tight


@_jit
def eptgc_blend(k_gaze, fits, turning, kc, kr, w, out):
    """guidance.eptgc_curvature's paths (n, M): in a turn, the road's curvature where the road
    turns as intended (the commands' beyond the visible road), else the gaze arc's, blended
    with the commands' by ``w``; the commands' elsewhere."""
    for r in range(kc.shape[0]):
        for q in range(kc.shape[1]):
            c = kc[r, q]
            if turning[r]:
                if fits[r]:
                    k = kr[r, q]
                    ki = c if k != k else k
                else:
                    ki = k_gaze[r]
                out[r, q] = (1.0 - w) * ki + w * c
            else:
                out[r, q] = c


@_jit
def follow_lane(xs, ys, s, visible, e0, kept, w, rx, ry, rc, rs, step, n, closed, ox, oy):
    """guidance.follow_lane after the start's projection (``e0``): within the window, the
    centreline at ``s`` moved along its normal by ``e0 * kept``, blended with the commands'
    path by ``w``; beyond it the commands' path."""
    for r in range(xs.shape[0]):
        for q in range(xs.shape[1]):
            # (looked up where not visible too: a non-finite arc length raises as in numpy)
            i, f = _road_cell(s[r, q], step, n, closed)
            if not visible[r, q]:
                ox[r, q], oy[r, q] = xs[r, q], ys[r, q]
                continue
            cx = rx[i] + f * (rx[i + 1] - rx[i])
            cy = ry[i] + f * (ry[i + 1] - ry[i])
            e_lane = e0[r] * kept[r, q]
            ox[r, q] = (1.0 - w) * (cx - rs[i] * e_lane) + w * xs[r, q]
            oy[r, q] = (1.0 - w) * (cy + rc[i] * e_lane) + w * ys[r, q]


@_jit
def bound_visible(xs, ys, s, e, kept, kept_drift, x, y, psi, half, lim, rx, ry, rc, rs, rk,
                  straight, step, n, closed, ox, oy, ooff):
    """runner._bound_visible after the projection (s, e of every point): the lane prior
    (``kept``, ``kept_drift``: the shares of the start's offset and of the drift kept per
    path and point (n, M), trialstats.sim.prior; empty: none) on the points up to the first
    one out of the window about the pose or off a straight (``|curvature| < straight``),
    every later point moved by the shift of the last of them; then the points inside the
    window moved into ``|e| <= lim`` along the road normal."""
    lane = kept.size > 0
    for r in range(xs.shape[0]):
        c_p, s_p = math.cos(psi[r]), math.sin(psi[r])
        shift_x, shift_y = 0.0, 0.0
        held = False
        for q in range(xs.shape[1]):
            dx, dy = xs[r, q] - x[r], ys[r, q] - y[r]
            visible = abs(dx * c_p + dy * s_p) <= half and abs(-dx * s_p + dy * c_p) <= half
            if not visible:
                held = True
                ox[r, q] = xs[r, q] + shift_x if lane else xs[r, q]
                oy[r, q] = ys[r, q] + shift_y if lane else ys[r, q]
                ooff[r, q] = 0.0
                continue
            i, f = _road_cell(s[r, q], step, n, closed)
            cx = rx[i] + f * (rx[i + 1] - rx[i])
            cy = ry[i] + f * (ry[i + 1] - ry[i])
            c, sn = rc[i], rs[i]
            eq = e[r, q]
            held = held or abs(rk[i]) >= straight
            if lane and not held:
                eq = kept[r, q] * e[r, 0] + kept_drift[r, q] * (eq - e[r, 0])
                shift_x = (cx - sn * eq) - xs[r, q]
                shift_y = (cy + c * eq) - ys[r, q]
                px, py = cx - sn * eq, cy + c * eq
            elif lane:
                # from a curve on: the last straight point's shift (the prior starts no turn)
                px, py = xs[r, q] + shift_x, ys[r, q] + shift_y
                eq = e[r, q] + (-sn * shift_x + c * shift_y)
            else:
                px, py = xs[r, q], ys[r, q]
            out = abs(eq) > lim
            if out:
                e_b = _clip(eq, -lim, lim)
                ox[r, q] = cx - sn * e_b
                oy[r, q] = cy + c * e_b
            else:
                ox[r, q] = px
                oy[r, q] = py
            ooff[r, q] = abs(eq)


# -- the vehicle --------------------------------------------------------------------------------
@_jit
def vehicle_actuate(sw_cmd, sw, sw_limit, lag, rate, ratio, sw_new, delta):
    """VehicleBatch.step, part 1: the actuator (lag, rate limit) and the road-wheel angle."""
    for r in range(sw.size):
        target = _clip(sw_cmd[r], -sw_limit, sw_limit)
        dsw = _clip((target - sw[r]) * lag, -rate, rate)
        s = sw[r] + dsw
        sw_new[r] = s
        delta[r] = (s / ratio) * DEG2RAD


@_jit
def vehicle_integrate(x, y, psi, v, sw, ay, roll, roll_rate, yaw_rate, rolled, sw_new, tan_d,
                      beta, throttle, brake, active, accel_max, brake_max, drag, rolling, dt,
                      wheelbase, understeer, yaw_lag, lagged, friction, w, z, roll_gain,
                      rollover):
    """VehicleBatch.step, part 2 (after numpy's tan and arctan): the state, in place."""
    ww = w * w
    zw2 = 2.0 * z * w
    for r in range(x.size):
        vr = v[r]
        acc = (accel_max * throttle[r] - brake_max * brake[r] - drag * vr * vr
               - rolling * (1.0 if vr > 0 else 0.0))
        v_new = _maximum(vr + acc * dt, 0.0)
        b = beta[r]
        yr = vr * math.cos(b) * tan_d[r] / (wheelbase + understeer * vr * vr)
        if lagged:
            yr = yaw_rate[r] + (yr - yaw_rate[r]) * yaw_lag
        cap = friction / _maximum(vr, 0.1)
        yr = _clip(yr, -cap, cap)
        a_y = vr * yr
        x[r] = x[r] + vr * math.cos(psi[r] + b) * dt
        y[r] = y[r] + vr * math.sin(psi[r] + b) * dt
        psi[r] = psi[r] + yr * dt
        acc_roll = ww * (roll_gain * a_y - roll[r]) - zw2 * roll_rate[r]
        rr = roll_rate[r] + acc_roll * dt
        roll_rate[r] = rr
        ro = roll[r] + rr * dt
        roll[r] = ro
        sw[r] = sw_new[r]
        v[r] = v_new
        yaw_rate[r] = yr
        ay[r] = a_y
        rolled[r] = rolled[r] or (active[r] and abs(ro) > rollover)


# -- the Stanley tracker ------------------------------------------------------------------------
@_jit
def stanley_errors(px, py, wheels, v, j, ax, ay, ux, uy, length, heading, kappa, ff,
                   k_gain, soft, last, num, den, partial):
    """StanleyTracker.steer, part 1: the errors on the current segment (the arguments of
    numpy's arctan2 into ``num``, ``den``; feed-forward plus heading error into ``partial``);
    moves ``j`` on where the front axle passed the segment's end."""
    two_pi = 2.0 * np.pi
    for r in range(px.size):
        jr = j[r]
        wx = px[r] - ax[r, jr]
        wy = py[r] - ay[r, jr]
        uxr, uyr = ux[r, jr], uy[r, jr]
        along = wx * uxr + wy * uyr
        e = wx * uyr - wy * uxr
        seg = length[r, jr]
        tangent = heading[r, jr] + kappa[r, jr] * (_clip(along, 0.0, seg) - 0.5 * seg)
        heading_err = (tangent - wheels[r] + np.pi) % two_pi - np.pi
        partial[r] = ff[r, jr] + heading_err
        num[r] = k_gain * e
        den[r] = soft + v[r]
        if along > seg:
            j[r] = min(jr + 1, last)


@_jit
def stanley_vehicle_errors(x, y, psi, sw, v, lf, ratio, j, ax, ay, ux, uy, length, heading,
                           kappa, ff, k_gain, soft, last, num, den, partial):
    """stanley_errors from the vehicles' state: the front axle (VehicleBatch.front_axle) and
    the direction it moves in (heading plus road-wheel angle)."""
    n = x.size
    px, py, wheels = np.empty(n), np.empty(n), np.empty(n)
    for r in range(n):
        px[r] = x[r] + lf * math.cos(psi[r])
        py[r] = y[r] + lf * math.sin(psi[r])
        wheels[r] = psi[r] + (sw[r] / ratio) * DEG2RAD
    stanley_errors(px, py, wheels, v, j, ax, ay, ux, uy, length, heading, kappa, ff, k_gain,
                   soft, last, num, den, partial)


@_jit
def log_rows(log, ids, active, n_log, t, x, y, steer, speed, throttle, brake, sw, roll,
             rolled):
    """_Batch._log's writes: one sample of the 20 Hz log (log: sample, trial, column) for
    every active row of the batch, in the order of runner.LOG_COLUMNS."""
    for r in range(ids.size):
        if not active[r]:
            continue
        i = ids[r]
        k = n_log[i]
        row = log[k, i]
        row[0] = t
        row[1] = x[r]
        row[2] = y[r]
        row[3] = steer[r]
        row[4] = speed[r]
        row[5] = throttle[r]
        row[6] = brake[r]
        row[7] = sw[r]
        row[8] = roll[r]
        row[9] = 1.0 if rolled[r] else 0.0
        n_log[i] = k + 1


@_jit
def path_segments(xs, ys, dx, dy, seg):
    """StanleyTracker.load, part 1: the segments of paths (rows, M): their components and
    lengths (at least 1e-6)."""
    for r in range(xs.shape[0]):
        for q in range(xs.shape[1] - 1):
            a = xs[r, q + 1] - xs[r, q]
            b = ys[r, q + 1] - ys[r, q]
            dx[r, q] = a
            dy[r, q] = b
            seg[r, q] = _maximum(np.hypot(a, b), 1e-6)


@_jit
def path_load(rows, xs, ys, dx, dy, seg, angle, first, k_max, wheelbase, ax, ay, ux, uy,
              length, heading, kappa, j, lk):
    """StanleyTracker.load, part 2 (after numpy's arctan2 of the segments): the headings
    unwrapped as numpy.unwrap does, the curvature and its 3-tap mean, into the tracker's rows;
    ``lk``: the clipped L * kappa, for numpy's arcsin."""
    m1 = seg.shape[1]
    two_pi = 2.0 * np.pi
    h = np.empty(m1)
    k = np.empty(m1)
    for i in range(rows.size):
        # numpy.unwrap(angle, axis=1): corrections by whole turns, summed along the path
        h[0] = angle[i, 0]
        correct = 0.0
        for q in range(1, m1):
            dd = angle[i, q] - angle[i, q - 1]
            ddmod = np.mod(dd + np.pi, two_pi) - np.pi
            if ddmod == -np.pi and dd > 0:
                ddmod = np.pi
            ph = ddmod - dd
            if abs(dd) < np.pi:
                ph = 0.0
            correct = correct + ph
            h[q] = angle[i, q] + correct
        for q in range(1, m1):
            k[q] = (h[q] - h[q - 1]) / (0.5 * (seg[i, q] + seg[i, q - 1]))
        k[0] = k[1]
        prev = k[0]
        for q in range(1, m1 - 1):  # the 3-tap mean of the unsmoothed values
            cur = k[q]
            k[q] = (prev + cur + k[q + 1]) / 3.0
            prev = cur
        r = rows[i]
        for q in range(m1):
            kq = _clip(k[q], -k_max, k_max)
            ax[r, q] = xs[i, q]
            ay[r, q] = ys[i, q]
            ux[r, q] = dx[i, q] / seg[i, q]
            uy[r, q] = dy[i, q] / seg[i, q]
            length[r, q] = seg[i, q]
            heading[r, q] = h[q]
            kappa[r, q] = kq
            lk[i, q] = _clip(wheelbase * kq, -1.0, 1.0)
        j[r] = min(max(first[i] - 1, 0), m1 - 1)


@_jit
def stanley_command(partial, at2, ratio, out):
    """StanleyTracker.steer, part 2 (after numpy's arctan2): steering-wheel degrees."""
    for r in range(partial.size):
        out[r] = ((partial[r] + at2[r]) * RAD2DEG) * ratio


@_jit
def vehicle_command(partial, at2, ratio, guided, good, steer, sw, sw_limit, lag, rate, sw_new,
                    delta):
    """_Batch.vehicle's command and VehicleBatch.step's actuator in one loop: Stanley's
    wheel angle (after numpy's arctan2) where guided, else the operator's (``steer``), 0
    before the first packet (``good`` < 0); then the actuator and the road-wheel angle."""
    for r in range(sw.size):
        cmd = ((partial[r] + at2[r]) * RAD2DEG) * ratio if guided[r] else steer[r]
        if good[r] < 0:
            cmd = 0.0
        target = _clip(cmd, -sw_limit, sw_limit)
        dsw = _clip((target - sw[r]) * lag, -rate, rate)
        s = sw[r] + dsw
        sw_new[r] = s
        delta[r] = (s / ratio) * DEG2RAD


# -- the FIFO queues ----------------------------------------------------------------------------
@_jit
def fifo_receive(arrival, lost, nxt, good, sent, t, sbuf, scur, vbuf, vcur, fresh):
    """FifoLink.receive: take in every packet that has arrived by ``t``; copy the newest good
    one's fields into the current values; ``fresh`` where one came. Returns the next arrival
    time (inf: none pending)."""
    cap = arrival.shape[1]
    limit = t + 1e-9
    due = np.inf
    for r in range(nxt.size):
        k = nxt[r]
        newest = -1
        while k < sent and arrival[r, k % cap] <= limit:
            if not lost[r, k % cap]:
                newest = k
            k += 1
        nxt[r] = k
        fresh[r] = newest >= 0
        if newest >= 0:
            slot = newest % cap
            good[r] = newest
            for f in range(sbuf.shape[0]):
                scur[f, r] = sbuf[f, r, slot]
            for q in range(vbuf.shape[2]):
                vcur[r, q] = vbuf[r, slot, q]
        if k < sent:
            due = min(due, arrival[r, k % cap])
    return due


@_jit
def fifo_arrival(t_send, delay, jitter, last, out):
    """FifoLink.send's arrival times: send + delay (+ |jitter|, if it has a row per queue),
    made monotone (FIFO order). Returns the earliest."""
    first = np.inf
    with_jitter = jitter.size == delay.size
    for r in range(delay.size):
        a = t_send + delay[r]
        if with_jitter:
            a = a + abs(jitter[r])
        a = _maximum(a, last[r])
        out[r] = a
        last[r] = a
        first = min(first, a)
    return first


# -- numpy's own transcendental loops, called from compiled code --------------------------------
# ``tan``, ``arctan``, ``arctan2`` and ``arcsin`` must give numpy's bits (see the module's
# docstring), which is why the kernels above leave them to numpy calls between two kernels. A
# compiled loop can give the same bits by calling numpy's own inner loop of the ufunc -- the C
# function numpy itself calls for a contiguous float64 array (its SIMD code where the CPU has
# it) -- through its address, read from the ufunc object. :func:`ufunc_loops` finds the loops
# and checks each against the ufunc on a few thousand values; where anything does not match
# (another layout of the ufunc object, another numpy), it returns None and the callers keep
# the numpy calls (:data:`FUSED` False).

import ctypes  # noqa: E402  (the part of the module that needs it)


class _UfuncHead(ctypes.Structure):
    """The head of numpy's PyUFuncObject (numpy/ufuncobject.h), on a CPython whose object
    header is a reference count and a type pointer."""

    _fields_ = [("ob_refcnt", ctypes.c_ssize_t), ("ob_type", ctypes.c_void_p),
                ("nin", ctypes.c_int), ("nout", ctypes.c_int), ("nargs", ctypes.c_int),
                ("identity", ctypes.c_int), ("functions", ctypes.POINTER(ctypes.c_void_p)),
                ("data", ctypes.POINTER(ctypes.c_void_p)), ("ntypes", ctypes.c_int),
                ("reserved1", ctypes.c_int), ("name", ctypes.c_char_p),
                ("types", ctypes.POINTER(ctypes.c_char))]


_LOOP_TYPE = ctypes.CFUNCTYPE(None, ctypes.POINTER(ctypes.c_void_p),
                              ctypes.POINTER(ctypes.c_ssize_t),
                              ctypes.POINTER(ctypes.c_ssize_t), ctypes.c_void_p)
#: the ufuncs the fused loop calls, in the order of :func:`ufunc_loops`' array
LOOP_UFUNCS = ("tan", "arctan", "arctan2", "arcsin", "exp")
TAN, ARCTAN, ARCTAN2, ARCSIN, EXP = range(5)


def _float64_loop(ufunc: np.ufunc) -> int | None:
    """The address of ``ufunc``'s all-float64 inner loop (None: not found as expected)."""
    if type(ufunc) is not np.ufunc or object.__basicsize__ != 16:  # pragma: no cover
        return None  # (a free-threaded or debug CPython has a larger object header)
    head = _UfuncHead.from_address(id(ufunc))
    nargs = ufunc.nin + ufunc.nout
    if (head.name != ufunc.__name__.encode() or head.nin != ufunc.nin
            or head.nout != ufunc.nout or head.nargs != nargs
            or head.ntypes != ufunc.ntypes):  # pragma: no cover
        return None
    double = bytes([np.dtype(np.float64).num])
    for k in range(head.ntypes):
        if all(head.types[k * nargs + i] == double for i in range(nargs)):
            if head.data[k] is not None:  # pragma: no cover - a loop that needs its data
                return None
            return head.functions[k]
    return None  # pragma: no cover


def _call(address: int, arrays: list[np.ndarray]) -> None:
    """Call an inner loop on contiguous float64 arrays (inputs, then the output)."""
    n = arrays[-1].size
    args = (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])
    dims = (ctypes.c_ssize_t * 1)(n)
    steps = (ctypes.c_ssize_t * len(arrays))(*[8] * len(arrays))
    _LOOP_TYPE(address)(args, dims, steps, None)


def ufunc_loops() -> np.ndarray | None:
    """The inner loops of :data:`LOOP_UFUNCS` (int64 addresses), each checked to give the
    ufunc's bits on 4,099 values; None if any is missing or differs."""
    rng = np.random.default_rng(20261215)
    x = np.concatenate([rng.normal(0.0, 1.5, 4096), [0.0, -0.0, 1e-300]])
    probes = {"tan": [x], "arctan": [x * 3.0], "arctan2": [x, rng.normal(0.0, 2.0, x.size)],
              "arcsin": [np.clip(x * 0.5, -1.0, 1.0)], "exp": [x * 2.0]}
    out = []
    for name in LOOP_UFUNCS:
        ufunc = getattr(np, name)
        address = _float64_loop(ufunc)
        if address is None:  # pragma: no cover
            return None
        ins = probes[name]
        got = np.empty(x.size)
        _call(address, [*ins, got])
        if not np.array_equal(got.view(np.int64), ufunc(*ins).view(np.int64)):  # pragma: no cover
            return None
        out.append(address)
    return np.array(out, dtype=np.int64)


LOOPS: np.ndarray | None = None
if numba is not None:
    try:
        LOOPS = ufunc_loops()
    except Exception:  # pragma: no cover - anything unexpected: keep the numpy calls
        LOOPS = None
#: whether the vehicle's sub-steps between two operator ticks run as one compiled call
#: (:func:`vehicle_tick`; needs numba and numpy's loops, :func:`ufunc_loops`)
FUSED = ENABLED and LOOPS is not None


if numba is not None:
    from llvmlite import ir as _ir
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def _call_loop(typingctx, fn, args, dims, steps):
        """Call the C function at address ``fn`` as a numpy inner loop
        ``loop(char **args, npy_intp *dims, npy_intp *steps, void *data)`` (data NULL)."""
        sig = numba.types.void(numba.types.intp, numba.types.intp, numba.types.intp,
                               numba.types.intp)

        def codegen(context, builder, signature, values):
            i8p = _ir.IntType(8).as_pointer()
            i64p = _ir.IntType(64).as_pointer()
            fnty = _ir.FunctionType(_ir.VoidType(), [i8p.as_pointer(), i64p, i64p, i8p])
            func = builder.inttoptr(values[0], fnty.as_pointer())
            builder.call(func, [builder.inttoptr(values[1], i8p.as_pointer()),
                                builder.inttoptr(values[2], i64p),
                                builder.inttoptr(values[3], i64p), _ir.Constant(i8p, None)])
            return context.get_dummy_value()

        return sig, codegen
else:  # pragma: no cover
    def _call_loop(fn, args, dims, steps):
        raise RuntimeError("numba is not installed")


@_jit
def np_unary(fn, x, out):
    """``out[...] = ufunc(x)`` through the ufunc's inner loop ``fn`` (contiguous float64)."""
    buf = np.empty(5, np.intp)
    buf[0] = x.ctypes.data
    buf[1] = out.ctypes.data
    buf[2] = x.size
    buf[3] = 8
    buf[4] = 8
    base = buf.ctypes.data
    _call_loop(fn, base, base + 16, base + 24)


@_jit
def np_binary(fn, a, b, out):
    """``out[...] = ufunc(a, b)`` through the ufunc's inner loop ``fn`` (contiguous float64)."""
    buf = np.empty(7, np.intp)
    buf[0] = a.ctypes.data
    buf[1] = b.ctypes.data
    buf[2] = out.ctypes.data
    buf[3] = a.size
    buf[4] = 8
    buf[5] = 8
    buf[6] = 8
    base = buf.ctypes.data
    _call_loop(fn, base, base + 24, base + 32)


# -- the vehicle between two operator ticks, fused ----------------------------------------------
@_jit
def _receive_paths(t, p, loops, car, trk, up, fresh, guided, s_car, road):
    """_Batch.vehicle's path load for the rows where a packet came (``fresh``) and the
    method is guided: the received path truncated by its time stamps, bounded to the drivable
    area in the vehicle's LiDAR window, loaded into the tracker (StanleyTracker.load_xy)."""
    x, y, psi = car[0], car[1], car[2]
    tax, tay, tux, tuy, tlen, thead, tkap, tff, tj = trk
    scur, vcur = up[5], up[7]
    rx, ry, rc, rs, rk = road
    n = fresh.size
    rows = np.empty(n, np.int64)
    cnt = 0
    for r in range(n):
        if fresh[r] and guided[r]:
            rows[cnt] = r
            cnt += 1
    if cnt == 0:
        return
    rows = rows[:cnt]
    m = p.n_pts
    px, py = np.empty((cnt, m)), np.empty((cnt, m))
    s_guess = np.empty((cnt, m))
    first = np.empty(cnt, np.int64)
    pose_x, pose_y, pose_psi = np.empty(cnt), np.empty(cnt), np.empty(cnt)
    along = np.empty(m)
    for i in range(cnt):
        r = rows[i]
        for q in range(m):
            px[i, q] = vcur[r, p.traj_x + q]
            py[i, q] = vcur[r, p.traj_y + q]
        # truncation: the first t_d of the path (time stamps before now) is past
        fi = int(np.floor((t - scur[p.f_t_seen, r]) / p.pred_dt + 1e-9))
        first[i] = fi
        along[0] = 0.0
        for q in range(1, m):  # numpy's cumsum: a running sum from the first term
            h = np.hypot(px[i, q] - px[i, q - 1], py[i, q] - py[i, q - 1])
            along[q] = h if q == 1 else along[q - 1] + h
        a0 = along[min(fi, m - 1)]
        for q in range(m):
            s_guess[i, q] = s_car[r] + along[q] - a0
        pose_x[i], pose_y[i], pose_psi[i] = x[r], y[r], psi[r]
    # runner._bound_visible without the lane prior (taus None)
    s_out, e_out = np.empty((cnt, m)), np.empty((cnt, m))
    road_project(px.reshape(cnt * m), py.reshape(cnt * m), s_guess.reshape(cnt * m), 4, rx,
                 ry, rc, rs, rk, p.road_step, p.road_n, p.road_closed, s_out.reshape(cnt * m),
                 e_out.reshape(cnt * m))
    bx, by, off = np.empty((cnt, m)), np.empty((cnt, m)), np.empty((cnt, m))
    # (no prior on the vehicle: the curvature bound of the prior's straights is not read)
    bound_visible(px, py, s_out, e_out, np.empty((0, 0)), np.empty((0, 0)), pose_x, pose_y,
                  pose_psi, p.lidar_half, p.lim, rx, ry, rc, rs, rk, 0.0, p.road_step, p.road_n,
                  p.road_closed, bx, by, off)
    # StanleyTracker.load_xy
    dx, dy, seg = np.empty((cnt, m - 1)), np.empty((cnt, m - 1)), np.empty((cnt, m - 1))
    path_segments(bx, by, dx, dy, seg)
    angle = np.empty((cnt, m - 1))
    np_binary(loops[ARCTAN2], dy, dx, angle)
    lk = np.empty((cnt, m - 1))
    path_load(rows, bx, by, dx, dy, seg, angle, first, p.k_max, p.wheelbase, tax, tay, tux,
              tuy, tlen, thead, tkap, tj, lk)
    ff = np.empty((cnt, m - 1))
    np_unary(loops[ARCSIN], lk, ff)
    for i in range(cnt):
        tff[rows[i]] = ff[i]


@_jit
def _vehicle_step(t, p, loops, car, trk, up, u_due, guided, active, s_car, road):
    """_Batch.vehicle with the kernels (one 100 Hz step): the uplink's newest packet, the
    guided rows' received paths, Stanley, the command and the actuator, the vehicle model.
    Returns the uplink's next arrival time."""
    x, y, psi, v, sw, ay, roll, roll_rate, yaw_rate, rolled = car
    tax, tay, tux, tuy, tlen, thead, tkap, tff, tj = trk
    u_arr, u_lost, u_next, u_good, u_sbuf, u_scur, u_vbuf, u_vcur, u_sent = up
    n = x.size
    if not t + 1e-9 < u_due:  # (FifoLink.receive's fast path: nothing can have arrived)
        fresh = np.empty(n, np.bool_)
        u_due = fifo_receive(u_arr, u_lost, u_next, u_good, u_sent, t, u_sbuf, u_scur, u_vbuf,
                             u_vcur, fresh)
        _receive_paths(t, p, loops, car, trk, up, fresh, guided, s_car, road)
    # StanleyTracker.errors, then the command and the actuator (vehicle_command)
    num, den, partial = np.empty(n), np.empty(n), np.empty(n)
    stanley_vehicle_errors(x, y, psi, sw, v, p.lf, p.ratio, tj, tax, tay, tux, tuy, tlen,
                           thead, tkap, tff, p.k_gain, p.soft, p.last_segment, num, den,
                           partial)
    at2 = np.empty(n)
    np_binary(loops[ARCTAN2], num, den, at2)
    sw_new, delta = np.empty(n), np.empty(n)
    vehicle_command(partial, at2, p.ratio, guided, u_good, u_scur[p.f_steer], sw, p.sw_limit,
                    p.lag, p.rate, sw_new, delta)
    # VehicleBatch.integrate
    tan_d = np.empty(n)
    np_unary(loops[TAN], delta, tan_d)
    arg = np.empty(n)
    for r in range(n):
        arg[r] = p.lr_over_l * tan_d[r]
    beta = np.empty(n)
    np_unary(loops[ARCTAN], arg, beta)
    vehicle_integrate(x, y, psi, v, sw, ay, roll, roll_rate, yaw_rate, rolled, sw_new, tan_d,
                      beta, u_scur[p.f_throttle], u_scur[p.f_brake], active, p.accel_max,
                      p.brake_max, p.drag, p.rolling, p.dt, p.wheelbase, p.understeer,
                      p.yaw_lag, p.lagged, p.friction, p.roll_w, p.roll_z, p.roll_gain,
                      p.rollover)
    return u_due


@_jit
def log_sample(t, p, car, rows, out, road):
    """_Batch._log's sample at time ``t``: the progress along the road, the log's row of every
    active trial, the trials that finish or roll over (no longer active). Returns how many
    ended and how many are still active."""
    x, y, v, sw, roll, rolled = car[0], car[1], car[3], car[4], car[6], car[9]
    ids, active, s_car, throttle, brake, op_steer = rows[:6]
    log, n_log, finished, rolled_out = out
    rx, ry, rc, rs, rk = road
    n = x.size
    guess = np.empty(n)
    for r in range(n):
        guess[r] = s_car[r] + v[r] * p.log_every * p.dt
    e_out = np.empty(n)
    road_project(x, y, guess, 3, rx, ry, rc, rs, rk, p.road_step, p.road_n, p.road_closed,
                 s_car, e_out)
    log_rows(log, ids, active, n_log, t, x, y, op_steer, v, throttle, brake, sw, roll, rolled)
    n_ended, n_active = 0, 0
    for r in range(n):
        if not active[r]:
            continue
        done = s_car[r] >= p.finish_s
        if done:
            finished[ids[r]] = True
        if rolled[r]:
            rolled_out[ids[r]] = True
        if done or rolled[r]:
            active[r] = False
            n_ended += 1
        else:
            n_active += 1
    return n_ended, n_active


@_jit
def downlink_send(s, p, car, down, d_sent, d_due, d_down, noise):
    """FifoLink.send of the downlink's packet at step ``s`` (the vehicle's state, now; the
    step's jitter and loss draws), as runner._Batch.advance sends it; ``d_sent`` packets were
    sent before. Returns the downlink's next arrival time, the packets sent, and 1 if its ring
    is full (nothing sent), else 0."""
    x, y, psi, v, sw, yaw_rate = car[0], car[1], car[2], car[3], car[4], car[8]
    d_arr, d_lost, d_next, d_last, d_sbuf = down[0], down[1], down[2], down[3], down[4]
    d_fields = down[6]
    normals, uniforms, k = noise
    n = x.size
    cap = d_arr.shape[1]
    t = s * p.dt
    if d_sent - d_next.min() >= cap:
        return d_due, d_sent, 1
    slot = d_sent % cap
    sub = s % p.operator_every
    first = np.inf
    for r in range(n):
        a = t + d_down[r]
        if p.jitter > 0.0:
            a = a + abs(p.jitter * normals[r, k, p.jitter_col + sub])
        a = _maximum(a, d_last[r])
        d_arr[r, slot] = a
        d_last[r] = a
        first = min(first, a)
        d_lost[r, slot] = (uniforms[r, k, p.loss_col + sub] < p.loss if p.loss > 0.0
                           else False)
    if first < d_due:
        d_due = first
    for r in range(n):
        d_sbuf[d_fields[0], r, slot] = x[r]
        d_sbuf[d_fields[1], r, slot] = y[r]
        d_sbuf[d_fields[2], r, slot] = psi[r]
        d_sbuf[d_fields[3], r, slot] = v[r]
        d_sbuf[d_fields[4], r, slot] = yaw_rate[r]
        d_sbuf[d_fields[5], r, slot] = sw[r]
        d_sbuf[d_fields[6], r, slot] = t
    return d_due, d_sent + 1, 0


@_jit
def uplink_send(t, p, up, sent, due, d_up, noise, jitter_col, loss_col, steer, throttle,
                brake, t_seen, xs, ys):
    """FifoLink.send of the station's packet at time ``t`` on the uplink (the commands, the
    video frame's time, the predicted path), with the tick's jitter and loss draws (columns
    ``jitter_col``, ``loss_col``), as runner._Batch.station sends it; ``sent`` packets were
    sent before. Returns the uplink's next arrival time, the packets sent, and 1 if its ring
    is full (nothing sent), else 0."""
    u_arr, u_lost, u_next, u_last, u_sbuf, u_vbuf = up
    normals, uniforms, k = noise
    n = u_arr.shape[0]
    cap = u_arr.shape[1]
    if sent - u_next.min() >= cap:
        return due, sent, 1
    slot = sent % cap
    first = np.inf
    for r in range(n):
        a = t + d_up[r]
        if p.jitter > 0.0:
            a = a + abs(p.jitter * normals[r, k, jitter_col])
        a = _maximum(a, u_last[r])
        u_arr[r, slot] = a
        u_last[r] = a
        first = min(first, a)
        u_lost[r, slot] = uniforms[r, k, loss_col] < p.loss if p.loss > 0.0 else False
    if first < due:
        due = first
    for r in range(n):
        u_sbuf[p.f_steer, r, slot] = steer[r]
        u_sbuf[p.f_throttle, r, slot] = throttle[r]
        u_sbuf[p.f_brake, r, slot] = brake[r]
        u_sbuf[p.f_t_seen, r, slot] = t_seen[r]
        for q in range(p.n_pts):
            u_vbuf[r, slot, p.traj_x + q] = xs[r, q]
            u_vbuf[r, slot, p.traj_y + q] = ys[r, q]
    return due, sent + 1, 0


@_jit
def vehicle_tick(s0, n_sub, p, loops, car, trk, up, u_due, down, d_due, rows, noise, out,
                 road):
    """``n_sub`` 100 Hz steps from step ``s0`` (all within one operator tick) in one call:
    _Batch.step without the station. Step ``s0``'s log and downlink packet are the caller's
    (the station reads them); from the next step on, each step's 20 Hz log (where due: the
    finish and rollover checks, the trials that end), its downlink packet and the vehicle
    (:func:`_vehicle_step`), in the same operations as the runner's code.

    Returns (the step at which every trial had ended, else -1; the trials that ended; the
    uplink's and the downlink's next arrival time, packets sent on the downlink; 1 if the
    downlink's ring overflowed, else 0).
    """
    d_sent = down[5]
    active, s_car, guided, d_down = rows[1], rows[2], rows[6], rows[7]
    n_ended = 0
    for j in range(n_sub):
        s = s0 + j
        t = s * p.dt
        if j > 0:
            if s % p.log_every == 0:  # _Batch._log (within a tick: no compaction)
                ended, n_active = log_sample(t, p, car, rows, out, road)
                n_ended += ended
                if n_active == 0:
                    return s, n_ended, u_due, d_due, d_sent, 0
            # FifoLink.send of the downlink's packet (the vehicle's state, now)
            d_due, d_sent, overflow = downlink_send(s, p, car, down, d_sent, d_due, d_down,
                                                    noise)
            if overflow:
                return -1, n_ended, u_due, d_due, d_sent, 1
        u_due = _vehicle_step(t, p, loops, car, trk, up, u_due, guided, active, s_car, road)
    return -1, n_ended, u_due, d_due, d_sent, 0


# -- the operator's tick ------------------------------------------------------------------------
@_jit
def _minimum(a, b):
    """numpy's minimum for floats: NaN propagates."""
    return a if (a <= b or a != a) else b


@_jit
def operator_tick(loops, x, y, psi, v, yr, noise, looked, shown, departs, display, state,
                  params, c, road):
    """OperatorBatch.tick (the operator's 10 Hz decision from the delayed view) in the same
    operations: the seen and the predicted arc length (RoadTable.project), the supervision's
    share (supervise), the two-point steering with numpy's own arctan2, the speed choice
    (allowed_speed) and the pedals. ``state`` (steer, theta_near, theta_far, s_seen, s_pred,
    worry, effort, throttle, brake: copies the caller keeps) is updated in place; ``looked``:
    the rows that look at the screen; ``display``: whether ``shown`` and ``departs`` are
    given. ``params`` (skill, perceived_delay, noise, gain, lat_acc, v_pref); ``c`` the
    configuration's scalars."""
    steer, th_near_old, th_far_old, s_seen, s_pred, worry, effort, ped_t, ped_b = state
    skill, pd, p_noise, p_gain, lat_acc, v_pref = params
    (tick_s, cap, drift_s, drift_delay, straight_kappa, preview_per_delay, near_dist, far_time,
     perc, k_far, k_near, k_int, gain_ref, motor, sw_limit, a_tick, effort_ref, caution,
     effort_caution, speed_gain, two_decel) = c
    rx, ry, rc, rs, rk, step, n_road, closed, d = road
    n = x.size
    guess, e_seen = np.empty(n), np.empty(n)
    for r in range(n):
        guess[r] = s_seen[r] + v[r] * tick_s
    road_project(x, y, guess, 3, rx, ry, rc, rs, rk, step, n_road, closed, s_seen, e_seen)
    tau, psi_p, xp, yp = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    comp = np.empty(n)
    for r in range(n):
        t = _minimum(skill[r] * pd[r], cap)
        tau[r] = t
        psi_p[r] = psi[r] + yr[r] * t
        xp[r] = x[r] + v[r] * t * math.cos(psi[r] + 0.5 * yr[r] * t)
        yp[r] = y[r] + v[r] * t * math.sin(psi[r] + 0.5 * yr[r] * t)
        guess[r] = s_seen[r] + v[r] * t
        comp[r] = 1.0
        if display:  # supervise: drift_kept of the perceived delay where the road is straight
            i, _ = _road_cell(s_seen[r] + v[r] * pd[r], step, n_road, closed)
            if shown[r] and not departs[r] and abs(rk[i]) < straight_kappa:
                if drift_s > 0:
                    q = (drift_delay * pd[r]) / drift_s
                    comp[r] = 1.0 / (1.0 + q * q)
    e_pred = np.empty(n)
    road_project(xp, yp, guess, 3, rx, ry, rc, rs, rk, step, n_road, closed, s_pred, e_pred)
    nx, ny, fx, fy = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for r in range(n):
        lag = pd[r] * preview_per_delay
        sin_p, cos_p = math.sin(psi_p[r]), math.cos(psi_p[r])
        for far in range(2):
            s_pt = (s_pred[r] + near_dist + 0.5 * v[r] * lag if far == 0
                    else s_pred[r] + _maximum(v[r] * (far_time + lag), 10.0))
            i, f = _road_cell(s_pt, step, n_road, closed)
            dx = (rx[i] + f * (rx[i + 1] - rx[i])) - xp[r]
            dy = (ry[i] + f * (ry[i + 1] - ry[i])) - yp[r]
            fwd, left = dx * cos_p + dy * sin_p, -dx * sin_p + dy * cos_p
            if far == 0:
                nx[r], ny[r] = fwd, left
            else:
                fx[r], fy[r] = fwd, left
    at_near, at_far = np.empty(n), np.empty(n)
    np_binary(loops[ARCTAN2], ny, nx, at_near)
    np_binary(loops[ARCTAN2], fy, fx, at_far)
    v_allow = np.empty(n)
    allowed_speed(s_pred, lat_acc, d, two_decel, rk, step, n_road, closed, v_allow)
    for r in range(n):
        pr = perc * p_noise[r]
        th_near = at_near[r] + pr * noise[r, 0]
        th_far = at_far[r] + pr * noise[r, 1]
        first = th_near_old[r] != th_near_old[r]
        d_near = 0.0 if first else th_near - th_near_old[r]
        d_far = 0.0 if first else th_far - th_far_old[r]
        if looked[r]:
            th_near_old[r], th_far_old[r] = th_near, th_far
        gain = p_gain[r] * gain_ref / _maximum(v[r], gain_ref)
        d_phi = gain * (k_far * d_far + comp[r] * (k_near * d_near + k_int * th_near * tick_s))
        new = steer[r] + d_phi * RAD2DEG + motor * p_noise[r] * noise[r, 2]
        new = _clip(new, -sw_limit, sw_limit)
        if not looked[r]:
            new = steer[r]
        rate = abs(new - steer[r]) / tick_s
        steer[r] = new
        a = a_tick if looked[r] else 0.0
        worry[r] = (1.0 - a) * worry[r] + a * abs(e_seen[r])
        effort[r] = (1.0 - a) * effort[r] + a * rate
        strain = _maximum(effort[r] - effort_ref, 0.0)
        v_des = _minimum(v_pref[r], v_allow[r]) / (1.0 + caution * worry[r]
                                                   + effort_caution * strain)
        u = speed_gain * (v_des - v[r])
        if looked[r]:
            ped_t[r] = _clip(u, 0.0, 1.0)
            ped_b[r] = _clip(-0.6 * u, 0.0, 1.0)


# -- the gaze's targets -------------------------------------------------------------------------
@_jit
def gaze_targets(loops, x, y, psi, v, s, look_ahead, u_curve, u_edge, half, curve_kappa,
                 cam_h, span_x, span_y, rx, ry, rc, rs, rk, step, n, closed, gx, gy, tp_ok):
    """gaze.gaze_targets (with numpy's arctan2 through its loop): each row's look-ahead
    point, or the tangent point of a curve within the preview, on the screen (``gx``, ``gy``)
    and whether it is a tangent point (``tp_ok``). ``u_curve``, ``u_edge``: the numpy code's
    two linspace grids; ``span_x``, ``span_y``: gaze._screen_span."""
    rows = x.size
    m = u_edge.size
    ex_x, ex_y = np.empty((rows, m)), np.empty((rows, m))
    side = np.empty(rows)
    has_curve = np.empty(rows, np.bool_)
    preview = np.empty(rows)
    for r in range(rows):
        pv = _maximum(v[r] * look_ahead[r], 6.0)
        preview[r] = pv
        reach = pv * 1.3 + 5.0
        # a curve within the preview (or the one being driven): its first point, its side
        first_k = 0.0
        found = False
        for q in range(u_curve.size):
            i, _ = _road_cell(s[r] + u_curve[q] * reach, step, n, closed)
            k = rk[i]
            if q == 0:
                first_k = k
            if abs(k) > curve_kappa:
                first_k = k
                found = True
                break
        has_curve[r] = found
        sd = 1.0 if first_k > 0 else (-1.0 if first_k < 0 else 0.0)  # numpy's sign (0 for 0)
        side[r] = sd
        # the inner edge's points in the vehicle frame (operator.to_vehicle_frame)
        c_p, s_p = math.cos(psi[r]), math.sin(psi[r])
        for q in range(m):
            i, f = _road_cell(s[r] + u_edge[q] * reach, step, n, closed)
            cx = rx[i] + f * (rx[i + 1] - rx[i])
            cy = ry[i] + f * (ry[i + 1] - ry[i])
            ex = cx - rs[i] * half * sd
            ey = cy + rc[i] * half * sd
            dx, dy = ex - x[r], ey - y[r]
            ex_x[r, q] = dx * c_p + dy * s_p
            ex_y[r, q] = -dx * s_p + dy * c_p
    angle = np.empty((rows, m))
    np_binary(loops[ARCTAN2], ex_y, ex_x, angle)
    for r in range(rows):
        # the least bearing towards the inside (the first of equal ones, as argmin)
        j = 0
        best = np.inf
        for q in range(m):
            b = side[r] * angle[r, q] if ex_x[r, q] > 2.0 else np.inf
            if q == 0 or b < best:
                best = b
                j = q
        ok = has_curve[r] and math.isfinite(best)
        tp_ok[r] = ok
        if ok:
            tx, ty = ex_x[r, j], ex_y[r, j]
        else:  # the look-ahead point on the centreline
            i, f = _road_cell(s[r] + preview[r], step, n, closed)
            px = rx[i] + f * (rx[i + 1] - rx[i])
            py = ry[i] + f * (ry[i + 1] - ry[i])
            c_p, s_p = math.cos(psi[r]), math.sin(psi[r])
            dx, dy = px - x[r], py - y[r]
            tx, ty = dx * c_p + dy * s_p, -dx * s_p + dy * c_p
        # gaze.project_to_screen
        tx = _maximum(tx, 1.0)
        gx[r] = _clip(0.5 - (ty / tx) / span_x, 0.0, 1.0)
        gy[r] = _clip(0.5 + (cam_h / tx) / span_y, 0.0, 1.0)


# -- the gaze's tick ----------------------------------------------------------------------------
@_jit
def _sum(a):
    """numpy's ``a.sum()`` along a contiguous row: its pairwise summation (8 accumulators up
    to 128 values, halves beyond), added to the reduction's initial 0.0."""
    n = a.size
    if n < 8:
        res = -0.0
        for i in range(n):
            res = res + a[i]
    elif n <= 128:
        r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
        i = 8
        while i < n - n % 8:
            r0 += a[i]
            r1 += a[i + 1]
            r2 += a[i + 2]
            r3 += a[i + 3]
            r4 += a[i + 4]
            r5 += a[i + 5]
            r6 += a[i + 6]
            r7 += a[i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += a[i]
            i += 1
    else:
        n2 = n // 2
        n2 -= n2 % 8
        res = _sum(a[:n2]) + _sum(a[n2:])
    return res


@_jit
def _row_sum(a):
    return 0.0 + _sum(a)


@_jit
def gaze_glances(loops, glance_left, glance_at, lapse_left, on_curve, uniforms, draws, m,
                 glance_prob, lapse_median, lapse_sd, tick_s, p_lapse, new_left, new_at,
                 glancing, begin, ticks):
    """GazeBatch.tick, part 1 (with numpy's exp through its loop): glances that start or go
    on, and the rows where an urge to look away may begin (``begin``, before the operator's
    judgement) with its length in ticks."""
    n = glance_left.size
    arg = np.empty(n)
    for r in range(n):
        arg[r] = lapse_sd * draws[r, 1]
    e = np.empty(n)
    np_unary(loops[EXP], arg, e)
    for r in range(n):
        start = glance_left[r] == 0 and not on_curve[r] and uniforms[r, m] < glance_prob
        if start:
            new_left[r] = 2 + int(uniforms[r, m + 1] * 4)
            new_at[r, 0] = 0.1 + 0.8 * uniforms[r, m + 2]
            new_at[r, 1] = 0.15 + 0.3 * uniforms[r, m + 3]
        else:
            new_left[r] = max(glance_left[r] - 1, 0)
            new_at[r, 0] = glance_at[r, 0]
            new_at[r, 1] = glance_at[r, 1]
        g = new_left[r] > 0
        glancing[r] = g
        # numpy's round (half to even) of a positive time, at least one tick
        u = (lapse_median * e[r]) / tick_s
        f = math.floor(u)
        d = u - f
        if d > 0.5 or (d == 0.5 and f % 2.0 == 1.0):
            f = f + 1.0
        ticks[r] = int(_maximum(f, 1.0))
        begin[r] = (lapse_left[r] == 0 and not on_curve[r] and not g
                    and draws[r, 0] < p_lapse)


@_jit
def gaze_samples(loops, begin, ticks, lapse_left, glancing, glance_at, tx, ty, px, py, ramp,
                 fix_noise, normals, uniforms, dropout_prob, blink_prob, hist_x, hist_y, aoi,
                 intent, candidate, span_x, thr, horizon, sd_max, new_lapse, distracted, ntx,
                 nty, gx, gy, nhx, nhy, naoi, on_road, nintent, ncandidate):
    """GazeBatch.tick, part 2 (after the operators' judgement on ``begin``) and _fit_aoi
    (numpy's arctan through its loop, numpy's pairwise sums): the distractions, the tick's
    samples, the history, the AOI and the intention, into the new arrays."""
    n, m = gx.shape
    w = hist_x.shape[1]
    has = np.empty(n, np.bool_)
    hx, hy, dx, dy = np.empty(w), np.empty(w), np.empty(w), np.empty(w)
    for r in range(n):
        left = ticks[r] if begin[r] else max(lapse_left[r] - 1, 0)
        new_lapse[r] = left
        dist = left > 0
        distracted[r] = dist
        t_x = glance_at[r, 0] if glancing[r] else tx[r]
        t_y = glance_at[r, 1] if glancing[r] else ty[r]
        ntx[r], nty[r] = t_x, t_y
        p_x = t_x if px.size == 0 else px[r]
        p_y = t_y if py.size == 0 else py[r]
        sd = fix_noise[r]
        blink = uniforms[r, m + 4] < blink_prob or dist
        for q in range(m):
            a = (p_x + (t_x - p_x) * ramp[q]) + sd * normals[r, q]
            b = (p_y + (t_y - p_y) * ramp[q]) + sd * normals[r, m + q]
            if uniforms[r, q] < dropout_prob or blink:
                a, b = np.nan, np.nan
            else:
                a, b = _clip(a, 0.0, 1.0), _clip(b, 0.0, 1.0)
            gx[r, q], gy[r, q] = a, b
        for q in range(w - m):
            nhx[r, q] = hist_x[r, q + m]
            nhy[r, q] = hist_y[r, q + m]
        for q in range(m):
            nhx[r, w - m + q] = gx[r, q]
            nhy[r, w - m + q] = gy[r, q]
        # _fit_aoi: the valid samples' mean and sd (numpy's sums of the zero-filled rows)
        cnt = 0
        for q in range(w):
            ok = math.isfinite(nhx[r, q])
            cnt += ok
            hx[q] = nhx[r, q] if ok else 0.0
            hy[q] = nhy[r, q] if ok else 0.0
        has[r] = cnt >= 3
        c = max(cnt, 1)
        mx = _row_sum(hx) / c
        my = _row_sum(hy) / c
        for q in range(w):
            ok = math.isfinite(nhx[r, q])
            u = hx[q] - mx
            v = hy[q] - my
            dx[q] = u * u if ok else 0.0
            dy[q] = v * v if ok else 0.0
        sx = math.sqrt(_row_sum(dx) / c)
        sy = math.sqrt(_row_sum(dy) / c)
        if has[r]:
            naoi[r, 0], naoi[r, 1], naoi[r, 2], naoi[r, 3] = mx, my, sx, sy
        else:
            for q in range(4):
                naoi[r, q] = aoi[r, q]
    # the classifier: the AOI centre's bearing (GazeBatch.aoi_bearing)
    arg = np.empty(n)
    for r in range(n):
        arg[r] = (0.5 - naoi[r, 0]) * span_x
    bearing = np.empty(n)
    np_unary(loops[ARCTAN], arg, bearing)
    for r in range(n):
        cls = 1 if bearing[r] > thr else (-1 if bearing[r] < -thr else 0)  # LEFT, RIGHT
        road = naoi[r, 1] > horizon
        on_road[r] = road
        if not (has[r] and road and naoi[r, 2] <= sd_max):
            cls = intent[r]
        nintent[r] = cls if cls == candidate[r] else intent[r]
        ncandidate[r] = cls
