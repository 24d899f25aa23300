"""Compiled (numba) projection of a chunk of paths onto a route, bit-identical to the numpy code.

:meth:`trialstats.route.Route.project_paths` projects every sample of every trial; its numpy
code (``_nearest_vertex``, ``_project_global``, ``_track``) builds a dozen temporaries of the
chunk's size per pass, and those, not the arithmetic, are most of its cost. The kernels here
run the same passes sample by sample, one loop each:

* :func:`anchors_grid` -- the samples ``_nearest_vertex`` asks the k-d tree for (every 8th of
  each path and its last: the anchors) and their nearest vertex, found exactly in a uniform
  grid of the vertices (:func:`nearest_grid`) instead: the same vertex as the tree's, since
  wherever two vertices are (nearly) equally near, or a point lies far from the route, the
  grid answers -1 and the caller asks the tree, whose own tie rule then decides;
* :func:`nearest_local` -- the rest of ``_nearest_vertex``: the guess interpolated between
  two anchors, the 5-vertex search around it, and for the samples numpy asks the tree for (a
  window edge, a jump between anchors) the grid, else the tree (marked for the caller). So
  the nearest vertex of every sample is the numpy code's, ties included.
* :func:`project_track` -- ``_project_global`` (the foot of the perpendicular on the two
  segments at that vertex, the earlier one winning a tie) and the part of ``_track`` that
  finds out whether the globally nearest points of a path all lie in the tracking window of
  ``Route.project_path``'s docstring, unwrapped on a closed loop. A path where one does not
  (a jump, a corner cut through another part of the route) is marked, and the caller runs
  ``_track``'s numpy code on it (from the same global points): the windowed search is the
  rare case, and it stays the one implementation.

The arithmetic is numpy's, operation for operation and in the same order (``x * x`` for
``** 2``, numpy's ``clip`` with its two ways of treating ``-0.0``, sequential sums as
``cumsum``, ``%`` with Python's sign rule as numpy's), and numba compiles without fast-math
(no fused multiply-add, no reordering), so ``s`` and ``e`` are the same bits
(``tests/test_route_kernels.py`` compares them with the numpy code's). Inputs the kernels do
not take (a non-finite or huge coordinate, where numpy's overflow rules would have to be
copied too) make :func:`anchors_grid` return -1, and the caller runs the numpy code.

numba is optional (``pip install 'trialstats[fast]'``); without it, with ``TRIALSTATS_NUMBA``
set to ``0``, ``false``, ``no`` or ``off``, when it fails to load, when numba finds no
writable folder to cache the compiled code in (compiling costs seconds, more than the numpy
code on any fleet), :data:`ENABLED` is False, and where ``trialstats.route._self_check``
finds a difference the kernels are not used either: the numpy code runs, the same output,
slower. The first run on a machine compiles the kernels (about 2 s of CPU) into numba's
cache. This module is imported only when a
projection first runs (the simulator and the statistics never need it), and
:func:`trialstats.route.prepare_projection` loads it before the metrics workers fork, so
they inherit the loaded kernels.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trialstats import _numba

#: coordinates beyond this (m) go to the numpy code: squares and sums of such values can
#: overflow, and the kernels do not copy numpy's handling of inf and NaN
MAX_COORD = 1.0e100

numba: Any = _numba.load("the route projection")

_UNCACHED: list[str] = []  # kernels numba found no folder to cache in


def _jit(func):
    if numba is None:  # pragma: no cover
        return func
    compiled = _numba.njit_cached(numba, func)
    if compiled is None:
        # no writable cache folder: compiling at every run would cost more than the numpy
        # code saves, so the numpy code runs (ENABLED below)
        _UNCACHED.append(func.__name__)
        return func
    return compiled


@_jit
def nearest_grid(xk, yk, gx, gy, x0, y0, cell, nx, ny, start, items, max_ring):
    """The nearest vertex of a point, exactly, by a uniform grid of the vertices (``start``:
    where each cell's vertices begin in ``items``, cells row by row in x); -1 where the k-d
    tree must answer: a near-tie (two vertices equally near to 1e-9, where the tree's own
    rule decides) or a point more than ``max_ring`` cells from the nearest vertex.

    The rings of cells around the point's cell are searched until no vertex outside them can
    be nearer than the best one (or near-tied with it).
    """
    # a few thousand ulps of the largest coordinate of the grid
    slack = 1e-12 * (abs(x0) + abs(y0) + (nx + ny) * cell)
    cx = int(np.floor((xk - x0) / cell))
    cy = int(np.floor((yk - y0) / cell))
    cx = min(max(cx, 0), nx - 1)
    cy = min(max(cy, 0), ny - 1)
    best, second, bi = np.inf, np.inf, -1
    for r in range(max_ring + 1):
        for i in range(cx - r, cx + r + 1):
            if i < 0 or i >= nx:
                continue
            edge = i == cx - r or i == cx + r
            j = cy - r
            while j <= cy + r:
                if 0 <= j < ny:
                    c = i * ny + j
                    for q in range(start[c], start[c + 1]):
                        w = items[q]
                        dx, dy = gx[w] - xk, gy[w] - yk
                        d2 = dx * dx + dy * dy
                        if d2 < best:
                            best, second, bi = d2, best, w
                        elif d2 < second:
                            second = d2
                j = j + 1 if edge or j == cy + r else cy + r
        # the nearest any vertex outside the searched square can be (a side at the grid's
        # edge has none beyond it)
        bound = np.inf
        if cx - r > 0:
            bound = min(bound, xk - (x0 + (cx - r) * cell))
        if cx + r < nx - 1:
            bound = min(bound, x0 + (cx + r + 1) * cell - xk)
        if cy - r > 0:
            bound = min(bound, yk - (y0 + (cy - r) * cell))
        if cy + r < ny - 1:
            bound = min(bound, y0 + (cy + r + 1) * cell - yk)
        # (with margins: a vertex on a cell's edge may sit in the cell beside it by the
        # rounding of its cell index, and the tree's own rounding must not matter)
        bound -= slack
        if bound == np.inf or (bound > 0.0 and bound * bound * (1.0 - 1e-9)
                               > best * (1.0 + 1e-9)):
            if bi < 0 or second <= best * (1.0 + 1e-9):
                return -1
            return bi
    return -1


@_jit
def anchors_grid(x, y, offsets, every, gx, gy, x0, y0, cell, nx, ny, start, items, max_ring,
                 anchors, va):
    """The anchors of ``Route._nearest_vertex`` (every ``every``-th sample of each path and
    its last one) into ``anchors``, their nearest vertices into ``va`` (-1 where the k-d tree
    must answer, :func:`nearest_grid`); returns their number, or -1 for inputs the kernels do
    not take (a non-finite or huge coordinate)."""
    for i in range(x.size):
        if not (abs(x[i]) <= MAX_COORD and abs(y[i]) <= MAX_COORD):  # NaN too
            return -1
    na = 0
    for p in range(offsets.size - 1):
        a, b = offsets[p], offsets[p + 1] - 1
        if b < a:  # an empty path
            continue
        k = a
        while k < b:
            anchors[na] = k
            na += 1
            k += every
        anchors[na] = b
        na += 1
    for q in range(na):
        k = anchors[q]
        va[q] = nearest_grid(x[k], y[k], gx, gy, x0, y0, cell, nx, ny, start, items, max_ring)
    return na


@_jit
def nearest_local(x, y, anchors, va, nv, closed, max_seglen, px, py, pidx, width, gx, gy,
                  x0, y0, cell, nx, ny, start, items, max_ring, v, redo, step):
    """``Route._nearest_vertex`` given the nearest vertices ``va`` of the samples ``anchors``.

    ``width`` vertices are searched around each guess (``px, py, pidx``: the padded vertex
    arrays). Writes the nearest vertex of every sample into ``v``; where numpy asks the k-d
    tree, the grid answers (:func:`nearest_grid`), and where it cannot, ``redo[i] = True``
    (the caller asks the tree). The distance from each sample to the one before goes into
    ``step`` (``step[0]`` is not written). Returns the number of samples marked.
    """
    na = anchors.size
    half = nv // 2
    count = 0
    # path_len[i] of numpy (a cumsum of the steps, across path boundaries too), kept for the
    # block's first anchor only
    pl = 0.0
    i = 0
    for b in range(na - 1):
        a0, a1 = anchors[b], anchors[b + 1]
        pl0 = pl
        while i < a1:  # the path length up to anchor a1
            i += 1
            d = np.hypot(x[i] - x[i - 1], y[i] - y[i - 1])
            step[i] = d
            pl = pl + d
        i = a1
        dv = va[b + 1] - va[b]
        if closed:
            dv = (dv + half) % nv - half
        jump = abs(dv) * max_seglen > 2.0 * (pl - pl0) + 2.0
        stop = a1 + 1 if b == na - 2 else a1  # the last anchor belongs to the last block
        for k in range(a0, stop):
            frac = (k - a0) / (a1 - a0)
            guess = va[b] + np.int64(np.rint(frac * dv))
            if closed:
                first = guess % nv
            else:
                first = min(max(guess, 0), nv - 1)
            best = 0
            qx, qy = px[first] - x[k], py[first] - y[k]
            bd = qx * qx + qy * qy  # numpy's ``** 2`` of an array is ``x * x``
            for j in range(1, width):
                qx, qy = px[first + j] - x[k], py[first + j] - y[k]
                d2 = qx * qx + qy * qy
                if d2 < bd:  # argmin: the first of equal values
                    best, bd = j, d2
            vk = pidx[first + best]
            v[k] = vk
            edge = best == 0 or best == width - 1
            if not closed:  # the ends of an open route are real minima
                edge = edge and vk != 0 and vk != nv - 1
            if edge or jump:
                w = nearest_grid(x[k], y[k], gx, gy, x0, y0, cell, nx, ny, start, items,
                                 max_ring)
                if w < 0:
                    redo[k] = True
                    count += 1
                else:
                    v[k] = w
    return count


@_jit
def _clip_scalar(a, lo, hi):
    """numpy's clip with scalar bounds: ``-0.0`` clipped to ``[0, 1]`` stays ``-0.0``."""
    a = a if a >= lo else lo
    return a if a <= hi else hi


@_jit
def _clip_array(a, lo, hi):
    """numpy's clip with array bounds (its ``max(a, lo)`` then ``min(., hi)`` of ``a > lo``
    and ``a < hi``): ``-0.0`` clipped to ``[0, 1]`` becomes ``0.0``."""
    a = a if a > lo else lo
    return a if a < hi else hi


@_jit
def _foot(xk, yk, g, closed, last, sx, sy, sdx, sdy, slen2):
    """The foot of the perpendicular from a point on segment ``g``: the position ``u`` on
    it, the offset from the foot to the point and its squared length."""
    ax, ay, dx, dy = sx[g], sy[g], sdx[g], sdy[g]
    qx, qy = xk - ax, yk - ay
    u = (qx * dx + qy * dy) / slen2[g]
    if closed:
        u = _clip_scalar(u, 0.0, 1.0)
    else:
        u = _clip_array(u, -np.inf if g == 0 else 0.0, np.inf if g == last else 1.0)
    fx, fy = qx - u * dx, qy - u * dy
    return u, fx, fy, fx * fx + fy * fy


@_jit
def project_track(x, y, v, offsets, closed, length, route_s, seglen, sx, sy, sdx, sdy, slen2,
                  back, ahead, step, sg, eg, s, ok):
    """``Route._project_global`` for every sample (into ``sg``, ``eg``), then, path by path
    (``offsets``: the start of each and the end), its globally nearest points unwrapped as
    ``_track`` does (into ``s``) and ``ok[k]`` whether every one of them lies in the tracking
    window ``[s_prev - back, s_prev + ahead + 2 * step]`` (then ``s`` and ``eg`` are path
    ``k``'s answer; else ``_track`` must search). ``step``: :func:`nearest_local`'s."""
    nseg = seglen.size
    last = nseg - 1
    for k in range(x.size):
        vk = v[k]
        if closed:
            g0, g1 = (vk - 1) % nseg, vk % nseg
        else:
            g0, g1 = min(max(vk - 1, 0), last), min(max(vk, 0), last)
        u0, fx0, fy0, d0 = _foot(x[k], y[k], g0, closed, last, sx, sy, sdx, sdy, slen2)
        u1, fx1, fy1, d1 = _foot(x[k], y[k], g1, closed, last, sx, sy, sdx, sdy, slen2)
        if d1 < d0:  # the earlier segment wins a tie
            g0, u0, fx0, fy0, d0 = g1, u1, fx1, fy1, d1
        sk = route_s[g0] + u0 * seglen[g0]
        cross = sdx[g0] * fy0 - sdy[g0] * fx0
        eg[k] = np.copysign(np.sqrt(d0), cross)
        if closed and sk >= length:
            sk = sk - length
        sg[k] = sk
    half = length / 2
    for p in range(offsets.size - 1):
        o, end = offsets[p], offsets[p + 1]
        if end == o:
            ok[p] = True
            continue
        if closed:  # -L/2 <= s < L/2 at the start, then unwrapped
            prev = sg[o] - length if sg[o] >= half else sg[o]
            first = prev
            s[o] = first
            acc = 0.0
            for k in range(o + 1, end):
                cur = sg[k] - length if sg[k] >= half else sg[k]
                acc = acc + (((cur - prev) + half) % length - half)
                prev = cur
                s[k] = first + acc
        else:
            for k in range(o, end):
                s[k] = sg[k]
        good = True
        for k in range(o + 1, end):
            lo = s[k - 1] - back
            hi = s[k - 1] + ahead + 2.0 * step[k]
            if s[k] < lo or s[k] > hi:
                good = False
                break
        ok[p] = good
    return 0


#: whether the kernels can be used (``trialstats.route`` also checks their bits once)
ENABLED = numba is not None and not _UNCACHED
