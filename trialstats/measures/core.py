"""The driving-performance measures as pure functions on one trial's arrays.

Every function takes the samples of one trial (``t`` in s, the lateral offset ``e`` in m, positive
to the left of the direction of travel, the steering angle in deg, ...) and optionally
``inside``: one bool per *interval* between two samples, True where the interval belongs to the
region of the route being measured (:mod:`trialstats.measures.regions` builds it; None = the
whole trial). Between samples every signal is taken as linear in time, as in
:mod:`trialstats.metrics`, so the time-weighted measures do not depend on the sampling beyond
that interpolation.

The definitions follow SAE J2944 (2015), *Operational definitions of driving performance
measures and statistics*; each docstring states the unit, the definition, the reference and the
options J2944 asks a report to state.
"""

from __future__ import annotations

import functools
import math

import numpy as np

#: the time step of steering entropy (Nakayama et al. 1999)
ENTROPY_STEP_S = 0.15


class MeasureError(ValueError):
    """A measure cannot be computed for this trial: the reason, one line (goes in ``message``)."""


# -- helpers on intervals ----------------------------------------------------------------------
def _inside(t: np.ndarray, inside: np.ndarray | None) -> np.ndarray:
    return np.ones(len(t) - 1, dtype=bool) if inside is None else np.asarray(inside, bool)


def pieces(inside: np.ndarray) -> np.ndarray:
    """Runs of consecutive True intervals as sample ranges ``[i0, i1]`` (samples i0..i1), one
    row per run.

    >>> pieces(np.array([True, True, False, True])).tolist()
    [[0, 2], [3, 4]]
    """
    d = np.diff(np.asarray(inside, bool).astype(np.int8), prepend=0, append=0)
    return np.column_stack([np.flatnonzero(d == 1), np.flatnonzero(d == -1)])


def duration(t: np.ndarray, inside: np.ndarray | None = None) -> float:
    """Time spent in the region (s): the sum of the intervals inside it.

    >>> duration(np.array([0.0, 1.0, 3.0, 6.0]), np.array([True, False, True]))
    4.0
    """
    dt = np.diff(np.asarray(t, float))
    return float(dt.sum()) if inside is None else float(dt[np.asarray(inside, bool)].sum())


def sample_weights(t: np.ndarray, inside: np.ndarray | None = None) -> np.ndarray:
    """Time weights of the samples: the mean of the (inside) intervals on either side.

    Evenly spaced samples weigh the same (so a weighted mean or SD is the plain one); an end
    sample, or one at a region's boundary, takes its one interval; a sample with no interval
    inside weighs 0.

    >>> sample_weights(np.array([0.0, 1.0, 3.0]))
    array([1. , 1.5, 2. ])
    """
    ins = _inside(t, inside)
    dt = np.diff(np.asarray(t, float)) * ins
    total = np.zeros(len(t))
    count = np.zeros(len(t))
    total[:-1] += dt
    total[1:] += dt
    count[:-1] += ins
    count[1:] += ins
    return np.divide(total, count, out=np.zeros(len(t)), where=count > 0)


def _need_time(t: np.ndarray, inside: np.ndarray | None) -> float:
    total = duration(t, inside)
    if not total > 0:
        raise MeasureError("no time in the region (empty region for this trial)")
    return total


# -- lateral position (J2944 section 10.1) ---------------------------------------------------
def mlp(t: np.ndarray, e: np.ndarray, inside: np.ndarray | None = None) -> float:
    """MLP, mean lateral position (m), J2944 10.1.2: ``(1/T) integral e dt`` over the region.

    ``e`` is the signed offset of the logged vehicle reference point from the centreline,
    positive to the left of the direction of travel; time-weighted by
    :func:`sample_weights`, so irregular sampling does not bias it (evenly spaced samples give
    the plain mean). J2944 options stated: reference point = the logged position,
    reference line = the route centreline, time-weighted.

    >>> round(mlp(np.array([0.0, 1.0, 3.0]), np.array([0.0, 1.0, 1.0])), 6)
    0.777778
    """
    _need_time(t, inside)
    w = sample_weights(t, inside)
    return float(np.dot(w, e) / w.sum())


