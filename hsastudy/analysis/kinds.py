"""Which participants an analysis holds: real and synthetic participants are never pooled unasked.

A participant's kind is recorded in its schedule (and participant.json) and follows its id: P..
a person (real), S.. a synthetic pilot (`schedule.participant_kind`). `analyze` analyses the
real participants; the synthetic ones on request (`--synthetic`), or when a study has no real
participant at all (said so); both together only on request (`--all`), with the kind as a
column of every table and a warning. Every table gets a `kind` column; `stats.json` says which
kind it holds under "participants".
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import pandas as pd

from hsastudy.errors import HsaStudyError
from hsastudy.study.schedule import participant_kind
from hsastudy.vocab import ParticipantKind

ALL = "all"  # both kinds, pooled on request


@dataclass(frozen=True)
class Selection:
    """The participants an analysis holds. label: real, synthetic or "all"; note: what the
    operator must be told (a default that fell to the synthetic ones, or a pooled analysis)."""

    label: str
    kinds: frozenset[ParticipantKind]
    note: str | None = None

    def keeps(self, participant: str) -> bool:
        return participant_kind(participant) in self.kinds

    def record(self, ids: Iterable[str]) -> dict:
        """The "participants" record of stats.json (with the note, if there is one)."""
        note = {"note": self.note} if self.note else {}
        return {"kind": self.label, "ids": sorted(set(ids)), **note}


def choose(present: Iterable[str], wanted: str | None) -> Selection:
    """The selection for the study's participants `present` (ids) and the kind asked for
    (None: the default, real; "all": both). Asking for a kind the study lacks is refused."""
    have = {participant_kind(p) for p in present}
    if wanted == ALL:
        both = frozenset(ParticipantKind)
        note = None
        if len(have) > 1:
            note = "real and synthetic participants pooled (--all): every table has their kind"
        return Selection(ALL, both, note)
    if wanted is None:
        if ParticipantKind.REAL not in have and ParticipantKind.SYNTHETIC in have:
            return Selection(
                ParticipantKind.SYNTHETIC,
                frozenset([ParticipantKind.SYNTHETIC]),
                "no real participant in this study: analysing its synthetic participants",
            )
        wanted = ParticipantKind.REAL
    kind = ParticipantKind(wanted)
    if have and kind not in have:
        raise HsaStudyError(f"this study has no {kind} participant (it has {_kinds(have)})")
    return Selection(kind, frozenset([kind]))


def _kinds(have: set[ParticipantKind]) -> str:
    return " and ".join(sorted(f"{k} ones" for k in have))


def select(table: pd.DataFrame, selection: Selection) -> pd.DataFrame:
    """The rows of the selected participants, with a `kind` column after `participant` (a row
    of participant "all" gets the selection's label)."""
    if table.empty and "participant" not in table.columns:
        return table
    ids = table["participant"].astype(str)
    kind = ids.map(lambda p: selection.label if p == ALL else participant_kind(p))
    keep = (ids == ALL) | kind.isin(selection.kinds)
    out = table[keep.to_numpy()].copy()
    out.insert(out.columns.get_loc("participant") + 1, "kind", kind[keep].astype(str))
    return out
