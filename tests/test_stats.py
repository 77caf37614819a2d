"""Statistics against other software's numbers and closed forms."""

import json
import math

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats as sps

from hsastudy.analysis import stats
from tests.helpers import run_cli


def _rm_anova_wide_long():
    wide = pg.read_dataset("rm_anova_wide")  # pingouin's bundled data, 12 subjects x 4 times
    long = wide.reset_index(names="subject").melt(
        id_vars="subject", var_name="time", value_name="y"
    )
    return wide, long


def test_rm_anova_matches_jamovi():
    """JAMOVI on pingouin's rm_anova_wide: F = 5.20065, p = 0.00656, eps_GG = 0.69433,
    Mauchly W = 0.30678 (the values pingouin's own test suite checks against JAMOVI)."""
    _, long = _rm_anova_wide_long()
    r = stats.analyse_measure(long, "y", "time", "subject")
    a = r["anova"]
    assert a["F"] == pytest.approx(5.20065, abs=5e-5)
    assert a["p"] == pytest.approx(0.00656, abs=5e-6)
    assert a["eps_gg"] == pytest.approx(0.69433, abs=5e-6)
    assert a["W"] == pytest.approx(0.30678, abs=5e-6)
    assert (a["df1"], a["df2"], a["n_subjects"]) == (3, 24, 9)
    assert len(a["dropped"]) == 3  # three subjects have a missing time point (listwise)
    # Greenhouse-Geisser p is the F tail at eps-scaled dfs; HF by the classic formula.
    assert a["p_gg"] == pytest.approx(sps.f.sf(a["F"], 3 * a["eps_gg"], 24 * a["eps_gg"]))
    n, k, e = 9, 4, a["eps_gg"]
    assert a["eps_hf"] == pytest.approx(
        min(1, (n * (k - 1) * e - 2) / ((k - 1) * (n - 1 - (k - 1) * e)))
    )
    assert a["np2"] == pytest.approx(a["F"] * 3 / (a["F"] * 3 + 24))


def test_tukey_two_levels_is_the_paired_t_test():
    """For k = 2 the studentized range with sqrt(2) reduces to |T|: Tukey p = paired-t p."""
    rng = np.random.default_rng(3)
    a, b = rng.normal(0, 1, 10), rng.normal(0.6, 1, 10)
    wide = pd.DataFrame({"A": a, "B": b})
    (pair,) = stats.tukey_rm(wide)
    t = sps.ttest_rel(a, b)
    assert pair["p"] == pytest.approx(t.pvalue, rel=1e-6)
    half = sps.t.ppf(0.975, 9) * pair["se"]
    assert (pair["ci_low"], pair["ci_high"]) == pytest.approx(
        (pair["diff"] - half, pair["diff"] + half), rel=1e-6
    )
    assert pair["diff"] == pytest.approx(np.mean(a - b))
    assert pair["se"] == pytest.approx(np.std(a - b, ddof=1) / math.sqrt(10))


@pytest.mark.parametrize(
    ("k", "df", "q"),
    [(3, 10, 3.877), (4, 9, 4.415), (4, 11, 4.256), (4, 24, 3.901), (4, 30, 3.845)],
)
def test_tukey_rm_is_significant_exactly_at_the_published_critical_values(k, df, q):
    """Tukey's q(0.05; k, df) from the published tables (e.g. Harter 1960): tukey_rm on k
    conditions of df + 1 subjects, with a pair whose paired difference sits exactly at
    sqrt(2) |t| = q, gives that pair p = 0.05 and a 95 % interval of half-width q SE / sqrt(2).
    (One condition, one subject or the sqrt 2 off moves p by 0.0009 or more.)"""
    rng = np.random.default_rng(k * 100 + df)
    n = df + 1
    z = rng.normal(size=n)
    z = (z - z.mean()) / z.std(ddof=1)  # mean 0, sd 1 exactly
    se = 0.7
    diff = q / math.sqrt(2) * se + z * se * math.sqrt(n)  # sd/sqrt(n) = se, mean/se = q/sqrt 2
    base = rng.normal(50, 10, n)
    wide = pd.DataFrame({"A": base + diff, "B": base})
    for c in range(k - 2):
        wide[f"C{c}"] = base + rng.normal(0, 3, n)
    pair = next(t for t in stats.tukey_rm(wide) if (t["a"], t["b"]) == ("A", "B"))
    assert pair["df"] == df and pair["se"] == pytest.approx(se)
    assert pair["p"] == pytest.approx(0.05, abs=2e-4)  # the table's 3 decimals: p within 3e-5
    assert (pair["ci_high"] - pair["diff"]) * math.sqrt(2) / se == pytest.approx(q, abs=2e-3)