def sdlp(t: np.ndarray, e: np.ndarray, inside: np.ndarray | None = None) -> float:
    """SDLP, standard deviation of lateral position (m), J2944 10.1.3, with N - 1.

    The samples carry their time weights ``w_i`` (:func:`sample_weights`) scaled to sum to
    the number ``N`` of samples with weight (frequency weights), so
    ``SDLP^2 = sum w_i (e_i - MLP)^2 / (N - 1)``: on evenly spaced samples this is the plain
    sample SD with N - 1, and a stretch sampled densely weighs no more than its duration.
    J2944 options stated: reference point = the logged position, N - 1, time-weighted, over the
    region's samples. ``A sin`` over whole periods gives ``A / sqrt(2)`` (for large N).

    >>> round(sdlp(np.arange(5.0), np.array([1.0, -1.0, 1.0, -1.0, 1.0])), 6)
    1.095445
    """
    _need_time(t, inside)
    w = sample_weights(t, inside)
    n = int(np.count_nonzero(w))
    if n < 2:
        raise MeasureError("fewer than two samples in the region")
    w = w * (n / w.sum())
    e = np.asarray(e, float)
    m = float(np.dot(w, e) / n)
    return float(math.sqrt(max(float(np.dot(w, (e - m) ** 2)) / (n - 1), 0.0)))


