"""The study's books: every trial file of a participant, what its bytes say, and its status.

`AttemptIndex` judges a participant's trial files (`attempts.assess`) from the manifest
(`study.manifest`) and the logs themselves. A file whose size and mtime are those its manifest
entry recorded is not read again: the entry holds its sha256 and what its bytes said (`facts`).
Any other file is read and hashed once per process, in worker processes when there are many
(`read_all` reads the files of many participants in one pool). `verify` reads and hashes
everything (`verify_study`).

The manifest is never the only witness: a log that is not in it, and that nothing contradicts
(its CRCs, its header against its folder, name and schedule), still counts, and is re-admitted
(`AttemptIndex.settle`) by the next run or by `verify --repair`.
"""

from __future__ import annotations

import hashlib
import os
import stat
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from hsastudy.errors import HsaStudyError
from hsastudy.study import integrity
from hsastudy.study.attempts import Attempt, assess, log_facts_of, parse_trial_file_name
from hsastudy.study.manifest import (
    CLOSED,
    FOUND,
    READMITTED,
    Entry,
    Manifest,
    now_iso,
    read_manifest,
    write_manifest,
)
from hsastudy.study.workspace import Workspace, participant_lock
from hsastudy.vocab import AttemptStatus

PARALLEL_FROM = 8  # files to read before a pool of processes pays for itself


# statuses a file keeps in the manifest: a whole attempt, or one a killed process left behind
KEPT = (AttemptStatus.COMPLETE, AttemptStatus.ABORTED, AttemptStatus.INCOMPLETE)


@dataclass(frozen=True)
class FileState:
    """A trial file as read: its size (bytes), mtime (ns), sha256 and what its bytes say."""

    size: int
    mtime_ns: int
    sha256: str
    facts: dict


def log_facts(path: Path) -> dict:
    """What a log's bytes say: readable, its header (HEADER_KEYS), complete, outcome, problem,
    corrupt, and the hash of the protocol it embeds (recomputed, not trusted)."""
    try:
        from hsastudy.logs.mcaplog import read_trial  # (numpy, mcap: only when a log is read)

        log = read_trial(path, with_ticks=False)
    except HsaStudyError as exc:
        return {"readable": False, "reason": str(exc)}
    return log_facts_of(log)


def read_file(path: Path) -> FileState:
    """Read, hash and decode one trial file (its stat taken before and after: a file that changed
    while it was read is read again)."""
    for _ in range(3):
        before = os.stat(path)
        with open(path, "rb") as f:
            digest = hashlib.file_digest(f, "sha256").hexdigest()
        facts = log_facts(path)
        after = os.stat(path)
        if (before.st_size, before.st_mtime_ns) == (after.st_size, after.st_mtime_ns):
            break
    return FileState(after.st_size, after.st_mtime_ns, digest, facts)