def test_tukey_uses_paired_differences_not_pooled_error():
    """MATLAB's repeated-measures multcompare: SE from each pair's differences, df = n - 1.

    With a large between-subject spread the paired test finds what pingouin's between-subjects
    pairwise_tukey (pooled error, df = N - k) misses."""
    rng = np.random.default_rng(0)
    base = rng.normal(50, 20, 12)  # subjects differ a lot; conditions shift everyone a little
    wide = pd.DataFrame(
        {
            c: base + shift + rng.normal(0, 0.5, 12)
            for c, shift in zip("ABCD", (0.0, 1.0, 2.0, 3.0), strict=True)
        }
    )
    ours = {(t["a"], t["b"]): t for t in stats.tukey_rm(wide)}
    assert all(t["df"] == 11 for t in ours.values())
    long = wide.reset_index(names="s").melt(id_vars="s", var_name="c", value_name="y")
    between = pg.pairwise_tukey(long, dv="y", between="c")
    p_between = (
        between.set_index(["A", "B"])["p_tukey"]
        if "p_tukey" in between
        else between.set_index(["A", "B"])["p-tukey"]
    )
    assert ours[("A", "D")]["p"] < 1e-6 and p_between[("A", "D")] > 0.5


def test_listwise_rule_reproduces_the_papers_degrees_of_freedom():
    """12 participants, two without a successful NA trial: task metrics F(3,27), surveys F(3,33)."""
    rng = np.random.default_rng(1)
    rows = [
        {"p": f"P{i:02d}", "c": c, "v": rng.normal()}
        for i in range(1, 13)
        for c in ("NA", "HSC", "SA", "HSA")
        if not (c == "NA" and i in (3, 8))
    ]
    r = stats.analyse_measure(pd.DataFrame(rows), "v", "c", "p")
    assert (r["anova"]["df1"], r["anova"]["df2"]) == (3, 27)
    assert [d["subject"] for d in r["anova"]["dropped"]] == ["P03", "P08"]
    full = [
        {"p": f"P{i:02d}", "c": c, "v": rng.normal()}
        for i in range(1, 13)
        for c in ("NA", "HSC", "SA", "HSA")
    ]
    r = stats.analyse_measure(pd.DataFrame(full), "v", "c", "p")
    assert (r["anova"]["df1"], r["anova"]["df2"]) == (3, 33)


def test_stats_cli_treats_NA_as_a_condition(tmp_path):
    _, long = _rm_anova_wide_long()
    long["time"] = long["time"].map(
        {"Before": "NA", "1 week": "HSC", "2 week": "SA", "3 week": "HSA"}
    )
    f = tmp_path / "long.csv"
    long.to_csv(f, index=False)

    def stats_cli(dv):
        return run_cli("stats", f, "--dv", dv, "--within", "time", "--subject", "subject")

    res = stats_cli("y")
    assert res.exit_code == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["anova"]["F"] == pytest.approx(5.20065, abs=5e-5)
    assert set(out["anova"]) >= {
        "F",
        "df1",
        "df2",
        "p",
        "p_gg",
        "eps_gg",
        "p_hf",
        "eps_hf",
        "W",
        "p_spher",
        "np2",
        "n_subjects",
        "dropped",
    }
    assert len(out["posthoc"]) == 6
    pairs = {(t["a"], t["b"]) for t in out["posthoc"]}
    assert ("NA", "HSC") in pairs  # levels in order of appearance; NA is a level
    for key in ("a", "b", "diff", "se", "df", "p", "ci_low", "ci_high"):
        assert key in out["posthoc"][0]
    bad = stats_cli("nope")
    assert bad.exit_code == 2 and "nope" in bad.stderr and "Traceback" not in bad.stderr


