# The reference numbers of tests/test_lmm.py: lme4 + lmerTest + emmeans on each table here.
#   Rscript tests/data/lmm/lmm_reference.R   (from the repository's top folder)
# Model: y ~ condition + (1 | participant), REML; anova(m, ddf = "Satterthwaite") (type III);
# pairs(emmeans(m, ~ condition, lmer.df = "satterthwaite"), adjust = "tukey").
suppressPackageStartupMessages({library(lmerTest); library(emmeans); library(jsonlite)})
here <- "tests/data/lmm"
out <- list()
for (f in sort(list.files(here, pattern = "\\.csv$"))) {
  d <- read.csv(file.path(here, f), na.strings = "", stringsAsFactors = FALSE)
  d$condition <- factor(d$condition, levels = unique(d$condition))
  m <- lmer(y ~ condition + (1 | participant), data = d, REML = TRUE)
  a <- anova(m, ddf = "Satterthwaite")
  vc <- as.data.frame(VarCorr(m))
  em <- emmeans(m, ~ condition, lmer.df = "satterthwaite")
  ems <- as.data.frame(summary(em))
  pr <- as.data.frame(summary(pairs(em, adjust = "tukey")))
  out[[sub("\\.csv$", "", f)]] <- list(
    lmm = list(F = a[["F value"]], df1 = a[["NumDF"]], df2 = a[["DenDF"]], p = a[["Pr(>F)"]],
               var_subject = vc$vcov[vc$grp == "participant"],
               var_residual = vc$vcov[vc$grp == "Residual"],
               n_obs = nrow(d), n_subjects = length(unique(d$participant))),
    emmeans = lapply(seq_len(nrow(ems)), function(i) list(
      level = as.character(ems$condition[i]), emmean = ems$emmean[i], se = ems$SE[i],
      df = ems$df[i])),
    posthoc = lapply(seq_len(nrow(pr)), function(i) list(
      contrast = as.character(pr$contrast[i]), diff = pr$estimate[i], se = pr$SE[i],
      df = pr$df[i], t = pr$t.ratio[i], p = pr$p.value[i]))
  )
}
writeLines(toJSON(out, auto_unbox = TRUE, digits = NA, pretty = TRUE),
           file.path(here, "reference.json"))
cat("wrote", file.path(here, "reference.json"), "\n")
