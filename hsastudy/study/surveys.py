"""Questionnaires: NASA-TLX, the post-condition survey, the final rankings (SPEC §5).

Validation and the stored form live here; the CLI asks the questions. Stored per participant:
participants/P07/surveys/tlx_HSA.json, post_HSA.json, rank.json, each with the answers, the
block the schedule puts that condition in, the protocol hash, a timestamp, and the history of
replaced answers (nothing is ever silently overwritten). Only a scheduled participant has
answers: an id without a schedule is refused, naming the known ids.

Blinding: the participants are told nothing about the conditions, so every question is asked
after every condition, Q6 included ("If you felt haptic feedback ..."); "did not feel any" is a
missing answer (None). The participant meets blocks, not condition codes: see `block_of`.
"""

from __future__ import annotations

import datetime as _dt
import fcntl
import math
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from hsastudy.csvfile import read_csv_file
from hsastudy.errors import HsaStudyError
from hsastudy.study.schedule import check_participant_id
from hsastudy.study.workspace import Workspace, id_list, read_json, write_json

TLX_SCALES = ("mental", "physical", "temporal", "performance", "effort", "frustration")
TLX_TEXT = {  # NASA Task Load Index (Hart & Staveland 1988), the standard item texts
    "mental": ("Mental Demand", "How mentally demanding was the task?", "Very Low", "Very High"),
    "physical": (
        "Physical Demand",
        "How physically demanding was the task?",
        "Very Low",
        "Very High",
    ),
    "temporal": (
        "Temporal Demand",
        "How hurried or rushed was the pace of the task?",
        "Very Low",
        "Very High",
    ),
    "performance": (
        "Performance",
        "How successful were you in accomplishing what you were asked to do?",
        "Perfect",
        "Failure",
    ),
    "effort": (
        "Effort",
        "How hard did you have to work to accomplish your level of performance?",
        "Very Low",
        "Very High",
    ),
    "frustration": (
        "Frustration",
        "How insecure, discouraged, irritated, stressed, and annoyed were you?",
        "Very Low",
        "Very High",
    ),
}
POST_QUESTIONS = {  # the paper's wording, each answered 0-100
    "q1": "How easy was it to complete the task?",
    "q2": "How easy was it to control the robot?",
    "q3": "How confident were you in your ability to move the robot?",
    "q4": "How well did the robot's motion match your intended motion?",
    "q5": "How would you rate your overall experience with this condition?",
    "q6": "If you felt haptic feedback, how much did the feedback help you navigate the robot?",
}
POST_SHORT = {  # ours: each question in a few words, for figure panels and report headings
    "q1": "ease of the task",
    "q2": "ease of control",
    "q3": "confidence",
    "q4": "motion as intended",
    "q5": "overall experience",
    "q6": "haptic feedback helped",
}
RATING_SCALE = (0, 100)  # every TLX and post-condition rating (`parse_score`)
RANK_CRITERIA = ("favourite", "awareness", "immersion", "quickest", "safest")
RANK_TEXT = {
    "favourite": "Which method was your favourite?",
    "awareness": "Which method gave you the best awareness of the robot's environment?",
    "immersion": "Which method made you feel most immersed in the robot's environment?",
    "quickest": "Which method would you choose to accomplish a task quickly?",
    "safest": "Which method would you choose to accomplish a task safely?",
}
KINDS = ("tlx", "post", "rank")


_SCORE = re.compile(r"\d{1,3}(\.0*)?", re.ASCII)  # 0-100 written plainly: 50, 50.0, 050


def parse_score(text) -> int:
    """A 0-100 rating: a whole number in range, written in ASCII digits (an optional ".0").
    Raises ValueError with a reason. What float() also takes is refused: "1_0", full-width
    digits, "1e-400" (which it reads as 0), "inf", "nan"."""
    s = str(text).strip()
    if not s:
        raise ValueError("empty: a value 0-100 is needed")
    if not _SCORE.fullmatch(s):
        try:
            v = float(s)
        except ValueError:
            raise ValueError(f"{s[:20]!r} is not a number") from None
        if not math.isfinite(v):  # inf, nan, and 1e400 (which float() makes inf)
            raise ValueError(f"{s[:20]} is not a finite number: a value 0-100 is needed")
        if not 0 <= v <= 100:
            raise ValueError(f"{s[:20]} is outside 0-100")
        raise ValueError(f"{s[:20]} is not a whole number 0-100 written in digits")
    v = int(float(s))
    if not 0 <= v <= 100:
        raise ValueError(f"{s} is outside 0-100")
    return v


def validate_tlx(values: dict) -> dict:
    return {k: parse_score(values[k]) for k in TLX_SCALES}