def _textbook_sphericity(wide: np.ndarray):
    """Greenhouse-Geisser ε, Huynh-Feldt ε and Mauchly's W with its p, written out from the
    textbook formulas (Greenhouse & Geisser 1959; Huynh & Feldt 1976; Mauchly 1940, with the
    second-order chi-square term of R's mauchly.test, as hsastudy has reported it so far)."""
    n, k = wide.shape
    S = np.cov(wide, rowvar=False)
    Sc = S - S.mean(0)[None] - S.mean(1)[:, None] + S.mean()
    gg = np.trace(Sc) ** 2 / ((k - 1) * (Sc**2).sum())
    hf = min(1.0, (n * (k - 1) * gg - 2) / ((k - 1) * (n - 1 - (k - 1) * gg)))
    C = np.linalg.qr(np.vstack([np.ones(k), np.eye(k)[:-1]]).T)[0][:, 1:]  # orthonormal contrasts
    M = C.T @ S @ C
    W = np.linalg.det(M) / (np.trace(M) / (k - 1)) ** (k - 1)
    d, m = k - 1, n - 1
    f = 1 - (2 * d**2 + d + 2) / (6 * d * m)
    w2 = (d + 2) * (d - 1) * (d - 2) * (2 * d**3 + 6 * d**2 + 3 * k + 2) / (288 * (m * d * f) ** 2)
    chi2 = -m * f * np.log(W)
    p1, p2 = sps.chi2.sf(chi2, d * (d + 1) / 2 - 1), sps.chi2.sf(chi2, d * (d + 1) / 2 + 3)
    return gg, hf, W, p1 + w2 * (p2 - p1)


@pytest.mark.parametrize(("n", "k", "seed"), [(12, 4, 0), (10, 4, 1), (9, 3, 2), (15, 5, 3)])
def test_sphericity_and_corrections_equal_the_textbook_formulas(n, k, seed):
    rng = np.random.default_rng(seed)
    base = rng.normal(0, 2, (n, 1))
    wide = base + rng.normal(0, 1, (n, k)) * rng.uniform(0.5, 2.0, k) + np.arange(k) * 0.4
    a = stats.rm_anova(pd.DataFrame(wide, columns=[f"c{i}" for i in range(k)]))
    gg, hf, W, p_w = _textbook_sphericity(wide)
    assert a["eps_gg"] == pytest.approx(gg, rel=1e-10)
    assert a["eps_hf"] == pytest.approx(hf, rel=1e-10)
    assert a["W"] == pytest.approx(W, rel=1e-8) and a["p_spher"] == pytest.approx(p_w, rel=1e-6)
    df1, df2 = k - 1, (k - 1) * (n - 1)
    assert a["p_gg"] == pytest.approx(sps.f.sf(a["F"], df1 * gg, df2 * gg), rel=1e-10)
    assert a["p_hf"] == pytest.approx(sps.f.sf(a["F"], df1 * hf, df2 * hf), rel=1e-10)
    assert a["p_lb"] == pytest.approx(sps.f.sf(a["F"], 1, df2 / df1), rel=1e-10)


