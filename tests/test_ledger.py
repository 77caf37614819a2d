"""The study's books: a participant's run built once, an attempt index that reads only what
changed, the manifest as a journal that never loses a log."""

import json
import os
import re

import pytest

from hsastudy import ledger
from hsastudy.demo import synthetic_source
from hsastudy.runner import ParticipantRun, run_trial, scan_attempts
from hsastudy.study.manifest import read_manifest
from hsastudy.study.schedule import participant_schedule
from hsastudy.study.workspace import Workspace
from tests.helpers import run_cli


@pytest.fixture
def flown(protocol, tmp_path):
    """S01 with its first three trials flown."""
    ws = Workspace(tmp_path / "participants")
    ws.save_schedules([participant_schedule(protocol, "S01", 0, 7)], False)
    make = synthetic_source(protocol, "S01", 7)
    for index in (1, 2, 3):
        run_trial(protocol, ws, "S01", index, make)
    return ws


class Counted:
    """Counts calls of a function it replaces (and still calls it)."""

    def __init__(self, monkeypatch, owner, name):
        self.calls: list = []
        real = getattr(owner, name)

        def counted(*args, **kw):
            self.calls.append(args)
            return real(*args, **kw)

        monkeypatch.setattr(owner, name, counted)


def test_a_run_reads_its_schedule_once_and_only_new_logs(protocol, flown, monkeypatch):
    schedules = Counted(monkeypatch, Workspace, "read_schedule")
    reads = Counted(monkeypatch, ledger, "read_file")
    make = synthetic_source(protocol, "S01", 7)
    with ParticipantRun(protocol, flown, "S01", make) as run:
        assert run.pending()[:2] == [4, 5]
        results = [run.fly(index) for index in (4, 5)]
        assert run.pending()[0] == 6
    assert len(schedules.calls) == 1
    # each new log is read once, as it closes; the three earlier ones never (their size and
    # mtime are those their manifest entries recorded)
    assert [c[0].name for c in reads.calls] == [r.path.name for r in results]
    assert [r.attempt.status for r in results] == ["complete", "complete"]


def test_a_changed_file_is_read_again_and_caught(protocol, flown, monkeypatch):
    (first, *_) = sorted(flown.trials_dir("S01").glob("*.mcap"))
    data = bytearray(first.read_bytes())
    data[-40] ^= 0x01  # the same size; the mtime moves
    first.write_bytes(bytes(data))
    reads = Counted(monkeypatch, ledger, "read_file")
    attempts = {a.path.name: a for a in scan_attempts(flown, "S01")}
    assert attempts[first.name].status == "corrupt"
    assert [c[0].name for c in reads.calls] == [first.name]


def test_status_reads_no_log_when_nothing_changed(protocol, flown, monkeypatch):
    def fail(path):
        raise AssertionError(f"{path} was read")

    monkeypatch.setattr(ledger, "read_file", fail)
    res = run_cli("status", "--root", flown.root)
    assert res.exit_code == 0, res.stderr
    assert re.search(r"S01 *│ *– *│ *3 *│ *13 *│", res.stdout), res.stdout  # practice done pending


def test_a_legacy_manifest_is_read_and_upgraded(protocol, flown):
    """hsastudy 0.2's manifest (no format, no stat, no facts) still checks the files, and the
    next run adds what it lacks without changing a recorded sha256."""
    path = flown.manifest_path("S01")
    new = json.loads(path.read_text())
    old = {
        "participant": "S01",
        "files": {
            name: {k: e[k] for k in ("sha256", "bytes", "status", "recorded_at")}
            for name, e in new["files"].items()
        },
    }
    path.write_text(json.dumps(old))
    legacy = read_manifest(path, "S01")
    assert legacy.legacy and len(legacy.entries) == 3 and not legacy.problems
    assert [a.status for a in scan_attempts(flown, "S01")] == ["complete"] * 3
    with ParticipantRun(protocol, flown, "S01", synthetic_source(protocol, "S01", 7)):
        pass
    upgraded = read_manifest(path, "S01")
    assert not upgraded.legacy and all(e.facts for e in upgraded.entries.values())
    assert {n: e.sha256 for n, e in upgraded.entries.items()} == {
        n: e["sha256"] for n, e in old["files"].items()
    }


def test_one_run_per_participant_at_a_time(protocol, flown):
    make = synthetic_source(protocol, "S01", 7)
    with ParticipantRun(protocol, flown, "S01", make):
        with pytest.raises(Exception, match="being run by another process"):
            with ParticipantRun(protocol, flown, "S01", make):
                pass
    assert os.path.exists(flown.participant_dir("S01") / ".lock")
