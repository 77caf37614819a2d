"""`hsastudy verify`: every trial file against its manifest, its name and its schedule.

A problem is something that must not be there: a file changed after it closed (corrupt: a CRC or
its sha256), a log whose header disagrees with its name, folder or schedule (mismatched), one
that is not in the manifest, a manifest entry whose file is gone, a file in a trials folder that
is not a trial log, trials for an id without a schedule, a schedule made with another protocol.
Interrupted attempts (incomplete, aborted) are not problems: they are kept and marked by design,
and are listed as notes.
"""

from __future__ import annotations

from dataclasses import dataclass

from hsastudy.runner import scan_attempts
from hsastudy.study.attempts import parse_trial_file_name
from hsastudy.study.protocol import Protocol
from hsastudy.study.workspace import Workspace
from hsastudy.vocab import AttemptStatus


@dataclass(frozen=True)
class Finding:
    participant: str
    file: str  # a file name, or "" for the participant as a whole
    what: str
    problem: bool  # False: a note (an interrupted attempt, a participant with no manifest)


def verify_study(ws: Workspace, protocol: Protocol) -> list[Finding]:
    """Every finding for every participant folder, problems and notes, in folder order."""
    found: list[Finding] = []
    for pid in ws.participants():
        has_schedule = ws.schedule_path(pid).exists()
        trials = ws.trials_dir(pid)
        files = sorted(trials.iterdir()) if trials.is_dir() else []
        if not has_schedule:
            if files:
                found.append(Finding(pid, "", "trial files for an id without a schedule", True))
            continue
        schedule = ws.read_schedule(pid)
        if not protocol.matches(schedule["protocol_hash"]):
            found.append(
                Finding(pid, "schedule.json", "made with another protocol than this study's", True)
            )
        manifest = ws.read_manifest(pid)
        if manifest is None and files:
            found.append(
                Finding(pid, "", "no manifest (logs written before hsastudy 0.2): unchecked", False)
            )
        for f in files:
            if f.name.startswith(".") or parse_trial_file_name(f.name) is None:
                found.append(Finding(pid, f.name, "not a trial log in a trials folder", True))
        for a in scan_attempts(ws, pid):
            if a.status == AttemptStatus.COMPLETE:
                continue
            note = a.status in (AttemptStatus.INCOMPLETE, AttemptStatus.ABORTED)
            found.append(Finding(pid, a.path.name, f"{a.status}: {a.problem}", not note))
        for name in sorted(manifest or {}):
            if not (trials / name).exists():
                found.append(Finding(pid, name, "in the manifest, but the file is gone", True))
    return found
