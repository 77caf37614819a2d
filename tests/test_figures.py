"""The paper's figures: all five groups, brackets exactly where stats says, byte-identical."""

import json

import numpy as np
import pandas as pd
import pytest

from hsastudy import stats
from hsastudy.analysis import survey_statistics
from hsastudy.paper import draw_paper_figures
from hsastudy.surveys import POST_QUESTIONS, RANK_CRITERIA, TLX_SCALES

CONDS = ["NA", "HSC", "SA", "HSA"]


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    """Analysis tables of a made-up 12-participant study with some real effects."""
    d = tmp_path_factory.mktemp("tables")
    rng = np.random.default_rng(0)
    pids = [f"P{i:02d}" for i in range(1, 13)]
    shift = {"NA": 0.0, "HSC": 0.2, "SA": 1.0, "HSA": 1.1}
    means = pd.DataFrame(
        [
            {
                "participant": p,
                "condition": c,
                "measure": m,
                "value": 1 + shift[c] * (m != "v_avg_mps") + rng.normal(0, 0.3),
                "n_trials": 3,
            }
            for p in pids
            for c in CONDS
            for m in ("v_avg_mps", "t_collision_s", "disagreement")
        ]
    )
    means.to_csv(d / "means.csv", index=False)
    measures = {
        m: stats.analyse_measure(
            means[means["measure"] == m], "value", "condition", "participant", CONDS
        )
        for m in ("v_avg_mps", "t_collision_s", "disagreement")
    }
    tlx = pd.DataFrame(
        [
            {
                "participant": p,
                "condition": c,
                "scale": s,
                "value": int(np.clip(50 - 20 * shift[c] + rng.normal(0, 10), 0, 100)),
            }
            for p in pids
            for c in CONDS
            for s in TLX_SCALES
        ]
    )
    post = pd.DataFrame(
        [
            {
                "participant": p,
                "condition": c,
                "question": q,
                "value": (
                    None
                    if q == "q6" and c in ("NA", "SA")
                    else int(np.clip(50 + 20 * shift[c] + rng.normal(0, 10), 0, 100))
                ),
            }
            for p in pids
            for c in CONDS
            for q in POST_QUESTIONS
        ]
    )
    ranks = pd.DataFrame(
        [
            {"participant": p, "criterion": k, "condition": c, "score": s}
            for p in pids
            for k in RANK_CRITERIA
            for c, s in zip(rng.permutation(CONDS), (4, 3, 2, 1), strict=True)
        ]
    )
    for name, t in (("tlx", tlx), ("post", post), ("rankings", ranks)):
        t.to_csv(d / f"{name}.csv", index=False)
    surveys = survey_statistics(tlx, post, ranks, CONDS)
    fails = [
        {"participant": "all", "condition": c, "trials": 48, "failures": f, "timeouts": 0}
        for c, f in zip(CONDS, (26, 8, 0, 0), strict=True)
    ]
    (d / "stats.json").write_text(
        json.dumps({"measures": measures, **surveys, "failures": fails, "conditions": CONDS})
    )
    return d


def test_all_groups_written_with_brackets_exactly_where_significant(tables, tmp_path):
    drawn = draw_paper_figures(tables, tmp_path, synthetic=True)
    for group in ("failures", "metrics", "tlx", "post", "rankings"):
        for ext in ("pdf", "png"):
            f = tmp_path / f"{group}.{ext}"
            assert f.exists() and f.stat().st_size > 1000, f
    summary = json.loads((tables / "stats.json").read_text())

    def expected(result):
        return sorted((t["a"], t["b"]) for t in result.get("posthoc", []) if t["significant"])

    for key, result in summary["measures"].items():
        assert sorted(drawn["metrics"][key]) == expected(result)
    for key, result in summary["tlx"].items():
        assert sorted(drawn["tlx"][key]) == expected(result)
    for key, result in summary["post"].items():
        assert sorted(drawn["post"][key]) == expected(result)
    assert any(drawn["metrics"].values())  # the made-up effects are there to be bracketed


def test_same_tables_give_byte_identical_files(tables, tmp_path):
    draw_paper_figures(tables, tmp_path / "a", synthetic=False)
    draw_paper_figures(tables, tmp_path / "b", synthetic=False)
    for f in sorted((tmp_path / "a").iterdir()):
        assert f.read_bytes() == (tmp_path / "b" / f.name).read_bytes(), f.name