# 8 subjects x 4 conditions, D's spread about 15 times the others': sphericity badly violated.
SPHERICITY_VIOLATED = [
    [-1.46, -1.13, -1.0, -0.47],
    [-0.38, -0.08, -0.64, 3.15],
    [-0.05, 0.7, 0.36, -0.43],
    [1.17, 1.97, 1.85, 5.18],
    [0.33, 0.97, 0.74, 6.3],
    [1.14, 1.51, 1.58, 9.91],
    [-0.82, -0.35, -0.26, 5.06],
    [1.14, 1.57, 2.47, -1.38],
]


def test_no_pair_is_significant_after_a_non_significant_corrected_omnibus():
    """Issue #30: Tukey pairs were called significant from the uncorrected p (0.005) while the
    Greenhouse-Geisser-corrected omnibus p was 0.067. Here the uncorrected p is .0099 and the
    corrected .062 (ε = .34, by the textbook formula): the omnibus decides "no", every pair is
    exploratory, and A - B (Tukey p = .0006 on its own) is not called significant."""
    wide = np.array(SPHERICITY_VIOLATED)
    long = pd.DataFrame(
        [{"s": i, "c": c, "y": wide[i, j]} for i in range(8) for j, c in enumerate("ABCD")]
    )
    r = stats.analyse_measure(long, "y", "c", "s")
    a = r["anova"]
    gg = _textbook_sphericity(wide)[0]
    assert a["p_omnibus"] == pytest.approx(sps.f.sf(a["F"], 3 * gg, 21 * gg), rel=1e-10)
    assert a["p"] < 0.01 < 0.05 < a["p_omnibus"] and a["correction"] == "Greenhouse-Geisser"
    assert not r["significant"] and r["exploratory"]
    assert len(r["posthoc"]) == 6 and not any(t["significant"] for t in r["posthoc"])
    ab = next(t for t in r["posthoc"] if (t["a"], t["b"]) == ("A", "B"))
    assert ab["p"] < 0.001
    # the same data with the omnibus significant: that pair is called significant
    assert stats.tukey_rm(pd.DataFrame(wide, columns=list("ABCD")))[0]["significant"]


@given(st.integers(3, 15), st.integers(2, 5), st.integers(0, 2**31 - 1))
def test_generalised_eta_squared_is_pingouins(n, k, seed):
    """ges (Olejnik & Algina 2003) against pingouin's rm_anova "ng2", on random complete tables
    with subject and condition effects."""
    rng = np.random.default_rng(seed)
    y = rng.normal(size=(n, 1)) * 2 + rng.normal(size=(1, k)) + rng.normal(size=(n, k))
    wide = pd.DataFrame(y, columns=[f"c{j}" for j in range(k)])
    long = wide.reset_index().melt(id_vars="index", var_name="cond", value_name="v")
    ref = pg.rm_anova(long, dv="v", within="cond", subject="index").iloc[0]["ng2"]
    assert stats.generalised_eta_squared(y) == pytest.approx(ref, rel=1e-9)


@given(st.integers(3, 15), st.floats(0.05, 2.0), st.integers(0, 2**31 - 1))
def test_tost_pairs_are_pingouins_paired_tost(n, bound, seed):
    """Each pair's TOST p equals pingouin.tost(paired=True) at the same bound; the overall p
    is the largest (intersection-union)."""
    rng = np.random.default_rng(seed)
    y = rng.normal(size=(n, 1)) + rng.normal(scale=0.3, size=(n, 3)) + [0.0, 0.1, -0.2]
    wide = pd.DataFrame(y, columns=["NA", "HSC", "SA"])
    out = stats.tost_paired(wide, bound)
    for t in out["pairs"]:
        ref = pg.tost(wide[t["a"]], wide[t["b"]], bound=bound, paired=True).iloc[0]["pval"]
        assert t["p"] == pytest.approx(ref, rel=1e-9, abs=1e-15)
    assert out["p"] == max(t["p"] for t in out["pairs"])
    assert out["equivalent"] == (out["p"] < 0.05)
