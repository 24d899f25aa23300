"""Fast look-ups on the route for the simulator's inner loop.

:class:`~trialstats.route.Route` is the geometry the analysis uses; the simulator asks it the
same questions tens of thousands of times per trial, where ``searchsorted`` and the windowed
projection dominate the run time. :class:`RoadTable` resamples the same centreline on a uniform
grid of arc length (so a look-up is an index, not a search) and projects points with a few
Newton steps from a nearby guess (the vehicle moves at most a few metres between calls). With
numba, :meth:`RoadTable.frame`, :meth:`~RoadTable.curvature` and :meth:`~RoadTable.project` run
as compiled loops (:mod:`trialstats.sim.kernels`; the same bits as the numpy code).

>>> from trialstats.protocol import load_protocol, bundled_protocol_path
>>> from trialstats.route import Route
>>> road = RoadTable(Route.from_protocol(load_protocol(bundled_protocol_path())))
>>> s, e = road.project(np.array([10.0]), np.array([1.0]), np.array([9.0]))
>>> round(float(s[0]), 6), round(float(e[0]), 6)
(10.0, 1.0)
"""

from __future__ import annotations

import numpy as np

from trialstats.route import Route
from trialstats.sim import kernels

GRID_M = 0.05  # grid spacing: far below the route's own 0.25 m vertex spacing


class RoadTable:
    """The route's centreline, heading and curvature on a uniform arc-length grid."""

    def __init__(self, route: Route, step: float = GRID_M) -> None:
        self.length = route.length
        self.width_m = route.width_m
        self.closed = route.closed
        n = int(np.ceil(route.length / step)) + 1
        self.step = route.length / (n - 1)
        s = np.arange(n) * self.step
        xy = route.point_at(s)
        self.x, self.y = xy[:, 0].copy(), xy[:, 1].copy()
        # heading and curvature sampled at the cell centres, so a cell is one constant value
        mid = np.minimum(s + 0.5 * self.step, route.length - 1e-9)
        h = np.unwrap(route.heading_at(mid))
        self.cos_h, self.sin_h = np.cos(h), np.sin(h)
        self.kappa = route.curvature_at(mid)
        self.n = n

    def _index(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = s / self.step
        # NaN or +-inf has no cell: the compiled look-up raises the same (kernels._road_cell),
        # not numpy's IndexError for the integer a NaN is cast to (nor, on an open road, the
        # table's end for an infinite one)
        if not np.isfinite(u).all():
            raise FloatingPointError(kernels.NONFINITE_ARC)
        if self.closed:
            u = np.mod(u, self.n - 1)
        else:
            u = np.clip(u, 0.0, self.n - 1 - 1e-9)
        i = u.astype(np.int64)
        return i, u - i

    def frame(self, s: np.ndarray) -> tuple[np.ndarray, ...]:
        """Centreline point, heading cosine and sine, and curvature at arc length ``s``."""
        s = np.asarray(s, dtype=float)
        if not kernels.ENABLED:
            return self._frame_numpy(s)
        flat = np.ascontiguousarray(s).ravel()
        out = [np.empty(flat.size) for _ in range(5)]
        kernels.road_frame(flat, self.x, self.y, self.cos_h, self.sin_h, self.kappa, self.step,
                           self.n, self.closed, *out)
        return tuple(o.reshape(s.shape) for o in out)

    def _frame_numpy(self, s: np.ndarray) -> tuple[np.ndarray, ...]:
        i, f = self._index(s)
        x = self.x[i] + f * (self.x[i + 1] - self.x[i])
        y = self.y[i] + f * (self.y[i + 1] - self.y[i])
        return x, y, self.cos_h[i], self.sin_h[i], self.kappa[i]

    def point(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y, *_ = self.frame(s)
        return x, y

    def curvature(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if not kernels.ENABLED:
            i, _ = self._index(s)
            return self.kappa[i]
        flat = np.ascontiguousarray(s).ravel()
        out = np.empty(flat.size)
        kernels.road_curvature(flat, self.kappa, self.step, self.n, self.closed, out)
        return out.reshape(s.shape)

    def project(self, x: np.ndarray, y: np.ndarray, s_guess: np.ndarray,
                iterations: int = 3) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and signed lateral offset (left > 0) of points near ``s_guess``.

        Newton steps on the along-track offset; the result keeps the unwrapped scale of
        ``s_guess`` (on a closed loop it may exceed ``L``).
        """
        if not kernels.ENABLED:
            return self._project_numpy(x, y, s_guess, iterations)
        xb, yb, sb = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float),
                                         np.asarray(s_guess, dtype=float))
        shape = sb.shape
        s_out, e_out = np.empty(sb.size), np.empty(sb.size)
        kernels.road_project(np.ascontiguousarray(xb).ravel(), np.ascontiguousarray(yb).ravel(),
                             np.ascontiguousarray(sb).ravel(), iterations, self.x, self.y,
                             self.cos_h, self.sin_h, self.kappa, self.step, self.n, self.closed,
                             s_out, e_out)
        return s_out.reshape(shape), e_out.reshape(shape)

    def _project_numpy(self, x: np.ndarray, y: np.ndarray, s_guess: np.ndarray,
                       iterations: int = 3) -> tuple[np.ndarray, np.ndarray]:
        s = np.array(s_guess, dtype=float)
        for _ in range(iterations):
            cx, cy, c, sn, k = self._frame_numpy(s)
            dx, dy = x - cx, y - cy
            along = dx * c + dy * sn
            e = dy * c - dx * sn
            s = s + np.clip(along / np.maximum(1.0 - k * e, 0.2), -20.0, 20.0)
        cx, cy, c, sn, _ = self._frame_numpy(s)
        return s, (y - cy) * c - (x - cx) * sn
