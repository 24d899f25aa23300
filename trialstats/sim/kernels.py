"""Compiled (numba) drop-ins for the simulator's innermost loops, bit-identical to the numpy code.

The batch loop (:mod:`trialstats.sim.runner`) advances a few hundred trials at 100 Hz; at that
size a numpy call costs a few microseconds whatever it computes, and a step made of some fifty
of them is mostly call overhead. These kernels fuse the hottest ones -- the projection onto
the road table (:class:`~trialstats.sim.road.RoadTable`), the vehicle model
(:class:`~trialstats.sim.vehicle.VehicleBatch`), the Stanley tracker's step
(:class:`~trialstats.sim.guidance.StanleyTracker`) and the FIFO queues
(:class:`~trialstats.sim.network.FifoLink`) -- into one loop each over the trials.

Each kernel does the same IEEE arithmetic in the same order as the numpy code it replaces, so
the seeded outputs are the same bytes with or without numba (``tests/test_sim_kernels.py``
compares every kernel with its numpy twin, and whole simulated studies file by file). Two
rules keep it so:

* no transcendental function whose numpy result can differ in the last bit from the C
  library's: numpy has its own SIMD code for ``tan``, ``arctan``, ``arcsin``, ``arctan2``,
  ``exp`` and ``log`` on CPUs with AVX-512, so those stay numpy calls between two kernels
  (``sin``, ``cos``, ``sqrt``, ``hypot`` and ``%`` agree and are used inside);
* no fused multiply-add or reordering: numba compiles without fast-math, and the error
  model is numpy's (a division by zero gives inf or nan, as in numpy).

numba is optional (``pip install 'trialstats[fast]'``). Without it, or with the environment
variable ``TRIALSTATS_NUMBA`` set to ``0``, ``false``, ``no`` or ``off``, :data:`ENABLED` is
False and the callers run their numpy code: the same files, slower. A numba that is installed
but fails to load (e.g. llvmlite's library) gives a warning and the same fallback. The compiled
code is cached on disk (``cache=True``: beside this file, or numba's per-user cache folder where
the package folder is read-only), so only the first run on a machine pays the compilation (a
few seconds).
"""

from __future__ import annotations

import math
import os
import warnings
from typing import Any

import numpy as np

#: the values of ``TRIALSTATS_NUMBA`` that switch the kernels off
OFF_VALUES = ("0", "false", "no", "off")

numba: Any = None
if os.environ.get("TRIALSTATS_NUMBA", "1").strip().lower() not in OFF_VALUES:
    try:  # numba is an optional extra: without it the callers use their numpy code
        import numba
    except ImportError:  # pragma: no cover - depends on the environment
        numba = None
    except Exception as exc:  # pragma: no cover - e.g. llvmlite's library fails to load
        # (OSError): a broken install must not stop the simulator, which runs without it
        warnings.warn(f"trialstats: numba could not be loaded ({type(exc).__name__}: {exc}); "
                      "the simulator runs its numpy code (the same files, slower)",
                      RuntimeWarning, stacklevel=2)
        numba = None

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


def _jit(func):
    if numba is None:  # pragma: no cover
        return func
    try:
        return numba.njit(cache=True, nogil=True, error_model="numpy")(func)
    except RuntimeError:  # pragma: no cover - no writable cache folder anywhere: compile
        # in memory, at every run (numba raises this when it finds no cache locator)
        return numba.njit(nogil=True, error_model="numpy")(func)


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
@_jit
def _road_cell(s, step, n, closed):
    """RoadTable._index for one arc length: the cell and the fraction within it."""
    u = s / step
    if closed:
        if not 0.0 < u < n - 1:  # (inside the table the modulo is u itself, exactly)
            u = np.mod(u, n - 1)
    else:
        u = _clip(u, 0.0, n - 1 - 1e-9)
    i = int(u) if u == u else 0
    # a guard numpy does not need (it raises on such an index): a NaN arc length, or the
    # modulo of a tiny negative number rounding up to n - 1, stays inside the table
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
def bound_visible(xs, ys, s, e, kept, kept_drift, x, y, psi, half, lim, rx, ry, rc, rs, rk,
                  straight, step, n, closed, ox, oy, ooff):
    """runner._bound_visible after the projection (s, e of every point): the lane prior
    (``kept``, ``kept_drift``: the shares of the start's offset and of the drift kept per
    point, trialstats.sim.prior; empty: none) on the points up to the first one out of the
    window about the pose or off a straight (``|curvature| < straight``), every later point
    moved by the shift of the last of them; then the points inside the window moved into
    ``|e| <= lim`` along the road normal."""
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
                eq = kept[q] * e[r, 0] + kept_drift[q] * (eq - e[r, 0])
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
                      wheelbase, friction, w, z, roll_gain, rollover):
    """VehicleBatch.step, part 2 (after numpy's tan and arctan): the state, in place."""
    ww = w * w
    zw2 = 2.0 * z * w
    for r in range(x.size):
        vr = v[r]
        acc = (accel_max * throttle[r] - brake_max * brake[r] - drag * vr * vr
               - rolling * (1.0 if vr > 0 else 0.0))
        v_new = _maximum(vr + acc * dt, 0.0)
        b = beta[r]
        yr = vr * math.cos(b) * tan_d[r] / wheelbase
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
    """_Batch._log's writes: one sample of the 20 Hz log (log: trial, sample, column) for
    every active row of the batch, in the order of runner.LOG_COLUMNS."""
    for r in range(ids.size):
        if not active[r]:
            continue
        i = ids[r]
        k = n_log[i]
        row = log[i, k]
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