def edge_episodes(t: np.ndarray, e: np.ndarray, half: float,
                  inside: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Start and end times of the episodes with ``|e| > half``, crossings interpolated.

    ``e`` is linear between samples; where it changes sign between two samples and one of them
    is beyond the edge, the centreline crossing is inserted first so that ``|e|`` is linear on
    each piece. Episodes are cut at the region's boundaries (an episode inside two stretches of
    a region counts in each).

    >>> edge_episodes(np.array([0.0, 1.0, 2.0]), np.array([0.0, 2.0, 0.0]), 1.0)
    (array([0.5]), array([1.5]))
    """
    t = np.asarray(t, float)
    e = np.asarray(e, float)
    starts: list[np.ndarray] = []
    ends: list[np.ndarray] = []
    for i0, i1 in pieces(_inside(t, inside)):
        s0, s1 = episodes_beyond(t[i0:i1 + 1], e[i0:i1 + 1], half)
        starts.append(s0)
        ends.append(s1)
    if not starts:
        return np.empty(0), np.empty(0)
    return np.concatenate(starts), np.concatenate(ends)


def episodes_beyond(t_c: np.ndarray, e_c: np.ndarray,
                    half: float) -> tuple[np.ndarray, np.ndarray]:
    """Start and end times of the episodes with ``|e| > half`` on one stretch of samples, each
    interpolated where ``|e|`` crosses ``half`` (``metrics.max_offroad_s`` uses it too).

    Where ``e`` changes sign between two samples and one of them is beyond the edge, ``|e|``
    is not linear between them (``e`` is): the centreline crossing is inserted first.

    >>> episodes_beyond(np.array([0.0, 1.0, 2.0]), np.array([0.0, 2.0, 0.0]), 1.0)
    (array([0.5]), array([1.5]))
    """
    off = np.abs(e_c) > half
    flip = np.flatnonzero((e_c[:-1] * e_c[1:] < 0) & (off[:-1] | off[1:]))
    if flip.size:
        t_zero = t_c[flip] + (t_c[flip + 1] - t_c[flip]) * e_c[flip] / (e_c[flip] - e_c[flip + 1])
        t_c = np.insert(t_c, flip + 1, t_zero)
        e_c = np.insert(e_c, flip + 1, 0.0)
    g = np.abs(e_c) - half
    on = g > 0
    if not on.any():
        return np.empty(0), np.empty(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cross = t_c[:-1] + (t_c[1:] - t_c[:-1]) * g[:-1] / (g[:-1] - g[1:])
    starts_at = np.flatnonzero(on & np.concatenate([[True], ~on[:-1]]))
    ends_at = np.flatnonzero(on & np.concatenate([~on[1:], [True]]))
    start = np.where(starts_at == 0, t_c[0], cross[np.maximum(starts_at - 1, 0)])
    last = len(t_c) - 1
    end = np.where(ends_at == last, t_c[-1], cross[np.minimum(ends_at, last - 1)])
    return start, end


def lane_departures(t: np.ndarray, e: np.ndarray, lane_width_m: float,
                    vehicle_width_m: float = 0.0,
                    inside: np.ndarray | None = None) -> tuple[int, float]:
    """Lane departures: their number and total time (s), J2944 10.2 (lane exceedance).

    A departure is an episode with any part of the vehicle beyond a lane edge: ``|e| +
    vehicle_width_m / 2 > lane_width_m / 2`` (the vehicle centred on the logged reference point;
    ``vehicle_width_m = 0`` makes it the reference point itself). Start and end interpolated
    between samples. J2944 options stated: lane = the road of ``route.width_m`` unless
    ``lane_width_m`` says otherwise, vehicle width, both edges.

    >>> lane_departures(np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.0, 2.0, 0.0, -2.0]), 2.0)
    (2, 1.5)
    """
    half = lane_width_m / 2.0 - vehicle_width_m / 2.0
    if half <= 0:
        raise MeasureError(f"vehicle_width_m {vehicle_width_m:g} is not narrower than the lane "
                           f"({lane_width_m:g} m)")
    _need_time(t, inside)
    start, end = edge_episodes(t, e, half, inside)
    return len(start), float(np.sum(end - start))


def offroad_time(t: np.ndarray, e: np.ndarray, road_width_m: float,
                 inside: np.ndarray | None = None) -> float:
    """Total time (s) with the reference point off the road, ``|e| > road_width_m / 2``.

    The validity rule's criterion (``max_offroad_s`` is its longest episode), summed over all
    episodes in the region; crossings interpolated.

    >>> offroad_time(np.array([0.0, 1.0, 2.0]), np.array([0.0, 8.0, 0.0]), 8.0)
    1.0
    """
    _need_time(t, inside)
    start, end = edge_episodes(t, e, road_width_m / 2.0, inside)
    return float(np.sum(end - start))


def time_to_line_crossing(t: np.ndarray, e: np.ndarray, lane_width_m: float,
                          vehicle_width_m: float = 0.0,
                          inside: np.ndarray | None = None) -> tuple[float, float]:
    """TLC (s): its median and minimum over the region's samples, first-order approximation.

    van Winsum, de Waard & Brookhuis (2000), the first-order TLC: at each sample the distance
    from the vehicle's side to the lane edge it moves towards, divided by the lateral speed
    ``de/dt`` (central differences in time, ``numpy.gradient``): ``(h - e) / v`` for ``v > 0``,
    ``(h + e) / -v`` for ``v < 0`` with ``h = lane_width_m / 2 - vehicle_width_m / 2``.
    Samples with ``v = 0`` (TLC infinite) and samples already across the edge are left out.
    J2944 options stated: first-order (no curvature, no heading), lane = the road, vehicle
    width, median and minimum over the samples in the region.

    >>> t = np.arange(5.0); e = 0.1 * t
    >>> [round(v, 9) for v in time_to_line_crossing(t, e, 2.0)]
    [8.0, 6.0]
    """
    t = np.asarray(t, float)
    e = np.asarray(e, float)
    h = lane_width_m / 2.0 - vehicle_width_m / 2.0
    v = np.gradient(e, t)
    w = sample_weights(t, inside) > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        tlc = np.where(v > 0, (h - e) / v, (h + e) / -v)
    keep = w & (v != 0) & (np.abs(e) < h)
    if not keep.any():
        raise MeasureError("no sample in the region moves towards a lane edge (TLC undefined)")
    return float(np.median(tlc[keep])), float(np.min(tlc[keep]))


# -- steering ----------------------------------------------------------------------------------
def steering_rate(t: np.ndarray, steer: np.ndarray, inside: np.ndarray | None = None) -> float:
    """Mean absolute steering rate (deg/s): ``(1/T) integral |d steer/dt| dt``.

    With the angle linear between samples this is the total variation ``sum |d steer|`` over
    the region divided by its duration. J2944 options stated: no filtering, time-weighted.

    >>> steering_rate(np.array([0.0, 1.0, 2.0]), np.array([0.0, 4.0, 2.0]))
    3.0
    """
    total = _need_time(t, inside)
    d = np.abs(np.diff(np.asarray(steer, float)))
    return float(d[_inside(t, inside)].sum() / total)


def butterworth2(cutoff_hz: float, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """The second-order digital Butterworth low-pass ``(b, a)``: the bilinear transform of the
    analog prototype with the cut-off pre-warped, ``K = tan(pi fc / fs)``, as
    ``scipy.signal.butter(2, fc, fs=fs)`` designs it (the test compares the two).

    >>> b, a = butterworth2(0.6, 20.0)
    >>> round(float(b.sum() / a.sum()), 12)  # unit gain at 0 Hz
    1.0
    """
    k = math.tan(math.pi * cutoff_hz / fs_hz)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b = np.array([k * k, 2 * k * k, k * k]) * norm
    a = np.array([1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm])
    return b, a


def _lfilter2(b: np.ndarray, a: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """A second-order IIR filter with initial state ``zi`` (direct form II transposed, as
    ``scipy.signal.lfilter``), as one banded solve: ``y_n + a1 y_(n-1) + a2 y_(n-2) =
    b0 x_n + b1 x_(n-1) + b2 x_(n-2)``, the state entering the first two equations. (A
    block-wise split into the two complex poles with cumulative sums was no faster.)"""
    from scipy.linalg import solve_banded  # imported with scipy.spatial already

    rhs = np.convolve(x, b)[:len(x)]
    rhs[0] += zi[0]
    rhs[1] += zi[1]
    ab = np.zeros((3, len(x)))
    ab[0] = 1.0
    ab[1, :-1] = a[1]
    ab[2, :-2] = a[2]
    return solve_banded((2, 0), ab, rhs, check_finite=False)


def butterworth_lowpass(signal: np.ndarray, fs_hz: float, cutoff_hz: float) -> np.ndarray:
    """``signal`` low-pass filtered forwards and backwards (zero phase) by the second-order
    Butterworth filter :func:`butterworth2`.

    What Markkula & Engström's reference implementation does with MATLAB's ``butter`` and
    ``filtfilt``, and with scipy's defaults: the signal extended by odd reflection of 9 samples
    at each end, the filter started in its steady state for the first value, run forwards, then
    backwards. Written here, not with ``scipy.signal``, because importing that package costs
    more CPU than filtering every trial of a study (benchmarks/bench_measures.py); the test
    compares the two. Raises :class:`MeasureError` if the cut-off is not below the Nyquist
    frequency or the signal is too short for the padding.
    """
    if not cutoff_hz < fs_hz / 2.0:
        raise MeasureError(f"sampling rate {fs_hz:.3g} Hz too low for the {cutoff_hz:g} Hz "
                           f"low-pass filter (needs more than {2 * cutoff_hz:g} Hz)")
    x = np.asarray(signal, float)
    pad = 9  # scipy's default: 3 * max(len(a), len(b))
    if len(x) <= pad:
        raise MeasureError(f"{len(x)} samples, too few for the low-pass filter")
    b, a = _butter2(cutoff_hz, fs_hz)
    zi = _steady_state(b, a)
    ext = np.concatenate([2 * x[0] - x[pad:0:-1], x, 2 * x[-1] - x[-2:-pad - 2:-1]])
    y = _lfilter2(b, a, ext, zi * ext[0])
    y = _lfilter2(b, a, y[::-1], zi * y[-1])[::-1]
    return y[pad:-pad]


def _steady_state(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The state of the filter after a unit step forever (``scipy.signal.lfilter_zi``):
    ``z0 = b1 + b2 - (a1 + a2) * y`` and ``z1 = b2 - a2 * y`` with ``y = sum b / sum a``."""
    y = b.sum() / a.sum()
    return np.array([b[1] + b[2] - (a[1] + a[2]) * y, b[2] - a[2] * y])


