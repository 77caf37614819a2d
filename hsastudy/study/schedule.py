"""Counterbalanced condition orders and per-trial layout seeds (pure: no file I/O).

Squares are lists of rows; a row is the order in which one participant meets the conditions,
as indices into the protocol's condition list.
"""

from __future__ import annotations

import hashlib
import json
import re
from typing import TYPE_CHECKING

from hsastudy.errors import HsaStudyError
from hsastudy.study import streams
from hsastudy.study.protocol import Protocol
from hsastudy.vocab import ParticipantKind

if TYPE_CHECKING:
    import numpy as np  # (imported where used: a participant id check needs no numpy)

# P07: a person; S07: a synthetic participant. ASCII digits only, matched in full (no newline).
PARTICIPANT_ID = re.compile(r"[PS][0-9]{2,3}", re.ASCII)


def williams_square(n: int) -> list[list[int]]:
    """A balanced Latin square (Williams 1949).

    Even n: n rows, every condition once in every position and every ordered pair of
    conditions adjacent exactly once. Odd n: no n-row square balances carry-over, so the square
    is followed by its mirror image (each row reversed), 2n rows, in which every ordered pair is
    adjacent exactly twice.
    """
    if n < 1:
        raise HsaStudyError(f"a Latin square needs at least 1 condition, got {n}")
    first, lo, hi = [0], 1, n - 1
    while len(first) < n:  # 0, 1, n-1, 2, n-2, ...
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [[(c + i) % n for c in first] for i in range(n)]
    if n % 2:
        rows += [row[::-1] for row in rows]
    return rows


def cyclic_square(n: int) -> list[list[int]]:
    """The plain cyclic Latin square: row i is i, i+1, ... (mod n). Not carry-over balanced."""
    if n < 1:
        raise HsaStudyError(f"a Latin square needs at least 1 condition, got {n}")
    return [[(i + j) % n for j in range(n)] for i in range(n)]


def randomize_square(rows: list[list[int]], rng: np.random.Generator):
    """Permute the rows and relabel the conditions; both properties of a Latin square survive.

    Returns (square, row_permutation, label_permutation).
    """
    n = len(rows[0])
    row_perm = rng.permutation(len(rows)).tolist()
    label_perm = rng.permutation(n).tolist()
    square = [[label_perm[c] for c in rows[r]] for r in row_perm]
    return square, row_perm, label_perm


def participant_kind(participant: str) -> ParticipantKind:
    """Who flies under an id: P.. a person (real), S.. a synthetic pilot."""
    check_participant_id(participant)
    return ParticipantKind.REAL if participant[0] == "P" else ParticipantKind.SYNTHETIC


def draw_study_seed() -> int:
    """A random study seed, for a schedule made without --seed (recorded in every schedule)."""
    import secrets

    return secrets.randbelow(1 << 31)


def participant_number(participant: str) -> int:
    check_participant_id(participant)
    return int(participant[1:])


def check_participant_id(participant: str) -> None:
    """Refuse anything but a pseudonymous id (P07, S03): never a name or an e-mail address."""
    if PARTICIPANT_ID.fullmatch(participant):
        return
    looks = (
        "an e-mail address"
        if "@" in participant
        else ("a name" if re.search(r"[A-Za-z]{3,}", participant) else "not an id")
    )
    raise HsaStudyError(
        f"participant id must be pseudonymous like P07 (or S07 for a synthetic participant); "
        f"the value given looks like {looks} and was not stored"
    )


def layout_seed(study_seed: int, participant: str, trial_index: int) -> int:
    """The layout seed of one trial, from the study seed, the participant and the trial index.

    A stream of its own (`streams.LAYOUT_PERSON`, `LAYOUT_SYNTHETIC`); the same inputs give
    the same seed on every machine. trial_index 0 is the practice flight.
    """
    stream = streams.LAYOUT_PERSON if participant.startswith("P") else streams.LAYOUT_SYNTHETIC
    return stream.seed(study_seed, participant=participant_number(participant), trial=trial_index)


def build_square(protocol: Protocol, kind: str, randomize: bool, study_seed: int):
    """The study's square, and a record of how it was made."""
    n = len(protocol.conditions)
    rows = williams_square(n) if kind == "williams" else cyclic_square(n)
    record = {"kind": kind, "randomized": randomize}
    if randomize:
        rows, row_perm, label_perm = randomize_square(rows, streams.SQUARE.generator(study_seed))
        record |= {"row_permutation": row_perm, "label_permutation": label_perm}
    record["rows"] = [[protocol.conditions[c].name for c in row] for row in rows]
    return rows, record


