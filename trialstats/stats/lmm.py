"""Trial-level linear mixed model beside the RM-ANOVA: REML, type-III F tests with Satterthwaite
or Kenward-Roger df, estimated marginal means and pairwise contrasts (lme4 + lmerTest/pbkrtest +
emmeans in R). Every valid trial is used; a subject who lost a cell is not removed.

Random-effects structures (``random``):

* ``"intercept"``: ``(1 | subject)``;
* ``"rm_anova"``: ``(1 | subject)`` + ``(1 | subject:E)`` for every within effect E (the
  highest-order one only when some cell has several trials, else it is the residual): the
  error strata of the RM-ANOVA, so on balanced data its F tests and df equal the ANOVA's;
* ``random_slopes=[...]`` (with ``"intercept"``): ``(1 + A | subject)``, unstructured.

A singular fit (a variance, or a Cholesky diagonal, below lme4's ``isSingular`` tolerance) is
simplified as lme4 users do (the random slopes are dropped, else the zero-variance term) and
refitted; ``LMMResult.notes`` says what was fitted instead. Formulas: ``docs/statistics.md``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from trialstats.errors import InputError, UsageError
from trialstats.stats.aggregate import check_columns, level_order, numeric_column
from trialstats.stats.anova import effect_sources
from trialstats.stats.lmm_ddf import (
    KenwardRoger,
    Satterthwaite,
    _coding,
    f_pvalue,
    fixed_design,
    type3_contrasts,
)
from trialstats.stats.lmm_fit import Fit, Model, RandomTerm, fit_reml, singular_terms
from trialstats.stats.pairwise import P_ADJUST, adjust_p

RANDOM = ("intercept", "rm_anova")
DDF = ("satterthwaite", "kenward-roger")
TRANSFORMS = ("none", "log")
#: columns of the F-test table (``lmm.csv``)
LMM_COLUMNS = ["metric", "transform", "ddf", "source", "F", "df1", "df2", "p"]
EMM_COLUMNS = ["emmean", "SE", "df", "ci_low", "ci_high"]
PAIR_COLUMNS = ["factor", "fixed_factor", "fixed_level", "A", "B", "estimate", "SE", "df", "t",
                "p", "p_adj", "p_adjust", "significant"]


class FitError(InputError):
    """The requested random-effects structure cannot be estimated from these data."""


@dataclass
class LMMResult:
    """One fitted model: F tests, marginal means, contrasts, variances and notes.

    ``anova``: ddf, source, F, df1, df2, p (one row per term and df method);
    ``emmeans``: ddf, the factors, emmean, SE, df, ci_low, ci_high (95%);
    ``pairwise``: ddf, factor, fixed_factor, fixed_level, A, B, estimate (A - B), SE, df, t, p,
    p_adj, p_adjust, significant; ``variances``: term, name, variance (and covariances);
    ``formula``: what was fitted, lme4-style; ``notes``: what was simplified and why.
    """

    anova: pd.DataFrame
    emmeans: pd.DataFrame
    pairwise: pd.DataFrame
    variances: pd.DataFrame
    formula: str
    requested: str
    notes: list[str] = field(default_factory=list)
    n_trials: int = 0
    n_subjects: int = 0
    deviance: float = float("nan")
    theta: list[float] = field(default_factory=list)
    sigma: float = float("nan")


def _terms_for(structure: str, slopes: Sequence[str], codes: np.ndarray, subj: np.ndarray,
               within: list[str], levels: list[int], reps: bool,
               sname: str = "subject") -> list[RandomTerm]:
    ones = np.ones((len(subj), 1))
    if slopes:
        cols, names = [ones], ["(Intercept)"]
        for f in slopes:
            i = within.index(f)
            cols.append(_coding(levels[i], "sum")[codes[:, i]])
            names.extend(f"{f}{j + 1}" for j in range(levels[i] - 1))
        lhs = " + ".join(["1", *slopes])
        return [RandomTerm(f"{lhs} | {sname}", subj, np.hstack(cols), names)]
    terms = [RandomTerm(sname, subj, ones, ["(Intercept)"])]
    if structure == "rm_anova":
        effects = effect_sources(within)
        if not reps:  # one trial per cell: subject x the highest effect is the residual
            effects = effects[:-1]
        for source, idx in effects:
            key = np.column_stack([subj, codes[:, list(idx)]])
            _, group = np.unique(key, axis=0, return_inverse=True)
            terms.append(RandomTerm(f"{sname}:{source}", group.ravel(), ones, ["(Intercept)"]))
    return terms


def _formula(terms: list[RandomTerm], within: list[str], dv: str = "y") -> str:
    fixed = " * ".join(within)
    parts = [f"(1 | {t.name})" if " | " not in t.name else f"({t.name})" for t in terms]
    return f"{dv} ~ {fixed}" + "".join(f" + {p}" for p in parts)


def _variances(fit: Fit) -> pd.DataFrame:
    rows, pos = [], 0
    s2 = fit.sigma**2
    for t in fit.terms:
        tri = t.tri()
        T = np.zeros((t.q, t.q))
        for k, (i, j) in enumerate(tri):
            T[i, j] = fit.theta[pos + k]
        C = s2 * T @ T.T
        for i, j in tri:
            name = t.columns[i] if i == j else f"cov({t.columns[j]}, {t.columns[i]})"
            rows.append({"term": t.name, "name": name, "variance": float(C[i, j])})
        pos += len(tri)
    rows.append({"term": "Residual", "name": "", "variance": float(s2)})
    return pd.DataFrame(rows, columns=["term", "name", "variance"])


def lmm(
    data: pd.DataFrame,
    *,
    dv: str,
    within: str | Sequence[str],
    subject: str,
    random: str = "intercept",
    random_slopes: Sequence[str] = (),
    ddf: str | Sequence[str] = "satterthwaite",
    transform: str = "none",
    p_adjust: str = "holm",
    alpha: float = 0.05,
    compare: str | None = None,
    levels: dict[str, Sequence[Any]] | None = None,
    what: str = "table",
    marginal: bool = True,
) -> LMMResult:
    """Fit a trial-level LMM by REML and test every fixed effect (type III, sum contrasts).

    ``ddf``: ``satterthwaite`` (lmerTest), ``kenward-roger`` (pbkrtest) or both (a list).
    ``transform``: ``log`` analyses log(dv) per trial. ``compare``: the factor whose level
    pairs are compared at each level of the other factors (default: the first within factor);
    ``p_adjust`` is applied within each such family (as ``pairs(emmeans(m, ~ A | B))``).
    ``marginal=False`` skips the marginal means and contrasts (for Monte Carlo studies).

    >>> import pingouin as pg
    >>> df = pg.read_dataset("rm_anova2")
    >>> res = lmm(df, dv="Performance", within=["Time", "Metric"], subject="Subject",
    ...           random="rm_anova")
    >>> res.anova[["source", "df1", "df2"]].round(6).values.tolist()
    [['Time', 1, 9.0], ['Metric', 2, 18.0], ['Time:Metric', 2, 18.0]]
    """
    within = [within] if isinstance(within, str) else list(within)
    ddfs = [ddf] if isinstance(ddf, str) else list(ddf)
    if not isinstance(data, pd.DataFrame):
        raise UsageError(f"data: expected a pandas DataFrame, got {type(data).__name__}")
    if not 1 <= len(within) <= 3:
        raise UsageError(f"within: expected one to three factors, got {within}")
    if random not in RANDOM:
        raise UsageError(f"random: expected one of {list(RANDOM)}, got {random!r}")
    for d in ddfs:
        if d not in DDF:
            raise UsageError(f"ddf: expected one of {list(DDF)}, got {d!r}")
    if transform not in TRANSFORMS:
        raise UsageError(f"transform: expected one of {list(TRANSFORMS)}, got {transform!r}")
    if p_adjust not in P_ADJUST:
        raise UsageError(f"p_adjust: expected one of {list(P_ADJUST)}, got {p_adjust!r}")
    slopes = list(random_slopes or [])
    for f in slopes:
        if f not in within:
            raise UsageError(f"random_slopes: {f!r} is not one of the within factors {within}")
    if slopes and random != "intercept":
        raise UsageError("random_slopes: only with random='intercept' ((1 + A | subject)); "
                         "with 'rm_anova' the slope would duplicate (1 | subject:A)")
    compare = compare or within[0]
    if compare not in within:
        raise UsageError(f"compare: expected one of the factors {within}, got {compare!r}")
    check_columns(data, [subject, *within, dv], what)
    y_all = numeric_column(data, dv, what)
    keep = y_all.notna().to_numpy() & data[[subject, *within]].notna().all(axis=1).to_numpy()
    frame = data.loc[keep, [subject, *within]].copy()
    y = y_all.to_numpy()[keep]
    if transform == "log":
        if np.any(y <= 0):
            raise InputError(f"{what}: {dv}: {int(np.sum(y <= 0))} value(s) <= 0; the log "
                             "transform needs positive values")
        y = np.log(y)
    order = {f: list((levels or {}).get(f) or level_order(frame[f])) for f in within}
    for f in within:
        present = set(frame[f])
        gone = [v for v in order[f] if v not in present]
        if gone and (levels or {}).get(f):
            raise InputError(f"{what}: {dv}: level(s) {gone} of factor '{f}' have no trial "
                             "with a value")
        order[f] = [v for v in order[f] if v in present]
        if len(order[f]) < 2:
            raise InputError(f"{what}: {dv}: factor '{f}' has {len(order[f])} level(s) "
                             f"{order[f]} in the data; a factor needs at least two")
    codes = np.column_stack([pd.Categorical(frame[f].astype(object), categories=order[f]).codes
                             for f in within]).astype(int)
    if np.any(codes < 0):
        i, j = np.argwhere(codes < 0)[0]
        raise InputError(f"{what}: {dv}: factor '{within[j]}' has the level "
                         f"{frame[within[j]].iloc[i]!r}, not one of {order[within[j]]}")
    subjects = level_order(frame[subject])
    subj = pd.Categorical(frame[subject].astype(object), categories=subjects).codes.astype(int)
    n = len(y)
    if len(subjects) < 2:
        raise InputError(f"{what}: {dv}: {len(subjects)} subject(s) with values; the mixed "
                         "model needs at least two")
    K = int(np.prod([len(order[f]) for f in within]))
    cell_id = np.ravel_multi_index(codes.T, [len(order[f]) for f in within])
    if len(np.unique(cell_id)) < K:
        raise InputError(f"{what}: {dv}: some cells of {' x '.join(within)} have no trial; "
                         "the full-factorial fixed effects cannot be estimated")
    if n <= K + 1:
        raise InputError(f"{what}: {dv}: {n} trials for {K} cells; too few to estimate "
                         "the residual variance")
    if np.ptp(y) == 0:
        raise InputError(f"{what}: {dv}: every value is {y[0]:g}; a variable without "
                         "variance cannot be modelled")
    per_subject = np.bincount(subj, minlength=len(subjects))
    notes = []
    if np.any(per_subject == 1):
        lone = [str(s) for s, c in zip(subjects, per_subject, strict=True) if c == 1]
        notes.append(f"subject(s) {', '.join(lone)} have a single trial: they inform the "
                     "fixed effects only through the subject variance")
    levels_n = [len(order[f]) for f in within]
    shown = f"log({dv})" if transform == "log" else dv
    X, _ = fixed_design(codes, within, levels_n, "sum")
    reps = bool(np.any(np.bincount(subj * K + cell_id) > 1))
    terms = _terms_for(random, slopes, codes, subj, within, levels_n, reps, subject)
    requested = _formula(terms, within, shown)

    fit, model = None, None
    for _ in range(len(terms) + 2):
        model = Model(X, y, subj, terms)
        try:
            fit = fit_reml(model)
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            if any(t.q > 1 for t in terms):
                notes.append(f"{_formula(terms, within, shown)} did not converge ({exc}); the "
                             "random slopes were dropped")
                terms = _terms_for("intercept", [], codes, subj, within, levels_n, reps, subject)
                continue
            raise FitError(f"{what}: {dv}: {_formula(terms, within, shown)}: {exc}") from None
        sing = singular_terms(fit)
        if not sing:
            break
        names = ", ".join(terms[k].name for k in sing)
        if any(terms[k].q > 1 for k in sing):
            notes.append(f"singular fit of {_formula(terms, within, shown)} (a variance of "
                         f"({names}) estimated as 0 or perfectly correlated); the random "
                         "slopes were dropped")
            terms = _terms_for("intercept", [], codes, subj, within, levels_n, reps, subject)
        else:
            notes.append(f"singular fit: the variance of ({names}) was estimated as 0; the "
                         "term was dropped")
            terms = [t for k, t in enumerate(terms) if k not in sing]
    assert fit is not None and model is not None
    if singular_terms(fit):
        raise FitError(f"{what}: {dv}: no non-singular random-effects structure found")

    Ls = type3_contrasts(within, levels_n)
    engines: dict[str, Any] = {}
    rows = []
    for d in ddfs:
        eng = Satterthwaite(model, fit) if d == "satterthwaite" else KenwardRoger(model, fit)
        engines[d] = eng
        for source, _ in effect_sources(within):
            F, df1, df2 = eng.ftest(Ls[source])
            rows.append({"ddf": d, "source": source, "F": F, "df1": int(df1),
                         "df2": float(df2), "p": f_pvalue(F, df1, df2)})
    anova = pd.DataFrame(rows, columns=["ddf", "source", "F", "df1", "df2", "p"])

    cells = list(itertools.product(*(range(k) for k in levels_n)))
    Xc, _ = fixed_design(np.array(cells), within, levels_n, "sum")
    emm_rows, pair_rows = [], []
    ci = within.index(compare)
    others = [f for f in within if f != compare]
    for d, eng in engines.items() if marginal else ():
        V = eng.vcov if d == "satterthwaite" else eng.PhiA
        for c, x in zip(cells, Xc, strict=True):
            est, se, df = float(x @ fit.beta), float(np.sqrt(x @ V @ x)), eng.df1(x)
            half = float(stats.t.ppf(0.975, df)) * se
            emm_rows.append({"ddf": d, **{f: order[f][c[i]] for i, f in enumerate(within)},
                             "emmean": est, "SE": se, "df": df, "ci_low": est - half,
                             "ci_high": est + half})
        index = {c: k for k, c in enumerate(cells)}
        for fixed in itertools.product(*(range(len(order[f])) for f in others)):
            fam = []
            for a, b in itertools.combinations(range(levels_n[ci]), 2):
                ca, cb = list(fixed), list(fixed)
                ca.insert(ci, a)
                cb.insert(ci, b)
                lvec = Xc[index[tuple(ca)]] - Xc[index[tuple(cb)]]
                est, se = float(lvec @ fit.beta), float(np.sqrt(lvec @ V @ lvec))
                df = eng.df1(lvec)
                t = est / se
                fam.append({"ddf": d, "factor": compare,
                            "fixed_factor": ", ".join(others) if others else None,
                            "fixed_level": (", ".join(str(order[f][v]) for f, v in
                                                      zip(others, fixed, strict=True))
                                            if len(others) > 1 else
                                            (order[others[0]][fixed[0]] if others else None)),
                            "A": order[compare][a], "B": order[compare][b], "estimate": est,
                            "SE": se, "df": df, "t": t,
                            "p": float(2 * stats.t.sf(abs(t), df))})
            padj = adjust_p(np.array([r["p"] for r in fam]), p_adjust)
            for r, pa in zip(fam, padj, strict=True):
                r.update(p_adj=float(pa), p_adjust=p_adjust, significant=bool(pa < alpha))
            pair_rows.extend(fam)
    return LMMResult(
        anova=anova,
        emmeans=pd.DataFrame(emm_rows, columns=["ddf", *within, *EMM_COLUMNS]),
        pairwise=pd.DataFrame(pair_rows, columns=["ddf", *PAIR_COLUMNS]),
        variances=_variances(fit), formula=_formula(terms, within, shown), requested=requested,
        notes=notes, n_trials=n, n_subjects=len(subjects), deviance=fit.deviance,
        theta=[float(t) for t in fit.theta], sigma=fit.sigma)


def lmm_frames(results: dict[tuple[str, str], LMMResult]) -> dict[str, pd.DataFrame]:
    """The tables of several fits, keyed (metric, transform): ``lmm`` (metric, transform, ddf,
    source, F, df1, df2, p), ``lmm_emmeans`` and ``lmm_pairwise`` (metric, transform first).
    """
    parts: dict[str, list[pd.DataFrame]] = {"lmm": [], "lmm_emmeans": [], "lmm_pairwise": []}
    for (metric, tr), res in results.items():
        for key, frame in (("lmm", res.anova), ("lmm_emmeans", res.emmeans),
                           ("lmm_pairwise", res.pairwise)):
            f = frame.copy()
            f.insert(0, "transform", tr)
            f.insert(0, "metric", metric)
            parts[key].append(f)
    empty = {"lmm": LMM_COLUMNS, "lmm_emmeans": ["metric", "transform", "ddf", *EMM_COLUMNS],
             "lmm_pairwise": ["metric", "transform", "ddf", *PAIR_COLUMNS]}
    return {k: (pd.concat(v, ignore_index=True) if v else pd.DataFrame(columns=empty[k]))
            for k, v in parts.items()}
