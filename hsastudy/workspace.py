"""The study's folders on disk: participants, schedules, demographics.

participants/
  schedule.csv                 study-wide plan (one row per trial)
  P07/participant.json         pseudonymous id + optional demographics
  P07/schedule.json            the participant's schedule (see schedule.py)
  P07/trials/*.mcap            one file per trial attempt
Writes are atomic (temporary file + rename), so a crash never leaves half a JSON file.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .errors import HsaStudyError
from .schedule import check_participant_id

SEXES = ("F", "M", "X")  # X: another answer or prefers not to say
HANDEDNESS = ("left", "right", "ambidextrous")
AGE_RANGE = (18, 100)


def atomic_write_text(path: Path, text: str) -> None:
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


def write_json(path: Path, data) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise HsaStudyError(f"{path}: no such file") from None
    except (OSError, ValueError) as exc:
        raise HsaStudyError(f"{path}: unreadable JSON ({exc.__class__.__name__})") from None


@dataclass(frozen=True)
class Workspace:
    """A study folder holding `participants/`."""

    root: Path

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

    # ---- schedules ----------------------------------------------------------------------
    def read_schedule(self, participant: str) -> dict:
        path = self.schedule_path(participant)
        if not path.exists():
            raise HsaStudyError(f"{participant} has no schedule; run `hsastudy schedule` first")
        return read_json(path)

    def save_schedules(self, schedules: list[dict], force: bool) -> dict[str, str]:
        """Write each participant's schedule; returns participant -> 'written'|'unchanged'|'kept'.

        An existing different schedule is refused unless force; a participant who has flown trials
        is never changed (reported as 'kept'), force or not. Nothing is written if any is refused.
        """
        actions: dict[str, str] = {}
        refused = []
        for s in schedules:
            pid = s["participant"]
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
            if actions[s["participant"]] == "written":
                write_json(self.schedule_path(s["participant"]), s)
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
        path = self.participant_dir(participant) / "participant.json"
        if path.exists():
            old = read_json(path)
            if old == record:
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


def participant_record(participant: str, age, sex, handedness) -> dict:
    check_participant_id(participant)
    if age is not None and not AGE_RANGE[0] <= age <= AGE_RANGE[1]:
        raise HsaStudyError(f"--age {age}: must be between {AGE_RANGE[0]} and {AGE_RANGE[1]}")
    if sex is not None and sex not in SEXES:
        raise HsaStudyError(f"--sex {sex!r}: must be one of {', '.join(SEXES)}")
    if handedness is not None and handedness not in HANDEDNESS:
        raise HsaStudyError(f"--handedness {handedness!r}: must be one of {', '.join(HANDEDNESS)}")
    return {"participant": participant, "age": age, "sex": sex, "handedness": handedness}


SCHEDULE_COLUMNS = (
    "participant",
    "square_row",
    "index",
    "block",
    "condition",
    "trial_in_block",
    "layout_seed",
)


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
