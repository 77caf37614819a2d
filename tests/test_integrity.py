"""Integrity of the logs: CRCs, headers against names and schedules, the manifest, verify."""

import shutil

import pandas as pd
import pytest

from hsastudy.analysis.analyze import analyse
from hsastudy.analysis.trial_table import collect_trials
from hsastudy.demo import synthetic_source
from hsastudy.logs.mcaplog import read_trial
from hsastudy.runner import pending_trials, run_trial, scan_attempts
from hsastudy.study.manifest import read_manifest
from hsastudy.study.schedule import participant_ids, participant_schedule
from hsastudy.study.workspace import Workspace, file_sha256
from tests.helpers import run_cli


@pytest.fixture
def study(protocol, tmp_path):
    """Two synthetic participants who flew their first trial."""
    root = tmp_path / "participants"
    ws = Workspace(root)
    ids = participant_ids(2, "S")
    ws.save_schedules([participant_schedule(protocol, p, i, 5) for i, p in enumerate(ids)], False)
    for pid in ids:
        run_trial(protocol, ws, pid, 1, synthetic_source(protocol, pid, 5))
    return ws


def test_every_closed_attempt_is_in_the_manifest(study):
    for pid in ("S01", "S02"):
        (path,) = study.trials_dir(pid).glob("*.mcap")
        entry = read_manifest(study.manifest_path(pid), pid).get(path.name)
        assert entry.sha256 == file_sha256(path) and entry.bytes == path.stat().st_size
        assert entry.status == "complete" and entry.mtime_ns == path.stat().st_mtime_ns
        assert entry.facts["complete"] and entry.facts["header"]["participant"] == pid
    res = run_cli("verify", "--root", study.root)
    assert res.exit_code == 0 and "no problem" in res.stdout


def test_a_flipped_bit_is_caught_by_verify_and_kept_out_of_analyze(protocol, study, tmp_path):
    (path,) = study.trials_dir("S01").glob("*.mcap")
    log = read_trial(path)
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x10  # inside a compressed chunk of ticks
    path.write_bytes(bytes(data))
    damaged = read_trial(path)
    assert damaged.corrupt and not damaged.complete  # (zstd or a CRC: the bytes changed)
    assert log.complete  # (it was fine before)
    (a,) = scan_attempts(study, "S01")
    assert a.status == "corrupt" and pending_trials(study, "S01")[0] == 1
    res = run_cli("verify", "--root", study.root)
    assert res.exit_code == 1 and path.name in res.stdout and "corrupt" in res.stdout
    table, _ = collect_trials(study.root)
    row = table[table["file"].str.startswith("S01/")].iloc[0]
    assert row["status"] == "corrupt" and not row["used"]


def test_a_bit_outside_the_crcs_is_caught_by_the_manifest(study):
    """A change the CRCs miss (the summary at the end of the file): the sha256 catches it."""
    (path,) = study.trials_dir("S02").glob("*.mcap")
    data = bytearray(path.read_bytes())
    data[-40] ^= 0x01  # inside the footer's offsets: every record still reads
    path.write_bytes(bytes(data))
    log = read_trial(path)
    (a,) = scan_attempts(study, "S02")
    assert a.status == "corrupt" and "manifest" in a.problem, (log.complete, a)


def test_a_log_copied_into_another_folder_is_named_and_excluded(protocol, study, tmp_path):
    s01 = study.read_schedule("S01")
    s02 = study.read_schedule("S02")
    # the trial of S02 whose condition is that of S01's trial 1, so the file name fits
    cond = s01["trials"][0]["condition"]
    index = next(t["index"] for t in s02["trials"] if t["condition"] == cond)
    run_trial(protocol, study, "S02", index, synthetic_source(protocol, "S02", 5))
    (src,) = study.trials_dir("S01").glob("t01_*_a1.mcap")
    (real,) = study.trials_dir("S02").glob(f"t{index:02d}_*_a1.mcap")
    copy = real.with_name(real.name.replace("_a1", "_a2"))
    shutil.copy(src, copy)
    attempts = {a.path.name: a for a in scan_attempts(study, "S02")}
    assert attempts[copy.name].status == "mismatched"
    why = attempts[copy.name].problem
    assert "header says participant 'S01', its folder says 'S02'" in why
    assert not attempts[copy.name].recorded
    assert attempts[real.name].status == "complete"  # the real attempt still counts
    res = run_cli("verify", "--root", study.root)
    assert res.exit_code == 1 and copy.name in res.stdout and "mismatched" in res.stdout
    summary = analyse(study.root, tmp_path / "out", list(protocol.condition_names))
    trials = pd.read_csv(tmp_path / "out" / "trials.csv", keep_default_na=False, na_values=[""])
    by_file = trials.set_index("file")
    assert not by_file.loc[f"S02/trials/{copy.name}", "used"]
    assert by_file.loc[f"S02/trials/{real.name}", "used"]  # not "superseded" by the copy
    assert f"S02/trials/{copy.name}" in {e["file"] for e in summary["excluded"]}


def test_analyze_refuses_logs_of_different_protocols_unless_asked(protocol, study, tmp_path):
    import dataclasses

    other = dataclasses.replace(protocol, control=dataclasses.replace(protocol.control, cbf_k1=3.0))
    study.save_schedules([participant_schedule(other, "S03", 2, 5)], force=False)
    run_trial(other, study, "S03", 1, synthetic_source(other, "S03", 5))
    res = run_cli("analyze", "--root", study.root, "--out", tmp_path / "out")
    assert res.exit_code == 2 and "2 different protocols" in res.stderr
    assert "--mixed-protocols" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out" / "trials.csv").exists()  # nothing half-written
    res = run_cli("analyze", "--root", study.root, "--out", tmp_path / "out", "--mixed-protocols")
    assert res.exit_code == 0, res.stderr
