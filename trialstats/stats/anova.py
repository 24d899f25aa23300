"""Repeated-measures ANOVA by orthonormal contrasts, batched over many datasets.

Every effect (a main effect or an interaction) of a fully within-subject design is tested on the
subjects' scores on an orthonormal contrast basis of that effect (the multivariate formulation of
car, afex, SPSS and JASP): with ``Z`` the (n, d) contrast scores, ``SS = n * |mean(Z)|^2`` and
``SS_error = sum |Z - mean(Z)|^2``. The covariance of ``Z`` gives the Greenhouse-Geisser and
Huynh-Feldt epsilons and Mauchly's test. Formulas and references: ``docs/statistics.md``.

pingouin's ``rm_anova`` handles at most two factors and one dataset per call; here one call does
a whole batch with a few matrix products, which is what power analysis and Monte Carlo need.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from trialstats.errors import UsageError
from trialstats.options import HOMOGENEITY_TESTS

#: the statistics of every effect, in output order
STATISTICS = ("SS", "df1", "df2", "MS", "F", "p", "eps_gg", "p_gg", "eps_hf", "p_hf",
              "W_mauchly", "chi2_mauchly", "p_mauchly", "eta2_p", "eta2_g")


def orthonormal_contrasts(k: int) -> np.ndarray:
    """A (k, k - 1) matrix of orthonormal contrasts (columns orthogonal to the grand mean).

    >>> C = orthonormal_contrasts(3)
    >>> C.shape, bool(np.allclose(C.T @ C, np.eye(2))), bool(np.allclose(C.sum(axis=0), 0))
    ((3, 2), True, True)
    """
    # Helmert contrasts, normalized: deterministic and exact for small k.
    C = np.zeros((k, k - 1))
    for j in range(1, k):
        C[:j, j - 1] = 1.0
        C[j, j - 1] = -float(j)
        C[:, j - 1] /= np.sqrt(j * (j + 1))
    return C


def effect_sources(factors: Sequence[str]) -> list[tuple[str, tuple[int, ...]]]:
    """Every effect of a full factorial: (source name, factor indices), main effects first.

    >>> [s for s, _ in effect_sources(["A", "B", "C"])]
    ['A', 'B', 'C', 'A:B', 'A:C', 'B:C', 'A:B:C']
    """
    out = []
    for order in range(1, len(factors) + 1):
        for combo in itertools.combinations(range(len(factors)), order):
            out.append((":".join(factors[i] for i in combo), combo))
    return out


def effect_contrasts(levels: Sequence[int], effect: Sequence[int]) -> np.ndarray:
    """The (prod(levels), d) orthonormal contrast matrix of one effect on the flattened cells.

    Cells are flattened in C order (last factor fastest). Factors in the effect contribute their
    contrasts, the others their normalized mean ``1/sqrt(k)``; the Kronecker product keeps the
    columns orthonormal.
    """
    C = np.ones((1, 1))
    for i, k in enumerate(levels):
        part = orthonormal_contrasts(k) if i in effect else np.full((k, 1), 1.0 / np.sqrt(k))
        C = np.kron(C, part)
    return C


def _mauchly(S: np.ndarray, n: int, d: int, n_cells: int) -> tuple[np.ndarray, ...]:
    """Mauchly's W, chi-square and p of a batch of (d, d) covariances from n subjects.

    The p-value includes the second-order term of Anderson (1958) as in R's ``mauchly.test``,
    car, afex and pingouin, which use the total number of cells in that term.
    """
    nan = np.full(S.shape[0], np.nan)
    df_resid = n - 1
    if d < 2 or df_resid < d:  # one df: sphericity holds trivially; n - 1 < d: S is singular
        return nan, nan.copy(), nan.copy()
    sign, logdet = np.linalg.slogdet(S)
    tr = np.trace(S, axis1=1, axis2=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        # A singular covariance with some spread has W = 0 (chi2 = inf, p = 0); no spread at
        # all (tr = 0) leaves W = 0/0 undefined.
        logW = np.where(sign > 0, logdet - d * np.log(tr / d), -np.inf)
    logW = np.where(tr > 0, logW, np.nan)
    W = np.exp(logW)
    rho = 1 - (2 * d**2 + d + 2) / (6 * d * df_resid)
    w2 = ((d + 2) * (d - 1) * (d - 2) * (2 * d**3 + 6 * d**2 + 3 * n_cells + 2)
          / (288 * (df_resid * d * rho) ** 2))
    chi2 = -df_resid * rho * logW
    f = d * (d + 1) / 2 - 1
    p1 = stats.chi2.sf(chi2, f)
    p2 = stats.chi2.sf(chi2, f + 4)
    p = np.clip(p1 + w2 * (p2 - p1), 0.0, 1.0)
    return W, chi2, p


def rm_anova_batch(Y: np.ndarray, *, within: Sequence[str]) -> dict[str, dict[str, np.ndarray]]:
    """Repeated-measures ANOVA of B complete datasets at once.

    ``Y`` has shape (B, n, k1, k2, ...): B datasets, n subjects, one axis per within factor
    (``within`` names them in order). Returns ``{source: {statistic: array of length B}}`` for
    the sources ``A``, ``B``, ``A:B``, ... and the statistics in :data:`STATISTICS`. Type III sums
    of squares (equal to types I and II: the design is balanced by construction). Statistics
    that are undefined are NaN: Mauchly's test for an effect with one df or with n - 1 < df.

    >>> rng = np.random.default_rng(0)
    >>> out = rm_anova_batch(rng.normal(size=(4, 9, 3, 5)), within=["method", "delay"])
    >>> sorted(out), float(out["method:delay"]["df1"][0]), float(out["method:delay"]["df2"][0])
    (['delay', 'method', 'method:delay'], 8.0, 64.0)
    """
    Y = np.asarray(Y, dtype=float)
    factors = list(within)
    if Y.ndim != 2 + len(factors) or len(factors) == 0:
        raise UsageError(f"Y must have shape (B, n, k1, ..., k{len(factors)}) for factors "
                         f"{factors}, got {Y.shape}")
    if len(set(factors)) != len(factors):
        raise UsageError(f"factor names must be distinct, got {factors}")
    B, n, *levels = Y.shape
    if n < 2:
        raise UsageError(f"need at least two subjects, got {n}")
    if min(levels) < 2:
        raise UsageError(f"every factor needs at least two levels, got {levels}")
    if not np.all(np.isfinite(Y)):
        raise UsageError("Y contains NaN or infinite values")
    K = int(np.prod(levels))
    flat = Y.reshape(B, n, K)
    # Centre on the grand mean of each dataset: no effect changes, and sums of squares are not
    # computed as differences of large numbers (adding 1e6 to every value changes nothing).
    flat = flat - flat.mean(axis=(1, 2), keepdims=True)
    subject_means = flat.mean(axis=2)  # (B, n)
    ss_subjects = K * np.sum((subject_means - subject_means.mean(axis=1, keepdims=True)) ** 2,
                             axis=1)

    effects = effect_sources(factors)
    per_effect = []
    for source, idx in effects:
        C = effect_contrasts(levels, idx)
        Z = flat @ C  # (B, n, d)
        d = C.shape[1]
        zbar = Z.mean(axis=1, keepdims=True)
        Zc = Z - zbar
        ss = n * np.sum(zbar[:, 0, :] ** 2, axis=1)
        ss_err = np.sum(Zc**2, axis=(1, 2))
        S = np.einsum("bni,bnj->bij", Zc, Zc) / (n - 1)
        per_effect.append((source, d, ss, ss_err, S))
    ss_err_total = sum(e[3] for e in per_effect) + ss_subjects

    out: dict[str, dict[str, np.ndarray]] = {}
    for source, d, ss, ss_err, S in per_effect:
        df1, df2 = float(d), float(d * (n - 1))
        with np.errstate(divide="ignore", invalid="ignore"):
            ms = ss / df1
            F = ms / (ss_err / df2)
            p = stats.f.sf(F, df1, df2)
            if d == 1:
                eps_gg = np.ones(B)
            else:
                tr = np.trace(S, axis1=1, axis2=2)
                eps_gg = np.minimum(tr**2 / (d * np.einsum("bij,bij->b", S, S)), 1.0)
            num = n * d * eps_gg - 2
            den = d * (n - 1 - d * eps_gg)
            # HF is capped at 1 (car, afex, pingouin); a non-positive denominator only arises
            # when n - 1 <= d and means the estimate is beyond any bound, so it is 1 too.
            # HF >= GG holds exactly (d * eps_gg >= 1); the floor only stops rounding at
            # eps_gg = 1/d with n = 2 from giving a negative HF.
            eps_hf = np.where(den > 0, np.minimum(num / np.where(den > 0, den, 1.0), 1.0), 1.0)
            eps_hf = np.maximum(eps_hf, eps_gg)
            p_gg = stats.f.sf(F, df1 * eps_gg, df2 * eps_gg)
            p_hf = stats.f.sf(F, df1 * eps_hf, df2 * eps_hf)
            eta2_p = ss / (ss + ss_err)
            # Bakeman (2005): with all factors manipulated within subjects, the denominator
            # holds every error term and the subjects' sum of squares.
            eta2_g = ss / (ss + ss_err_total)
        W, chi2, p_m = _mauchly(S, n, d, K)
        out[source] = {
            "SS": ss, "df1": np.full(B, df1), "df2": np.full(B, df2), "MS": ms, "F": F, "p": p,
            "eps_gg": eps_gg, "p_gg": p_gg, "eps_hf": eps_hf, "p_hf": p_hf,
            "W_mauchly": W, "chi2_mauchly": chi2, "p_mauchly": p_m,
            "eta2_p": eta2_p, "eta2_g": eta2_g,
        }
    return out


def anova_frame(Y: np.ndarray, within: Sequence[str]) -> pd.DataFrame:
    """The ANOVA table of one complete dataset Y (n, k1, ...): one row per source."""
    res = rm_anova_batch(np.asarray(Y, dtype=float)[None], within=within)
    rows = [{"source": source, **{k: float(v[0]) for k, v in st.items()}}
            for source, st in res.items()]
    return pd.DataFrame(rows, columns=["source", *STATISTICS])


def rm_anova(
    data: pd.DataFrame,
    *,
    dv: str,
    subject: str,
    within: str | Sequence[str],
    transform: str = "none",
    aggregate: str = "mean",
    alpha: float = 0.05,
    homogeneity: str = HOMOGENEITY_TESTS[0],
) -> pd.DataFrame:
    """Repeated-measures ANOVA of a tidy table (pingouin's ``rm_anova``, for 1 to 3 factors).

    Repetitions are aggregated per subject x cell (``aggregate``: mean or median), subjects
    missing a cell are removed, and ``transform`` (none, log or auto: log when the
    ``homogeneity`` test, Brown-Forsythe or Levene, rejects at ``alpha``) is applied to the
    subject x cell values. Returns one row per source with the columns ``source`` and
    :data:`STATISTICS`. ``.attrs`` holds the ``transform`` decision (a dict), ``removed`` and
    ``cell_counts`` (DataFrames).

    >>> import pingouin as pg
    >>> df = pg.read_dataset("rm_anova2")
    >>> aov = rm_anova(df, dv="Performance", subject="Subject", within=["Time", "Metric"])
    >>> aov[["source", "df1", "df2", "F"]].round(3)
            source  df1   df2       F
    0         Time  1.0   9.0  33.852
    1       Metric  2.0  18.0  26.959
    2  Time:Metric  2.0  18.0  12.632
    """
    from trialstats.stats.aggregate import aggregate_cells
    from trialstats.stats.assumptions import apply_transform, choose_transform

    within = [within] if isinstance(within, str) else list(within)
    if not 1 <= len(within) <= 3:
        raise UsageError(f"within: expected one to three factors, got {within}")
    agg = aggregate_cells(data, dv=dv, subject=subject, within=within, aggregate=aggregate)
    raw_rows = pd.to_numeric(data[dv], errors="coerce").to_numpy(dtype=float)
    decision = choose_transform(agg.Y, transform, alpha, dv, raw_rows, homogeneity=homogeneity)
    out = anova_frame(apply_transform(agg.Y, decision["chosen"]), within)
    out.attrs.update(transform=decision, removed=agg.removed, cell_counts=agg.cell_counts)
    return out
