"""Fixed-effects designs, type-III hypotheses and the two small-sample df methods of an LMM.

No Python library has these, so they are written here after their R reference implementations:

* the sum-to-zero design and lmerTest's type-III contrast matrices (``get_contrasts_type3``:
  the treatment-coded type-III contrasts, orthogonalised against the terms that contain them,
  mapped to the model's coding). Satterthwaite df of multi-df terms depend on this basis;
* Satterthwaite df as lmerTest's ``contest1D``/``contestMD``: the Hessian of the REML deviance
  in (theta, sigma) and the Jacobian of vcov(beta), by central differences with Richardson
  extrapolation (numDeriv's method), the eigen-decomposition for multi-df terms and
  ``get_Fstat_ddf``;
* Kenward-Roger as pbkrtest's ``vcovAdj`` and ``.KR_adjust``/``Lb_ddf``: the adjusted
  covariance on the linear covariance parameters (variances, covariances, residual variance)
  and the scaled F with its df.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

from trialstats.stats.anova import effect_sources
from trialstats.stats.lmm_fit import Fit, Model, cov_params


# -- designs ----------------------------------------------------------------------------------
def _coding(k: int, kind: str) -> np.ndarray:
    if kind == "sum":  # R's contr.sum
        return np.vstack([np.eye(k - 1), -np.ones((1, k - 1))])
    if kind == "treatment":  # R's contr.treatment
        return np.vstack([np.zeros((1, k - 1)), np.eye(k - 1)])
    return np.eye(k)  # indicators, all levels


def _term_columns(codes: np.ndarray, levels: Sequence[int], idx: tuple[int, ...],
                  kind: str) -> tuple[np.ndarray, list[tuple[int, ...]]]:
    """Columns of one term for rows of factor codes (n, n_factors), first factor fastest (R)."""
    mats = [_coding(levels[i], kind)[codes[:, i]] for i in idx]
    combos = list(itertools.product(*(range(m.shape[1]) for m in reversed(mats))))
    cols, labels = [], []
    for combo in combos:
        combo = combo[::-1]
        col = np.ones(len(codes))
        for m, c in zip(mats, combo, strict=True):
            col = col * m[:, c]
        cols.append(col)
        labels.append(combo)
    return np.column_stack(cols), labels


def fixed_design(codes: np.ndarray, factors: Sequence[str], levels: Sequence[int],
                 kind: str = "sum") -> tuple[np.ndarray, dict[str, list[int]]]:
    """Full-factorial model matrix (intercept first) and the columns of each term.

    >>> X, cols = fixed_design(np.array([[0, 0], [1, 2]]), ["a", "b"], [2, 3])
    >>> X.shape, cols
    ((2, 6), {'(Intercept)': [0], 'a': [1], 'b': [2, 3], 'a:b': [4, 5]})
    """
    parts, cols = [np.ones((len(codes), 1))], {"(Intercept)": [0]}
    pos = 1
    for source, idx in effect_sources(list(factors)):
        M, _ = _term_columns(codes, levels, idx, kind)
        parts.append(M)
        cols[source] = list(range(pos, pos + M.shape[1]))
        pos += M.shape[1]
    return np.hstack(parts), cols


def _zapsmall(x: np.ndarray, digits: int = 7) -> np.ndarray:
    """R's zapsmall (lmerTest rounds its contrast matrices with it)."""
    mx = np.max(np.abs(x), initial=0.0)
    d = max(0, digits - int(np.ceil(np.log10(mx)))) if mx > 0 else digits
    return np.round(x, d)


def type3_contrasts(factors: Sequence[str], levels: Sequence[int]) -> dict[str, np.ndarray]:
    """lmerTest's type-III L matrix of every term, for the sum-coded full factorial.

    Computed on the cells (the design's unique rows): with every cell present the result does
    not depend on how many rows each cell has.
    """
    factors = list(factors)
    cells = np.array(list(itertools.product(*(range(k) for k in levels))))
    Xt, tcols = fixed_design(cells, factors, levels, "treatment")
    Xs, _ = fixed_design(cells, factors, levels, "sum")
    sources = effect_sources(factors)
    # rdX: intercept and the indicators of every term; the rows of L that lmerTest keeps are
    # the indicator columns named like treatment columns (all levels past the first)
    rd_parts, keep = [np.ones((len(cells), 1))], [0]
    pos = 1
    for _, idx in sources:
        M, labels = _term_columns(cells, levels, idx, "indicator")
        rd_parts.append(M)
        keep.extend(pos + j for j, lab in enumerate(labels) if all(v > 0 for v in lab))
        pos += M.shape[1]
    rdX = np.hstack(rd_parts)
    L = _zapsmall(np.linalg.solve(Xt, rdX).T)  # (rdX params, treatment columns)
    order = sorted(range(len(sources)), key=lambda k: -len(sources[k][1]))  # stable
    for k in order:
        name, idx = sources[k]
        containing = [s for s, jdx in sources if set(idx) < set(jdx)]
        if containing:
            xc = L[:, [c for s in containing for c in tcols[s]]]
            yc = L[:, tcols[name]]
            coef, *_ = np.linalg.lstsq(xc, yc, rcond=None)
            L[:, tcols[name]] = _zapsmall(yc - xc @ coef)
    L = L[keep]  # rows in the order of the treatment columns
    to_sum = _zapsmall(np.linalg.solve(Xt, Xs))
    out = {}
    for name, _ in sources:
        Lt = L[:, tcols[name]].T
        Lt = Lt[np.sum(np.abs(Lt), axis=1) > 1e-8]
        out[name] = Lt @ to_sum
    return out


