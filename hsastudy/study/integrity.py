"""What `hsastudy verify` finds in a participant's folder (pure: the ledger reads the files).

A problem is something that must not be there: a file changed after it closed (corrupt: a CRC or
its sha256), a log whose header disagrees with its name, folder or schedule (mismatched), a
missing, damaged or partial manifest (a log it does not record), a manifest entry whose file is
gone, a file in a trials folder that is not a trial log, trials for an id without a schedule, a
schedule made with another protocol or in another study (its study id). Interrupted attempts
(incomplete, aborted) are not problems: they are kept and marked by design, and are listed as
notes, as is what a repair did.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from hsastudy.study.attempts import Attempt, parse_trial_file_name
from hsastudy.study.manifest import Manifest
from hsastudy.vocab import AttemptStatus

REPAIR = "`hsastudy verify --repair` re-admits it"


@dataclass(frozen=True)
class Finding:
    participant: str
    file: str  # a file name, or "" for the participant as a whole
    what: str
    problem: bool  # False: a note (an interrupted attempt, what a repair did)


def participant_findings(
    participant: str,
    *,
    schedule: dict | None,
    protocol_ok: bool,
    folder: list[tuple[str, bool]],
    manifest: Manifest,
    attempts: list[Attempt],
    admitted: Sequence[Attempt] = (),
    recorded: Manifest | None = None,
    other_study: str | None = None,
) -> list[Finding]:
    """Every finding for one participant folder, problems and notes.

    folder: (name, is a regular file) of everything in its trials folder; manifest: as it was
    read; attempts: every trial log, judged; admitted: what a repair re-admitted; recorded: the
    manifest after the repair (default: manifest); other_study: why the schedule is not this
    study's (None: it is).
    """
    recorded = recorded or manifest
    repaired = recorded is not manifest
    found: list[Finding] = []

    def add(file: str, what: str, problem: bool = True) -> None:
        found.append(Finding(participant, file, what, problem))

    if schedule is None:
        if folder:
            add("", "trial files for an id without a schedule")
        return found
    if other_study:
        add("schedule.json", other_study)
    if not protocol_ok:
        add("schedule.json", "made with another protocol than this study's")
    if not manifest.exists and attempts:
        if repaired:
            add("manifest.json", "was missing; written by the repair", False)
        else:
            n = len(attempts)
            add("manifest.json", f"missing: {n} log(s) unrecorded; {REPAIR.replace('it', 'them')}")
    for why in manifest.problems:
        add("manifest.json", f"repaired: {why}" if repaired else why, not repaired)
    for name, regular in folder:
        if name.startswith(".") or parse_trial_file_name(name) is None:
            add(name, "not a trial log in a trials folder")
        elif not regular:
            add(name, "named like a trial log, but not a regular file")
    readmitted = {a.path.name for a in admitted}
    for a in attempts:
        name = a.path.name
        if name in readmitted:
            add(name, f"{a.status}: re-admitted into the manifest by the repair", False)
        elif a.status == AttemptStatus.COMPLETE and not a.recorded:
            add(name, f"complete, but not in the manifest; {REPAIR}")
        elif a.status != AttemptStatus.COMPLETE:
            note = a.status in (AttemptStatus.INCOMPLETE, AttemptStatus.ABORTED)
            unrecorded = "" if a.recorded or not note else " (not in the manifest)"
            add(name, f"{a.status}: {a.problem}{unrecorded}", not note)
    on_disk = {a.path.name for a in attempts} | {name for name, _ in folder}
    for name in sorted(recorded.entries):
        if name not in on_disk:
            add(name, "in the manifest, but the file is gone")
    if recorded.damaged:
        add("manifest.json", f"{len(recorded.damaged)} damaged entr(ies) kept under 'damaged'",
            False)  # fmt: skip
    return found
