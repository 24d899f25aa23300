# Reference values for tests/test_stats_lmm.py: lme4 + lmerTest + pbkrtest + emmeans on the
# tables written by make_lmm_data.py. Run from the repo root:
#   python tests/data/make_lmm_data.py && Rscript tests/data/lmm_reference.R
# Versions used are written to lmm_reference_versions.csv.
suppressMessages({library(lmerTest); library(pbkrtest); library(emmeans)})
options(contrasts = c("contr.sum", "contr.poly"))
emm_options(lmerTest.limit = 1e5, pbkrtest.limit = 1e5)
# a tight optimum: lme4's default stopping point moves Satterthwaite df in the 5th digit
ctrl <- lmerControl(optimizer = "nloptwrap",
                    optCtrl = list(xtol_abs = 1e-13, ftol_abs = 1e-15, xtol_rel = 1e-15,
                                   ftol_rel = 1e-16, maxeval = 1e5),
                    check.conv.singular = "ignore")
dir <- "tests/data"
formulas <- list(
  intercept = y ~ method * delay + (1 | subject),
  rm_anova = y ~ method * delay + (1 | subject) + (1 | subject:method) +
    (1 | subject:delay) + (1 | subject:method:delay),
  slopes = y ~ method * delay + (1 + method | subject))
cases <- list(c("balanced", "intercept"), c("balanced", "rm_anova"),
              c("missing", "intercept"), c("missing", "rm_anova"),
              c("slopes", "slopes"), c("slopes", "intercept"),
              c("unequal", "intercept"), c("unequal", "rm_anova"))
anova_rows <- list(); fit_rows <- list(); emm_rows <- list(); pair_rows <- list()
for (cs in cases) {
  ds <- cs[1]; mod <- cs[2]
  d <- read.csv(file.path(dir, paste0("lmm_", ds, ".csv")))
  d$method <- factor(d$method); d$delay <- factor(d$delay_ms); d$subject <- factor(d$subject)
  m <- lmer(formulas[[mod]], data = d, REML = TRUE, control = ctrl)
  vc <- as.data.frame(VarCorr(m))
  fit_rows[[length(fit_rows) + 1]] <- data.frame(
    dataset = ds, model = mod,
    what = c("deviance", "sigma", paste0("theta", seq_along(getME(m, "theta"))),
             paste0("vc:", vc$grp, ":", vc$var1, ":", vc$var2)),
    value = c(REMLcrit(m), sigma(m), getME(m, "theta"), vc$vcov))
  for (ddf in c("Satterthwaite", "Kenward-Roger")) {
    a <- anova(m, type = 3, ddf = ddf)
    anova_rows[[length(anova_rows) + 1]] <- data.frame(
      dataset = ds, model = mod, ddf = ddf, source = rownames(a), F = a[["F value"]],
      df1 = a$NumDF, df2 = a$DenDF, p = a[["Pr(>F)"]])
    lmer_df <- if (ddf == "Satterthwaite") "satterthwaite" else "kenward-roger"
    em <- emmeans(m, ~ method | delay, lmer.df = lmer_df)
    es <- as.data.frame(summary(em))
    emm_rows[[length(emm_rows) + 1]] <- data.frame(
      dataset = ds, model = mod, ddf = ddf, method = es$method, delay_ms = es$delay,
      emmean = es$emmean, SE = es$SE, df = es$df)
    pr <- as.data.frame(summary(pairs(em, adjust = "holm")))
    pair_rows[[length(pair_rows) + 1]] <- data.frame(
      dataset = ds, model = mod, ddf = ddf, delay_ms = pr$delay, contrast = pr$contrast,
      estimate = pr$estimate, SE = pr$SE, df = pr$df, t = pr$t.ratio, p_holm = pr$p.value)
  }
}
w <- function(x, f) write.csv(do.call(rbind, x), file.path(dir, f), row.names = FALSE)
w(anova_rows, "lmm_reference_anova.csv"); w(fit_rows, "lmm_reference_fit.csv")
w(emm_rows, "lmm_reference_emmeans.csv"); w(pair_rows, "lmm_reference_pairs.csv")
# the classical RM-ANOVA of the balanced table's cell means (error strata), for the
# equality with random = "rm_anova"
d <- read.csv(file.path(dir, "lmm_balanced.csv"))
cm <- aggregate(y ~ subject + method + delay_ms, data = d, FUN = mean)
cm$method <- factor(cm$method); cm$delay <- factor(cm$delay_ms); cm$subject <- factor(cm$subject)
s <- summary(aov(y ~ method * delay + Error(subject / (method * delay)), data = cm))
aov_rows <- list()
for (stratum in names(s)) {
  t <- s[[stratum]][[1]]
  rn <- trimws(rownames(t))
  for (i in seq_along(rn)) if (rn[i] != "Residuals")
    aov_rows[[length(aov_rows) + 1]] <- data.frame(
      source = sub(":", ":", rn[i]), F = t[i, "F value"], df1 = t[i, "Df"],
      df2 = t["Residuals", "Df"], p = t[i, "Pr(>F)"])
}
w(aov_rows, "lmm_reference_aov.csv")
write.csv(data.frame(package = c("R", "lme4", "lmerTest", "pbkrtest", "emmeans"),
                     version = c(R.version.string, as.character(packageVersion("lme4")),
                                 as.character(packageVersion("lmerTest")),
                                 as.character(packageVersion("pbkrtest")),
                                 as.character(packageVersion("emmeans")))),
          file.path(dir, "lmm_reference_versions.csv"), row.names = FALSE)
