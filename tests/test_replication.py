"""The paper's findings as data, checked against the paper's own numbers, and how a study is
judged against them (replication.csv)."""

import math
import re
from pathlib import Path

import pytest
from scipy import stats as sps

from hsastudy.analysis.replication import (
    BY_CONSTRUCTION_VERDICTS,
    SAFE_FAILURES,
    Predictive,
    failure_pattern_holds,
    paper_findings,
    replication_table,
    task_verdicts,
)

CONDITIONS = ["NA", "HSC", "SA", "HSA"]
PAPER = Path(__file__).resolve().parents[2] / "shared" / "paper" / "000_ecc10d2b73fa9809.txt"
EXCERPTS = Path(__file__).resolve().parent / "data" / "paper_results.txt"  # (from PAPER)


def _printed_digits(x: float) -> int:
    return len(re.sub(r"e.*", "", f"{x:g}").replace(".", "").lstrip("0"))


def test_every_finding_the_issue_lists_is_there():
    ids = [f["id"] for f in paper_findings()]
    tlx = ["mental", "physical", "temporal", "performance", "effort", "frustration"]
    expected = ["failures", "t_collision", "disagreement", "v_avg"] + [f"tlx_{s}" for s in tlx]
    expected += [f"q{i}" for i in range(1, 7)] + ["ranking_first", "ranking_second"]
    assert ids == expected
    failures = paper_findings()[0]
    assert failures["counts"] == {"NA": 26, "HSC": 8, "SA": 0, "HSA": 0} and failures["of"] == 48


@pytest.mark.parametrize(
    "finding", [f for f in paper_findings() if "F" in f], ids=lambda f: f["id"]
)
def test_each_printed_p_is_the_tail_of_its_F_except_q1(finding):
    """The upper tail of F(df1, df2) at the printed F, to the printed p's digits (a printed F has
    at most 5 significant digits, so allow its rounding too)."""
    df1, df2 = finding["df"]
    F, p = finding["F"], finding["p"]
    half = 0.5 * 10 ** (math.floor(math.log10(F)) - _printed_digits(F) + 1)
    lo, hi = sps.f.sf(F + half, df1, df2), sps.f.sf(F - half, df1, df2)
    p_half = 0.5 * 10 ** (math.floor(math.log10(p)) - _printed_digits(p) + 1)
    consistent = lo - p_half <= p <= hi + p_half
    if finding["id"] == "q1":  # recorded in the file: 13.055 gives 8.7e-6, printed 1.198e-4
        assert not consistent and sps.f.sf(F, df1, df2) == pytest.approx(8.7e-6, rel=0.01)
        assert "does not follow" in finding["note"]
    else:
        assert consistent, (finding["id"], lo, hi)
    assert finding["significant"] == (p < 0.05)


def _paper_paragraphs(text: str) -> list[str]:
    return [re.sub(r"\s+", " ", p).strip() for p in re.split(r"\n\s*\n", text)]


def test_each_source_sentence_is_the_papers():
    """Every quote of paper_findings.toml is in the paper's Results (tests/data: its paragraphs)."""
    text = " ".join(line for line in EXCERPTS.read_text(encoding="utf-8").splitlines()
                    if not line.startswith("#"))  # fmt: skip
    for f in paper_findings():
        for part in f["source"].split("..."):
            assert re.sub(r"\s+", " ", part.strip(" .")) in text, f["id"]


@pytest.mark.skipif(not PAPER.exists(), reason="the paper's text is not beside this checkout")
def test_the_excerpts_are_the_papers_paragraphs():
    paragraphs = set(_paper_paragraphs(PAPER.read_text(encoding="utf-8")))
    excerpts = [line for line in EXCERPTS.read_text(encoding="utf-8").splitlines()
                if not line.startswith("#")]  # fmt: skip
    assert len(excerpts) == 5 and all(e in paragraphs for e in excerpts)


def test_failure_pattern():
    assert failure_pattern_holds({"NA": 26, "HSC": 8, "SA": 0, "HSA": 0})
    assert failure_pattern_holds({"NA": 3, "HSC": 1, "SA": 0, "HSA": 0})
    assert not failure_pattern_holds({"NA": 8, "HSC": 8, "SA": 0, "HSA": 0})
    assert not failure_pattern_holds({"NA": 26, "HSC": 0, "SA": 0, "HSA": 0})
    assert not failure_pattern_holds({"NA": 26, "HSC": 8, "SA": 1, "HSA": 0})
    assert not failure_pattern_holds({"NA": 26, "HSC": 8, "SA": 0})


