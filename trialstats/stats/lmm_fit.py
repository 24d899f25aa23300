"""REML fit of a linear mixed model whose random effects are all nested in the subject.

The model is ``y = X beta + sum_t Z_t b_t + e`` with ``b_t ~ N(0, sigma^2 T_t T_t')`` per level
of the term's grouping factor (subject, or subject x a within effect) and ``e ~ N(0, sigma^2 I)``.
``T_t`` is lower triangular; its entries are lme4's ``theta`` (diagonal >= 0). Every grouping
factor is nested in the subject, so ``V = sigma^2 (I + sum_r c_r G_r)`` is block diagonal by
subject, with ``c`` the entries of ``T T'`` (pbkrtest's covariance parameters, divided by
sigma^2) and ``G_r`` 0/1-pattern matrices. We keep one dense block per subject (a padded
(S, m, m) stack, m <= ~50 trials here) and use batched Cholesky factorisations.

Why our own fitter and not statsmodels' MixedLM: MixedLM stops at a gradient tolerance that
leaves F, df and p uncertain in the 5th digit, offers no type-III F tests, no Satterthwaite or
Kenward-Roger df (which need the Hessian of lme4's deviance in lme4's parameters and the G
matrices), and is several times slower on this problem. The profiled REML deviance below is
lme4's (Bates et al. 2015, eq. 41), minimised with L-BFGS-B on an analytic gradient and then
polished with Newton steps so that the optimum is reproducible to ~1e-10.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

#: lme4's ``isSingular`` tolerance on the diagonal of the Cholesky factors
SINGULAR_TOL = 1e-4


@dataclass
class RandomTerm:
    """One random-effects term: a grouping of the rows (codes, per row) and its columns."""

    name: str          # e.g. "subject", "subject:method", "1 + method | subject"
    group: np.ndarray  # (n,) integer code of the row's level of the grouping factor
    M: np.ndarray      # (n, q) columns (intercept, or intercept and contrasts)
    columns: list[str]  # names of the columns of M

    @property
    def q(self) -> int:
        return self.M.shape[1]

    def tri(self) -> list[tuple[int, int]]:
        """(i, j) of the lower triangle, column-major: lme4's theta / pbkrtest's order."""
        return [(i, j) for j in range(self.q) for i in range(j, self.q)]


@dataclass
class Fit:
    """A converged REML fit (see :func:`fit_reml`)."""

    X: np.ndarray
    y: np.ndarray
    terms: list[RandomTerm]
    theta: np.ndarray
    sigma: float
    beta: np.ndarray
    vcov: np.ndarray
    deviance: float  # REML criterion, as lme4's REMLcrit
    n_iter: int
    grad_norm: float
    blocks: Blocks = field(repr=False)


class Blocks:
    """Per-subject padded stacks of X, y and the G matrices of every covariance parameter."""

    def __init__(self, X: np.ndarray, y: np.ndarray, subject: np.ndarray,
                 terms: list[RandomTerm]):
        codes = np.unique(subject)
        rows = [np.flatnonzero(subject == s) for s in codes]
        self.m = m = max(len(r) for r in rows)
        S, p = len(rows), X.shape[1]
        self.n, self.p = len(y), p
        self.rows = rows
        self.mask = np.zeros((S, m), dtype=bool)
        self.X = np.zeros((S, m, p))
        self.y = np.zeros((S, m))
        for s, r in enumerate(rows):
            self.mask[s, : len(r)] = True
            self.X[s, : len(r)] = X[r]
            self.y[s, : len(r)] = y[r]
        self.G = []  # one (S, m, m) stack per covariance parameter, in pbkrtest's order
        for t in terms:
            for i, j in t.tri():
                Gs = np.zeros((S, m, m))
                for s, r in enumerate(rows):
                    same = (t.group[r][:, None] == t.group[r][None, :]).astype(float)
                    a, b = t.M[r, i], t.M[r, j]
                    outer = np.outer(a, b)
                    if i != j:
                        outer = outer + outer.T
                    Gs[s, : len(r), : len(r)] = outer * same
                self.G.append(Gs)
        self.Gstack = np.stack(self.G) if self.G else np.zeros((0, S, m, m))
        # the random-effects columns of each subject (levels of each term x its columns) and
        # the pattern of every theta entry in the subject's block of Lambda (lme4's factor)
        cols_per = []
        for r in rows:
            cols = []
            for k, t in enumerate(terms):
                for g in np.unique(t.group[r]):
                    cols.append((k, g))
            cols_per.append(cols)
        nq = [sum(terms[k].q for k, _ in cols) for cols in cols_per]
        Q = max(nq, default=0)
        self.Z = np.zeros((S, m, Q))
        offsets = []
        pos_theta = np.cumsum([0] + [len(t.tri()) for t in terms])
        self.E = np.zeros((int(pos_theta[-1]), S, Q, Q))
        for s, (r, cols) in enumerate(zip(rows, cols_per, strict=True)):
            c0 = 0
            for k, g in cols:
                t = terms[k]
                sel = t.group[r] == g
                self.Z[s, : len(r), c0:c0 + t.q] = t.M[r] * sel[:, None]
                for e, (i, j) in enumerate(t.tri()):
                    self.E[pos_theta[k] + e, s, c0 + i, c0 + j] = 1.0
                c0 += t.q
            offsets.append(c0)
        self.ZtZ = np.einsum("smi,smj->sij", self.Z, self.Z)
        self.ZtX = np.einsum("smi,smj->sij", self.Z, self.X)
        self.Zty = np.einsum("smi,sm->si", self.Z, self.y)
        Xf = self.X.reshape(-1, p)
        yf = self.y.reshape(-1)
        self.XtX, self.Xty, self.yty = Xf.T @ Xf, Xf.T @ yf, float(yf @ yf)
        self.eyeQ = np.broadcast_to(np.eye(Q), (S, Q, Q))
        eye = np.zeros((S, m, m))
        eye[:, np.arange(m), np.arange(m)] = 1.0
        self.eye = eye


def theta_layout(terms: list[RandomTerm]) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """Lower bounds of theta (0 on diagonals) and (term, i, j) of each theta entry."""
    lower, where = [], []
    for k, t in enumerate(terms):
        for i, j in t.tri():
            lower.append(0.0 if i == j else -np.inf)
            where.append((k, i, j))
    return np.array(lower), where


def cov_params(theta: np.ndarray, terms: list[RandomTerm]) -> tuple[np.ndarray, np.ndarray]:
    """c = entries of T T' (lower triangle, column-major) and dc/dtheta."""
    c: list[float] = []
    jac_blocks: list[np.ndarray] = []
    pos = 0
    for t in terms:
        tri = t.tri()
        T = np.zeros((t.q, t.q))
        for k, (i, j) in enumerate(tri):
            T[i, j] = theta[pos + k]
        C = T @ T.T
        J = np.zeros((len(tri), len(tri)))
        for k, (i, j) in enumerate(tri):
            E = np.zeros((t.q, t.q))
            E[i, j] = 1.0
            dC = E @ T.T + T @ E.T
            J[:, k] = [dC[a, b] for a, b in tri]
        c.extend(C[a, b] for a, b in tri)
        jac_blocks.append(J)
        pos += len(tri)
    n = len(c)
    jac = np.zeros((n, n))
    pos = 0
    for J in jac_blocks:
        k = J.shape[0]
        jac[pos:pos + k, pos:pos + k] = J
        pos += k
    return np.array(c), jac