# -- Satterthwaite ---------------------------------------------------------------------------
def _steps(x: np.ndarray, d: float, eps: float = 1e-4) -> np.ndarray:
    zero_tol = np.sqrt(eps / 7e-7)
    return np.abs(d * x) + eps * (np.abs(x) < zero_tol)


def _richardson(values: list, r: int) -> Any:
    """Richardson extrapolation of estimates at h, h/2, h/4, ... with errors in h^2, h^4, ..."""
    a = list(values)
    for m in range(1, r):
        a = [(4**m * a[k + 1] - a[k]) / (4**m - 1) for k in range(len(a) - 1)]
    return a[0]


def hessian(f, x: np.ndarray, d: float = 0.1, r: int = 4) -> np.ndarray:
    """Hessian by central second differences with Richardson extrapolation (numDeriv::hessian)."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    h0 = _steps(x, d)
    f0 = f(x)
    H = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            ests = []
            for k in range(r):
                h = h0 / 2**k
                if i == j:
                    e = np.zeros(n)
                    e[i] = h[i]
                    ests.append((f(x + e) - 2 * f0 + f(x - e)) / h[i] ** 2)
                else:
                    ei, ej = np.zeros(n), np.zeros(n)
                    ei[i], ej[j] = h[i], h[j]
                    ests.append((f(x + ei + ej) - f(x + ei - ej) - f(x - ei + ej)
                                 + f(x - ei - ej)) / (4 * h[i] * h[j]))
            H[i, j] = H[j, i] = _richardson(ests, r)
    return H


def jacobian(f, x: np.ndarray, d: float = 1e-4, r: int = 4) -> list[np.ndarray]:
    """d f / d x_k for a matrix-valued f, central differences + Richardson (numDeriv)."""
    x = np.asarray(x, dtype=float)
    h0 = _steps(x, d)
    out = []
    for k in range(len(x)):
        ests = []
        for m in range(r):
            e = np.zeros(len(x))
            e[k] = h0[k] / 2**m
            ests.append((f(x + e) - f(x - e)) / (2 * e[k]))
        out.append(_richardson(ests, r))
    return out


class Satterthwaite:
    """lmerTest's df for contrasts of one fit."""

    def __init__(self, model: Model, fit: Fit):
        self.vcov = fit.vcov
        self.beta = fit.beta
        varpar = np.append(fit.theta, fit.sigma)
        H = hessian(model.deviance_varpar, varpar)
        self.A = 2.0 * np.linalg.inv(H)  # vcov of (theta, sigma), lmerTest's vcov_varpar
        self.jac = jacobian(model.vcov_varpar, varpar)

    def df1(self, k: np.ndarray) -> float:
        """df of the single contrast k'beta (contest1D)."""
        v = float(k @ self.vcov @ k)
        g = np.array([float(k @ J @ k) for J in self.jac])
        return 2.0 * v**2 / float(g @ self.A @ g)

    def ftest(self, L: np.ndarray, eps: float = np.sqrt(np.finfo(float).eps)
              ) -> tuple[float, int, float]:
        """(F, numerator df, denominator df) of L beta = 0, as lmerTest's contestMD."""
        L = np.atleast_2d(L)
        if L.shape[0] == 1:
            lb = float(L[0] @ self.beta)
            return lb**2 / float(L[0] @ self.vcov @ L[0]), 1, self.df1(L[0])
        d, P = np.linalg.eigh(L @ self.vcov @ L.T)
        d, P = d[::-1], P[:, ::-1]  # decreasing, as R's eigen
        pos = d > max(eps * d[0], 0.0)
        q = int(pos.sum())
        PtL = (P.T @ L)[:q]
        if q == 1:
            lb = float(PtL[0] @ self.beta)
            return lb**2 / float(PtL[0] @ self.vcov @ PtL[0]), 1, self.df1(PtL[0])
        F = float(np.sum((PtL @ self.beta) ** 2 / d[:q]) / q)
        nu = np.array([self.df1(PtL[m]) for m in range(q)])
        return F, q, fstat_ddf(nu)


