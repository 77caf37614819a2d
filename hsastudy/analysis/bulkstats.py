"""The statistics of `stats` for many studies at once: the rANOVA and the Tukey pairs, in numpy.

One array holds every study: y of shape (S, n, k), S studies of n subjects (rows) and k
conditions (columns), NaN where a subject has no value in a condition. Each study is analysed
exactly as `stats.analyse_measure` analyses its own wide table: the subjects with a value in
every condition (listwise), then

- `rm_anova`: F(k − 1, (k − 1)(n − 1)) and its p; Mauchly's W and its p (as pingouin and R's
  mauchly.test: the second-order chi-square term); Greenhouse-Geisser ε (capped at 1) and p;
  Huynh-Feldt ε = min(1, (n(k−1)ε_GG − 2)/((k−1)(n − 1 − (k−1)ε_GG))) and p; lower-bound ε and
  p; partial η². A study that `stats.rm_anova` would refuse gets NaN and the same reason.
- `tukey_rm`: for each pair (i, j), MATLAB's repeated-measures multcompare: d = mean(y_i − y_j),
  SE = sd(y_i − y_j)/√n, df = n − 1, q = √2·|d|/SE, p = P(Q_{k, n−1} > q) and the 95 %
  interval d ± q_{0.95; k, n−1}/√2 · SE.

The tests hold every number to `stats` (pingouin's rm_anova and epsilon, scipy's F and
studentized range) at 1e-9. What makes it fast: sums over masked arrays instead of a pandas
pivot and pingouin per study, scipy.special's F and chi-square tails on whole arrays, and one
studentized-range quantile per (k, n − 1, alpha), since q > q_crit is p < alpha. That p itself
(a numerical double integral in scipy, ~40 ms each) is computed only where asked, or where q
lies within 1e-6 of q_crit, so that the decision is always p < alpha.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import special
from scipy import stats as sps

from hsastudy.analysis.thresholds import ALPHA, MAX_ABS_VALUE

NEAR_CRITICAL = 1e-6  # |q / q_crit − 1| below which the decision is taken on p itself


@dataclass(frozen=True)
class Anova:
    """One rANOVA per study: arrays of shape (S,); NaN (and the reason in `why`) where a study
    cannot be tested."""

    F: np.ndarray
    df1: int
    df2: np.ndarray  # (k − 1)(n − 1), from each study's complete subjects
    p: np.ndarray
    p_gg: np.ndarray
    eps_gg: np.ndarray
    p_hf: np.ndarray
    eps_hf: np.ndarray
    p_lb: np.ndarray
    eps_lb: float
    W: np.ndarray
    p_spher: np.ndarray
    np2: np.ndarray
    n_subjects: np.ndarray  # complete subjects per study
    why: list[str]  # "" where the study was tested, else the reason ("not testable: ...")


@dataclass(frozen=True)
class Tukey:
    """Every pair (a, b) of conditions, per study: arrays of shape (S, pairs)."""

    pairs: list[tuple[int, int]]  # column indices (a, b), a < b, in itertools.combinations order
    diff: np.ndarray
    se: np.ndarray
    df: np.ndarray  # (S,): n − 1
    q: np.ndarray  # √2·|d|/SE (inf where SE = 0 and d ≠ 0, 0 where both are 0)
    q_crit: np.ndarray  # (S,): q_{1 − alpha; k, n − 1}
    ci_low: np.ndarray
    ci_high: np.ndarray
    significant: np.ndarray  # bool: p < alpha
    p: np.ndarray | None  # only when asked (p_values=True)


def complete(y: np.ndarray) -> np.ndarray:
    """(S, n) bool: the subjects with a value in every condition (NaN is missing)."""
    y = _check(y)
    return ~np.isnan(y).any(axis=2)


def _check(y: np.ndarray) -> np.ndarray:
    y = np.asarray(y, dtype=float)
    if y.ndim != 3:
        raise ValueError(f"values must be (studies, subjects, conditions), got shape {y.shape}")
    return y


def rm_anova(y: np.ndarray) -> Anova:
    """The one-way repeated-measures ANOVA of every study of y (S, n, k); see the module."""
    y = _check(y)
    S, _, k = y.shape
    if k < 2:
        raise ValueError(f"a repeated-measures ANOVA needs 2 conditions, got {k}")
    keep = complete(y)
    n = keep.sum(axis=1)
    w = keep[:, :, None]
    z = np.where(w, y, 0.0)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        col = z.sum(axis=1) / n[:, None]  # (S, k) condition means
        grand = col.mean(axis=1)  # (S,)
        row = z.mean(axis=2)  # (S, n) subject means (complete subjects)
        resid = np.where(w, z - row[:, :, None] - col[:, None, :] + grand[:, None, None], 0.0)
        ss_cond = n * ((col - grand[:, None]) ** 2).sum(axis=1)
        ss_err = (resid**2).sum(axis=(1, 2))
        df1, df2 = k - 1, (k - 1) * (n - 1)
        F = (ss_cond / df1) / (ss_err / df2)
        p = special.fdtrc(df1, df2, F)
        dev = np.where(w, z - col[:, None, :], 0.0)
        cov = np.einsum("sia,sib->sab", dev, dev) / (n - 1)[:, None, None]
        C = _orthonormal_contrasts(k)
        M = C.T @ cov @ C  # (S, d, d)
        d = k - 1
        tr = np.trace(M, axis1=1, axis2=2)
        tr2 = np.einsum("sab,sba->s", M, M)
        if d > 1:
            eps_gg = np.minimum(tr**2 / (d * tr2), 1.0)
            eps_hf = np.minimum((n * d * eps_gg - 2) / (d * (n - 1 - d * eps_gg)), 1.0)
            W, p_spher = _mauchly(M, n - 1, k)
            p_gg = special.fdtrc(df1 * eps_gg, df2 * eps_gg, F)
        else:  # two levels: sphericity holds trivially
            eps_gg = eps_hf = np.ones(S)
            W, p_spher = np.ones(S), np.ones(S)
            p_gg = p.copy()
        p_hf = special.fdtrc(df1 * eps_hf, df2 * eps_hf, F)
        eps_lb = 1.0 / d
        p_lb = special.fdtrc(df1 * eps_lb, df2 * eps_lb, F)
        np2 = F * df1 / (F * df1 + df2)
        why = [
            _untestable(y[s][keep[s]], int(n[s]), resid[s][keep[s]], F[s], p[s], eps_gg[s])
            for s in range(S)
        ]
    bad = np.array([bool(r) for r in why])
    out = {
        "F": F, "p": p, "p_gg": p_gg, "eps_gg": eps_gg, "p_hf": p_hf, "eps_hf": eps_hf,
        "p_lb": p_lb, "W": W, "p_spher": p_spher, "np2": np2,
    }  # fmt: skip
    for name, values in out.items():
        values = np.array(values, dtype=float)
        values[bad] = np.nan
        out[name] = values
    return Anova(df1=df1, df2=df2, eps_lb=eps_lb, n_subjects=n, why=why, **out)


def _untestable(y, n: int, resid, F, p, eps_gg) -> str:
    """Why `stats.rm_anova` would refuse this study's complete table (its messages, in its
    order), or ""."""
    if n < 3:
        return (
            f"not testable: a repeated-measures ANOVA needs at least 3 complete subjects, got {n}"
        )
    if not np.isfinite(y).all():
        return "not testable: a value is infinite"
    top = np.abs(y).max()
    if top > MAX_ABS_VALUE:
        return (
            f"not testable: values up to {top:.3g} (beyond {MAX_ABS_VALUE:g} a sum "
            "of squares overflows)"
        )
    if np.ptp(y) == 0:
        return f"not testable: zero variance (every value is {y.flat[0]:g})"
    if np.abs(resid).max() <= 1e-12 * top:
        return (
            "not testable: zero residual variance (every subject differs between the "
            "conditions by exactly the same amounts)"
        )
    if not (np.isfinite(F) and np.isfinite(p) and np.isfinite(eps_gg)):
        return "not testable: the ANOVA's F or p is not a number for these values"
    return ""


@functools.cache
def _orthonormal_contrasts(k: int) -> np.ndarray:
    """(k, k − 1): orthonormal columns, each orthogonal to the constant (any such basis gives
    the same ε and W)."""
    q, _ = np.linalg.qr(np.column_stack([np.ones(k), np.eye(k)[:, :-1]]))
    return q[:, 1:]


def _mauchly(M: np.ndarray, df_resid: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Mauchly's W and its p from the (S, d, d) contrast covariances (as pingouin._mauchly)."""
    d = M.shape[1]
    ddof = d * (d + 1) / 2 - 1
    sign, logdet = np.linalg.slogdet(M)
    # With fewer than d + 1 subjects M is singular (rank n − 1 < d): W = 0, whatever rounding
    # leaves of the determinant.
    regular = (sign > 0) & (df_resid >= d)
    logW = np.where(regular, logdet - d * np.log(np.trace(M, axis1=1, axis2=2) / d), -np.inf)
    f = 1 - (2 * d**2 + d + 2) / (6 * d * df_resid)
    w2 = (
        (d + 2)
        * (d - 1)
        * (d - 2)
        * (2 * d**3 + 6 * d**2 + 3 * k + 2)
        / (288 * (df_resid * d * f) ** 2)
    )
    chi2 = -df_resid * f * logW
    p1, p2 = special.chdtrc(ddof, chi2), special.chdtrc(ddof + 4, chi2)
    return np.exp(logW), p1 + w2 * (p2 - p1)


