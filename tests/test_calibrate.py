"""`hsastudy calibrate`: the surrogate posterior against a closed form, the paper's vector against
its findings file, the bulk study numbers against the one-study analysis, the parameter map, and
a tiny budget end to end."""

import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.analysis.analyze import TASK_MEASURES, participant_means, task_statistics
from hsastudy.analysis.paper_numbers import CALIBRATED, paper_vector, percentile, study_numbers
from hsastudy.analysis.replication import _pair_found, paper_findings
from hsastudy.batch import calibrate as cal
from hsastudy.batch import surrogate as sur
from hsastudy.batch.simulate import fly_study, study_values
from hsastudy.batch.sweep import cell_protocol


def test_the_papers_vector_is_its_findings_file():
    paper = {n.name: n for n in paper_vector()}
    assert {k: paper[k].paper for k in ("failures_NA", "failures_HSC", "failures_SA",
                                          "failures_HSA")} == {
        "failures_NA": 26, "failures_HSC": 8, "failures_SA": 0, "failures_HSA": 0}  # fmt: skip
    assert paper["F_t_collision"].paper == 6.7912
    assert paper["F_disagreement"].paper == 22.136
    assert paper["F_v_avg"].paper == 0.94655
    assert paper["df2_task"].paper == 27  # F(3,27): 10 of 12 participants
    assert paper["pairs_t_collision"].paper == 4 and paper["pairs_disagreement"].paper == 5
    assert paper["significant_v_avg"].paper == 0
    assert {n.name for n in paper_vector() if n.by_construction} == {"failures_SA", "failures_HSA"}
    assert set(CALIBRATED) <= set(paper)


@given(st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=50), st.floats(-1e3, 1e3))
def test_percentile_is_the_mid_rank(samples, value):
    p = percentile(value, samples)
    below = sum(s < value for s in samples)
    equal = sum(s == value for s in samples)
    assert p == pytest.approx(100 * (below + equal / 2) / len(samples))
    assert percentile(min(samples) - 1, samples) == 0
    assert percentile(max(samples) + 1, samples) == 100
    assert percentile(samples[0], [samples[0]] * 3) == 50


def test_weighted_quantile_of_a_known_density():
    """Weights 2x on a fine grid of [0, 1]: the CDF is x², the q-quantile sqrt(q)."""
    x = np.linspace(0, 1, 200_001)
    q = sur.weighted_quantile(x, 2 * x, [0.05, 0.5, 0.95])
    np.testing.assert_allclose(q, np.sqrt([0.05, 0.5, 0.95]), atol=1e-4)


def test_the_surrogate_posterior_of_a_linear_gaussian_model_is_the_closed_form():
    """y = b + A u + e, e ~ N(0, Σ) with correlated noise; flat prior on the unit square and
    an observation whose posterior N(m, (Aᵀ Σ⁻¹ A)⁻¹) lies well inside it: the surrogate fitted
    on 400 simulated points and importance-weighted prior draws give that mean and sd."""
    rng = np.random.default_rng(5)
    A = np.array([[2.0, 0.5], [-1.0, 3.0], [0.7, 0.7]])
    b = np.array([1.0, -2.0, 0.5])
    S = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.02], [0.0, 0.02, 0.05]])
    chol = np.linalg.cholesky(S)
    u = rng.random((400, 2))
    y = b + u @ A.T + rng.standard_normal((400, 3)) @ chol.T
    surrogate = sur.Surrogate.fit(u, y, ridge=1e-9)
    truth = np.array([0.4, 0.6])
    y_obs = b + A @ truth
    prior = rng.random((200_000, 2))
    w = sur.posterior_weights(surrogate, y_obs, prior)
    post_cov = np.linalg.inv(A.T @ np.linalg.inv(S) @ A)
    mean = (w[:, None] * prior).sum(axis=0)
    sd = np.sqrt((w[:, None] * (prior - mean) ** 2).sum(axis=0))
    # the fit's own error (400 points) and importance sampling's: a few per cent of an sd
    np.testing.assert_allclose(mean, truth, atol=0.15 * np.sqrt(np.diag(post_cov)).max())
    np.testing.assert_allclose(sd, np.sqrt(np.diag(post_cov)), rtol=0.15)
    assert sur.effective_sample_size(w) > 1000


