"""The study's folders on disk: participants, schedules, demographics.

participants/
  schedule.csv                 study-wide plan (one row per trial)
  P07/participant.json         pseudonymous id + optional demographics
  P07/schedule.json            the participant's schedule (see schedule.py)
  P07/trials/*.mcap            one file per trial attempt
  P07/manifest.json            the journal of every trial file admitted (`study.manifest`)
Writes are atomic (temporary file + rename), so a crash never leaves half a JSON file. Ids have one
width per study (P01..P99, or P001..P999), so P01 and P001 can never both exist.
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
import io
import json
import math
import os
import re
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from hsastudy.errors import HsaStudyError
from hsastudy.infile import check_input_file
from hsastudy.study.schedule import check_participant_id, participant_kind, schedule_problem

SEXES = ("F", "M", "X")  # X: another answer or prefers not to say
HANDEDNESS = ("left", "right", "ambidextrous")
AGE_RANGE = (18, 100)


def atomic_write_text(path: Path, text: str) -> None:
    """Write a whole file or nothing, durably: a temporary file beside it, fsync, rename over
    the old one, fsync of the folder (so the rename itself survives a power loss)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def fsync_dir(folder: Path) -> None:
    """Make a new, renamed or removed file's directory entry in folder durable."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def plain(o):
    """o as JSON-able data: numpy scalars as Python numbers, and every NaN or infinity as None
    (JSON has neither, and a reader must never meet one)."""
    if isinstance(o, dict):
        return {str(k): plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [plain(v) for v in o]
    if hasattr(o, "item") and not isinstance(o, (str, bytes)):  # numpy scalar
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def json_text(data, indent: int | None = 2) -> str:
    """Strict JSON of `plain(data)`: never NaN or Infinity."""
    return json.dumps(plain(data), indent=indent, allow_nan=False)


def write_json(path: Path, data) -> None:
    atomic_write_text(path, json_text(data) + "\n")


MAX_JSON_BYTES = 32 * 2**20  # ours: a study's JSON files (schedules, answers) are kilobytes


def read_json(path: Path):
    """A study file's JSON; a FIFO or a device (which would block or be read without end), a
    folder, or a file over MAX_JSON_BYTES is one error naming it."""
    check_input_file(path, "a JSON file", MAX_JSON_BYTES)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise HsaStudyError(f"{path}: no such file") from None
    except (OSError, ValueError) as exc:
        raise HsaStudyError(f"{path}: unreadable JSON ({exc.__class__.__name__})") from None


MARKER = "study.json"  # marks a study folder (`study.folder`)
STUDY_ID = re.compile(r"[0-9a-f]{16}", re.ASCII)


def read_study_id(root: Path) -> str | None:
    """The study id in root/study.json: None when there is no such file or it holds no id (a
    folder made before ids); a malformed id is refused."""
    path = root / MARKER
    if not path.is_file():
        return None
    data = read_json(path)
    study_id = data.get("study_id") if isinstance(data, dict) else None
    if study_id is None:
        return None
    if not isinstance(study_id, str) or not STUDY_ID.fullmatch(study_id):
        raise HsaStudyError(f"{path}: its study_id is not 16 hex digits (edited or damaged)")
    return study_id


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def id_list(ids: list[str]) -> str:
    """A short list of ids for a message: all of them, or the first and last few."""
    if not ids:
        return "none"
    if len(ids) <= 8:
        return ", ".join(ids)
    return f"{', '.join(ids[:3])}, …, {', '.join(ids[-2:])} ({len(ids)} in all)"


@dataclass(frozen=True)
class Workspace:
    """A study folder holding `participants/`."""

    root: Path

    @cached_property
    def study_id(self) -> str | None:
        """The id of the study folder holding these participants (its study.json), or None
        (no study folder, or one made before study ids): then no log is checked against it."""
        return read_study_id(self.root.parent)

    def check_same_study(self, participant: str, schedule: dict) -> None:
        """Refuse a schedule made in another study (a participant folder copied in)."""
        theirs = schedule.get("study_id")
        if self.study_id is not None and theirs != self.study_id:
            raise HsaStudyError(
                f"{participant}'s schedule belongs to {_study(theirs)}, not to this one "
                f"({self.study_id}): a participant folder copied from another study is not "
                "flown or analysed here"
            )

    def study_seed(self) -> int | None:
        """The seed the existing schedules were made with (None: no schedule yet)."""
        for pid in self.scheduled():
            seed = self.read_schedule(pid).get("study_seed")
            if isinstance(seed, int):
                return seed
        return None

    def participant_dir(self, participant: str) -> Path:
        check_participant_id(participant)
        return self.root / participant

    def schedule_path(self, participant: str) -> Path:
        return self.participant_dir(participant) / "schedule.json"

    def trials_dir(self, participant: str) -> Path:
        return self.participant_dir(participant) / "trials"

    def has_flown(self, participant: str) -> bool:
        d = self.trials_dir(participant)
        return d.is_dir() and any(d.glob("*.mcap"))

    def participants(self) -> list[str]:
        if not self.root.is_dir():
            return []
        found = []
        for d in sorted(self.root.iterdir()):
            try:
                check_participant_id(d.name)
            except HsaStudyError:
                continue
            if d.is_dir():
                found.append(d.name)
        return found

    def scheduled(self) -> list[str]:
        """The participants with a schedule."""
        return [p for p in self.participants() if self.schedule_path(p).exists()]

    def check_id_width(self, participant: str) -> None:
        """Refuse an id whose digits are not as many as the study's (P01 beside P001)."""
        check_participant_id(participant)
        widths = {len(p) for p in self.participants() if p[0] == participant[0]}
        if widths and len(participant) not in widths:
            w = min(widths) - 1
            raise HsaStudyError(
                f"{participant}: this study's {participant[0]} ids have {w} digits "
                f"({participant[0]}{'0' * (w - 1)}1 ...); one width per study"
            )

    # ---- schedules ----------------------------------------------------------------------
    def read_schedule(self, participant: str) -> dict:
        """A participant's schedule; an id without one is refused, naming the known ids."""
        path = self.schedule_path(participant)
        if not path.exists():
            raise HsaStudyError(
                f"{participant} has no schedule in {self.root}/ (scheduled: "
                f"{id_list(self.scheduled())}); check the id, or write its schedule first"
            )
        schedule = read_json(path)
        problem = schedule_problem(schedule)
        if problem:
            raise HsaStudyError(f"{path}: damaged or edited: {problem}; nothing was done")
        return schedule

    def save_schedules(self, schedules: list[dict], force: bool) -> dict[str, str]:
        """Write each participant's schedule; returns participant -> 'written'|'unchanged'|'kept'.

        An existing different schedule is refused unless force; a participant who has flown trials
        is never changed (reported as 'kept'), force or not. Nothing is written if any is refused.
        """
        actions: dict[str, str] = {}
        refused = []
        for s in schedules:
            pid = s["participant"]
            self.check_id_width(pid)
            path = self.schedule_path(pid)
            if not path.exists():
                actions[pid] = "written"
                continue
            old = read_json(path)
            if old.get("schedule_hash") == s["schedule_hash"]:
                actions[pid] = "unchanged"
            elif self.has_flown(pid):
                actions[pid] = "kept"
            elif force:
                actions[pid] = "written"
            else:
                refused.append(pid)
        if refused:
            raise HsaStudyError(
                f"{len(refused)} participant(s) ({', '.join(refused[:4])}"
                f"{', ...' if len(refused) > 4 else ''}) already have a different schedule; "
                "pass --force to replace them (participants who have flown are never changed)"
            )
        for s in schedules:
            pid = s["participant"]
            if actions[pid] == "written":
                write_json(self.schedule_path(pid), s)
        all_schedules = [
            self.read_schedule(p) for p in self.participants() if self.schedule_path(p).exists()
        ]
        atomic_write_text(self.root / "schedule.csv", schedule_csv(all_schedules))
        return actions

    # ---- demographics -------------------------------------------------------------------
    def add_participant(
        self, participant: str, age: int | None, sex: str | None, handedness: str | None
    ) -> dict:
        record = participant_record(participant, age, sex, handedness)
        self.check_id_width(participant)
        path = self.participant_dir(participant) / "participant.json"
        if path.exists():
            old = read_json(path)
            if old in (record, {k: v for k, v in record.items() if k != "kind"}):
                return record
            raise HsaStudyError(
                f"{participant} already exists with other details; "
                "edit is not supported, nothing was changed"
            )
        write_json(path, record)
        return record

    def participant_info(self, participant: str) -> dict:
        path = self.participant_dir(participant) / "participant.json"
        return read_json(path) if path.exists() else {"participant": participant}

    def manifest_path(self, participant: str) -> Path:
        """The participant's manifest (`study.manifest`)."""
        return self.participant_dir(participant) / "manifest.json"