@functools.lru_cache(maxsize=64)
def _butter2(cutoff_hz: float, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    return butterworth2(cutoff_hz, fs_hz)


def stationary_points(theta: np.ndarray) -> np.ndarray:
    """Indices of the stationary points of a sampled signal (Markkula & Engström 2006).

    With ``d_0 = 0`` and ``d_k = theta_k - theta_(k-1)``, sample ``k`` (of ``0 .. n-2``) is a
    stationary point where ``d`` changes sign between ``k`` and ``k + 1`` or ``d_k = 0`` (so
    the first sample always is one), as in the reference implementation.

    >>> stationary_points(np.array([0.0, 1.0, 2.0, 1.0, 0.0, 1.0]))
    array([0, 2, 4])
    """
    theta = np.asarray(theta, float)
    d = np.concatenate([[0.0], np.diff(theta)])
    sd = np.sign(d)
    return np.flatnonzero((np.abs(sd[:-1] - sd[1:]) == 2) | (d[:-1] == 0))


def upward_reversals(theta: np.ndarray, extrema: np.ndarray, gap_deg: float) -> int:
    """The number of upward reversals larger than ``gap_deg`` among the stationary points.

    Markkula & Engström (2006): walk the stationary points keeping the lowest one since the
    last reversal; a point more than ``gap_deg`` above it is a reversal (and the new start).
    Applied to ``-theta`` it counts the downward reversals.

    >>> upward_reversals(np.array([0.0, 5.0, 1.0, 3.0, -1.0, 4.0]), np.arange(6), 3.0)
    2
    """
    count = 0
    if len(extrema) == 0:
        return 0
    low = theta[extrema[0]]
    for k in extrema[1:]:
        v = theta[k]
        if v - low > gap_deg:
            count += 1
            low = v
        elif v <= low:
            low = v
    return count


def uniform_grid(t: np.ndarray, step_s: float) -> np.ndarray:
    """Times ``t_0, t_0 + step, ...`` up to the last sample (from the trial's first sample)."""
    t = np.asarray(t, float)
    n = math.floor((t[-1] - t[0]) / step_s + 1e-9) + 1
    return t[0] + step_s * np.arange(n)


def steering_reversal_rate(t: np.ndarray, steer: np.ndarray, *, cutoff_hz: float = 0.6,
                           gap_deg: float = 3.0, resample_hz: float | None = None,
                           inside: np.ndarray | None = None) -> float:
    """SRR, steering (wheel) reversal rate (reversals per minute), Markkula & Engström (2006).

    As standardised in J2944: the angle, resampled by linear interpolation to ``resample_hz``
    (default: the log's median sampling rate) from the first sample, is low-pass filtered by a
    second-order Butterworth filter at ``cutoff_hz`` applied forwards and backwards; its
    stationary points (:func:`stationary_points`) are searched for upward and downward reversals
    larger than ``gap_deg`` (:func:`upward_reversals`; the reference implementation's strict
    ``>``); the count divided by the time in the region, per minute. The whole trial is filtered;
    in a region the reversals are counted on each stretch's own stationary points. J2944 options
    stated: ``cutoff_hz`` (0.6 Hz with a 3 deg gap for visual load, 2 Hz with 0.1 deg for
    cognitive load), ``gap_deg``, filter order 2, zero-phase, the rate per minute.
    """
    t = np.asarray(t, float)
    steer = np.asarray(steer, float)
    total = _need_time(t, inside)
    dt = np.diff(t)
    fs = float(resample_hz) if resample_hz else 1.0 / float(np.median(dt))
    grid = uniform_grid(t, 1.0 / fs)
    filtered = butterworth_lowpass(np.interp(grid, t, steer), fs, cutoff_hz)
    keep_runs: list[tuple[int, int]] | np.ndarray
    if inside is None:
        keep_runs = [(0, len(grid) - 1)]
    else:
        # a grid sample belongs to the region when the interval of the log holding it does
        k = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(dt) - 1)
        keep_runs = pieces(np.asarray(inside, bool)[k][:-1] & np.asarray(inside, bool)[k][1:])
    extrema = stationary_points(filtered)
    count = 0
    for i0, i1 in keep_runs:
        ex = extrema[(extrema >= i0) & (extrema <= i1)]
        count += upward_reversals(filtered, ex, gap_deg)
        count += upward_reversals(-filtered, ex, gap_deg)
    return float(count / total * 60.0)


