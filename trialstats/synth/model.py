"""The truth of a synthetic within-subject design: cell means, covariance over cells, batches.

A subject's vector of cell values (one per cell of the full factorial, C order over the factors)
is drawn from a multivariate normal ``N(mu, Sigma)``. ``mu`` comes from :func:`cell_means`
(grand mean + main effects + interaction); ``Sigma`` from the covariance builders below, which
add up: a subject random intercept (``subject_sd**2 * J``), random slopes on a factor, and the
residual (subject x cell) part -- independent (compound symmetry overall: sphericity holds) or
autoregressive / unequal variances (sphericity broken).

>>> import numpy as np
>>> d = WithinDesign.from_levels({"method": ["DC", "PTGC"], "delay_ms": [200, 400, 600]})
>>> d.shape, d.sources
((2, 3), ['method', 'delay_ms', 'method:delay_ms'])
>>> mu = cell_means(d, 10.0, main={"method": [1.0, -1.0]})
>>> Y = simulate_batch(mu, compound_symmetry(d.n_cells, 2.0, 1.0), n=9, batch=4,
...                    rng=np.random.default_rng(0))
>>> Y.shape
(4, 9, 2, 3)
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from trialstats.errors import UsageError
from trialstats.protocol import all_numeric

if TYPE_CHECKING:
    from trialstats.protocol import Protocol

Level = str | int | float


@dataclass(frozen=True)
class WithinDesign:
    """A full-factorial within-subject design: factor names and their levels, in order."""

    names: tuple[str, ...]
    levels: tuple[tuple[Level, ...], ...]

    @classmethod
    def from_levels(cls, factors: Mapping[str, Sequence[Level]]) -> WithinDesign:
        """Build from ``{factor name: levels}`` (insertion order is the factor order)."""
        names = tuple(factors)
        levels = tuple(tuple(v) for v in factors.values())
        if not names or any(len(lv) < 2 for lv in levels):
            raise UsageError("a within design needs at least one factor with >= 2 levels each")
        return cls(names, levels)

    @classmethod
    def from_protocol(cls, protocol: Protocol) -> WithinDesign:
        """The factorial part of a protocol's design (the baseline cell is outside it)."""
        return cls.from_levels({f.name: f.levels for f in protocol.design.factors})

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(lv) for lv in self.levels)

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.shape))

    @property
    def sources(self) -> list[str]:
        """ANOVA sources: main effects, then interactions by order ('A', 'B', 'A:B', ...)."""
        out = []
        for r in range(1, len(self.names) + 1):
            out += [":".join(c) for c in itertools.combinations(self.names, r)]
        return out

    def cells(self) -> list[tuple[Level, ...]]:
        """The cells in C order (the order of the flattened covariance)."""
        return list(itertools.product(*self.levels))

    def df1(self, source: str) -> int:
        return int(np.prod([self.shape[self.names.index(f)] - 1 for f in source.split(":")]))

    def contrast(self, source: str) -> np.ndarray:
        """Orthonormal contrast matrix ``C`` (df1 x n_cells) of an effect.

        Kronecker product, factor by factor, of an orthonormal Helmert basis (for the factors in
        the effect) or a normalized averaging row ``1/sqrt(k)`` (for the others). ``C @ mu``
        are the effect's coordinates; ``C @ 1 = 0`` and ``C @ C.T = I``.
        """
        parts = set(source.split(":"))
        unknown = parts - set(self.names)
        if unknown:
            raise KeyError(f"unknown factor(s) {sorted(unknown)} in effect {source!r}")
        mat = np.ones((1, 1))
        for name, k in zip(self.names, self.shape, strict=True):
            block = helmert(k) if name in parts else np.full((1, k), 1.0 / np.sqrt(k))
            mat = np.kron(mat, block)
        return mat


def helmert(k: int) -> np.ndarray:
    """Orthonormal Helmert contrasts: (k-1) x k, rows orthonormal and orthogonal to ones.

    >>> H = helmert(3)
    >>> bool(np.allclose(H @ H.T, np.eye(2)) and np.allclose(H.sum(axis=1), 0))
    True
    """
    h = np.zeros((k - 1, k))
    for i in range(1, k):
        h[i - 1, :i] = 1.0
        h[i - 1, i] = -float(i)
        h[i - 1] /= np.sqrt(i * (i + 1))
    return h


