"""analyze end to end on real logs: which attempts count, exclusions, cache, tables."""

import json
import shutil

import pandas as pd
import pytest

from hsastudy.analysis import logindex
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
    held, table = (tmp_path / "stats.md").read_text().split("\n\n", 1)
    assert held == "Participants: synthetic (3)" and table.startswith("| measure |")
    assert "\\toprule" in (tmp_path / "stats.tex").read_text()


def test_second_run_uses_the_cache(protocol, study, tmp_path):
    first = analyse(study, tmp_path, list(protocol.condition_names))
    second = analyse(study, tmp_path, list(protocol.condition_names))
    assert first["cache"] == {"files": 14, "cached": 0, "damaged_entries": 0,
                              "statistics_reused": False}  # fmt: skip
    assert second["cache"] == {"files": 14, "cached": 14, "damaged_entries": 0,
                               "statistics_reused": True}  # fmt: skip
    assert first["measures"] == second["measures"]


def test_the_statistics_are_reused_only_for_the_same_inputs_and_an_intact_memo(
    protocol, study, tmp_path
):
    """The memo of the statistics: an edited value in it is not used (computed again, the
    same files as the first time); an edited output file is written again from the memo."""
    conditions = list(protocol.condition_names)
    analyse(study, tmp_path, conditions)
    names = ["trials.csv", "failures.csv", "means.csv", "stats.md", "stats.tex", "replication.csv"]
    first = {n: (tmp_path / n).read_text() for n in names}
    memo = tmp_path / ".cache" / "analysis.json"
    data = json.loads(memo.read_text())
    data["outputs"]["means.csv"] = data["outputs"]["means.csv"].replace("1", "2", 1)
    memo.write_text(json.dumps(data))
    again = analyse(study, tmp_path, conditions)
    assert not again["cache"]["statistics_reused"]
    assert {n: (tmp_path / n).read_text() for n in names} == first
    (tmp_path / "means.csv").write_text("edited")
    third = analyse(study, tmp_path, conditions)
    assert third["cache"]["statistics_reused"]
    assert {n: (tmp_path / n).read_text() for n in names} == first


def _trials_csv(out) -> str:
    return (out / "trials.csv").read_text()


def test_one_edited_value_in_the_analysis_cache_does_not_reach_trials_csv(
    protocol, study, tmp_path
):
    """Issue 25: a digit of one v_avg_mps changed in results/.cache/metrics.json. The entry no
    longer matches its check: it is dropped and its log read again, so trials.csv, the means
    and the statistics are those of the logs."""
    conditions = list(protocol.condition_names)
    first = analyse(study, tmp_path, conditions)
    before = _trials_csv(tmp_path)
    cache = tmp_path / ".cache" / "metrics.json"
    data = json.loads(cache.read_text())
    key = next(k for k, e in data["entries"].items() if e["facts"].get("metrics"))
    metrics = data["entries"][key]["facts"]["metrics"]
    original = metrics["v_avg_mps"]
    metrics["v_avg_mps"] = original + 1.0
    cache.write_text(json.dumps(data))
    second = analyse(study, tmp_path, conditions)
    assert (second["cache"]["cached"], second["cache"]["damaged_entries"]) == (13, 1)
    assert _trials_csv(tmp_path) == before
    assert second["measures"] == first["measures"]
    repaired = json.loads(cache.read_text())["entries"][key]["facts"]["metrics"]
    assert repaired["v_avg_mps"] == original


def test_a_log_whose_size_or_mtime_changed_is_hashed_again(protocol, study, tmp_path):
    """Same bytes with a new mtime (a touch): hashed, found the same, its facts kept. Other
    bytes of the same size (a flipped byte) with a new mtime: read again, and its sha256 is the
    new one, which the manifest contradicts."""
    import os

    conditions = list(protocol.condition_names)
    analyse(study, tmp_path, conditions)
    log = sorted((study / "S03" / "trials").glob("t01_*_a1.mcap"))[0]
    saved = log.read_bytes()
    try:
        st = log.stat()
        os.utime(log, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
        touched = analyse(study, tmp_path, conditions)
        assert touched["cache"]["cached"] == 14
        with pytest.MonkeyPatch.context() as mp:  # its new mtime is in the index: not hashed
            mp.setattr(logindex, "file_sha256", lambda path: pytest.fail(f"{path} hashed"))
            assert analyse(study, tmp_path, conditions)["cache"]["cached"] == 14
        flipped = bytearray(saved)
        flipped[len(saved) // 2] ^= 0x01
        log.write_bytes(bytes(flipped))
        os.utime(log, ns=(st.st_atime_ns, st.st_mtime_ns + 2 * 10**9))
        changed = analyse(study, tmp_path, conditions)
        assert changed["cache"]["cached"] == 13
        trials = pd.read_csv(tmp_path / "trials.csv", keep_default_na=False, na_values=[""])
        row = trials[trials["file"] == str(log.relative_to(study))].iloc[0]
        assert row["status"] == "corrupt" and not row["used"]
    finally:
        log.write_bytes(saved)
