"""Trial attempts: file names and status, one answer for runner, analysis, status and verify.

A trial attempt is one file, participants/P07/trials/t05_HSA_a1.mcap (trial index, condition,
attempt number). Its status follows from facts about the file, checked in this order:

| the file                                                          | status     |
|-------------------------------------------------------------------|------------|
| not a readable hsastudy log                                       | unreadable |
| a CRC fails, or its sha256 differs from the participant's manifest | corrupt    |
| its header (participant, trial, condition, attempt, layout seed)   | mismatched |
|   disagrees with its name, its folder or the participant's schedule |            |
| truncated (no summary: killed, power loss, disk full)             | incomplete |
| complete, and the trial_end outcome is success, crash or timeout  | complete   |
| complete, but the trial ended aborted, or has no trial_end        | aborted    |

Only a complete attempt counts: a trial is *done* when it has one. Every other attempt is kept,
reported and excluded, and the trial runs again as a new attempt.
"""

from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hsastudy.errors import HsaStudyError
from hsastudy.study import protocol as protocol_mod
from hsastudy.vocab import AttemptStatus, Outcome

FINAL_OUTCOMES = frozenset(o for o in Outcome if o.final)
# the /hsa/trial header fields a log is judged by (study_id: None in logs made outside a study
# folder, or before study ids)
HEADER_KEYS = ("participant", "condition", "block", "trial", "attempt", "layout_seed", "study_id")
TRIAL_FILE = re.compile(r"t([0-9]{2,3})_([A-Za-z_][A-Za-z0-9_]*)_a([0-9]+)\.mcap", re.ASCII)


def log_facts_of(log: Any) -> dict:
    """What a log read back (`logs.mcaplog.TrialLog`) says, as `assess` judges it: readable, its
    header (HEADER_KEYS), complete, outcome, problem, corrupt, and the hash of the protocol it
    embeds (recomputed, not trusted)."""
    t = log.trial
    try:
        protocol_hash = _protocol_hash(json.dumps(t["protocol"], sort_keys=True))
    except (KeyError, TypeError, ValueError):
        protocol_hash = None
    return {
        "readable": True,
        "header": {k: t.get(k) for k in HEADER_KEYS},
        "complete": log.complete,
        "outcome": log.outcome,
        "problem": log.problem,
        "corrupt": log.corrupt,
        "protocol_hash": protocol_hash,
    }


@functools.lru_cache(maxsize=16)
def _protocol_hash(text: str) -> str | None:
    """The hash of a protocol embedded in a log (its JSON, keys sorted), validated and hashed
    once per distinct text: a study's logs share one, and validating it was 3 ms a log."""
    try:
        return protocol_mod.from_dict(json.loads(text)).hash
    except (HsaStudyError, KeyError, TypeError, ValueError):
        return None


@dataclass(frozen=True)
class Attempt:
    """One trial attempt on disk, judged: its `AttemptStatus`, outcome, why it does not count
    (problem; empty for a complete attempt), whether the participant's manifest records it, and
    its sha256."""

    path: Path
    trial: int
    condition: str
    attempt: int
    status: AttemptStatus
    outcome: str | None
    problem: str | None = None
    recorded: bool = True
    sha256: str = ""


def trial_file_name(trial: int, condition: str, attempt: int) -> str:
    """The file name of an attempt, e.g. t05_HSA_a1.mcap."""
    return f"t{trial:02d}_{condition}_a{attempt}.mcap"


def parse_trial_file_name(name: str) -> tuple[int, str, int] | None:
    """(trial, condition, attempt) of a trial file name, or None for any other file."""
    m = TRIAL_FILE.fullmatch(name)
    return (int(m[1]), m[2], int(m[3])) if m else None