def cell_means(design: WithinDesign, grand_mean: float,
               main: Mapping[str, Sequence[float]] | None = None,
               interaction: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
    """Cell means ``grand_mean + sum of main effects + interactions``, shape ``design.shape``.

    ``main`` maps a factor to one deviation per level; ``interaction`` maps a source like
    ``'A:B'`` to an array over those factors' levels (in design order).

    >>> d = WithinDesign.from_levels({"A": [1, 2], "B": [1, 2]})
    >>> cell_means(d, 1.0, main={"B": [0.0, 2.0]}, interaction={"A:B": [[0, 0], [0, 1]]})
    array([[1., 3.],
           [1., 4.]])
    """
    mu = np.full(design.shape, float(grand_mean))
    for name, dev in (main or {}).items():
        axis = design.names.index(name)
        dev = np.asarray(dev, dtype=float)
        if dev.shape != (design.shape[axis],):
            raise UsageError(f"main effect {name!r}: expected {design.shape[axis]} values")
        mu = mu + dev.reshape([-1 if i == axis else 1 for i in range(len(design.shape))])
    for source, arr in (interaction or {}).items():
        axes = [design.names.index(f) for f in source.split(":")]
        arr = np.asarray(arr, dtype=float)
        if arr.shape != tuple(design.shape[a] for a in axes):
            raise UsageError(f"interaction {source!r}: expected shape "
                             f"{tuple(design.shape[a] for a in axes)}")
        full = [design.shape[i] if i in axes else 1 for i in range(len(design.shape))]
        mu = mu + arr.reshape(full)
    return mu


def compound_symmetry(n_cells: int, subject_sd: float, residual_sd: float) -> np.ndarray:
    """Random intercept + independent residual: ``subject_sd**2 J + residual_sd**2 I``.

    Sphericity holds for every effect (its contrasts see ``residual_sd**2 I``).
    """
    return subject_sd**2 * np.ones((n_cells, n_cells)) + residual_sd**2 * np.eye(n_cells)


def ar1_covariance(design: WithinDesign, residual_sd: float, rho: float,
                   factor: str | None = None, subject_sd: float = 0.0) -> np.ndarray:
    """Autoregressive residuals: correlation ``rho**|i - j|`` between levels of ``factor``
    (independent across the other factors), or across all cells in C order if ``factor`` is
    None; plus a random intercept. Breaks sphericity for effects involving that factor.
    """
    if factor is None:
        idx = np.arange(design.n_cells)
        r = rho ** np.abs(idx[:, None] - idx[None, :])
    else:
        r = np.ones((1, 1))
        for name, k in zip(design.names, design.shape, strict=True):
            i = np.arange(k)
            r = np.kron(r, rho ** np.abs(i[:, None] - i[None, :]) if name == factor else np.eye(k))
    return subject_sd**2 * np.ones_like(r) + residual_sd**2 * r


def unequal_variances(cov: np.ndarray, cell_sd_factor: np.ndarray) -> np.ndarray:
    """Scale a covariance so cell ``i`` has its SD multiplied by ``cell_sd_factor[i]``."""
    f = np.asarray(cell_sd_factor, dtype=float).ravel()
    return cov * f[:, None] * f[None, :]


def random_slopes_covariance(design: WithinDesign, factor: str, slope_sd: float,
                             scores: Sequence[float] | None = None) -> np.ndarray:
    """Covariance added by a subject-specific slope over ``factor``'s levels.

    Subject ``i`` gets ``u_i * (score - mean score)`` in every cell, ``u_i ~ N(0, slope_sd**2)``;
    ``scores`` default to the numeric levels (or 0, 1, ... for text levels). Add it to another
    covariance; it breaks sphericity of that factor's effects.
    """
    axis = design.names.index(factor)
    if scores is None:
        lv = design.levels[axis]
        numeric = all_numeric(lv)
        scores = [float(v) for v in lv] if numeric else list(range(len(lv)))
    c = np.asarray(scores, dtype=float)
    c = c - c.mean()
    full = np.ones(design.shape) * c.reshape([-1 if i == axis else 1
                                              for i in range(len(design.shape))])
    v = full.ravel()
    return slope_sd**2 * np.outer(v, v)


def covariance_root(cov: np.ndarray) -> np.ndarray:
    """``L`` with ``L @ L.T == cov`` for a positive semi-definite ``cov`` (eigen-decomposition,
    because Cholesky fails on the singular covariances a pilot with few subjects gives)."""
    cov = np.asarray(cov, dtype=float)
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    if w.min() < -1e-8 * max(1.0, abs(w.max())):
        raise UsageError("covariance is not positive semi-definite")
    return v * np.sqrt(np.clip(w, 0.0, None))


def simulate_batch(means: np.ndarray, cov: np.ndarray, n: int, batch: int,
                   rng: np.random.Generator) -> np.ndarray:
    """``batch`` datasets of ``n`` subjects: ``Y`` of shape ``(batch, n, *means.shape)``.

    Each subject's flattened cell vector is ``N(means.ravel(), cov)``, independent across
    subjects and datasets. The layout is what ``trialstats.stats.rm_anova_batch`` takes.
    """
    means = np.asarray(means, dtype=float)
    k = means.size
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (k, k):
        raise UsageError(f"covariance must be {k} x {k} for {means.shape} cells")
    root = covariance_root(cov)
    z = rng.standard_normal((batch, n, k))
    y = z @ root.T + means.ravel()
    return y.reshape((batch, n, *means.shape))