def entropy_errors(t: np.ndarray, steer: np.ndarray, step_s: float = ENTROPY_STEP_S,
                   inside: np.ndarray | None = None) -> np.ndarray:
    """The prediction errors of steering entropy (deg), Nakayama et al. (1999).

    The angle is resampled by linear interpolation every ``step_s`` (0.15 s) from the trial's
    first sample; each value from the fourth on is predicted by a second-order Taylor expansion
    of the three before it, ``p_n = th_(n-1) + (th_(n-1) - th_(n-2)) + ((th_(n-1) - th_(n-2)) -
    (th_(n-2) - th_(n-3))) / 2``, and the error is ``th_n - p_n``. In a region only the errors
    at grid times inside it are kept.

    >>> np.abs(entropy_errors(np.array([0.0, 0.6]), np.array([0.0, 0.6]))).max() < 1e-12
    np.True_
    """
    t = np.asarray(t, float)
    grid = uniform_grid(t, step_s)
    th = np.interp(grid, t, np.asarray(steer, float))
    if len(th) < 4:
        return np.empty(0)
    pred = th[2:-1] + (th[2:-1] - th[1:-2]) + 0.5 * ((th[2:-1] - th[1:-2]) - (th[1:-2] - th[:-3]))
    err = th[3:] - pred
    if inside is not None:
        dt = np.diff(t)
        k = np.clip(np.searchsorted(t, grid[3:], side="right") - 1, 0, len(dt) - 1)
        err = err[np.asarray(inside, bool)[k]]
    return err