def read_files(paths: list[Path]) -> list[FileState]:
    """read_file of each, in worker processes when there are many."""
    workers = min(len(paths) // PARALLEL_FROM + 1, os.cpu_count() or 1)
    if workers <= 1:
        return [read_file(p) for p in paths]
    from hsastudy.workers import worker_pool

    with worker_pool(workers) as pool:
        return list(pool.map(read_file, paths, chunksize=4))


def trial_files(folder: Path) -> list[Path]:
    """The trial logs of a trials folder: regular files named like t05_HSA_a1.mcap (a folder,
    a link or a device with such a name is not a log: `integrity` reports it)."""
    if not folder.is_dir():
        return []
    found = []
    for p in folder.iterdir():
        if parse_trial_file_name(p.name) is None:
            continue
        try:
            if stat.S_ISREG(p.lstat().st_mode):
                found.append(p)
        except FileNotFoundError:
            continue
    return sorted(found)


class AttemptIndex:
    """A participant's trial attempts, judged from the manifest and the logs.

    schedule: the participant's schedule (None: not checked against one). Build it once and call
    `attempts()` as often as needed: only files that are new or whose size or mtime changed
    are read again.
    """

    def __init__(self, ws: Workspace, participant: str, schedule: dict | None):
        self.ws, self.participant, self.schedule = ws, participant, schedule
        self.manifest_path = ws.manifest_path(participant)
        self.manifest: Manifest = read_manifest(self.manifest_path, participant)
        self._read: dict[str, FileState] = {}  # file name -> as read by this process

    def _stats(self) -> dict[Path, os.stat_result]:
        out = {}
        for path in trial_files(self.ws.trials_dir(self.participant)):
            try:
                out[path] = path.stat()
            except FileNotFoundError:  # gone since it was listed
                continue
        return out

    def _known(self, path: Path, st: os.stat_result) -> FileState | None:
        """The file's state without reading it: as this process read it, or as its manifest
        entry recorded it, if its size and mtime are still the same."""
        seen = self._read.get(path.name)
        if seen is not None and (seen.size, seen.mtime_ns) == (st.st_size, st.st_mtime_ns):
            return seen
        entry = self.manifest.get(path.name)
        if entry is not None and entry.facts is not None:
            if entry.matches_stat(st.st_size, st.st_mtime_ns):
                return FileState(st.st_size, st.st_mtime_ns, entry.sha256, entry.facts)
        return None

    def to_read(self, fresh: bool = False) -> list[Path]:
        """The files that must be read now (every file if fresh)."""
        self.manifest = read_manifest(self.manifest_path, self.participant)
        if fresh:
            self._read.clear()
        return [p for p, st in self._stats().items() if self._known(p, st) is None]

    def absorb(self, paths: Iterable[Path], states: Iterable[FileState]) -> None:
        for path, state in zip(paths, states, strict=True):
            self._read[path.name] = state

    def states(self, fresh: bool = False) -> dict[Path, FileState]:
        """Every trial file's state, reading only what must be read (everything if fresh)."""
        todo = self.to_read(fresh)
        self.absorb(todo, read_files(todo))
        out = {}
        for path, st in self._stats().items():
            known = self._known(path, st)
            if known is None:  # it changed a moment ago
                known = read_file(path)
                self._read[path.name] = known
            out[path] = known
        return out

    def judge(self, path: Path, state: FileState) -> Attempt:
        trial, condition, attempt = parse_trial_file_name(path.name) or (0, "", 0)
        entry = self.manifest.get(path.name)
        f = state.facts
        if not f.get("readable"):
            return Attempt(path, trial, condition, attempt, AttemptStatus.UNREADABLE, None,
                           str(f.get("reason")), entry is not None, state.sha256)  # fmt: skip
        elsewhere = [
            e.name for e in self.manifest.entries.values() if e.sha256 == state.sha256
        ]  # fmt: skip
        status, reason = assess(
            header=f["header"],
            complete=f["complete"],
            outcome=f["outcome"],
            problem=f["problem"],
            corrupt=f["corrupt"],
            participant=self.participant,
            file_name=path.name,
            schedule=self.schedule,
            recorded_sha256=entry.sha256 if entry is not None else None,
            sha256=state.sha256,
            recorded_as=None if not elsewhere or path.name in elsewhere else elsewhere[0],
            study_id=self.ws.study_id,
        )
        return Attempt(path, trial, condition, attempt, status, f["outcome"], reason,
                       entry is not None, state.sha256)  # fmt: skip

    def judged(self, fresh: bool = False) -> list[tuple[Attempt, FileState]]:
        """(attempt, state) of every file, in (trial, attempt) order."""
        pairs = [(self.judge(p, s), s) for p, s in self.states(fresh).items()]
        return sorted(pairs, key=lambda pair: (pair[0].trial, pair[0].attempt))

    def attempts(self, fresh: bool = False) -> list[Attempt]:
        """Every attempt on disk, judged, in (trial, attempt) order."""
        return [a for a, _ in self.judged(fresh)]

    def settle(self, fresh: bool = False) -> list[Attempt]:
        """Write what the manifest lacks (call under the participant's lock): re-admit every
        unrecorded log that nothing contradicts (complete or aborted), record interrupted
        attempts as found, upgrade legacy entries whose sha256 still matches. Returns the
        attempts re-admitted or found. OSError (the manifest cannot be written) propagates."""
        new, admitted = [], []
        for a, s in self.judged(fresh):
            entry = self.manifest.get(a.path.name)
            if entry is None and a.status in (
                AttemptStatus.COMPLETE,
                AttemptStatus.ABORTED,
                AttemptStatus.INCOMPLETE,
            ):
                new.append(
                    _entry(a, s, FOUND if a.status == AttemptStatus.INCOMPLETE else READMITTED)
                )
                admitted.append(a)
            elif entry is not None and entry.facts is None and entry.sha256 == a.sha256:
                new.append(Entry(entry.name, entry.sha256, entry.bytes, entry.status,
                                 entry.recorded_at, entry.how, s.mtime_ns, s.facts))  # fmt: skip
        if new or self.manifest.problems:  # a damaged manifest is rewritten, its damage kept
            self.manifest = write_manifest(self.manifest_path, self.participant, new)
        return admitted

    def record(self, path: Path, how: str = CLOSED) -> Attempt:
        """Read a trial file that has just closed and add its entry to the manifest, durably
        (call under the participant's lock). OSError propagates: the entry was not written."""
        self._read.pop(path.name, None)
        state = self.states()[path]
        attempt = self.judge(path, state)
        entry = _entry(attempt, state, how)
        self.manifest = write_manifest(self.manifest_path, self.participant, [entry])
        return attempt


def _entry(attempt: Attempt, state: FileState, how: str) -> Entry:
    return Entry(attempt.path.name, state.sha256, state.size, attempt.status, now_iso(), how,
                 state.mtime_ns, state.facts)  # fmt: skip


def read_all(indexes: Iterable[AttemptIndex], fresh: bool = False) -> None:
    """Read what each index must read, in one pool for all of them (a study-wide command)."""
    indexes = list(indexes)
    todo = [(ix, p) for ix in indexes for p in ix.to_read(fresh)]
    states = read_files([p for _, p in todo])
    for (ix, path), state in zip(todo, states, strict=True):
        ix.absorb([path], [state])


def study_indexes(ws: Workspace, participants: Iterable[str]) -> dict[str, AttemptIndex]:
    """An index per participant with a schedule, their new or changed files read at once."""
    indexes = {
        pid: AttemptIndex(ws, pid, ws.read_schedule(pid))
        for pid in participants
        if ws.schedule_path(pid).exists()
    }
    read_all(indexes.values())
    return indexes


def verify_study(ws: Workspace, protocol, repair: bool = False) -> list[integrity.Finding]:
    """Every finding for every participant folder (`integrity`), every file read and hashed.

    repair: first re-admit (under each participant's lock) every log the manifest lacks that
    nothing contradicts, and upgrade legacy entries; nothing is ever removed.
    """
    indexes = {}
    found: list[integrity.Finding] = []
    for pid in ws.participants():
        try:
            schedule = ws.read_schedule(pid) if ws.schedule_path(pid).exists() else None
        except HsaStudyError as exc:  # a damaged schedule: its logs cannot be judged
            found.append(integrity.Finding(pid, "schedule.json", str(exc), True))
            continue
        indexes[pid] = AttemptIndex(ws, pid, schedule)
    read_all(indexes.values(), fresh=True)
    for pid, ix in indexes.items():
        admitted: list[Attempt] = []
        before = ix.manifest
        other_study = None
        if ix.schedule is not None:
            try:
                ws.check_same_study(pid, ix.schedule)
            except HsaStudyError as exc:
                other_study = str(exc)
        if repair and ix.schedule is not None:
            with participant_lock(ws, pid):
                admitted = ix.settle()
        found += integrity.participant_findings(
            pid,
            schedule=ix.schedule,
            protocol_ok=ix.schedule is None or protocol.matches(ix.schedule["protocol_hash"]),
            other_study=other_study,
            manifest=before,
            folder=_listing(ws.trials_dir(pid)),
            attempts=ix.attempts(),
            admitted=admitted,
            recorded=ix.manifest if repair and ix.schedule is not None else None,
        )
    return found


def _listing(folder: Path) -> list[tuple[str, bool]]:
    """(name, is a regular file) of everything in a folder (none if it is missing)."""
    if not folder.is_dir():
        return []
    out = []
    for p in sorted(folder.iterdir()):
        try:
            out.append((p.name, stat.S_ISREG(p.lstat().st_mode)))
        except FileNotFoundError:
            continue
    return out