def participant_schedule(
    protocol: Protocol,
    participant: str,
    position: int,
    study_seed: int,
    square_kind: str | None = None,
    randomize: bool = False,
    study_id: str | None = None,
) -> dict:
    """The schedule of the participant at `position` (0-based) in the study.

    study_id: the study folder's id (`study.folder`), recorded when given; the participant's
    kind (real or synthetic) is recorded always.

    Rows of the square go to participants in turn; trials are blocked by condition. The result is
    JSON-able and carries its own hash (sha256 of the canonical form without the hash).
    """
    kind = square_kind or protocol.design.square
    rows, square = build_square(protocol, kind, randomize, study_seed)
    row_index = position % len(rows)
    order = [protocol.conditions[c].name for c in rows[row_index]]
    per_block = protocol.design.trials_per_condition
    trials = []
    for block, condition in enumerate(order, start=1):
        for k in range(1, per_block + 1):
            index = (block - 1) * per_block + k
            trials.append(
                {
                    "index": index,
                    "block": block,
                    "condition": condition,
                    "trial_in_block": k,
                    "layout_seed": layout_seed(study_seed, participant, index),
                }
            )
    schedule = {
        "participant": participant,
        "kind": participant_kind(participant),
        "study_seed": study_seed,
        "protocol_name": protocol.protocol.name,
        "protocol_hash": protocol.hash,
        "square": square,
        "square_row": row_index,
        "block_order": order,
        "practice": {
            "index": 0,
            "condition": "practice",
            "trees": 0,
            "assistance": False,
            "duration_s": protocol.trial.practice_s,
        },
        "trials": trials,
    }
    if study_id is not None:
        schedule["study_id"] = study_id
    schedule["schedule_hash"] = schedule_hash(schedule)
    return schedule


_FIELDS: dict[str, type] = {"participant": str, "protocol_hash": str, "schedule_hash": str,
                            "block_order": list, "trials": list}  # fmt: skip
_ROW_FIELDS: dict[str, type] = {"index": int, "block": int, "condition": str, "trial_in_block": int,
               "layout_seed": int}  # fmt: skip


def schedule_problem(schedule) -> str | None:
    """What makes a schedule read from disk unusable (None: nothing): every field a command
    uses, with its type, so that a damaged or hand-edited file is one clear error."""
    if not isinstance(schedule, dict):
        return "not a JSON object"
    for key, kind in _FIELDS.items():
        if not isinstance(schedule.get(key), kind):
            return f'its "{key}" is missing or not a {kind.__name__}'
    if not all(isinstance(c, str) for c in schedule["block_order"]):
        return 'its "block_order" holds something that is not a condition name'
    for i, row in enumerate(schedule["trials"], start=1):
        if not isinstance(row, dict):
            return f"its trial row {i} is not an object"
        for key, kind in _ROW_FIELDS.items():
            value = row.get(key)
            if not isinstance(value, kind) or isinstance(value, bool):
                return f'its trial row {i} has no {kind.__name__} "{key}"'
        if not 0 <= row["layout_seed"] < 1 << 64:
            return f'its trial row {i} has a "layout_seed" outside 0 .. 2^64 - 1'
        if row["index"] != i:
            return f'its trial row {i} has "index" {row["index"]}'
    if schedule_hash(schedule) != schedule["schedule_hash"]:
        return "its content does not match its schedule_hash"
    return None


def schedule_hash(schedule: dict) -> str:
    body = {k: v for k, v in schedule.items() if k != "schedule_hash"}
    return hashlib.sha256(
        json.dumps(body, sort_keys=True, separators=(",", ":")).encode()
    ).hexdigest()


def participant_ids(count: int, prefix: str = "P") -> list[str]:
    if prefix not in ("P", "S"):
        raise HsaStudyError(
            f"participant prefix must be P (people) or S (synthetic), got {prefix!r}"
        )
    if not 1 <= count <= 999:
        raise HsaStudyError(f"--participants must be between 1 and 999, got {count}")
    width = 2 if count <= 99 else 3
    return [f"{prefix}{i:0{width}d}" for i in range(1, count + 1)]