def test_task_verdicts_split_off_the_filters_part():
    """The failures verdict is the participants' NA > HSC > 0; SA = HSA = 0 is its own verdict,
    marked true by construction."""
    v = task_verdicts({"NA": 26, "HSC": 8, "SA": 1, "HSA": 0}, {}, CONDITIONS)
    assert v["failures"] is True and v[SAFE_FAILURES] is False
    v = task_verdicts({"NA": 8, "HSC": 8, "SA": 0, "HSA": 0}, {}, CONDITIONS)
    assert v["failures"] is False and v[SAFE_FAILURES] is True
    assert SAFE_FAILURES in BY_CONSTRUCTION_VERDICTS and "failures" not in BY_CONSTRUCTION_VERDICTS


def _result(p, pairs=(), p_omnibus=None):
    """An rANOVA result where each (lo, hi) in pairs is significant with lo < hi (p_omnibus:
    the corrected omnibus p, p itself unless given)."""
    posthoc = [{"a": lo, "b": hi, "diff": -1.0, "significant": True} for lo, hi in pairs]
    p_omnibus = p if p_omnibus is None else p_omnibus
    anova = {
        "F": 9.0,
        "df1": 3,
        "df2": 27,
        "p": p,
        "p_omnibus": p_omnibus,
        "correction": "Greenhouse-Geisser",
    }
    return {"anova": anova, "posthoc": posthoc}


def _summary(**measures):
    counts = {"NA": 26, "HSC": 8, "SA": 0, "HSA": 0}
    task = {
        "t_collision_s": _result(
            0.001, [("HSA", "HSC"), ("HSA", "NA"), ("SA", "HSC"), ("SA", "NA")]
        ),
        "disagreement": _result(
            1e-7, [("HSC", "HSA"), ("HSC", "SA"), ("NA", "HSA"), ("NA", "SA"), ("HSA", "SA")]
        ),  # fmt: skip
        "v_avg_mps": _result(0.43),
    } | measures
    return {
        "conditions": CONDITIONS,
        "failures": [{"condition": c, "failures": n, "trials": 48} for c, n in counts.items()],
        "measures": task,
    }


def test_a_study_like_the_paper_reproduces_every_task_finding():
    table = replication_table(_summary(), modelled_surveys=True).set_index("finding")
    for f in ("failures_NA", "failures_HSC", "t_collision", "disagreement", "v_avg"):
        assert table.loc[f, "reproduced"] == "yes" and table.loc[f, "evidence"] == "data", f
    assert table.loc["failures_NA", "ours"] == "26/48"
    assert table.loc["failures_NA", "ours_value"] == 26
    # SA and HSA never fail by the filter's construction: reported, flagged, not evidence
    for f in ("failures_SA", "failures_HSA"):
        assert table.loc[f, "reproduced"] == "yes" and table.loc[f, "by_construction"] == "yes"
        assert table.loc[f, "evidence"] == "by construction"
    assert table.loc["t_collision", "by_construction"] == "partly"
    assert table.loc["disagreement", "by_construction"] == "no"
    # partial eta squared of the paper's own F(3,27) = 6.7912: 3F / (3F + 27)
    assert table.loc["t_collision", "np2_paper"] == pytest.approx(3 * 6.7912 / (3 * 6.7912 + 27))
    # no questionnaires in this summary: those rows say so, and a synthetic study's are modelled
    assert table.loc["tlx_mental", "reproduced"] == "no data"
    assert table.loc["tlx_mental", "note"] == "no answers or logs for this measure"
    assert set(table.loc[["tlx_mental", "q1", "q6", "ranking_first"], "evidence"]) == {"modelled"}
    assert (
        replication_table(_summary(), modelled_surveys=False)
        .set_index("finding")
        .loc["q1", "evidence"]
        == "data"
    )


def test_what_is_not_reproduced_says_why():
    table = replication_table(
        _summary(
            v_avg_mps=_result(0.001, [("HSA", "NA")]),
            # SA < NA found in the other direction, HSA < HSC not at all
            t_collision_s=_result(0.001, [("HSA", "NA"), ("SA", "HSC"), ("NA", "SA")]),
            disagreement={"error": "not testable: zero variance"},
        ),
        modelled_surveys=True,
        predictive=Predictive({}),  # (none, and no reason: the notes alone)
    ).set_index("finding")
    assert table.loc["v_avg", "reproduced"] == "no"
    assert table.loc["v_avg", "note"] == "significant here, not in the paper"
    assert table.loc["t_collision", "reproduced"] == "no"
    assert table.loc["t_collision", "note"].startswith("not found here: HSA < HSC, SA < NA; ")
    assert table.loc["disagreement", "reproduced"] == "not testable"
    assert table.loc["disagreement", "ours"] == "not testable: zero variance"