def validate_post(values: dict) -> dict:
    """Q1-Q5 scores 0-100; Q6 a score, or None (empty) for "did not feel any", after any
    condition (asking it only where there was feedback would tell the conditions apart)."""
    out: dict[str, int | None] = {k: parse_score(values[k]) for k in ("q1", "q2", "q3", "q4", "q5")}
    q6 = values.get("q6")
    out["q6"] = None if q6 is None or str(q6).strip() == "" else parse_score(q6)
    return out


def block_of(schedule: dict, condition: str) -> int:
    """The 1-based block in which the schedule puts a condition."""
    if condition not in schedule["block_order"]:
        raise HsaStudyError(f"{schedule['participant']}'s schedule has no condition {condition!r}")
    return schedule["block_order"].index(condition) + 1


def condition_of_block(schedule: dict, block: int) -> str:
    """The condition of a 1-based block of the schedule."""
    order = schedule["block_order"]
    if not 1 <= block <= len(order):
        raise HsaStudyError(f"block {block}: {schedule['participant']} has blocks 1-{len(order)}")
    return order[block - 1]


def validate_ranking(order: list[str], conditions: tuple[str, ...]) -> list[str]:
    """An order best -> worst that must be a permutation of the conditions."""
    order = [c.strip() for c in order]
    if sorted(order) != sorted(conditions):
        raise ValueError(
            f"{','.join(order)} is not an order of {', '.join(conditions)} "
            "(each condition exactly once)"
        )
    return order


def rank_scores(order: list[str]) -> dict[str, int]:
    """Best-ranked = k points ... worst = 1 (the paper: 4 for the best of four)."""
    k = len(order)
    return {c: k - i for i, c in enumerate(order)}


def ranking_complete(record: dict | None) -> bool:
    """Whether a stored ranking answers every criterion (RANK_CRITERIA)."""
    answers = (record or {}).get("answers")
    return isinstance(answers, dict) and all(answers.get(c) for c in RANK_CRITERIA)


@dataclass(frozen=True)
class SurveyStore:
    ws: Workspace

    def path(self, participant: str, kind: str, condition: str | None) -> Path:
        name = f"{kind}_{condition}.json" if kind != "rank" else "rank.json"
        return self.ws.participant_dir(participant) / "surveys" / name

    def load(self, participant: str, kind: str, condition: str | None = None) -> dict | None:
        p = self.path(participant, kind, condition)
        return read_json(p) if p.exists() else None

    def check_new(self, participant: str, kind: str, condition: str | None) -> None:
        """Refuse before asking anything when an answer is stored already (replace it instead)."""
        self.ws.read_schedule(participant)
        if self.load(participant, kind, condition) is not None:
            raise HsaStudyError(
                f"{participant} already has a {kind} answer"
                f"{' for ' + condition if condition else ''}; nothing was asked",
                remedy="replace",
            )

    @contextmanager
    def _lock(self, participant: str) -> Iterator[None]:
        """One writer of a participant's answers at a time: others wait (an flock on
        surveys/.lock, released by the kernel even if the process is killed)."""
        folder = self.ws.participant_dir(participant) / "surveys"
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    def save(
        self,
        participant: str,
        kind: str,
        condition: str | None,
        answers,
        protocol_hash: str,
        replace: bool = False,
        extra: dict | None = None,
    ) -> str:
        """Store answers; returns 'written', 'unchanged' or 'replaced'. Refuses an id without a
        schedule, and a change unless replace (the old answer goes to the history)."""
        schedule = self.ws.read_schedule(participant)
        block = block_of(schedule, condition) if condition is not None else None
        with self._lock(participant):  # read and write as one: no replaced answer is lost
            return self._save(participant, kind, condition, block, answers, protocol_hash,
                              replace, extra)  # fmt: skip

    def _save(self, participant, kind, condition, block, answers, protocol_hash, replace, extra):
        old = self.load(participant, kind, condition)
        record = {
            "participant": participant,
            "kind": kind,
            "condition": condition,
            "block": block,
            "answers": answers,
            "protocol_hash": protocol_hash,
            **(extra or {}),
            "entered_at": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "history": [],
        }
        action = "written"
        if old is not None:
            if old["answers"] == answers:
                return "unchanged"
            if not replace:
                raise HsaStudyError(
                    f"{participant} already has a different {kind} answer"
                    f"{' for ' + condition if condition else ''}",
                    remedy="replace",
                )
            hist = old.pop("history", [])
            record["history"] = [*hist, old]
            action = "replaced"
        write_json(self.path(participant, kind, condition), record)
        return action

    def missing(self, participant: str, conditions: tuple[str, ...]) -> list[str]:
        gaps = [
            f"{k} {c}"
            for c in conditions
            for k in ("tlx", "post")
            if self.load(participant, k, c) is None
        ]
        if self.load(participant, "rank") is None:
            gaps.append("rank")
        return gaps


# ---- import -------------------------------------------------------------------------------
# as many as a protocol may have conditions (protocol_rules.MAX_CONDITIONS)
ORDINALS = ("first", "second", "third", "fourth", "fifth", "sixth", "seventh", "eighth", "ninth",
            "tenth")  # fmt: skip


