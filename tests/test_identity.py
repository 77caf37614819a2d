"""A study's identity and its participants' kinds (issue #25, "Mixing"): a folder copied from
another study is refused; real and synthetic participants are never pooled unasked."""

import json
import re
import shutil

import pandas as pd
import pytest

from hsastudy.demo import recorded_source, synthetic_source
from hsastudy.runner import run_trial
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.folder import StudyFolder, init_study, packaged_protocol_text
from hsastudy.study.workspace import Workspace, read_json
from hsastudy.vocab import ParticipantKind
from tests.helpers import run_cli


def _study(path, *ids, seed=7):
    """A study folder at path with ids scheduled (seed given) and trial 1 of each flown."""
    folder = init_study(path)
    p = folder.protocol()
    for prefix in sorted({i[0] for i in ids}):
        n = max(int(i[1:]) for i in ids if i[0] == prefix)
        args = ["schedule", "--study", path, "--participants", n, "--prefix", prefix]
        res = run_cli(*args, "--seed", seed)
        assert res.exit_code == 0, res.stderr
    ws = Workspace(folder.participants)
    for pid in sorted(ids, reverse=True):  # S first: a P trial flies an S trial's recording
        if pid[0] == "S":
            source = synthetic_source(p, pid, 5)
        else:
            source = recorded_source(p, next(ws.trials_dir(f"S{pid[1:]}").glob("*.mcap")))
        run_trial(p, ws, pid, 1, source)
    return folder


def test_init_draws_a_study_id_kept_in_study_json_and_the_protocol_copy(tmp_path):
    a, b = init_study(tmp_path / "a"), init_study(tmp_path / "b")
    assert re.fullmatch(r"[0-9a-f]{16}", a.study_id) and a.study_id != b.study_id
    assert read_json(a.root / "study.json")["study_id"] == a.study_id
    assert a.study_id in a.protocol_path.read_text().splitlines()[0]
    packaged = protocol_mod.loads(packaged_protocol_text(), source="packaged")
    assert a.protocol().hash == packaged.hash  # the stamp is a comment


def test_schedule_without_a_seed_draws_one_records_it_and_keeps_it(tmp_path):
    init_study(tmp_path / "s")
    res = run_cli("schedule", "--study", tmp_path / "s", "--participants", 2)
    assert res.exit_code == 0, res.stderr
    drawn = int(re.search(r"study seed (\d+) \(drawn", res.stdout)[1])
    schedule = read_json(tmp_path / "s" / "participants" / "P01" / "schedule.json")
    assert schedule["study_seed"] == drawn
    assert schedule["study_id"] == StudyFolder(tmp_path / "s").study_id
    assert schedule["kind"] == ParticipantKind.REAL
    res = run_cli("schedule", "--study", tmp_path / "s", "--participants", 3)  # one more
    assert res.exit_code == 0 and "drawn" not in res.stdout, res.stdout
    assert (
        read_json(tmp_path / "s" / "participants" / "P03" / "schedule.json")["study_seed"] == drawn
    )
    init_study(tmp_path / "t")
    res = run_cli("schedule", "--study", tmp_path / "t", "--participants", 2)
    assert int(re.search(r"study seed (\d+)", res.stdout)[1]) != drawn  # 1 in 2**31 to fail


def test_a_participant_folder_copied_from_another_study_is_refused(tmp_path):
    a = _study(tmp_path / "a", "S01", "S02")
    b = _study(tmp_path / "b", "S02")  # the same seed and protocol: the same schedules
    shutil.rmtree(b.participants / "S01")
    shutil.copytree(a.participants / "S01", b.participants / "S01")
    res = run_cli("verify", "--study", b.root)
    assert res.exit_code == 1
    assert re.search(r"S01 .*schedule\.json .*belongs to study " + a.study_id, res.stdout)
    assert "its header says study_id" in res.stdout
    res = run_cli("analyze", "--study", b.root)
    assert res.exit_code == 0, res.stderr
    trials = pd.read_csv(b.results / "trials.csv")
    s01 = trials[trials["participant"] == "S01"]
    assert len(s01) == 1 and not s01["used"].any() and "study_id" in s01["reason"].iloc[0]
    assert json.loads((b.results / "stats.json").read_text())["participants"]["ids"] == ["S02"]
    res = run_cli("run", "S01", "--study", b.root)
    assert res.exit_code == 2 and "belongs to study" in res.stderr
    assert "Traceback" not in res.stderr


@pytest.fixture
def mixed(tmp_path):
    """A study with P01-P03 and S01-S03, trial 1 flown by each (a P trial replays the
    recording of an S trial: what matters here is whom it is filed under)."""
    return _study(tmp_path / "m", "P01", "P02", "P03", "S01", "S02", "S03")


def _analysed(folder, *flags):
    res = run_cli("analyze", "--study", folder.root, *flags)
    assert res.exit_code == 0, res.stderr
    tables = {
        name: pd.read_csv(folder.results / f"{name}.csv", keep_default_na=False, na_values=[""])
        for name in ("trials", "failures", "means")
    }
    summary = json.loads((folder.results / "stats.json").read_text())
    return res, tables, summary


def test_a_study_of_p_and_s_analyses_p_alone_by_default(mixed):
    res, tables, summary = _analysed(mixed)
    assert set(tables["trials"]["participant"]) == {"P01", "P02", "P03"}
    assert set(tables["trials"]["kind"]) == {ParticipantKind.REAL}
    assert summary["participants"]["kind"] == ParticipantKind.REAL
    everyone = tables["failures"][tables["failures"]["participant"] == "all"]
    assert everyone["trials"].sum() == tables["trials"]["used"].sum()  # P's trials alone
    assert set(everyone["kind"]) == {ParticipantKind.REAL}
    assert (mixed.results / "stats.md").read_text().startswith("Participants: real (")
    assert "warning" not in res.stderr


def test_synthetic_alone_on_request_and_both_only_pooled_with_a_warning(mixed):
    _, tables, summary = _analysed(mixed, "--synthetic")
    assert set(tables["trials"]["participant"]) == {"S01", "S02", "S03"}
    assert summary["participants"]["kind"] == ParticipantKind.SYNTHETIC
    res, tables, summary = _analysed(mixed, "--all")
    assert "warning" in res.stderr and "pooled" in res.stderr
    kinds = dict(zip(tables["trials"]["participant"], tables["trials"]["kind"], strict=True))
    assert kinds == {f"P0{i}": "real" for i in (1, 2, 3)} | {
        f"S0{i}": "synthetic" for i in (1, 2, 3)
    }
    assert summary["participants"]["kind"] == "all"
    assert run_cli("analyze", "--study", mixed.root, "--all", "--synthetic").exit_code == 2


def test_a_synthetic_study_is_analysed_as_synthetic_and_says_so(tmp_path):
    folder = _study(tmp_path / "s", "S01")
    res, tables, summary = _analysed(folder)
    assert "no real participant" in res.stderr
    assert summary["participants"] == {
        "kind": "synthetic",
        "ids": ["S01"],
        "note": "no real participant in this study: analysing its synthetic participants",
    }
    res = run_cli("analyze", "--study", folder.root, "--synthetic")
    assert res.exit_code == 0
    res = run_cli("participant", "add", "P01", "--study", folder.root)
    assert res.exit_code == 0
    assert read_json(folder.participants / "P01" / "participant.json")["kind"] == "real"
