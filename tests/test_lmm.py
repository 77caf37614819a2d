"""The trial-level mixed model against R (lme4 + lmerTest + emmeans) and a closed form.

The reference numbers in tests/data/lmm/reference.json were written by
tests/data/lmm/lmm_reference.R from the tables beside it (made by make_tables.py): an
unbalanced table (participants missing a condition entirely, cells of one to four trials, a level
called NA), a three-level factor, and a table without an effect. CI needs no R.
"""

import json
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hsastudy.analysis import formatting, lmm, stats
from tests.helpers import ROOT, run_cli

DATA = ROOT / "tests" / "data" / "lmm"
REFERENCE = json.loads((DATA / "reference.json").read_text())
REL = 1e-6  # (the acceptance asks 1e-4; measured agreement is better than 1e-7)


def _close(got, want, key):
    assert got == pytest.approx(want, rel=REL, abs=1e-12), (key, got, want)


@pytest.mark.parametrize("table", sorted(REFERENCE))
def test_stats_lmm_equals_lme4_lmertest_emmeans(table):
    ref = REFERENCE[table]
    res = run_cli(
        "stats", DATA / f"{table}.csv", "--dv", "y", "--within", "condition",
        "--subject", "participant", "--model", "lmm", "--format", "json",
    )  # fmt: skip
    assert res.exit_code == 0, res.stderr
    ours = json.loads(res.stdout)
    assert ours["model"] == "lmm"
    for key in ("F", "df1", "df2", "p", "var_subject", "var_residual", "n_obs", "n_subjects"):
        _close(ours["lmm"][key], ref["lmm"][key], key)
    assert [e["level"] for e in ours["emmeans"]] == [e["level"] for e in ref["emmeans"]]
    for e, r in zip(ours["emmeans"], ref["emmeans"], strict=True):
        for key in ("emmean", "se", "df"):
            _close(e[key], r[key], f"emmean {e['level']} {key}")
    assert len(ours["posthoc"]) == len(ref["posthoc"])
    for e, r in zip(ours["posthoc"], ref["posthoc"], strict=True):
        assert r["contrast"] == f"{e['a']} - {e['b']}"
        for key in ("diff", "se", "df", "t", "p"):
            _close(e[key], r[key], f"{r['contrast']} {key}")


def test_with_one_value_per_cell_the_mixed_model_is_the_rm_anova():
    """Balanced, one value per subject and condition: REML's random-intercept model is the
    sphericity-assuming rANOVA: the same F on (k − 1, (k − 1)(n − 1)) df."""
    rng = np.random.default_rng(4)
    rows = [
        {"s": f"S{i:02d}", "c": c, "y": b + 0.4 * j + rng.normal()}
        for i, b in enumerate(rng.normal(0, 2, 10))
        for j, c in enumerate(("NA", "HSC", "SA", "HSA"))
    ]
    data = pd.DataFrame(rows)
    m = lmm.fit(data, "y", "c", "s")["lmm"]
    a = stats.analyse_measure(data, "y", "c", "s")["anova"]
    assert m["F"] == pytest.approx(a["F"], rel=1e-6) and m["df2"] == pytest.approx(27, rel=1e-6)
    assert m["p"] == pytest.approx(a["p"], rel=1e-5) and m["n_obs"] == 40


def test_the_mixed_model_uses_every_participant_with_a_successful_trial(protocol, tmp_path):
    """analyze: the rANOVA drops a participant who lacks a condition; the mixed model keeps
    every successful trial of everyone."""
    from hsastudy.analysis.analyze import participant_means, task_mixed_models, task_statistics

    table = pd.read_csv(DATA / "unbalanced_four.csv", keep_default_na=False, na_values=[""])
    trials = table.assign(used=True, outcome="success", v_avg_mps=table["y"],
                          t_collision_s=table["y"] ** 2, disagreement=table["y"] + 1)  # fmt: skip
    conditions = ["NA", "HSC", "SA", "HSA"]
    mixed = task_mixed_models(trials, conditions)
    ranova = task_statistics(participant_means(trials), trials, conditions)
    for m in ("v_avg_mps", "t_collision_s", "disagreement"):
        assert mixed[m]["lmm"]["n_subjects"] == 12 and mixed[m]["lmm"]["n_obs"] == len(table)
        assert ranova[m]["anova"]["n_subjects"] == 10  # P03 and P08 lack NA
    _close(mixed["v_avg_mps"]["lmm"]["F"], REFERENCE["unbalanced_four"]["lmm"]["F"], "F")
    md = formatting.lmm_markdown(mixed) + formatting.side_by_side(ranova, mixed)
    assert "12, 131 trials" in md and "dropped: P03, P08" in md


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_subjects=st.integers(2, 12),
    lam=st.sampled_from([0.0, 1e-4, 0.3, 1.0, 17.0, 1e6]),
)
def test_the_grouped_criterion_is_the_dense_one(seed, n_subjects, lam):
    """The profiled REML criterion summed per subject equals the dense n x n computation
    (Cholesky of I + lambda Z Z') at 1e-9, for unbalanced data."""
    from hsastudy.analysis.lmm import _design, _Groups, _profiled_deviance

    rng = np.random.default_rng(seed)
    rows = [
        {"p": f"P{s:02d}", "c": c, "y": float(rng.normal(s % 3, 1.0))}
        for s in range(n_subjects)
        for c in ("A", "B", "C")
        for _ in range(int(rng.integers(0, 4)))
    ]
    rows += [{"p": "P00", "c": c, "y": float(rng.normal())} for c in ("A", "B", "C")]
    rows += [{"p": "P01", "c": "A", "y": float(rng.normal())}]
    y, X, Z, _, _ = _design(pd.DataFrame(rows), "y", "c", "p", ["A", "B", "C"])
    n, p = X.shape
    L = np.linalg.cholesky(np.eye(n) + lam * Z @ Z.T)
    Xs, ys = np.linalg.solve(L, X), np.linalg.solve(L, y)
    beta = np.linalg.solve(Xs.T @ Xs, Xs.T @ ys)
    r = ys - Xs @ beta
    dense = (
        (n - p) * math.log(float(r @ r) / (n - p))
        + 2 * np.log(np.diag(L)).sum()
        + np.linalg.slogdet(Xs.T @ Xs)[1]
    )
    assert _profiled_deviance(lam, _Groups(y, X, Z)) == pytest.approx(dense, rel=1e-9, abs=1e-9)