class Model:
    """The REML criterion of one dataset and structure, with what the df methods need."""

    def __init__(self, X: np.ndarray, y: np.ndarray, subject: np.ndarray,
                 terms: list[RandomTerm]):
        self.Xfull, self.yfull, self.terms = X, y, terms
        self.b = Blocks(X, y, subject, terms)
        self.lower, self.where = theta_layout(terms)
        self.n, self.p = X.shape

    # -- core: everything at one value of the relative covariance parameters c -------------
    def _parts(self, c: np.ndarray):
        b = self.b
        V = b.eye + np.einsum("r,rsij->sij", c, b.Gstack) if len(c) else b.eye.copy()
        # padded rows carry V = 1 and nothing else (G is 0 there): log 1 = 0, X and y are 0
        L = np.linalg.cholesky(V)
        logdetV = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)))
        Vinv = np.linalg.inv(V)  # (S, m, m); m is small
        VX = Vinv @ b.X
        Vy = np.einsum("sij,sj->si", Vinv, b.y)
        XVX = np.einsum("smi,smj->ij", b.X, VX)
        XVy = np.einsum("smi,sm->i", b.X, Vy)
        yVy = float(np.einsum("sm,sm->", b.y, Vy))
        Lx = np.linalg.cholesky(XVX)
        beta = np.linalg.solve(XVX, XVy)
        r2 = yVy - float(XVy @ beta)
        logdetX = 2.0 * np.sum(np.log(np.diag(Lx)))
        return Vinv, VX, XVX, beta, r2, logdetV, logdetX

    def _fast(self, theta: np.ndarray):
        """(X'V^-1X, beta, r2, log|V|, log|X'V^-1X|) at theta through lme4's q x q system:
        V_s = I + Z_s L L' Z_s', so log|V_s| = log|L'Z'ZL + I| and V^-1 by Woodbury. The
        blocks are q x q (q = the subject's random effects, 1 to ~25 here) instead of n_s x n_s,
        which is what makes the many deviance evaluations of the df methods cheap."""
        b = self.b
        if len(theta) == 0:
            XVX, XVy, yVy, ldv = b.XtX, b.Xty, b.yty, 0.0
        else:
            Lam = np.einsum("k,ksij->sij", theta, b.E)
            LamT = np.swapaxes(Lam, 1, 2)
            M = LamT @ b.ZtZ @ Lam + b.eyeQ
            Lm = np.linalg.cholesky(M)
            ldv = 2.0 * float(np.sum(np.log(np.diagonal(Lm, axis1=1, axis2=2))))
            BX = LamT @ b.ZtX
            By = np.einsum("sji,sj->si", Lam, b.Zty)
            W = np.linalg.solve(M, np.concatenate([BX, By[:, :, None]], axis=2))
            XVX = b.XtX - np.einsum("sqi,sqj->ij", BX, W[:, :, :-1])
            XVy = b.Xty - np.einsum("sqi,sq->i", BX, W[:, :, -1])
            yVy = b.yty - float(np.einsum("sq,sq->", By, W[:, :, -1]))
        Lx = np.linalg.cholesky(XVX)
        beta = np.linalg.solve(XVX, XVy)
        r2 = yVy - float(XVy @ beta)
        ldx = 2.0 * float(np.sum(np.log(np.diag(Lx))))
        return XVX, beta, r2, ldv, ldx

    def profiled(self, theta: np.ndarray) -> float:
        """lme4's REML criterion (sigma profiled out) at theta."""
        try:
            *_, r2, ldv, ldx = self._fast(theta)
        except np.linalg.LinAlgError:
            return np.inf
        k = self.n - self.p
        if r2 <= 0:
            return np.inf
        return ldv + ldx + k * (1.0 + np.log(2.0 * np.pi * r2 / k))

    def profiled_grad(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        c, dc = cov_params(theta, self.terms)
        Vinv, VX, XVX, beta, r2, ldv, ldx = self._parts(c)
        k = self.n - self.p
        dev = ldv + ldx + k * (1.0 + np.log(2.0 * np.pi * r2 / k))
        b = self.b
        e = b.y - np.einsum("smp,p->sm", b.X, beta)
        Ve = np.einsum("sij,sj->si", Vinv, e)
        XVXi = np.linalg.inv(XVX)
        g = np.empty(len(c))
        for r, G in enumerate(b.G):
            tr_v = np.einsum("sij,sji->", Vinv, G)
            GVX = G @ VX
            tr_x = np.einsum("ij,ji->", XVXi, np.einsum("smi,smj->ij", VX, GVX))
            quad = np.einsum("si,sij,sj->", Ve, G, Ve)
            g[r] = tr_v - tr_x - k * quad / r2
        return dev, dc.T @ g

    def at(self, theta: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, float]:
        """(beta, sigma, vcov(beta), REML criterion) at theta."""
        XVX, beta, r2, ldv, ldx = self._fast(theta)
        k = self.n - self.p
        sigma2 = r2 / k
        dev = ldv + ldx + k * (1.0 + np.log(2.0 * np.pi * sigma2))
        return beta, float(np.sqrt(sigma2)), sigma2 * np.linalg.inv(XVX), float(dev)

    # -- lmerTest's parametrisation: varpar = (theta, sigma) ---------------------------------
    def deviance_varpar(self, varpar: np.ndarray) -> float:
        """REML deviance, not profiled, at (theta, sigma), as lmerTest's ``devfun_vp``."""
        theta, sigma = varpar[:-1], varpar[-1]
        _, _, r2, ldv, ldx = self._fast(theta)
        s2 = sigma**2
        return ldv + ldx + r2 / s2 + (self.n - self.p) * np.log(2.0 * np.pi * s2)

    def vcov_varpar(self, varpar: np.ndarray) -> np.ndarray:
        """vcov(beta) at (theta, sigma): sigma^2 (X' V_theta^-1 X)^-1, lmerTest's get_covbeta."""
        theta, sigma = varpar[:-1], varpar[-1]
        return sigma**2 * np.linalg.inv(self._fast(theta)[0])


def fit_reml(model: Model, theta0: np.ndarray | None = None, *, newton_steps: int = 20
             ) -> Fit:
    """Minimise the REML criterion; raise RuntimeError if it does not converge.

    L-BFGS-B (analytic gradient, box constraints of lme4) gets close; Newton steps on the
    free parameters (those not at a bound) with a finite-difference Hessian of the analytic
    gradient then reach the optimum to machine precision, which lme4's default stopping rule
    does not (its theta is off by ~1e-5, enough to move Satterthwaite df in the 5th digit).
    """
    nth = len(model.lower)
    if nth == 0:
        beta, sigma, vcov, dev = model.at(np.zeros(0))
        return Fit(model.Xfull, model.yfull, model.terms, np.zeros(0), sigma, beta, vcov, dev,
                   0, 0.0, model.b)
    if theta0 is None:
        theta0 = np.array([1.0 if lo == 0 else 0.0 for lo in model.lower])
    bounds = [(0.0 if lo == 0 else None, None) for lo in model.lower]
    # cheap evaluations (finite-difference gradient) to get near, then the exact gradient:
    # the first stage alone can stop on a flat stretch far from the optimum
    res = optimize.minimize(model.profiled, theta0, method="L-BFGS-B", bounds=bounds,
                            options={"maxiter": 2000, "ftol": 1e-10, "gtol": 1e-5})
    res2 = optimize.minimize(model.profiled_grad, res.x, jac=True, method="L-BFGS-B",
                             bounds=bounds, options={"maxiter": 2000, "ftol": 1e-15,
                                                     "gtol": 1e-9})
    theta = np.asarray(res2.x if res2.fun <= res.fun else res.x, dtype=float)
    n_iter = int(res.nit) + int(res2.nit)
    for _ in range(newton_steps):
        dev, g = model.profiled_grad(theta)  # the exact gradient fixes the optimum
        # a diagonal pushed to (near) 0 is at its bound: the fit is singular and the caller
        # simplifies it; it takes no part in the Newton steps or the convergence test
        free = ~((model.lower == 0) & (theta < SINGULAR_TOL) & (g > 0))
        gf = g[free]
        if not gf.size:
            break
        H = _fd_hessian(model.profiled, theta)  # only the step length depends on it
        H = 0.5 * (H + H.T)
        Hf = H[np.ix_(free, free)]
        try:
            step = np.linalg.solve(Hf, gf)
        except np.linalg.LinAlgError:
            break
        new = theta.copy()
        new[free] -= step
        new = np.where(model.lower == 0, np.maximum(new, 0.0), new)
        # a step that makes things worse beyond rounding: the quadratic model failed, stop
        if model.profiled(new) > dev + 1e-11 * max(1.0, abs(dev)):
            break
        theta = new
        n_iter += 1
        # the criterion is flat near the optimum: stop on the step, not on the gradient
        if np.max(np.abs(step)) < 1e-11 * max(1.0, float(np.max(np.abs(theta)))):
            break
    dev, g = model.profiled_grad(theta)
    free = ~((model.lower == 0) & (theta < SINGULAR_TOL) & (g > 0))
    gnorm = float(np.max(np.abs(g[free]), initial=0.0))
    if not np.isfinite(dev) or gnorm > 1e-4:
        raise RuntimeError(f"the REML fit did not converge (largest gradient {gnorm:.2g})")
    # lme4 reports the lower-triangular factor with a non-negative diagonal
    beta, sigma, vcov, dev = model.at(theta)
    return Fit(model.Xfull, model.yfull, model.terms, theta, sigma, beta, vcov, dev, n_iter,
               gnorm, model.b)


def _fd_hessian(f, x: np.ndarray) -> np.ndarray:
    """Central second differences of f at x (one step size; the Newton step length only)."""
    n = len(x)
    h = 1e-4 * np.maximum(1.0, np.abs(x))
    f0 = f(x)
    H = np.zeros((n, n))
    for i in range(n):
        ei = np.zeros(n)
        ei[i] = h[i]
        H[i, i] = (f(x + ei) - 2 * f0 + f(x - ei)) / h[i] ** 2
        for j in range(i + 1, n):
            ej = np.zeros(n)
            ej[j] = h[j]
            H[i, j] = H[j, i] = (f(x + ei + ej) - f(x + ei - ej) - f(x - ei + ej)
                                 + f(x - ei - ej)) / (4 * h[i] * h[j])
    return H


def singular_terms(fit: Fit) -> list[int]:
    """Indices of the terms with a Cholesky diagonal below lme4's isSingular tolerance."""
    out, pos = [], 0
    for k, t in enumerate(fit.terms):
        tri = t.tri()
        diag = [fit.theta[pos + m] for m, (i, j) in enumerate(tri) if i == j]
        if min(diag) < SINGULAR_TOL:
            out.append(k)
        pos += len(tri)
    return out
