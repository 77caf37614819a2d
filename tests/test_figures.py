"""The paper's figures: all five groups, brackets exactly where stats says, byte-identical."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from hsastudy.analysis import stats
from hsastudy.analysis.analyze import survey_statistics
from hsastudy.analysis.paper import draw_paper_figures
from hsastudy.study.surveys import POST_QUESTIONS, RANK_CRITERIA, TLX_SCALES, TLX_TEXT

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


def _brackets_drawn(ax) -> list[tuple[str, str]]:
    """The condition pairs an axes brackets, read off its artists: a bracket is a 4-point line
    up, across and down (x = i, i, j, j; y rises then holds), at box positions 1..k."""
    names = {
        round(t): lab.get_text()
        for t, lab in zip(ax.get_xticks(), ax.get_xticklabels(), strict=True)
    }
    pairs = []
    for line in ax.get_lines():
        x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
        if len(x) == 4 and x[0] == x[1] != x[2] == x[3] and y[1] == y[2] > y[0] == y[3]:
            pairs.append(tuple(sorted((names[round(x[0])], names[round(x[2])]))))
    return sorted(pairs)


def _panels(fig) -> dict:
    return {ax.get_title(): ax for ax in fig.axes if ax.get_title()}


def test_all_groups_written_with_brackets_exactly_where_significant(tables, tmp_path):
    figs = draw_paper_figures(tables, tmp_path, synthetic=True)
    for group in ("failures", "metrics", "tlx", "post", "rankings"):
        for ext in ("pdf", "png"):
            f = tmp_path / f"{group}.{ext}"
            assert f.exists() and f.stat().st_size > 1000, f
    summary = json.loads((tables / "stats.json").read_text())

    def expected(result):
        return sorted(
            tuple(sorted((t["a"], t["b"]))) for t in result.get("posthoc", []) if t["significant"]
        )

    metrics = _panels(figs["metrics"])
    titles = {"v_avg_mps": "Average speed", "t_collision_s": "Time in contact"}
    for key, result in summary["measures"].items():
        assert _brackets_drawn(metrics[titles.get(key, "Disagreement")]) == expected(result), key
    tlx = _panels(figs["tlx"])
    for key, result in summary["tlx"].items():
        assert _brackets_drawn(tlx[TLX_TEXT[key][0]]) == expected(result), key
    post = _panels(figs["post"])
    for key, result in summary["post"].items():
        assert _brackets_drawn(post[key.upper()]) == expected(result), key
    drawn = [_brackets_drawn(ax) for ax in metrics.values()]
    assert any(drawn)  # the made-up effects are there to be bracketed
    assert sum(map(len, drawn)) == sum(len(expected(r)) for r in summary["measures"].values())


def test_importing_figures_changes_no_global_state():
    """Importing analysis.figures (in a fresh interpreter) leaves rcParams and the backend."""
    code = (
        "import matplotlib; before = dict(matplotlib.rcParams); "
        "backend = matplotlib.rcParams._get_backend_or_none(); "
        "import hsastudy.analysis.figures; "
        "after = dict(matplotlib.rcParams); "
        "assert before == after, {k for k in before if before[k] != after[k]}; "
        "assert matplotlib.rcParams._get_backend_or_none() == backend"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_same_tables_give_byte_identical_files(tables, tmp_path):
    draw_paper_figures(tables, tmp_path / "a", synthetic=False)
    draw_paper_figures(tables, tmp_path / "b", synthetic=False)
    for f in sorted((tmp_path / "a").iterdir()):
        assert f.read_bytes() == (tmp_path / "b" / f.name).read_bytes(), f.name
