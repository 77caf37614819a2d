"""One answer for an attempt's status, wherever it is asked (runner/status and analysis)."""

import struct

import numpy as np

from hsastudy.analysis.trial_table import collect_trials
from hsastudy.inputs.recorded import RecordedInput
from hsastudy.logs.mcaplog import TrialLogWriter, read_trial
from hsastudy.records import Sample
from hsastudy.runner import run_trial, scan_attempts
from hsastudy.study.attempts import attempt_status, parse_trial_file_name, trial_file_name
from hsastudy.study.schedule import participant_schedule
from hsastudy.study.workspace import Workspace


def test_names_round_trip():
    assert trial_file_name(5, "HSA", 1) == "t05_HSA_a1.mcap"
    assert parse_trial_file_name("t05_HSA_a12.mcap") == (5, "HSA", 12)
    assert parse_trial_file_name("t05_HSA_a1.mcap.bak") is None
    assert parse_trial_file_name("notes.mcap") is None


def test_the_status_table():
    assert attempt_status(True, "success") == ("complete", "")
    assert attempt_status(True, "timeout")[0] == "complete"
    assert attempt_status(True, "aborted") == ("aborted", "aborted")
    assert attempt_status(True, None) == ("aborted", "no trial_end event")
    assert attempt_status(False, "aborted", "no footer") == ("incomplete", "truncated: no footer")
    assert attempt_status(True, "success", "x", corrupt=True) == ("corrupt", "x")
    assert attempt_status(True, "success", mismatch=["a", "b"]) == ("mismatched", "a; b")
    assert attempt_status(False, "success", "x")[0] == "incomplete"


def _cut_before_data_end(path):
    """Drop the DataEnd record, the summary and the footer; keep every chunk."""
    data = path.read_bytes()
    footer = len(data) - 8 - 29  # footer record: opcode, length, 2 offsets, crc; then the magic
    (summary_start,) = struct.unpack_from("<Q", data, footer + 9)
    path.write_bytes(data[: summary_start - 13])  # DataEnd: opcode, length, crc


def test_runner_and_analysis_agree_on_the_two_hard_cases(protocol, tmp_path):
    root = tmp_path / "participants"
    ws = Workspace(root)
    schedule = participant_schedule(protocol, "P01", 0, 7)
    ws.save_schedules([schedule], force=False)
    # 1. An attempt that ended aborted (its input ran out) in a file cut before its summary.
    hover = [Sample(0.0, 0.0, -0.02, 0)] * 50
    source = RecordedInput(np.arange(50) * 0.01, hover, 0.01, {"script": "hover"})
    cut = run_trial(protocol, ws, "P01", 1, lambda layout, row: source)
    assert read_trial(cut).outcome == "aborted"
    _cut_before_data_end(cut)
    log = read_trial(cut)
    assert not log.complete and log.outcome == "aborted"  # the trial_end survived the cut
    # 2. A complete file without a trial_end event.
    row = schedule["trials"][1]
    silent = ws.trials_dir("P01") / trial_file_name(2, row["condition"], 1)
    header = {**read_trial(cut).trial, "trial": 2, "condition": row["condition"]}
    header["layout_seed"] = row["layout_seed"]
    with TrialLogWriter(silent, header, 0.01):
        pass
    # (no manifest: as for logs written before hsastudy 0.2; with one, the cut file's sha256
    # would differ from its entry and the hand-written file would have none: test_integrity)
    ws.manifest_path("P01").unlink()
    statuses = {a.trial: a.status for a in scan_attempts(ws, "P01")}
    assert statuses == {1: "incomplete", 2: "aborted"}
    table, _ = collect_trials(root)
    assert dict(zip(table["trial"], table["status"], strict=True)) == statuses
    assert not table["used"].any()