@contextmanager
def participant_lock(ws: Workspace, participant: str) -> Iterator[None]:
    """One writer of a participant's trials and manifest at a time: an flock on
    participants/P07/.lock, released by the kernel even if the process is killed."""
    path = ws.participant_dir(participant) / ".lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise HsaStudyError(
                f"{participant} is being run by another process; one run per participant at a time"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        yield
    finally:
        os.close(fd)


def participant_record(participant: str, age, sex, handedness) -> dict:
    check_participant_id(participant)
    # (the values given are never echoed: a mistyped field may hold something personal)
    if age is not None and not AGE_RANGE[0] <= age <= AGE_RANGE[1]:
        raise HsaStudyError(f"age must be between {AGE_RANGE[0]} and {AGE_RANGE[1]}")
    if sex is not None and sex not in SEXES:
        raise HsaStudyError(f"sex must be one of {', '.join(SEXES)}")
    if handedness is not None and handedness not in HANDEDNESS:
        raise HsaStudyError(f"handedness must be one of {', '.join(HANDEDNESS)}")
    record = {"participant": participant, "kind": participant_kind(participant), "age": age}
    return record | {"sex": sex, "handedness": handedness}


SCHEDULE_COLUMNS = (
    "participant",
    "square_row",
    "index",
    "block",
    "condition",
    "trial_in_block",
    "layout_seed",
)


def _study(study_id) -> str:
    return f"study {study_id}" if study_id else "a study without an id"


def schedule_csv(schedules: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SCHEDULE_COLUMNS)
    for s in schedules:
        for t in s["trials"]:
            w.writerow(
                [
                    s["participant"],
                    s["square_row"],
                    t["index"],
                    t["block"],
                    t["condition"],
                    t["trial_in_block"],
                    t["layout_seed"],
                ]
            )
    return buf.getvalue()
