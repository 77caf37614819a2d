"""analyze end to end on real logs: which attempts count, exclusions, cache, tables."""

import json
import shutil

import pandas as pd
import pytest

from hsastudy.analysis.analyze import analyse
from hsastudy.demo import synthetic_source
from hsastudy.runner import run_trial
from hsastudy.study.schedule import participant_ids, participant_schedule
from hsastudy.study.workspace import Workspace


@pytest.fixture(scope="module")
def study(protocol, tmp_path_factory):
    """3 synthetic participants, the first trial of each block (every condition once)."""
    root = tmp_path_factory.mktemp("study") / "participants"
    ws = Workspace(root)
    ids = participant_ids(3, "S")
    ws.save_schedules(
        [participant_schedule(protocol, pid, i, 5) for i, pid in enumerate(ids)], force=False
    )
    for pid in ids:
        make = synthetic_source(protocol, pid, 5)
        for index in (1, 5, 9, 13):
            run_trial(protocol, ws, pid, index, make)
    # A re-run of S01 trial 1 supersedes the first attempt; a damaged copy stands beside it.
    run_trial(protocol, ws, "S01", 1, synthetic_source(protocol, "S01", 5), again=True)
    trials = root / "S02" / "trials"
    first = sorted(trials.glob("t05_*_a1.mcap"))[0]
    shutil.copy(first, trials / first.name.replace("_a1", "_a2"))
    damaged = trials / first.name.replace("_a1", "_a2")
    damaged.write_bytes(damaged.read_bytes()[: damaged.stat().st_size // 2])
    return root


def test_tables_and_exclusions(protocol, study, tmp_path):
    summary = analyse(study, tmp_path, list(protocol.condition_names))
    trials = pd.read_csv(tmp_path / "trials.csv", keep_default_na=False, na_values=[""])
    assert len(trials) == 14  # 12 flown + a re-run + a damaged copy
    used = trials[trials["used"]]
    assert len(used) == 12 and set(used["condition"]) == {"NA", "HSC", "SA", "HSA"}
    superseded = trials[(trials["participant"] == "S01") & (trials["trial"] == 1)]
    assert list(superseded.sort_values("attempt")["used"]) == [False, True]
    assert "superseded" in superseded.sort_values("attempt")["reason"].iloc[0]
    damaged = trials[trials["file"].str.contains("t05_.*_a2", regex=True)]
    # a copy of attempt 1 under attempt 2's name, cut in half: its header gives it away first
    assert damaged["status"].iloc[0] == "mismatched" and not damaged["used"].iloc[0]
    assert "header says attempt 1, its file name says 2" in damaged["reason"].iloc[0]
    assert {e["status"] for e in summary["excluded"]} == {"complete", "mismatched"}
    fails = pd.read_csv(tmp_path / "failures.csv", keep_default_na=False, na_values=[""])
    all_rows = fails[fails["participant"] == "all"].set_index("condition")
    assert all_rows.loc["NA", "trials"] == 3 and all_rows.loc["SA", "failures"] == 0
    means = pd.read_csv(tmp_path / "means.csv", keep_default_na=False, na_values=[""])
    ok = used[used["outcome"] == "success"]
    assert len(means) == 3 * ok.groupby(["participant", "condition"]).ngroups
    stats = json.loads((tmp_path / "stats.json").read_text())
    # Listwise: a participant counts only with a successful trial in every condition; three
    # participants with one trial per condition leave fewer than an rANOVA needs.
    complete = (ok.groupby("participant")["condition"].nunique() == 4).sum()
    assert complete < 3
    for key, r in stats["measures"].items():
        assert r == {
            "error": "not testable: a repeated-measures ANOVA needs at least 3 complete "
            f"subjects, got {complete}"
        }, key
    # The trial-level mixed model uses every participant with a successful trial (issue 19)
    for m in ("v_avg_mps", "t_collision_s", "disagreement"):
        fit = stats["lmm"][m]
        if "error" in fit:
            assert fit["error"].startswith("not testable"), (m, fit)
            continue
        assert fit["lmm"]["n_subjects"] == ok["participant"].nunique() > complete
        assert fit["lmm"]["n_obs"] == len(ok)
    assert "lmm" in stats["lmm"]["v_avg_mps"]  # speed varies: this one is always testable
    assert (tmp_path / "stats.md").read_text().startswith("| measure |")
    assert "\\toprule" in (tmp_path / "stats.tex").read_text()


def test_second_run_uses_the_cache(protocol, study, tmp_path):
    first = analyse(study, tmp_path, list(protocol.condition_names))
    second = analyse(study, tmp_path, list(protocol.condition_names))
    assert first["cache"] == {"files": 14, "cached": 0}
    assert second["cache"] == {"files": 14, "cached": 14}
    assert first["measures"] == second["measures"]
