"""Repeated-measures ANOVA and Tukey comparisons. The only module that imports pingouin.

Long (tidy) table in, plain dicts out (JSON-able). One within factor.

rANOVA (`rm_anova`): F, df1 = k − 1, df2 = (k − 1)(n − 1), uncorrected p; Mauchly's W and its p;
Greenhouse-Geisser ε and p; Huynh-Feldt ε = min(1, (n(k−1)ε_GG − 2)/((k−1)(n − 1 − (k−1)ε_GG)))
and p; lower-bound ε = 1/(k − 1) and p; partial η² = F·df1 / (F·df1 + df2). F, p, Mauchly, both
ε and the GG-corrected p come from pingouin (`rm_anova(correction=True)`, `epsilon`); the HF and
lower-bound p are the F tail at the ε-scaled degrees of freedom. Subjects without a value in every
condition are dropped (listwise) and reported.

Tukey (`tukey_rm`), as MATLAB's repeated-measures `multcompare` (Tukey-Kramer): for each pair
(i, j) of the k conditions with n complete subjects, d = mean(y_i − y_j), SE = sd(y_i − y_j)/√n,
df = n − 1, p = P(Q_{k, n−1} > √2·|d|/SE) (studentized range), and the simultaneous 95 %
interval d ± q_{0.95; k, n−1}/√2 · SE. Each pair gets its own error term from the paired
differences. This is *not* pingouin's `pairwise_tukey`, a between-subjects Tukey HSD whose pooled
error ignores the pairing (invalid for repeated measures), nor a pooled-error Tukey on the rANOVA's
MSE (which assumes sphericity); the three give very different p-values.

The omnibus decision (ours; the paper reports the uncorrected p): a measure's conditions differ
when the Greenhouse-Geisser-corrected p is below alpha (`p_omnibus`; for two conditions it is the
uncorrected p, ε = 1). It is used always, not only when Mauchly's test rejects sphericity: with
12 participants that test has little power, and the correction costs little when sphericity
holds. Tukey pairs are computed for every testable measure, but a pair is `significant` only
when the corrected omnibus is (else the pairs are `exploratory`): a pair must never be called
significant after a non-significant omnibus.
"""

from __future__ import annotations

import functools
import itertools
import math
import warnings

import numpy as np
import pandas as pd
import pingouin as pg
from scipy import stats as sps

from hsastudy.analysis.thresholds import ALPHA, MAX_ABS_VALUE
from hsastudy.errors import HsaStudyError

OMNIBUS_CORRECTION = "Greenhouse-Geisser"  # ours: which corrected p decides the omnibus


class NotTestable(HsaStudyError):
    """A measure whose test cannot be computed; the message says why ("not testable: ...")."""


def to_wide(
    data: pd.DataFrame, dv: str, within: str, subject: str, levels: list[str] | None = None
):
    """(wide table subjects x levels with complete rows, dropped [{subject, reason}])."""
    values = numeric_column(data, dv, within, subject)
    d = pd.DataFrame({"s": data[subject].astype(str), "w": data[within].astype(str), "y": values})
    dup = d.dropna().duplicated(["s", "w"])
    if dup.any():
        row = d.dropna()[dup].iloc[0]
        raise HsaStudyError(
            f"subject {row.s!r} has more than one {dv!r} value for {within} "
            f"{row.w!r}; aggregate to one value per subject and condition first"
        )
    wide = d.pivot_table(index="s", columns="w", values="y", aggfunc="first", dropna=False)
    levels = levels or list(pd.unique(d["w"]))  # order of appearance
    wide = wide.reindex(columns=levels)
    all_subjects = sorted(d["s"].unique())
    wide = wide.reindex(all_subjects)
    dropped = []
    for s, row in wide.iterrows():
        missing = [str(c) for c, v in row.items() if pd.isna(v)]
        if missing:
            dropped.append({"subject": s, "reason": f"no value for {', '.join(missing)}"})
    return wide.dropna(), dropped


def numeric_column(data: pd.DataFrame, dv: str, *others: str) -> pd.Series:
    """The dv column as numbers (an empty cell is missing); refuses a missing column, one
    column given for two roles, an empty factor or subject cell, or a non-numeric value,
    naming it and its CSV row."""
    for col in (dv, *others):
        if col not in data.columns:
            raise HsaStudyError(f"no column {col!r} (columns: {', '.join(map(str, data.columns))})")
    if len({dv, *others}) < 1 + len(others):
        raise HsaStudyError(f"the columns {', '.join((dv, *others))} must be different columns")
    for col in others:
        empty = data[col].isna() | (data[col].astype(str).str.strip() == "")
        if empty.any():
            raise HsaStudyError(f"column {col!r} has an empty cell (row {empty.idxmax() + 2})")
    values = pd.to_numeric(data[dv], errors="coerce")
    bad = data[values.isna() & data[dv].notna() & (data[dv].astype(str).str.strip() != "")]
    if len(bad):
        raise HsaStudyError(
            f"column {dv!r} has a non-numeric value {bad[dv].iloc[0]!r} (row {bad.index[0] + 2})"
        )
    return values