@functools.cache
def q_critical(k: int, df: int, alpha: float = ALPHA) -> float:
    """q_{1 − alpha; k, df}, the studentized range's upper alpha point (scipy)."""
    return float(sps.studentized_range.ppf(1 - alpha, k, df))


def tukey_rm(y: np.ndarray, alpha: float = ALPHA, p_values: bool = False) -> Tukey:
    """Every pair of conditions of every study of y (S, n, k), on its complete subjects; see
    the module. p_values=False leaves p out (it decides significance by q against q_crit)."""
    y = _check(y)
    S, _, k = y.shape
    keep = complete(y)
    n = keep.sum(axis=1)
    pairs = [(a, b) for a in range(k) for b in range(a + 1, k)]
    ia, ib = np.array([a for a, _ in pairs]), np.array([b for _, b in pairs])
    diffs = y[:, :, ia] - y[:, :, ib]  # (S, n, pairs)
    w = keep[:, :, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(w, diffs, 0.0).sum(axis=1) / n[:, None]
        dev = np.where(w, diffs - d[:, None, :], 0.0)
        se = np.sqrt((dev**2).sum(axis=1) / (n - 1)[:, None]) / np.sqrt(n)[:, None]
        q = np.where(se > 0, math.sqrt(2) * np.abs(d) / se, np.where(d != 0, np.inf, 0.0))
    df = n - 1
    q_crit = np.array([q_critical(k, int(v), alpha) if v >= 1 else np.nan for v in df])
    half = q_crit[:, None] / math.sqrt(2) * se
    significant = q > q_crit[:, None]
    p = None
    if p_values:
        p = _tukey_p(q, df, k)
        significant = p < alpha
    else:
        near = np.abs(q / q_crit[:, None] - 1) < NEAR_CRITICAL
        for s, j in zip(*np.nonzero(near), strict=True):
            significant[s, j] = _tukey_p(q[s : s + 1, j : j + 1], df[s : s + 1], k)[0, 0] < alpha
    return Tukey(pairs, d, se, df, q, q_crit, d - half, d + half, significant, p)


def _tukey_p(q: np.ndarray, df: np.ndarray, k: int) -> np.ndarray:
    """P(Q_{k, df} > q), elementwise (rows: studies), as `stats.tukey_rm` computes it."""
    p = np.ones(q.shape)
    finite = np.isfinite(q) & (q > 0) & (df[:, None] >= 1)
    dfs = np.broadcast_to(df[:, None], q.shape)
    if finite.any():
        p[finite] = np.minimum(sps.studentized_range.sf(q[finite], k, dfs[finite]), 1.0)
    p[np.isinf(q)] = 0.0
    return p