def templates(conditions: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    """The import templates' columns for a protocol's conditions (rankings: one per place)."""
    return {
        "tlx": ("participant", "condition", *TLX_SCALES),
        "post": ("participant", "condition", *POST_QUESTIONS),
        "rank": ("participant", "criterion", *ORDINALS[: len(conditions)]),
    }


def read_import(path: Path, protocol) -> tuple[str, list[dict]]:
    """Validate a whole import file (all or nothing). Returns (kind, rows ready to save).

    The kind is told by the header (one of `templates`); every row has exactly the header's
    cells. 'NA' is a condition, never missing; an empty Q6 is "did not feel any".
    """
    conds = protocol.condition_names
    tpl = templates(conds)
    csv_file = read_csv_file(path)
    header = csv_file.header
    kinds = [k for k, cols in tpl.items() if header == cols]
    if not kinds:
        raise HsaStudyError(
            f"{path}:1: the header matches no template "
            f"({'; '.join(','.join(c) for c in tpl.values())})"
        )
    kind = kinds[0]
    rows, seen = [], set()
    places = tpl["rank"][2:]
    for i, cells in csv_file.rows:

        def bad(col, why, row_number=i):
            raise HsaStudyError(
                f"{path}: row {row_number}, column {col}: {why}; nothing was imported"
            )

        if len(cells) != len(header):
            col = header[-1] if len(cells) > len(header) else header[len(cells)]
            bad(col, f"{len(cells)} cells where the header has {len(header)}")
        row = {k: v.strip() for k, v in zip(header, cells, strict=True)}
        pid = row["participant"]
        try:
            check_participant_id(pid)
        except HsaStudyError:
            bad("participant", "not a pseudonymous id like P07")
        if kind == "rank":
            crit = row["criterion"]
            if crit not in RANK_CRITERIA:
                bad("criterion", f"{crit!r} is not one of {', '.join(RANK_CRITERIA)}")
            order = [row[c] for c in places]
            try:
                validate_ranking(order, conds)
            except ValueError as exc:
                bad(f"{places[0]}..{places[-1]}", str(exc))
            key = (pid, crit)
            rows.append({"participant": pid, "criterion": crit, "order": order, "row": i})
        else:
            cond = row["condition"]
            if cond not in conds:
                bad("condition", f"{cond!r} is not one of {', '.join(conds)}")
            values = {}
            for col in tpl[kind][2:]:
                try:
                    values[col] = None if col == "q6" and not row[col] else parse_score(row[col])
                except ValueError as exc:
                    bad(col, str(exc))
            key = (pid, cond)
            rows.append({"participant": pid, "condition": cond, "values": values, "row": i})
        if key in seen:
            bad(tpl[kind][1], f"a second row for {key[0]} {key[1]}")
        seen.add(key)
    return kind, rows


def import_rows(
    store: SurveyStore, kind: str, rows: list[dict], protocol_hash: str, replace: bool
) -> dict[str, int]:
    """Save validated rows, all or nothing: an id without a schedule, or a conflicting answer
    without replace, refuses the whole import before anything is written."""
    for r in rows:
        if not store.ws.schedule_path(r["participant"]).exists():
            scheduled = id_list(store.ws.scheduled())
            raise HsaStudyError(
                f"row {r['row']}: {r['participant']} has no schedule (scheduled: {scheduled}); "
                "nothing was imported"
            )
    if kind == "rank":
        grouped: dict[str, dict] = {}
        for r in rows:
            grouped.setdefault(r["participant"], {})[r["criterion"]] = r["order"]
        items = [(pid, None, orders) for pid, orders in grouped.items()]
    else:
        items = [(r["participant"], r["condition"], r["values"]) for r in rows]
    if not replace:  # check everything before writing anything
        for pid, cond, answers in items:
            old = store.load(pid, kind, cond)
            if old is not None and kind == "rank":
                answers = {**old["answers"], **answers}
            if old is not None and old["answers"] != answers:
                raise HsaStudyError(
                    f"{pid} already has a different {kind} answer"
                    f"{' for ' + cond if cond else ''}; nothing was imported",
                    remedy="replace",
                )
    counts = {"written": 0, "unchanged": 0, "replaced": 0}
    for pid, cond, answers in items:
        if kind == "rank":
            old = store.load(pid, "rank")
            answers = {**(old["answers"] if old else {}), **answers}
        counts[store.save(pid, kind, cond, answers, protocol_hash, replace=replace)] += 1
    return counts


def write_templates(directory: Path, conditions: tuple[str, ...]) -> list[Path]:
    """The three import templates (header rows) for a protocol's conditions, in directory."""
    out = []
    for kind, cols in templates(conditions).items():
        p = directory / f"survey_{kind}_template.csv"
        p.write_text(",".join(cols) + "\n", encoding="utf-8")
        out.append(p)
    return out