def fstat_ddf(nu: np.ndarray, tol: float = 1e-8) -> float:
    """lmerTest's get_Fstat_ddf: the df of a mean of q squared t statistics with df nu."""
    nu = np.asarray(nu, dtype=float)
    if len(nu) == 1:
        return float(nu[0])
    if np.all(np.abs(np.diff(nu)) < tol):
        return float(nu.mean())
    if np.any(nu <= 2):
        return 2.0
    E = float(np.sum(nu / (nu - 2)))
    return 2 * E / (E - len(nu))


# -- Kenward-Roger ------------------------------------------------------------------------------
class KenwardRoger:
    """pbkrtest's adjusted covariance (vcovAdj) and its F test / df (.KR_adjust, Lb_ddf)."""

    def __init__(self, model: Model, fit: Fit):
        b = model.b
        c, _ = cov_params(fit.theta, fit.terms)
        s2 = fit.sigma**2
        V = b.eye + (np.einsum("r,rsij->sij", c, b.Gstack) if len(c) else 0.0)
        Sinv = np.linalg.inv(s2 * V)
        Gs = [*b.G, b.eye * b.mask[:, :, None]]  # the residual variance's G is I (real rows)
        Phi = fit.vcov
        TT = Sinv @ b.X
        HH = [G @ Sinv for G in Gs]
        OO = [H @ b.X for H in HH]
        ng = len(Gs)
        P = [-np.einsum("smi,smj->ij", o, TT) for o in OO]
        P = [0.5 * (p + p.T) for p in P]  # forceSymmetric
        Q = {}
        for r in range(ng):
            for s in range(r, ng):
                Q[r, s] = np.einsum("smi,smk,skj->ij", OO[r], Sinv, OO[s])
        IE2 = np.zeros((ng, ng))
        for r in range(ng):
            PhiPr = Phi @ P[r]
            for s in range(r, ng):
                kt = np.einsum("sij,sji->", HH[r], HH[s])
                IE2[r, s] = IE2[s, r] = (kt - 2 * np.sum(Phi * Q[r, s])
                                         + np.sum(PhiPr * (P[s] @ Phi)))
        condi = np.min(np.abs(np.linalg.eigvalsh(IE2)))
        W = 2 * (np.linalg.inv(IE2) if condi > 1e-10 else np.linalg.pinv(IE2))
        W = 0.5 * (W + W.T)
        p = Phi.shape[0]
        UU = np.zeros((p, p))
        for r in range(ng - 1):
            for s in range(r + 1, ng):
                UU += W[r, s] * (Q[r, s] - P[r] @ Phi @ P[s])
        UU = UU + UU.T
        for r in range(ng):
            UU += W[r, r] * (Q[r, r] - P[r] @ Phi @ P[r])
        self.Phi, self.P, self.W = Phi, P, W
        self.PhiA = Phi + 2 * Phi @ UU @ Phi
        self.beta = fit.beta

    def _aux(self, L: np.ndarray) -> tuple[int, float, float]:
        """(q, df2, A2) of .KR_adjust / Lb_ddf."""
        Phi = self.Phi
        Theta = L.T @ np.linalg.solve(L @ Phi @ L.T, L)
        TP = Theta @ Phi
        u = [TP @ Pm @ Phi for Pm in self.P]
        A1 = A2 = 0.0
        ng = len(u)
        for i in range(ng):
            for j in range(i, ng):
                e = 1.0 if i == j else 2.0
                A1 += e * self.W[i, j] * np.trace(u[i]) * np.trace(u[j])
                A2 += e * self.W[i, j] * np.sum(u[i] * u[j].T)
        q = int(np.linalg.matrix_rank(L))
        B = (A1 + 6 * A2) / (2 * q)
        g = ((q + 1) * A1 - (q + 4) * A2) / ((q + 2) * A2)
        den = 3 * q + 2 * (1 - g)
        c1, c2, c3 = g / den, (q - g) / den, (q + 2 - g) / den
        V0 = 1 + c1 * B
        V1 = 1 - c2 * B
        V2 = 1 - c3 * B
        V0 = 0.0 if abs(V0) < 1e-10 else V0
        ratio = (1 - A2 / q) / V1 if V1 != 0 else 0.0  # pbkrtest's .divZero
        rho = ratio**2 * V0 / V2 / q
        df2 = 4 + (q + 2) / (q * rho - 1)
        return q, float(df2), float(A2)

    def df1(self, k: np.ndarray) -> float:
        """Lb_ddf of one contrast."""
        return self._aux(np.atleast_2d(k))[1]

    def ftest(self, L: np.ndarray) -> tuple[float, int, float]:
        """(scaled F, q, df2) of L beta = 0 (pbkrtest's Ftest row)."""
        L = np.atleast_2d(L)
        q, df2, A2 = self._aux(L)
        scaling = 1.0 if abs(df2 - 2) < 1e-2 else df2 * (1 - A2 / q) / (df2 - 2)
        lb = L @ self.beta
        wald = float(lb @ np.linalg.solve(L @ self.PhiA @ L.T, lb))
        return scaling * wald / q, q, df2


def f_pvalue(F: float, df1: float, df2: float) -> float:
    return float(stats.f.sf(F, df1, df2))