def test_the_surrogate_has_three_studies_a_regressor():
    d = len(cal.PARAMETERS)
    for degree in sur.DEGREES:
        p = sur.features(np.zeros((1, d)), degree).shape[1]
        assert sur.degree_for(3 * p, d) == degree
        assert sur.degree_for(3 * p - 1, d) == sur.DEGREES[max(sur.DEGREES.index(degree) - 1, 0)]


@given(st.lists(st.floats(0, 1), min_size=len(cal.PARAMETERS), max_size=len(cal.PARAMETERS)))
def test_every_point_of_the_prior_box_is_a_valid_protocol(protocol, u):
    values = cal.values_at(np.array(u))
    p = cal.protocol_at(protocol, values)  # validated: no point of the box is refused
    a, r = values["control.cbf_pole"], values["control.cbf_pole_ratio"]
    # s² + k2 s + k1 = (s + a)(s + a r): real roots -a and -a r, never refused
    assert p.control.cbf_k1 == pytest.approx(a * a * r, rel=1e-12)
    assert p.control.cbf_k2 == pytest.approx(a + a * r, rel=1e-12)
    assert p.trial.crash_speed_mps == values["trial.crash_speed_mps"]
    assert p.control.haptic_gain_n_per_mps2 == values["control.haptic_gain_n_per_mps2"]
    for name in cal.REFERENCE_CV:
        mean, sd = getattr(p.pilot, name)
        if name in cal.MEAN_SD:
            assert mean == values[f"pilot.{name}"]
        assert sd == pytest.approx(values["pilot.spread"] * cal.REFERENCE_CV[name] * mean)
    for prm in cal.PARAMETERS:
        assert prm.low <= values[prm.name] <= prm.high


def test_the_bulk_numbers_are_the_one_study_analysis(protocol):
    """study_numbers on study_values' arrays = analyze's statistics of the same study."""
    seed = 11
    conditions = list(protocol.condition_names)
    measures = list(TASK_MEASURES)
    values, crashes = study_values(protocol, 12, seed, measures)
    numbers = study_numbers(values[None], crashes[None], conditions, measures)
    trials = fly_study(protocol, 12, seed)
    results = task_statistics(participant_means(trials), trials, conditions)
    for f in paper_findings():
        if f["kind"] == "failures":
            for c in conditions:
                n = int(((trials["condition"] == c) & (trials["outcome"] == "crash")).sum())
                assert numbers[f"failures_{c}"][0] == n
        elif f["kind"] == "anova" and f["group"] == "task":
            r = results[f["measure"]]
            assert numbers[f"F_{f['id']}"][0] == pytest.approx(r["anova"]["F"], rel=1e-9)
            assert numbers["df2_task"][0] == r["anova"]["df2"]
            if f["pairs"]:
                found = sum(_pair_found(r, lo, hi) for lo, hi in f["pairs"])
                assert numbers[f"pairs_{f['id']}"][0] == found


@pytest.mark.timeout(900)  # a local cluster's start on a loaded machine: minutes
def test_a_tiny_budget_runs_end_to_end(protocol, tmp_path):
    # (4 participants a study: the machinery, not the paper's design, is under test)
    result = cal.run_calibration(protocol, 10, tmp_path, seed=3, workers=1, participants=4)
    assert result["design_studies"] + result["predictive_studies"] == 10
    lines = (tmp_path / cal.CACHE).read_text().splitlines()
    assert len(lines) == 10
    for p in result["posterior"]:
        assert p["prior_low"] <= p["q05"] <= p["median"] <= p["q95"] <= p["prior_high"]
    packaged = json.loads((tmp_path / "predictive.json").read_text())
    for n in result["predictive"]:
        assert 0 <= n["percentile"] <= 100 and n["p05"] <= n["p50"] <= n["p95"]
        assert packaged["numbers"][n["number"]]["percentile"] == n["percentile"]
    shipped = result["shipped"]
    assert packaged["computed_for"]["protocol"] == cell_protocol(protocol, shipped).hash
    assert shipped["control.cbf_k2"] ** 2 >= 4 * shipped["control.cbf_k1"] * (1 - 1e-12)
    # a rerun flies nothing: every study is kept
    again = cal.run_calibration(protocol, 10, tmp_path, seed=3, workers=1, participants=4)
    assert again["predictive"] == result["predictive"]
    assert len((tmp_path / cal.CACHE).read_text().splitlines()) == 10
    assert math.isfinite(result["effective_sample_size"])
