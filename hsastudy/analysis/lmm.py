"""A trial-level linear mixed model beside the listwise rANOVA: every trial counts.

    y = condition + (1 | participant) + error,   fitted by REML

For a task metric every successful trial is a row, so a participant with one successful trial in
a condition still counts (the rANOVA drops every participant without one, and weighs a mean of
one trial like a mean of four). What is computed, as R's lme4 + lmerTest + emmeans compute it:

- REML estimates of the variance components: sigma_b^2 (participant) and sigma^2 (residual),
  the ratio lambda = sigma_b^2 / sigma^2 found by a bounded 1-D search of the profiled REML
  criterion (sigma^2 profiled out), as lme4 profiles it;
- the fixed effects beta = (X' V^-1 X)^-1 X' V^-1 y, V = sigma^2 I + sigma_b^2 Z Z', and their
  covariance C = (X' V^-1 X)^-1;
- Satterthwaite's degrees of freedom for any contrast L: nu = 2 (L C L')^2 / (g' A g), with
  g = d(L C L')/d(sigma_b^2, sigma^2) and A = 2 H^-1 the asymptotic covariance of the variance
  parameters, H the observed Hessian of the REML deviance at its optimum (analytic here; lmerTest
  differentiates numerically; at the optimum the value does not depend on the parametrisation);
- the omnibus F for condition (type III: all condition effects zero), its denominator df by the
  method of Fai and Cornelius (1996) over the eigen-decomposition of L C L', as lmerTest's
  `anova(m, ddf = "Satterthwaite")`;
- estimated marginal means per condition (the cell means of this one-factor model) with SE and
  df, and every pairwise contrast a − b with SE, Satterthwaite df, t and the Tukey-adjusted p
  (studentized range at that df), as emmeans' `pairs(emmeans(m, ~ condition), adjust = "tukey")`.

Pure numpy/scipy. The REML search (about 70 evaluations) sums per subject, O(n) each (`_Groups`);
the one fit at the optimum uses dense n x n matrices, fine for the thousands of rows of a study.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
from scipy import optimize
from scipy import stats as sps

from hsastudy.analysis.stats import NotTestable, numeric_column
from hsastudy.errors import HsaStudyError

LAMBDA_MAX = 1e6  # sigma_b^2 / sigma^2 searched in [0, LAMBDA_MAX]
MAX_ROWS = 4000  # ours: the fit holds about ten n x n float64 matrices (1.3 GB at 4,000 rows)


def _design(data: pd.DataFrame, dv: str, within: str, subject: str, levels: list[str] | None):
    values = numeric_column(data, dv, within, subject)
    d = data[[dv, within, subject]].copy()
    d[dv] = values
    d = d.dropna()
    if len(d) > MAX_ROWS:  # checked before a single n x n matrix is allocated
        gib = 10 * 8 * len(d) ** 2 / 2**30
        raise HsaStudyError(
            f"a mixed model of {len(d):,} rows needs about {gib:,.0f} GiB (dense n x n "
            f"matrices); at most {MAX_ROWS:,} rows: aggregate first, or use --model ranova"
        )
    d[within] = d[within].astype(str)
    d[subject] = d[subject].astype(str)
    levels = [str(v) for v in (levels or list(pd.unique(d[within])))]
    d = d[d[within].isin(levels)]
    present = [lv for lv in levels if (d[within] == lv).any()]
    if len(present) < 2:
        raise NotTestable(
            f"not testable: a mixed model needs 2 conditions with data, got {len(present)}"
        )
    subjects = sorted(d[subject].unique())
    if len(subjects) < 2:
        raise NotTestable("not testable: a mixed model needs at least 2 subjects")
    y = d[dv].to_numpy(float)
    if not np.isfinite(y).all():
        raise NotTestable("not testable: a value is infinite")
    k = len(present)
    X = np.zeros((len(d), k))
    X[:, 0] = 1.0  # intercept = the first level; treatment contrasts for the others
    codes = d[within].map({lv: i for i, lv in enumerate(present)}).to_numpy()
    for i in range(1, k):
        X[:, i] = codes == i
    groups = d[subject].map({s: i for i, s in enumerate(subjects)}).to_numpy()
    Z = np.zeros((len(d), len(subjects)))
    Z[np.arange(len(d)), groups] = 1.0
    if np.linalg.matrix_rank(X) < k:
        raise NotTestable("not testable: the conditions are confounded")
    return y, X, Z, present, subjects


class _Groups:
    """What the profiled REML criterion needs of the data, summed per subject once: with one
    random intercept H = I + lambda Z Z' is block diagonal, each block I + lambda 1 1' of
    inverse I - w 1 1' (w = lambda / (1 + lambda n_g)), so every product with H^-1 is a sum
    over the rows minus a sum over the subjects: O(n p^2) per evaluation, not O(n^3)."""

    def __init__(self, y: np.ndarray, X: np.ndarray, Z: np.ndarray):
        self.y, self.X = y, X
        self.counts = Z.sum(axis=0)  # rows per subject
        self.Sx, self.Sy = Z.T @ X, Z.T @ y  # per-subject sums (G x p, G)
        self.XtX, self.Xty = X.T @ X, X.T @ y


def _profiled_deviance(lam: float, g: _Groups) -> float:
    """The REML criterion with sigma^2 profiled out, up to a constant, at lambda:
    (n - p) log s2 + log det H + log det X'H^-1 X, s2 = r'H^-1 r / (n - p)."""
    n, p = g.X.shape
    w = lam / (1.0 + lam * g.counts)
    XtHX = g.XtX - g.Sx.T @ (w[:, None] * g.Sx)
    beta = np.linalg.solve(XtHX, g.Xty - g.Sx.T @ (w * g.Sy))
    r = g.y - g.X @ beta
    Sr = g.Sy - g.Sx @ beta
    s2 = max((float(r @ r) - float(w @ (Sr * Sr))) / (n - p), 1e-300)  # > 0: fit() checked y
    logdet_h = float(np.log1p(lam * g.counts).sum())
    return (n - p) * math.log(s2) + logdet_h + np.linalg.slogdet(XtHX)[1]


def fit(data: pd.DataFrame, dv: str, within: str, subject: str, levels=None) -> dict:
    """The REML fit, the F test, the marginal means and the Tukey-adjusted pairs (module doc)."""
    y, X, Z, levels, subjects = _design(data, dv, within, subject, levels)
    n, p = X.shape
    if n <= p + 1:
        raise NotTestable(f"not testable: {n} observations for {p} fixed effects")
    resid = y - X @ np.linalg.lstsq(X, y, rcond=None)[0]
    if float(resid @ resid) <= 1e-20 * max(float(y @ y), 1e-300):
        raise NotTestable("not testable: no variation within the conditions")
    XZ = np.hstack([X, Z])
    within_subject = y - XZ @ np.linalg.lstsq(XZ, y, rcond=None)[0]
    if float(within_subject @ within_subject) <= 1e-20 * max(float(y @ y), 1e-300):
        raise NotTestable("not testable: zero residual variance")
    ZZt = Z @ Z.T
    groups = _Groups(y, X, Z)
    # lambda on a sqrt scale (theta = sigma_b / sigma, as lme4), a grid first, then Brent
    thetas = np.concatenate([[0.0], np.geomspace(1e-4, math.sqrt(LAMBDA_MAX), 60)])
    devs = [_profiled_deviance(t * t, groups) for t in thetas]
    i = int(np.argmin(devs))
    lo, hi = thetas[max(i - 1, 0)], thetas[min(i + 1, len(thetas) - 1)]
    if hi > lo:
        res = optimize.minimize_scalar(
            lambda t: _profiled_deviance(t * t, groups),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-12, "maxiter": 500},
        )
        theta = float(res.x) if res.fun <= devs[i] else float(thetas[i])
    else:
        theta = float(thetas[i])
    lam = theta * theta
    H = np.eye(n) + lam * ZZt
    Hi = np.linalg.inv(H)
    XtHiX = X.T @ Hi @ X
    beta = np.linalg.solve(XtHiX, X.T @ Hi @ y)
    r = y - X @ beta
    s2 = float(r @ Hi @ r) / (n - p)
    sb2 = lam * s2
    V = s2 * np.eye(n) + sb2 * ZZt
    Vi = np.linalg.inv(V)
    C = np.linalg.inv(X.T @ Vi @ X)
    # derivatives of V by (sigma_b^2, sigma^2): Z Z' and I
    dV = [ZZt, np.eye(n)]
    P = Vi - Vi @ X @ C @ X.T @ Vi
    Py = P @ y
    hess = np.empty((2, 2))
    for a, b in itertools.product(range(2), repeat=2):
        PVa, PVb = P @ dV[a], P @ dV[b]
        hess[a, b] = -np.trace(PVa @ PVb) + 2 * Py @ dV[a] @ PVb @ Py
    boundary = sb2 <= 1e-10 * max(s2, 1e-300)
    A: np.ndarray
    if boundary:  # sigma_b^2 on its bound: only sigma^2 is free (as lmerTest at a singular fit)
        A = np.zeros((2, 2))
        A[1, 1] = 2.0 / hess[1, 1]
    else:
        A = 2.0 * np.linalg.inv(hess)
    # d C / d theta_i = C X' V^-1 V_i V^-1 X C
    ViX = Vi @ X
    dC = [C @ ViX.T @ Dv @ ViX @ C for Dv in dV]

    def satterthwaite(Lc: np.ndarray) -> tuple[float, float]:
        var = float(Lc @ C @ Lc)
        g = np.array([float(Lc @ D @ Lc) for D in dC])
        denom = float(g @ A @ g)
        return var, (2 * var * var / denom if denom > 0 else math.inf)

    # the omnibus test of condition: all k - 1 condition effects zero, in the basis lmerTest uses
    # for a model of one term (the rows of the Doolittle factor of X'X that belong to it); the
    # F does not depend on the basis, its Fai-Cornelius df does a little
    L = _doolittle_unit_lower(X.T @ X).T[1:, :]
    VL = L @ C @ L.T
    d, U = np.linalg.eigh(VL)
    PtL = U.T @ L
    t2 = (PtL @ beta) ** 2 / d
    F = float(t2.sum() / (p - 1))
    nus = [satterthwaite(PtL[m])[1] for m in range(p - 1)]
    df2 = _fstat_ddf(np.array(nus))
    p_value = float(sps.f.sf(F, p - 1, df2))
    emmeans = []
    for j, lv in enumerate(levels):
        Lc = np.zeros(p)
        Lc[0] = 1.0
        if j:
            Lc[j] = 1.0
        var, nu = satterthwaite(Lc)
        emmeans.append({"level": lv, "emmean": float(Lc @ beta), "se": math.sqrt(var), "df": nu})
    posthoc = []
    k = len(levels)
    for a, b in itertools.combinations(range(k), 2):
        Lc = np.zeros(p)
        if a:
            Lc[a] += 1.0
        if b:
            Lc[b] -= 1.0
        var, nu = satterthwaite(Lc)
        diff = float(Lc @ beta)
        se = math.sqrt(var)
        t = diff / se
        p_adj = (
            float(sps.studentized_range.sf(abs(t) * math.sqrt(2), k, nu))
            if k > 2
            else float(2 * sps.t.sf(abs(t), nu))
        )
        posthoc.append({"a": levels[a], "b": levels[b], "diff": diff, "se": se, "df": nu,
                        "t": t, "p": min(p_adj, 1.0)})  # fmt: skip
    return {
        "lmm": {
            "F": F,
            "df1": p - 1,
            "df2": df2,
            "p": p_value,
            "var_subject": 0.0 if boundary else sb2,  # (a singular fit: 0, as lme4)
            "var_residual": s2,
            "n_obs": n,
            "n_subjects": len(subjects),
            "subjects": subjects,
            "singular": bool(boundary),
        },
        "emmeans": emmeans,
        "posthoc": posthoc,
    }


def _doolittle_unit_lower(a: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """The unit lower-triangular L of a = L U (Doolittle, no pivoting), entries below eps set to
    zero, as lmerTest's `doolittle`."""
    n = a.shape[0]
    L, U = np.eye(n), np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            U[i, j] = a[i, j] - L[i, :i] @ U[:i, j]
        for j in range(i + 1, n):
            v = a[j, i] - L[j, :i] @ U[:i, i]
            L[j, i] = 0.0 if abs(U[i, i]) < eps else v / U[i, i]
    L[np.abs(L) < eps] = 0.0
    return L


def _fstat_ddf(nu: np.ndarray, tol: float = 1e-8) -> float:
    """The F test's denominator df from its one-df parts (Fai & Cornelius 1996; lmerTest)."""
    if len(nu) == 1:
        return float(nu[0])
    if np.all(np.abs(np.diff(nu)) < tol):
        return float(nu.mean())
    if np.any(nu <= 2):
        return 2.0
    E = float(np.sum(nu / (nu - 2)))
    return 2 * E / (E - len(nu))
