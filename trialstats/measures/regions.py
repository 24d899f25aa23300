"""Route regions: stretches of the route's arc length ``s`` a measure is computed over.

``roi`` of a ``[metrics]`` entry names one: ``"all"`` (the whole trial, start to finish),
``"curves"`` (every curve of the route, from its start to its end), ``"straights"`` (everything
else, including what lies before the start line or past the finish), ``"curve_entries"`` /
``"curve_exits"`` (``roi_length_m`` metres centred on each curve's start / end) or
``[from_s, to_s]`` (metres along the centreline, inside ``[0, L]``). ``curves`` and
``straights`` partition the trial: a time over the two sums to the time over ``all``.

A trial's samples are cut where ``s`` crosses a boundary of the region (the crossing interpolated
linearly in time, as every signal is between samples), so an interval between two samples lies
wholly inside or outside the region; :func:`region_view` returns the cut arrays and the
``inside`` mask of their intervals.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

REGION_KINDS = ("all", "curves", "straights", "curve_entries", "curve_exits")
#: crossings of a boundary closer than this to a sample are that sample (s)
SNAP_S = 1e-9
#: the default length of a curve entry / exit window (m)
DEFAULT_ROI_LENGTH_M = 20.0


def region_intervals(roi: str | tuple[float, float], curves: list[tuple[float, float]],
                     length: float, roi_length_m: float = DEFAULT_ROI_LENGTH_M) -> np.ndarray:
    """The region as sorted, disjoint ``[lo, hi]`` rows of arc length (``inf`` allowed).

    ``curves`` are the route's ``(start_s, end_s)``. Raises ``ValueError`` with the reason for
    an explicit interval outside ``[0, length]`` or a route without curves for a curve region.

    >>> region_intervals("straights", [(10.0, 20.0)], 50.0).tolist()
    [[-inf, 10.0], [20.0, inf]]
    >>> region_intervals("curve_entries", [(10.0, 20.0)], 50.0, 4.0).tolist()
    [[8.0, 12.0]]
    """
    if roi == "all":
        return np.array([[-np.inf, np.inf]])
    if isinstance(roi, tuple):
        lo, hi = roi
        if not (0.0 <= lo < hi <= length):
            raise ValueError(f"[{lo:g}, {hi:g}] is not inside the route (0 to {length:.6g} m, "
                             "from < to)")
        return np.array([[lo, hi]])
    if not curves:
        raise ValueError(f"'{roi}': the route has no curves")
    if roi == "curves":
        return _merge(np.array(curves, dtype=float))
    if roi == "straights":
        c = _merge(np.array(curves, dtype=float))
        edges = np.concatenate([[-np.inf], c.ravel(), [np.inf]]).reshape(-1, 2)
        return edges[edges[:, 1] > edges[:, 0]]
    at = np.array([c[0] if roi == "curve_entries" else c[1] for c in curves])
    half = roi_length_m / 2.0
    return _merge(np.column_stack([at - half, at + half]))


def _merge(iv: np.ndarray) -> np.ndarray:
    iv = iv[np.argsort(iv[:, 0])]
    out = [list(iv[0])]
    for lo, hi in iv[1:]:
        if lo <= out[-1][1]:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return np.array(out, dtype=float)


def region_view(arrays: Mapping[str, np.ndarray], intervals: np.ndarray
                ) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """``arrays`` (``t``, ``s`` and any other signals, sample-aligned) cut at the region's
    boundaries, and the ``inside`` mask of the cut arrays' intervals (None for ``all``).

    >>> a = {"t": np.array([0.0, 1.0]), "s": np.array([0.0, 10.0])}
    >>> cut, inside = region_view(a, np.array([[5.0, np.inf]]))
    >>> cut["t"].tolist(), inside.tolist()
    ([0.0, 0.5, 1.0], [False, True])
    """
    if np.isinf(intervals[0, 0]) and np.isinf(intervals[0, 1]):
        return dict(arrays), None
    t, s = arrays["t"], arrays["s"]
    bounds = np.unique(intervals[np.isfinite(intervals)])
    # the intervals between two samples that hold a boundary strictly inside (few: visit only
    # those, found by where each end falls among the sorted boundaries)
    lo, hi = np.minimum(s[:-1], s[1:]), np.maximum(s[:-1], s[1:])
    first = np.searchsorted(bounds, lo, side="right")
    last = np.searchsorted(bounds, hi, side="left")
    ks, fracs = [], []
    for i in np.flatnonzero(last > first):
        ks.append(np.full(last[i] - first[i], i))
        # where along the interval each boundary lies, in time order
        fracs.append(np.sort((bounds[first[i]:last[i]] - s[i]) / (s[i + 1] - s[i])))
    cut = dict(arrays)
    if ks:
        k, f = np.concatenate(ks), np.concatenate(fracs)
        dt = t[k + 1] - t[k]
        # a crossing within rounding of a sample would make an interval of ~0 s whose sample
        # weights (measures.core.sample_weights) then jump: the sample is the boundary
        keep = (f * dt > SNAP_S) & ((1 - f) * dt > SNAP_S)
        k, f = k[keep], f[keep]
        # the crossings inserted into every signal, each linear between its two samples
        cut = {name: np.insert(v, k + 1, v[k] + f * (v[k + 1] - v[k]))
               for name, v in arrays.items()}
    mid = 0.5 * (cut["s"][:-1] + cut["s"][1:])
    inside = np.zeros(len(mid), dtype=bool)
    for lo, hi in intervals:
        inside |= (mid >= lo) & (mid <= hi)
    return cut, inside


def time_inside(t_trial: np.ndarray, inside: np.ndarray | None, times: np.ndarray) -> np.ndarray:
    """Which of ``times`` (e.g. gaze samples) fall in the trial's time span and, for a region,
    in one of its inside intervals."""
    times = np.asarray(times, float)
    ok = (times >= t_trial[0]) & (times <= t_trial[-1])
    if inside is None:
        return ok
    k = np.clip(np.searchsorted(t_trial, times, side="right") - 1, 0, len(inside) - 1)
    return ok & inside[k]
