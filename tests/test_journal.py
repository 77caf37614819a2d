"""The manifest as a journal (issue #25, failures 1 and 2): a trial is finished only when its log
and its manifest entry are both durable; a lost or unwritable manifest never costs a good log."""

import errno
import json
import os
import re
import shutil
import subprocess
from contextlib import contextmanager

import pytest

from hsastudy.demo import synthetic_source
from hsastudy.errors import HsaStudyError
from hsastudy.runner import ParticipantRun, pending_trials, run_trial, scan_attempts
from hsastudy.study import manifest as manifest_mod
from hsastudy.study.manifest import read_manifest
from hsastudy.study.schedule import participant_schedule
from hsastudy.study.workspace import Workspace
from hsastudy.vocab import AttemptStatus
from tests.helpers import run_cli


@pytest.fixture
def flown(protocol, tmp_path):
    """S01 with trials 1 and 2 flown and recorded."""
    ws = Workspace(tmp_path / "participants")
    ws.save_schedules([participant_schedule(protocol, "S01", 0, 5)], False)
    for trial in (1, 2):
        run_trial(protocol, ws, "S01", trial, synthetic_source(protocol, "S01", 5))
    return ws


def _fly(protocol, ws, trial=None, again=False):
    with ParticipantRun(protocol, ws, "S01", synthetic_source(protocol, "S01", 5)) as run:
        return run.fly(trial or run.pending()[0], again)


def _no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_an_unwritable_manifest_fails_the_trial_and_a_repair_readmits_it(
    protocol, flown, monkeypatch
):
    with monkeypatch.context() as m:
        m.setattr(manifest_mod, "atomic_write_text", _no_space)
        with pytest.raises(HsaStudyError, match="manifest entry could not be written"):
            _fly(protocol, flown)
    log = flown.trials_dir("S01") / "t03_NA_a1.mcap"
    assert log.is_file()  # the log is kept
    assert log.name not in read_manifest(flown.manifest_path("S01"), "S01").entries
    res = run_cli("verify", "--root", flown.root)
    assert res.exit_code == 1 and "not in the manifest" in res.stdout
    res = run_cli("verify", "--repair", "--root", flown.root)
    assert res.exit_code == 0 and "re-admitted" in res.stdout
    entry = read_manifest(flown.manifest_path("S01"), "S01").get(log.name)
    assert entry is not None and entry.how == manifest_mod.READMITTED
    assert 3 not in pending_trials(flown, "S01")  # not flown again
    assert _fly(protocol, flown).path.name == "t04_NA_a1.mcap"


@contextmanager
def _unwritable(path):
    """path cannot be replaced: immutable (`chattr +i`, where permitted), else its folder
    read-only; skips where neither holds (root without chattr)."""
    immutable = (
        shutil.which("chattr")
        and subprocess.run(["chattr", "+i", path], capture_output=True).returncode == 0
    )
    if not immutable:
        os.chmod(path.parent, 0o555)
    try:
        if not immutable and os.access(path.parent, os.W_OK):
            pytest.skip("neither chattr +i nor a read-only folder stops this user")
        yield
    finally:
        if immutable:
            subprocess.run(["chattr", "-i", path], check=True)
        else:
            os.chmod(path.parent, 0o755)


def test_run_exits_nonzero_when_the_manifest_is_immutable(protocol, flown):
    """The lab's reproduction, through the command line."""
    with _unwritable(flown.manifest_path("S01")):
        res = run_cli("run", "S01", "--root", flown.root, "--trial", "3")
    assert res.exit_code == 2 and "manifest entry could not be written" in res.stderr
    assert "Traceback" not in res.stdout + res.stderr
    res = run_cli("run", "S01", "--root", flown.root)  # settles, then flies trial 4
    assert res.exit_code == 0 and "t04_NA_a1.mcap" in res.stdout
    assert [a.status for a in scan_attempts(flown, "S01")] == [AttemptStatus.COMPLETE] * 4


def test_a_deleted_manifest_is_a_problem_and_a_new_attempt_keeps_every_log(protocol, flown):
    flown.manifest_path("S01").unlink()
    res = run_cli("verify", "--root", flown.root)
    assert res.exit_code == 1 and "missing: 2 log(s) unrecorded" in res.stdout
    assert "written by the repair" not in res.stdout  # verify alone writes nothing
    assert not flown.manifest_path("S01").exists()
    _fly(protocol, flown, trial=1, again=True)
    entries = read_manifest(flown.manifest_path("S01"), "S01").entries
    assert sorted(entries) == ["t01_NA_a1.mcap", "t01_NA_a2.mcap", "t02_NA_a1.mcap"]
    assert pending_trials(flown, "S01") == list(range(3, 17))
    res = run_cli("status", "--root", flown.root)
    assert res.exit_code == 0, res.stderr
    assert re.search(r"S01 *│ *– *│ *2 *│ *14 *│", res.stdout), res.stdout  # done, pending
    assert run_cli("verify", "--root", flown.root).exit_code == 0


def test_a_new_attempt_never_shrinks_the_manifest(protocol, flown):
    before = read_manifest(flown.manifest_path("S01"), "S01").entries
    _fly(protocol, flown, trial=2, again=True)
    after = read_manifest(flown.manifest_path("S01"), "S01").entries
    assert set(before) < set(after)
    assert all(after[name] == before[name] for name in before)  # kept as they were


def test_a_damaged_manifest_is_rebuilt_from_the_logs_and_kept_as_evidence(protocol, flown):
    path = flown.manifest_path("S01")
    path.write_text('{"format": 2, "files": {"t01_NA_a1.mcap": "x"')  # torn
    res = run_cli("verify", "--root", flown.root)
    assert res.exit_code == 1 and "manifest is not JSON" in res.stdout
    res = run_cli("verify", "--repair", "--root", flown.root)
    assert res.exit_code == 0, res.stdout
    assert sorted(read_manifest(path, "S01").entries) == ["t01_NA_a1.mcap", "t02_NA_a1.mcap"]
    assert list(path.parent.glob("manifest.damaged-*.json"))  # the torn file kept


@pytest.mark.parametrize("command", ["verify", "status", "analyze", "run"])
def test_a_manifest_entry_that_is_a_string_is_one_line(protocol, flown, command, tmp_path):
    path = flown.manifest_path("S01")
    data = json.loads(path.read_text())
    data["files"]["t01_NA_a1.mcap"] = "x"
    path.write_text(json.dumps(data))
    args = [command, "--root", flown.root]
    if command == "run":
        args[1:1] = ["S01"]
    if command == "analyze":
        args += ["--out", tmp_path / "results"]
    res = run_cli(*args)
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    assert "Traceback" not in res.stdout + res.stderr
    if command == "verify":
        assert res.exit_code == 1 and "t01_NA_a1.mcap is not a record" in res.stdout


def test_two_swapped_logs_are_misplaced_not_corrupt(flown):
    trials = flown.trials_dir("S01")
    a, b = trials / "t01_NA_a1.mcap", trials / "t02_NA_a1.mcap"
    swap = trials / "swap"
    a.rename(swap)
    b.rename(a)
    swap.rename(b)
    res = run_cli("verify", "--root", flown.root)
    assert res.exit_code == 1 and "corrupt" not in res.stdout
    assert res.stdout.count("misplaced: these are the bytes the manifest records as") == 2
    assert scan_attempts(flown, "S01")[0].status == AttemptStatus.MISMATCHED
