"""The report's "Linear mixed model" block of one metric (beside its RM-ANOVA)."""

from __future__ import annotations

from typing import Any

import pandas as pd

from trialstats.report.content import heading, note, par, table
from trialstats.report.format import fmt_num, fmt_p, p_phrase

DDF_NAMES = {"satterthwaite": "Satterthwaite", "kenward-roger": "Kenward-Roger"}


def lmm_blocks(lmm: Any, metric: str, label: str, alpha: float,
               compared: bool = True) -> tuple[list[dict[str, Any]], list[str]]:
    """(blocks, sentences for the APA summary) of the mixed model of ``metric``.

    ``compared``: the RM-ANOVA is shown too, so a disagreement on an effect gets a sentence.
    """
    fit = lmm.fits.get(metric)
    blocks: list[dict[str, Any]] = [heading(f"Linear mixed model of {label}", 2)]
    if fit is None:
        return [], []
    if fit["error"]:
        blocks.append(note(f"No mixed model of {label}: {fit['error']}."))
        return blocks, []
    ddf = DDF_NAMES[lmm.ddf]
    blocks.append(par(
        f"Every valid trial ({fit['n_trials']} trials of {fit['n_subjects']} subjects; the "
        f"baseline condition left out, as in the ANOVA) in a linear mixed model fitted by REML: "
        f"{fit['formula']}, sum-to-zero contrasts, type-III F "
        f"tests with {ddf} denominator df (Kenward-Roger and Satterthwaite are both in "
        "lmm.csv)."
        + (" With random intercepts only, the error strata of the RM-ANOVA are pooled, hence "
           "the large df; [analysis] random = \"rm_anova\" fits the ANOVA's error structure."
           if lmm.random == "intercept" and not lmm.random_slopes else "")))
    for text in fit["notes"]:
        blocks.append(note(f"Fitted instead of what was asked: {text}."
                           if "instead" in text or "dropped" in text else f"{text}."))
    sel = lmm.anova[(lmm.anova["metric"] == metric) & (lmm.anova["ddf"] == lmm.ddf)]
    rows = [[str(r["source"]), fmt_num(r["df1"], 0), fmt_num(r["df2"], 2), fmt_num(r["F"], 2),
             fmt_p(r["p"])] for r in sel.astype(object).to_dict("records")]
    var = pd.DataFrame(fit["variances"])
    vtext = "; ".join(
        f"{r['term']}{(' ' + r['name']) if r['name'] and r['name'] != '(Intercept)' else ''} "
        f"{fmt_num(r['variance'], 4)}" for r in var.to_dict("records"))
    blocks.append(table(f"Linear mixed model of {label}: type-III F tests ({ddf} df). "
                        f"Random-effect variances: {vtext}.",
                        ["effect", "df1", "df2", "F", "p"], rows))
    sentences = []
    parts = []
    for r in sel.astype(object).to_dict("records"):
        kind = "interaction" if ":" in str(r["source"]) else "main effect"
        name = str(r["source"]).replace(":", " x ")
        sig = "significant" if float(r["p"]) < alpha else "not significant"
        parts.append(f"the {kind} of {name} was {sig}, F({fmt_num(r['df1'], 0)}, "
                     f"{fmt_num(r['df2'], 2)}) = {fmt_num(r['F'], 2)}, {p_phrase(r['p'])}")
    if parts:
        text = (f"In the mixed model of {label} ({ddf} df), " + "; ".join(parts) + ".")
        blocks.append(par(text))
        sentences.append(text)
    if compared:
        agree = lmm.agreement[lmm.agreement["metric"] == metric]
        for r in agree[~agree["agree"].astype(bool)].astype(object).to_dict("records"):
            name = str(r["source"]).replace(":", " x ")
            which = "the RM-ANOVA" if r["significant_rm_anova"] else "the mixed model"
            text = (f"The two analyses disagree on the effect of {name} on {label} at alpha = "
                    f"{alpha:g}: only {which} finds it significant (RM-ANOVA, Greenhouse-"
                    f"Geisser: {p_phrase(r['p_rm_anova'])}; mixed model: "
                    f"{p_phrase(r['p_lmm'])}).")
            blocks.append(par(text))
            sentences.append(text)
    return blocks, sentences