def entropy_alpha(baseline_errors: np.ndarray) -> float:
    """alpha: the 90th percentile of the absolute baseline prediction errors (numpy's default
    linear percentile), so that 90 % of the baseline errors lie within +-alpha (Nakayama et al.
    1999).

    >>> entropy_alpha(np.arange(-10.0, 11.0))
    9.0
    """
    return float(np.percentile(np.abs(np.asarray(baseline_errors, float)), 90))


def steering_entropy(errors: np.ndarray, alpha: float) -> float:
    """Steering entropy ``H = -sum p_i log_9 p_i`` over the nine bins of Nakayama et al. (1999).

    The bins of the prediction errors have edges at ``-5a, -2.5a, -a, -0.5a, 0.5a, a, 2.5a,
    5a`` (the outer two open), ``a`` = :func:`entropy_alpha` of the same subject's
    baseline-condition errors; ``0 log 0 = 0``. Dimensionless, 0 (all in one bin) to 1 (even).
    J2944 options stated: step 0.15 s, second-order Taylor prediction, alpha from the baseline
    condition, nine bins, log base 9.

    >>> steering_entropy(np.array([-6.0, -3.0, -2.0, -0.7, 0.0, 0.7, 2.0, 3.0, 6.0]), 1.0)
    1.0
    """
    errors = np.asarray(errors, float)
    if errors.size == 0:
        raise MeasureError("no steering prediction errors in the region")
    if not alpha > 0:
        raise MeasureError("alpha is 0: the baseline steering never varies")
    edges = alpha * np.array([-5.0, -2.5, -1.0, -0.5, 0.5, 1.0, 2.5, 5.0])
    counts = np.bincount(np.searchsorted(edges, errors, side="left"), minlength=9)
    p = counts[counts > 0] / errors.size
    return float(-np.sum(p * np.log(p)) / math.log(9.0))


# -- speed ---------------------------------------------------------------------------------------
def speed_stats(t: np.ndarray, x: np.ndarray, y: np.ndarray,
                inside: np.ndarray | None = None) -> tuple[float, float]:
    """Mean and SD of speed (km/h) over the region, from the path.

    The speed of each interval is its chord length over its duration; the mean is
    time-weighted (path length / time), the SD weights the intervals by their durations scaled
    to sum to their number ``N`` and divides by ``N - 1``. J2944 options stated: speed from
    the logged positions (not a speedometer), time-weighted, N - 1.

    >>> speed_stats(np.array([0.0, 1.0, 2.0]), np.array([0.0, 10.0, 30.0]), np.zeros(3))
    (54.0, 25.455844122715714)
    """
    total = _need_time(t, inside)
    ins = _inside(t, inside)
    dt = np.diff(np.asarray(t, float))[ins]
    dist = np.hypot(np.diff(x), np.diff(y))[ins]
    mean = float(dist.sum() / total)
    v = dist / dt
    n = len(v)
    if n < 2:
        return mean * 3.6, float("nan")
    w = dt * (n / dt.sum())
    sd = math.sqrt(max(float(np.dot(w, (v - mean) ** 2)) / (n - 1), 0.0))
    return mean * 3.6, sd * 3.6