def rm_anova(wide: pd.DataFrame, dropped: list[dict] | None = None) -> dict:
    """One-way repeated-measures ANOVA on a complete wide table (subjects x conditions)."""
    n, k = wide.shape
    if k < 2:
        raise NotTestable(f"not testable: a repeated-measures ANOVA needs 2 conditions, got {k}")
    if n < 3:
        raise NotTestable(
            f"not testable: a repeated-measures ANOVA needs at least 3 complete subjects, got {n}"
        )
    wide = wide.astype(float)
    y = wide.to_numpy()
    if not np.isfinite(y).all():
        raise NotTestable("not testable: a value is infinite")
    if np.abs(y).max() > MAX_ABS_VALUE:
        raise NotTestable(
            f"not testable: values up to {np.abs(y).max():.3g} (beyond {MAX_ABS_VALUE:g} a sum "
            "of squares overflows)"
        )
    if np.ptp(y) == 0:
        raise NotTestable(f"not testable: zero variance (every value is {y.flat[0]:g})")
    resid = y - y.mean(axis=1, keepdims=True) - y.mean(axis=0, keepdims=True) + y.mean()
    if np.abs(resid).max() <= 1e-12 * np.abs(y).max():
        raise NotTestable(
            "not testable: zero residual variance (every subject differs between the "
            "conditions by exactly the same amounts)"
        )
    with warnings.catch_warnings():  # pingouin 0.7 on pandas 3 warns about its own internals
        warnings.filterwarnings("ignore", message="The inplace keyword")
        warnings.filterwarnings("ignore", category=RuntimeWarning)  # NaN checked below
        res = pg.rm_anova(wide, correction=True).iloc[0]
        eps_hf = float(pg.epsilon(wide, correction="hf"))
    if not all(key in res and np.isfinite(float(res[key])) for key in ("F", "p_unc", "eps")):
        raise NotTestable("not testable: the ANOVA's F or p is not a number for these values")
    F, df1, df2 = float(res["F"]), int(res["ddof1"]), int(res["ddof2"])
    p = float(res["p_unc"])
    eps_gg = float(res["eps"])
    # Two levels: sphericity holds trivially, and pingouin reports no test or correction.
    p_gg = float(res["p_GG_corr"]) if "p_GG_corr" in res else p
    W = float(res["W_spher"]) if "W_spher" in res else 1.0
    p_spher = float(res["p_spher"]) if "p_spher" in res else 1.0
    eps_lb = 1.0 / (k - 1)

    def corrected(eps):
        return float(sps.f.sf(F, df1 * eps, df2 * eps)) if math.isfinite(F) else float("nan")

    return {
        "F": F,
        "df1": df1,
        "df2": df2,
        "p": p,
        "p_gg": p_gg,
        "p_omnibus": p_gg,
        "correction": OMNIBUS_CORRECTION,
        "eps_gg": eps_gg,
        "p_hf": corrected(eps_hf),
        "eps_hf": eps_hf,
        "p_lb": corrected(eps_lb),
        "eps_lb": eps_lb,
        "W": W,
        "p_spher": p_spher,
        "np2": F * df1 / (F * df1 + df2) if math.isfinite(F) else float("nan"),
        "ges": generalised_eta_squared(y),
        "n_subjects": n,
        "subjects": [str(s) for s in wide.index],
        "dropped": list(dropped or []),
    }


def generalised_eta_squared(y: np.ndarray) -> float:
    """Generalised η² of a one-way within-subjects design (Olejnik & Algina 2003; Bakeman
    2005): SS_condition / (SS_condition + SS_subjects + SS_error), from a complete (n, k)
    table. Unlike partial η² it keeps the between-subject variance in the denominator, so it
    compares with between-subjects designs; it cannot be computed from F and df alone."""
    grand = y.mean()
    ss_cond = y.shape[0] * float(((y.mean(axis=0) - grand) ** 2).sum())
    ss_subj = y.shape[1] * float(((y.mean(axis=1) - grand) ** 2).sum())
    ss_total = float(((y - grand) ** 2).sum())
    ss_err = ss_total - ss_cond - ss_subj
    return ss_cond / (ss_cond + ss_subj + ss_err) if ss_total > 0 else float("nan")


