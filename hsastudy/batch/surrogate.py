"""The surrogate synthetic likelihood of `hsastudy calibrate` (`batch.calibrate`): a Gaussian
model of a whole study's summary vector as a function of the free parameters, fitted on design
studies, and the importance weights of prior points under it.

Parameters are unit-cube coordinates u (N, d); summary vectors y (N, m) are on their fitting
scale (`analysis.paper_numbers.transform`). Pure numerics: no I/O, no simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEGREES = ("linear", "squares", "quadratic")  # the surrogate's mean, simplest first


def features(u: np.ndarray, degree: str) -> np.ndarray:
    """(N, p) regressors of unit-cube points u (N, d), centred on the box: 1 and u ("linear"),
    also u_i² ("squares"), or also every product u_i u_j ("quadratic")."""
    z = np.asarray(u, dtype=float) - 0.5
    cols = [np.ones(len(z)), *z.T]
    d = z.shape[1]
    if degree == "squares":
        cols += [z[:, i] ** 2 for i in range(d)]
    elif degree == "quadratic":
        cols += [z[:, i] * z[:, j] for i in range(d) for j in range(i, d)]
    return np.column_stack(cols)


def degree_for(n: int, d: int) -> str:
    """The richest mean n studies support in d parameters: 3 studies per regressor."""
    terms = {"linear": 1 + d, "squares": 1 + 2 * d, "quadratic": 1 + d + d * (d + 1) // 2}
    fits = [g for g in DEGREES if n >= 3 * terms[g]]
    return fits[-1] if fits else "linear"


@dataclass(frozen=True)
class Surrogate:
    """A Gaussian model of a study's (transformed) summary vector given the parameters:
    mean = features(u) @ coef, sd = exp(features_linear(u) @ log_sd_coef), correlation corr."""

    coef: np.ndarray  # (p, m)
    log_sd_coef: np.ndarray  # (d + 1, m)
    corr: np.ndarray  # (m, m)
    degree: str  # of the mean (`features`)

    @classmethod
    def fit(cls, u: np.ndarray, y: np.ndarray, ridge: float = 1e-3) -> Surrogate:
        """From design points u (N, d) and their vectors y (N, m)."""
        u, y = np.asarray(u, float), np.asarray(y, float)
        degree = degree_for(*u.shape)
        X = features(u, degree)
        penalty = ridge * len(u) * np.eye(X.shape[1])
        penalty[0, 0] = 0.0  # (the intercept is not shrunk)
        coef = np.linalg.solve(X.T @ X + penalty, X.T @ y)
        resid = y - X @ coef
        # log |r| regressed linearly: E log|r| = log sd + E log|N(0,1)| (= -0.635)
        L = features(u, "linear")
        logabs = np.log(np.abs(resid) + 1e-9) + 0.6351814227307391
        small = ridge * len(u) * np.eye(L.shape[1])
        small[0, 0] = 0.0
        log_sd_coef = np.linalg.solve(L.T @ L + small, L.T @ logabs)
        z = resid / np.exp(L @ log_sd_coef)
        corr = np.corrcoef(z.T) if y.shape[1] > 1 else np.ones((1, 1))
        corr = np.nan_to_num(corr) + 1e-6 * np.eye(len(corr))
        np.fill_diagonal(corr, 1.0)
        return cls(coef, log_sd_coef, corr, degree)

    def mean(self, u: np.ndarray) -> np.ndarray:
        return features(u, self.degree) @ self.coef

    def sd(self, u: np.ndarray) -> np.ndarray:
        return np.exp(features(u, "linear") @ self.log_sd_coef)

    def log_likelihood(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N,) log density of the vector y (m,) at each point of u (N, d)."""
        z = (np.asarray(y, float)[None, :] - self.mean(u)) / (sd := self.sd(u))
        inv = np.linalg.inv(self.corr)
        _, logdet = np.linalg.slogdet(self.corr)
        quad = np.einsum("ni,ij,nj->n", z, inv, z)
        return -0.5 * quad - np.log(sd).sum(axis=1) - 0.5 * logdet


def weighted_quantile(x: np.ndarray, w: np.ndarray, q) -> np.ndarray:
    """Quantiles q (0..1) of x under weights w (the weighted empirical distribution)."""
    order = np.argsort(x)
    x, w = x[order], w[order]
    cdf = (np.cumsum(w) - 0.5 * w) / w.sum()
    return np.interp(q, cdf, x)


def posterior_weights(surrogate: Surrogate, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Normalised importance weights of prior points u (N, d) for the observed vector y."""
    ll = surrogate.log_likelihood(u, y)
    w = np.exp(ll - ll.max())
    return w / w.sum()


def effective_sample_size(w: np.ndarray) -> float:
    return float(1.0 / np.sum(w**2))