def header_problems(
    header: dict,
    participant: str,
    file_name: str,
    schedule: dict | None,
    study_id: str | None = None,
) -> list[str]:
    """How a log's /hsa/trial header disagrees with where it lies and what was scheduled.

    participant: the folder it is in; schedule: that participant's schedule (None: not checked);
    study_id: the id of the study folder it is in (None: not checked).
    """
    parsed = parse_trial_file_name(file_name)
    if parsed is None:
        return [f"{file_name} is not a trial file name"]
    trial, condition, attempt = parsed
    problems = []
    expected = {"participant": participant, "trial": trial, "condition": condition}
    expected["attempt"] = attempt
    if schedule is not None:
        rows = [t for t in schedule.get("trials", []) if t.get("index") == trial]
        if not rows:
            problems.append(f"{participant}'s schedule has no trial {trial}")
        else:
            if rows[0]["condition"] != condition:
                problems.append(
                    f"{participant}'s schedule has {rows[0]['condition']} for trial {trial}, "
                    f"the file name {condition}"
                )
            expected["layout_seed"] = rows[0]["layout_seed"]
    if study_id is not None:
        expected["study_id"] = study_id
    for key, want in expected.items():
        got = header.get(key)
        if got != want:
            problems.append(f"its header says {key} {got!r}, {_where(key)} says {want!r}")
    return problems


def _where(key: str) -> str:
    where = {"participant": "its folder", "layout_seed": "the schedule", "study_id": "this study"}
    return where.get(key, "its file name")


def attempt_status(
    complete: bool,
    outcome: str | None,
    problem: str | None = None,
    *,
    corrupt: bool = False,
    mismatch: list[str] | None = None,
) -> tuple[AttemptStatus, str]:
    """(status, reason) of a readable attempt; see the module's table."""
    if corrupt:
        return AttemptStatus.CORRUPT, problem or "changed after it was written"
    if mismatch:
        return AttemptStatus.MISMATCHED, "; ".join(mismatch)
    if not complete:
        return AttemptStatus.INCOMPLETE, f"truncated: {problem or 'no footer'}"
    if outcome in FINAL_OUTCOMES:
        return AttemptStatus.COMPLETE, ""
    return AttemptStatus.ABORTED, str(Outcome.ABORTED) if outcome else "no trial_end event"


def assess(
    *,
    header: dict,
    complete: bool,
    outcome: str | None,
    problem: str | None,
    corrupt: bool,
    participant: str,
    file_name: str,
    schedule: dict | None,
    recorded_sha256: str | None,
    sha256: str,
    recorded_as: str | None = None,
    study_id: str | None = None,
) -> tuple[AttemptStatus, str]:
    """(status, reason) of a readable attempt, from everything that can be checked about it.

    recorded_sha256: the file's sha256 in the participant's manifest (None: not recorded there).
    A file whose bytes differ from what the manifest recorded is corrupt. A file the manifest
    does not record is judged by its own bytes alone (CRCs, header against its folder, name and
    schedule): the manifest is a witness, not the only one (`hsastudy.ledger`).
    recorded_as: the other name under which the manifest records these very bytes (a file that
    was moved or swapped: misplaced, not changed). study_id: the study folder's id (a log of
    another study is mismatched).
    """
    mismatch = header_problems(header, participant, file_name, schedule, study_id)
    if recorded_as is not None and recorded_as != file_name:
        mismatch.insert(0, f"misplaced: these are the bytes the manifest records as {recorded_as}")
    elif recorded_sha256 is not None and recorded_sha256 != sha256:
        corrupt, problem = True, "its sha256 differs from the manifest: changed after it closed"
    return attempt_status(complete, outcome, problem, corrupt=corrupt, mismatch=mismatch)


def trial_status(schedule: dict, attempts: list[Attempt]) -> list[dict]:
    """Per scheduled trial: done or pending, its final outcome, and every attempt."""
    rows = []
    for t in schedule["trials"]:
        mine = [a for a in attempts if a.trial == t["index"]]
        done = [a for a in mine if a.status == AttemptStatus.COMPLETE]
        rows.append(
            {
                **t,
                "attempts": mine,
                "done": bool(done),
                "outcome": done[-1].outcome if done else None,
            }
        )
    return rows


PRACTICE = "practice"  # the practice flight's name in its file name and record
PRACTICE_DIR = "practice"  # its folder in the participant's (beside trials/)


def practice_flights(participant_dir: Path) -> list[Path]:
    """The practice flights on disk, in the order flown (participants/P07/practice/)."""
    folder = participant_dir / PRACTICE_DIR
    found = []
    for f in folder.glob("t00_*.mcap"):
        parsed = parse_trial_file_name(f.name)
        if parsed is not None and parsed[1] == PRACTICE:
            found.append((parsed[2], f))
    return [f for _, f in sorted(found)]