def tost_paired(wide: pd.DataFrame, bound: float, alpha: float = ALPHA) -> dict:
    """Equivalence of every pair of conditions by two one-sided paired t-tests (TOST, Schuirmann
    1987; Lakens 2017) against the smallest effect of interest ±bound (the measure's unit): per
    pair (a, b), d = y_a − y_b, p = max(P(t ≥ (mean d + bound)/SE), P(t ≤ (mean d − bound)/SE))
    on n − 1 df. All conditions are equivalent when every pair is (intersection-union: the
    largest pair p, no correction needed). Returns {"bound", "p", "equivalent", "pairs": [{"a",
    "b", "diff", "p"}]}."""
    n = wide.shape[0]
    pairs: list[dict] = []
    for a, b in itertools.combinations(wide.columns, 2):
        d = wide[a].to_numpy(float) - wide[b].to_numpy(float)
        se = float(d.std(ddof=1) / math.sqrt(n))
        m = float(d.mean())
        if se > 0:
            p = max(float(sps.t.sf((m + bound) / se, n - 1)),
                    float(sps.t.cdf((m - bound) / se, n - 1)))  # fmt: skip
        else:
            p = 0.0 if abs(m) < bound else 1.0
        pairs.append({"a": str(a), "b": str(b), "diff": m, "p": p})
    p_all = max(float(t["p"]) for t in pairs)
    return {"bound": bound, "p": p_all, "equivalent": p_all < alpha, "pairs": pairs}


@functools.lru_cache(maxsize=64)
def _studentized_range_quantile(q: float, k: int, df: int) -> float:
    """scipy's studentized range quantile, once per (q, k, df): it is found by root finding
    over a numerically integrated cdf (0.14 s a call), and an analysis asks it the same for
    every measure with the same participants."""
    return float(sps.studentized_range.ppf(q, k, df))


def tukey_rm(wide: pd.DataFrame, alpha: float = ALPHA, omnibus: bool = True) -> list[dict]:
    """All pairs, MATLAB repeated-measures multcompare (Tukey-Kramer); see module docstring.

    A pair is `significant` when its p < alpha and the omnibus (`omnibus`) was significant."""
    n, k = wide.shape
    q_crit = _studentized_range_quantile(1 - alpha, k, n - 1)
    out = []
    for a, b in itertools.combinations(wide.columns, 2):
        diff = wide[a].to_numpy(float) - wide[b].to_numpy(float)
        d = float(diff.mean())
        se = float(diff.std(ddof=1) / math.sqrt(n))
        if se > 0:
            p = float(sps.studentized_range.sf(math.sqrt(2) * abs(d) / se, k, n - 1))
        else:
            p = 0.0 if d != 0 else 1.0
        half = q_crit / math.sqrt(2) * se
        out.append(
            {
                "a": str(a),
                "b": str(b),
                "diff": d,
                "se": se,
                "df": n - 1,
                "p": min(p, 1.0),
                "ci_low": d - half,
                "ci_high": d + half,
                "significant": omnibus and p < alpha,
            }
        )
    return out


def analyse_measure(
    data: pd.DataFrame,
    dv: str,
    within: str,
    subject: str,
    levels: list[str] | None = None,
    alpha: float = ALPHA,
    equivalence_bound: float | None = None,
) -> dict:
    """rANOVA and Tukey pairs: {"anova": {...}, "significant": bool, "posthoc": [...],
    "exploratory": bool}. `significant` is the corrected omnibus (`p_omnibus` < alpha); when it
    is not, the pairs are exploratory and none is significant. With equivalence_bound, also
    "equivalence": `tost_paired` at that bound."""
    wide, dropped = to_wide(data, dv, within, subject, levels)
    anova = rm_anova(wide, dropped)
    significant = anova["p_omnibus"] < alpha
    posthoc = tukey_rm(wide, alpha, omnibus=significant)
    out = {
        "anova": anova,
        "significant": significant,
        "posthoc": posthoc,
        "exploratory": not significant,
    }
    if equivalence_bound is not None:
        out["equivalence"] = tost_paired(wide, equivalence_bound, alpha)
    return out


def friedman_kendall(wide: pd.DataFrame) -> dict:
    """Friedman's test and Kendall's W on a complete wide table of ranks or scores."""
    n, k = wide.shape
    chi2, p = sps.friedmanchisquare(*[wide[c].to_numpy(float) for c in wide.columns])
    return {
        "chi2": float(chi2),
        "df": k - 1,
        "p": float(p),
        "kendall_w": float(chi2 / (n * (k - 1))),
        "n_subjects": n,
    }
