"""The lane prior's shares: what a predictor fitted to zero-delay drives keeps of a path's
lateral offsets, per horizon.

The predictor's context (the LiDAR's view of the road) pulls the commands' path towards the
lane the way a model trained on drives that keep to it would: by least squares, the offset a
drive reaches ``tau`` later is about :func:`offset_kept` times the offset it has now plus
:func:`drift_kept` times the change the commands' path predicts. ``benchmarks/sim_lane_prior.py``
measures both on the simulator's zero-delay DC trials and fits their horizons
(``prior_offset_s``, ``prior_drift_s``); the guidance applies them
(``trialstats.sim.runner._bound_visible``), and the supervising operator's relaxation uses the
second (:meth:`trialstats.sim.operator.OperatorBatch.supervise`). The context's pull on
the path's curvature, :func:`context_taken`, is measured the same way
(``benchmarks/sim_context.py``) and applied by :func:`trialstats.sim.guidance.shape_by_context`.
"""

from __future__ import annotations

import numpy as np

#: the road is straight where its curvature is below this (1/m: radii above 500 m); the prior
#: acts on straights only
STRAIGHT_KAPPA = 2e-3


def offset_kept(taus: np.ndarray, hold_s: float) -> np.ndarray:
    """The lane prior's share of the path start's offset from the centreline kept ``tau``
    ahead: ``1 / (1 + (tau / T)^2)``, ``T = hold_s`` (0: all of it).

    The least-squares coefficient of the offset a zero-delay drive reaches ``tau`` later on
    the offset it has now (``benchmarks/sim_lane_prior.py``): a driver off the centreline
    stays about there for a while, then drifts back. The form is the precision-weighted
    fusion of an estimate whose error grows in proportion to the horizon with one (the lane)
    whose error does not; they weigh the same at ``T``.

    >>> [round(float(v), 3) for v in offset_kept(np.array([0.0, 1.0, 3.0, 6.0]), 3.0)]
    [1.0, 0.9, 0.5, 0.2]
    """
    return _fused(taus, hold_s)


def drift_kept(taus: np.ndarray, trust_s: float) -> np.ndarray:
    """The lane prior's share of the offset the commands' path adds to its start's, kept
    ``tau`` ahead: ``1 / (1 + (tau / T)^2)``, ``T = trust_s`` (0: all of it).

    The least-squares coefficient of the offset change a zero-delay drive makes ``tau``
    later on the change the commands' path predicts (``benchmarks/sim_lane_prior.py``): the
    commands held (and their trend) foretell the next few tenths of a second, and ever less
    after, because a driver keeps correcting.

    >>> [round(float(v), 3) for v in drift_kept(np.array([0.0, 0.6, 1.2, 2.4]), 1.2)]
    [1.0, 0.8, 0.5, 0.2]
    """
    return _fused(taus, trust_s)


def context_taken(taus: np.ndarray, trust_s: float) -> np.ndarray:
    """The context's share of the path's curvature ``tau`` ahead: ``(tau / T)^2 / (1 + (tau /
    T)^2)``, ``T = trust_s`` (0: none).

    The least-squares weight of the road's curvature (or of straight, on a straight) against
    the commands' in the curvature a zero-delay drive has ``tau`` later
    (``benchmarks/sim_context.py``): the commands foretell the next few tenths of a second,
    the road what the driver will be steering a second or two on. The same fusion as
    :func:`drift_kept`, from the road's side.

    >>> [round(float(v), 3) for v in context_taken(np.array([0.0, 0.5, 1.0, 2.0]), 1.0)]
    [0.0, 0.2, 0.5, 0.8]
    """
    return 1.0 - _fused(taus, trust_s) if trust_s > 0 else np.zeros_like(
        np.asarray(taus), dtype=float)


def horizons(taus: np.ndarray, round_trip: np.ndarray, share: float) -> np.ndarray:
    """The horizons the prior and the context are read at, per path (n, M): ``tau - share x
    D``, at least 0, for paths whose round trip is ``D`` (n,).

    The shares above are least-squares fits over the horizon from the pose the predictor
    sees. A predictor fitted to zero-delay drives (``share`` 0) counts it from there; one
    fitted to drives at the trial's delay has learnt that the operator's latest command acts
    on the vehicle only a round trip after the pose the station sees, so its horizons
    count from then (``share`` 1: the commands' extrapolation is trusted at the point where
    they take effect as at the start of a zero-delay path, and the lane's pull starts there).

    >>> horizons(np.array([0.0, 0.5, 1.0, 2.0]), np.array([0.0, 0.6]), 1.0).tolist()
    [[0.0, 0.5, 1.0, 2.0], [0.0, 0.0, 0.4, 1.4]]
    """
    taus = np.asarray(taus, dtype=float)[None, :]
    return np.maximum(taus - share * np.asarray(round_trip, dtype=float)[:, None], 0.0)


def _fused(taus: np.ndarray, horizon_s: float) -> np.ndarray:
    if horizon_s <= 0:
        return np.ones_like(np.asarray(taus), dtype=float)
    q = np.asarray(taus, dtype=float) / horizon_s
    return 1.0 / (1.0 + q * q)
