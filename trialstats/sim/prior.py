"""The lane prior's shares: what a predictor fitted to zero-delay drives keeps of a path's
lateral offsets, per horizon.

The predictor's context (the LiDAR's view of the road) pulls the commands' path towards the
lane the way a model trained on drives that keep to it would: by least squares, the offset a
drive reaches ``tau`` later is about :func:`offset_kept` times the offset it has now plus
:func:`drift_kept` times the change the commands' path predicts. ``benchmarks/sim_lane_prior.py``
measures both on the simulator's zero-delay DC trials and fits their horizons
(``prior_offset_s``, ``prior_drift_s``); the guidance applies them
(:func:`trialstats.sim.guidance.lane_prior`), and the supervising operator's relaxation uses the
second (:meth:`trialstats.sim.operator.OperatorBatch.supervise`).
"""

from __future__ import annotations

import numpy as np


def offset_kept(taus: np.ndarray, hold_s: float) -> np.ndarray:
    """The lane prior's share of the path start's offset from the centreline kept ``tau``
    ahead: ``1 / (1 + (tau / T)^4)``, ``T = hold_s`` (0: all of it).

    The least-squares coefficient of the offset a zero-delay drive reaches ``tau`` later on
    the offset it has now (``benchmarks/sim_lane_prior.py``): a driver off the centreline
    stays about there for a second or two, then drifts back.

    >>> [round(float(v), 3) for v in offset_kept(np.array([0.0, 1.0, 2.0, 3.0]), 2.0)]
    [1.0, 0.941, 0.5, 0.165]
    """
    if hold_s <= 0:
        return np.ones_like(taus, dtype=float)
    return 1.0 / (1.0 + (taus / hold_s) ** 4)


def drift_kept(taus: np.ndarray, trust_s: float) -> np.ndarray:
    """The lane prior's share of the offset the commands' path adds to its start's, kept
    ``tau`` ahead: ``exp(-tau / T)``, ``T = trust_s`` (0: all of it).

    The least-squares coefficient of the offset change a zero-delay drive makes ``tau``
    later on the change the commands' path predicts (``benchmarks/sim_lane_prior.py``): the
    commands held (and their trend) foretell the next few tenths of a second, and ever less
    after, because a driver keeps correcting.

    >>> [round(float(v), 3) for v in drift_kept(np.array([0.0, 1.1, 2.2]), 1.1)]
    [1.0, 0.368, 0.135]
    """
    if trust_s <= 0:
        return np.ones_like(taus, dtype=float)
    return np.exp(-np.asarray(taus, dtype=float) / trust_s)
