"""The statistics of many studies at once equal `stats` (pingouin's rm_anova and epsilon,
scipy's F and studentized range) study by study, at 1e-9, and JAMOVI's numbers."""

import math

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hsastudy.analysis import bulkstats, stats

ANOVA_KEYS = ("F", "p", "p_gg", "eps_gg", "p_hf", "eps_hf", "p_lb", "W", "p_spher", "np2")


def _studies(seed: int, S: int, n: int, k: int, missing: float = 0.1) -> np.ndarray:
    """S studies of n subjects x k conditions: a subject effect, a condition effect of random
    size, unequal variances (sphericity violated), some values missing."""
    rng = np.random.default_rng(seed)
    y = (
        rng.normal(0, 2, (S, n, 1))
        + rng.normal(0, 1, (S, n, k)) * rng.uniform(0.3, 3.0, (S, 1, k))
        + rng.uniform(0, 1.5, (S, 1, 1)) * np.arange(k)
    )
    y[rng.uniform(size=y.shape) < missing] = np.nan
    return y


def _scalar(y_study: np.ndarray, alpha: float = 0.05) -> dict:
    """The same study through `stats` (a long table, as `analyze` builds it)."""
    n, k = y_study.shape
    rows = [
        {"s": f"S{i:02d}", "c": f"c{j}", "v": y_study[i, j]}
        for i in range(n)
        for j in range(k)
        if not np.isnan(y_study[i, j])
    ]
    try:
        return stats.analyse_measure(pd.DataFrame(rows), "v", "c", "s",
                                     [f"c{j}" for j in range(k)], alpha)  # fmt: skip
    except stats.NotTestable as exc:
        return {"error": str(exc)}


def _assert_close(ours: float, theirs: float) -> None:
    assert ours == pytest.approx(theirs, rel=1e-9, abs=1e-300)


def _assert_singular(a, s: int, ref: dict) -> None:
    """Fewer complete subjects than conditions: the contrast covariance has rank n − 1 < k − 1,
    so W = 0 and sphericity is rejected (p = 0). pingouin's W is then what rounding leaves of a
    zero determinant (0 or ~1e-17), and its p the chi-square tail of that rest."""
    assert a.W[s] == 0 and a.p_spher[s] == 0 and abs(ref["W"]) < 1e-12


@pytest.mark.parametrize(("n", "k", "seed"), [(12, 4, 0), (8, 4, 1), (6, 3, 2), (15, 5, 3),
                                               (10, 2, 4)])  # fmt: skip
def test_every_study_equals_stats(n, k, seed):
    y = _studies(seed, 4, n, k)
    a = bulkstats.rm_anova(y)
    t = bulkstats.tukey_rm(y, p_values=True)
    for s in range(len(y)):
        ref = _scalar(y[s])
        if "error" in ref:
            assert a.why[s] == ref["error"] and math.isnan(a.F[s])
            continue
        r = ref["anova"]
        assert a.why[s] == "" and a.n_subjects[s] == r["n_subjects"]
        assert (a.df1, a.df2[s]) == (r["df1"], r["df2"])
        for key in ANOVA_KEYS:
            if key in ("W", "p_spher") and r["n_subjects"] - 1 < k - 1:
                _assert_singular(a, s, r)
                continue
            _assert_close(getattr(a, key)[s], r[key])
        assert a.eps_lb == r["eps_lb"]
        # Tukey on every testable study (stats gives the pairs only where p < alpha)
        pairs = stats.tukey_rm(pd.DataFrame(y[s][~np.isnan(y[s]).any(axis=1)]))
        assert len(pairs) == len(t.pairs)
        for j, ref_pair in enumerate(pairs):
            for key in ("diff", "se", "p", "ci_low", "ci_high"):
                value = t.p[s, j] if key == "p" else getattr(t, key)[s, j]
                _assert_close(value, ref_pair[key])
            assert t.df[s] == ref_pair["df"]
            assert bool(t.significant[s, j]) == ref_pair["significant"]


def test_significance_without_p_is_p_below_alpha():
    """q against the studentized range's quantile decides as p < alpha, for every pair of 30
    studies (some close to the line)."""
    y = _studies(7, 30, 9, 4, missing=0.05)
    fast = bulkstats.tukey_rm(y, alpha=0.05)
    exact = bulkstats.tukey_rm(y, alpha=0.05, p_values=True)
    assert fast.p is None
    np.testing.assert_array_equal(fast.significant, exact.significant)
    assert 0 < exact.significant.sum() < exact.significant.size


def test_jamovi_numbers_in_bulk():
    """JAMOVI on pingouin's rm_anova_wide (12 subjects, 3 with a missing time point):
    F = 5.20065, p = 0.00656, eps_GG = 0.69433, Mauchly W = 0.30678."""
    wide = pg.read_dataset("rm_anova_wide").to_numpy(float)
    y = np.stack([wide, wide[::-1]])  # the same study twice, subjects in another order
    a = bulkstats.rm_anova(y)
    np.testing.assert_allclose(a.F, 5.20065, atol=5e-5)
    np.testing.assert_allclose(a.p, 0.00656, atol=5e-6)
    np.testing.assert_allclose(a.eps_gg, 0.69433, atol=5e-6)
    np.testing.assert_allclose(a.W, 0.30678, atol=5e-6)
    assert a.n_subjects.tolist() == [9, 9] and a.df2.tolist() == [24, 24]


def test_untestable_studies_get_the_reason_stats_gives():
    base = _studies(3, 1, 6, 4, missing=0.0)[0]
    few = base.copy()
    few[2:, 0] = np.nan  # only 2 complete subjects
    flat = np.full((6, 4), 3.0)
    additive = np.add.outer(np.arange(6.0), np.array([0.0, 1.0, 2.0, 5.0]))
    infinite = base.copy()
    infinite[1, 1] = np.inf
    huge = base * 1e160
    y = np.stack([base, few, flat, additive, infinite, huge])
    a = bulkstats.rm_anova(y)
    for s in range(len(y)):
        ref = _scalar(y[s])
        assert a.why[s] == ref.get("error", ""), s
    assert a.why[0] == "" and all(a.why[1:]) and np.isnan(a.F[1:]).all()


@settings(max_examples=40, deadline=None)
@given(
    st.integers(3, 9),
    st.integers(2, 5),
    st.integers(0, 2**32 - 1),
    st.floats(0.0, 0.3),
)
def test_any_study_equals_stats(n, k, seed, missing):
    y = _studies(seed, 1, n, k, missing)
    a = bulkstats.rm_anova(y)
    ref = _scalar(y[0])
    if "error" in ref:
        assert a.why[0] == ref["error"]
        return
    for key in ANOVA_KEYS:
        if key in ("W", "p_spher") and ref["anova"]["n_subjects"] < k:
            _assert_singular(a, 0, ref["anova"])
            continue
        _assert_close(getattr(a, key)[0], ref["anova"][key])


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="studies, subjects, conditions"):
        bulkstats.rm_anova(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="2 conditions"):
        bulkstats.rm_anova(np.zeros((2, 5, 1)))