# -- gaze (normalized screen coordinates, x 0..1 left to right, y 0..1 top to bottom) ----------
def _valid(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    return np.isfinite(gx) & np.isfinite(gy)


def gaze_valid_share(gx: np.ndarray, gy: np.ndarray) -> float:
    """Share of gaze samples with both coordinates present (0-1); blinks and lost tracks are
    the missing ones. J2944 does not define it; it qualifies every other gaze measure.

    >>> gaze_valid_share(np.array([0.5, np.nan, 0.4, 0.5]), np.array([0.5, np.nan, 0.5, 0.5]))
    0.75
    """
    if len(gx) == 0:
        raise MeasureError("no gaze samples in the region")
    return float(_valid(gx, gy).mean())


def gaze_dispersion(g: np.ndarray) -> float:
    """SD (N - 1) of one gaze coordinate over the valid samples (screen units, 0-1): the
    horizontal or vertical gaze dispersion (Victor et al. 2005 use its SD likewise).

    >>> round(gaze_dispersion(np.array([0.4, 0.6, np.nan])), 9)
    0.141421356
    """
    g = np.asarray(g, float)
    g = g[np.isfinite(g)]
    if g.size < 2:
        raise MeasureError("fewer than two valid gaze samples in the region")
    return float(np.std(g, ddof=1))


def percent_road_centre(gx: np.ndarray, gy: np.ndarray, centre: tuple[float, float],
                        radius: float) -> float:
    """PRC (%): the share of valid gaze samples within ``radius`` of the road-centre point.

    After Victor, Harbluk & Engström (2005), on gaze samples rather than fixations, with the
    road centre a fixed screen point (``centre``, screen units) and the circle's ``radius`` in
    screen units (normalized by the screen width horizontally, its height vertically).

    >>> gx, gy = np.array([0.5, 0.55, 0.9]), np.array([0.5, 0.5, 0.5])
    >>> round(percent_road_centre(gx, gy, (0.5, 0.5), 0.1), 6)
    66.666667
    """
    ok = _valid(gx, gy)
    if not ok.any():
        raise MeasureError("no valid gaze sample in the region")
    d2 = (gx[ok] - centre[0]) ** 2 + (gy[ok] - centre[1]) ** 2
    return float(100.0 * np.mean(d2 <= radius * radius))


def dwell_share(gx: np.ndarray, gy: np.ndarray, rect: tuple[float, float, float, float]) -> float:
    """Share of valid gaze samples (0-1) inside the AOI rectangle ``(x0, y0, x1, y1)``
    (screen units, edges included): the dwell share of ISO 15007 on samples.

    >>> dwell_share(np.array([0.1, 0.5, 0.9]), np.array([0.1, 0.5, 0.9]), (0.0, 0.0, 0.5, 0.5))
    0.6666666666666666
    """
    ok = _valid(gx, gy)
    if not ok.any():
        raise MeasureError("no valid gaze sample in the region")
    x, y = gx[ok], gy[ok]
    x0, y0, x1, y1 = rect
    return float(np.mean((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)))


def fixations_ivt(t: np.ndarray, gx: np.ndarray, gy: np.ndarray, *,
                  velocity_threshold: float, min_duration_s: float) -> tuple[int, float]:
    """Fixations by the velocity-threshold identification I-VT: their count and mean
    duration (s), Salvucci & Goldberg (2000).

    The point-to-point velocity of each interval between two valid samples (screen units per
    second); a run of consecutive intervals below ``velocity_threshold`` is a fixation (a
    missing sample or a faster interval ends it), kept if it lasts at least ``min_duration_s``
    (from its first to its last sample).
    Written here rather than with pymovements: that package works in pixels or degrees on its
    own data frame (polars), and the companion has normalized screen coordinates.

    >>> t = np.arange(10) * 0.1
    >>> gx = np.array([0.1, 0.1, 0.1, 0.1, 0.5, 0.9, 0.9, 0.9, 0.9, 0.9]); gy = np.zeros(10)
    >>> n, mean = fixations_ivt(t, gx, gy, velocity_threshold=1.0, min_duration_s=0.2)
    >>> n, round(mean, 9)
    (2, 0.35)
    """
    t = np.asarray(t, float)
    ok = _valid(gx, gy)
    if len(t) < 2 or not ok.any():
        raise MeasureError("no valid gaze sample in the region")
    with np.errstate(invalid="ignore"):
        v = np.hypot(np.diff(gx), np.diff(gy)) / np.diff(t)
    slow = (v < velocity_threshold) & ok[:-1] & ok[1:]  # per interval
    runs = pieces(slow)
    durations = t[runs[:, 1]] - t[runs[:, 0]]
    kept = durations[durations >= min_duration_s - 1e-12]
    if not kept.size:
        return 0, float("nan")
    return int(kept.size), float(np.mean(kept))
