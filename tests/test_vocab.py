"""One vocabulary: the enums write the strings the logs always had, and nothing else spells them."""

import ast
import json
from pathlib import Path

import orjson
import pytest

from hsastudy.engine import kernel, kernel_filter
from hsastudy.logs.topics import HSA_SCHEMAS, TOPICS
from hsastudy.vocab import (
    OUTCOME_BY_CODE,
    STATUS_BY_CODE,
    AttemptStatus,
    EventKind,
    FilterStatus,
    Outcome,
    ParticipantKind,
    Topic,
)

PACKAGE = Path(__file__).resolve().parent.parent / "hsastudy"
VOCABULARIES = (Outcome, FilterStatus, EventKind, Topic, AttemptStatus, ParticipantKind)

# The strings of hsastudy 0.2's logs and tables, written out here by hand (not from the enums):
# a renamed member would change every log written after it.
LOGGED = {
    Outcome: ["success", "crash", "timeout", "aborted"],
    FilterStatus: ["solved", "infeasible", "solver_failed"],
    EventKind: [
        "trial_start", "inspect", "contact_begin", "contact_end", "wall_contact_begin",
        "wall_contact_end", "crash", "filter_infeasible", "device_lost", "device_regained",
        "trial_end",
    ],
    Topic: ["/hsa/trial", "/hsa/tick", "/hsa/event", "/scene", "/tf", "/uav/pose",
            "/plot/u_ref", "/plot/u_cbf", "/plot/force"],
    AttemptStatus: ["complete", "aborted", "incomplete", "corrupt", "mismatched", "unreadable"],
}  # fmt: skip


@pytest.mark.parametrize("vocab", LOGGED, ids=lambda v: v.__name__)
def test_the_members_are_the_logged_strings(vocab):
    assert [m.value for m in vocab] == LOGGED[vocab]


@pytest.mark.parametrize("member", [m for v in VOCABULARIES for m in v], ids=str)
def test_a_member_serialises_as_its_string_in_every_writer(member):
    # orjson writes the log's messages, json the schemas and the study's records
    doc = {"kind": member, "list": [member]}
    plain = {"kind": member.value, "list": [member.value]}
    assert (
        orjson.dumps(doc)
        == orjson.dumps(plain)
        == json.dumps(plain, separators=(",", ":")).encode()
    )
    assert json.dumps({member: 1}) == json.dumps({member.value: 1})
    with pytest.raises(TypeError):  # orjson takes no enum as a key (vocab's docstring says so)
        orjson.dumps({member: 1})
    assert f"{member}" == str(member) == member.value
    assert member == member.value and hash(member) == hash(member.value)


def test_kernel_codes_are_the_positions_of_the_enums():
    by_name = {
        "NO_OUTCOME": None, "SUCCESS": Outcome.SUCCESS, "CRASH": Outcome.CRASH,
        "TIMEOUT": Outcome.TIMEOUT, "ABORTED": Outcome.ABORTED,
    }  # fmt: skip
    assert sorted(getattr(kernel, n) for n in by_name) == list(range(len(OUTCOME_BY_CODE)))
    for name, outcome in by_name.items():
        assert OUTCOME_BY_CODE[getattr(kernel, name)] is outcome
    assert STATUS_BY_CODE[kernel_filter.SOLVED] is FilterStatus.SOLVED
    assert STATUS_BY_CODE[kernel_filter.INFEASIBLE] is FilterStatus.INFEASIBLE
    assert type(kernel.SUCCESS) is int  # numba freezes plain ints as constants


def test_schemas_list_the_vocabularies():
    event = HSA_SCHEMAS["hsa.Event"]["properties"]
    assert event["kind"]["enum"] == LOGGED[EventKind]
    assert event["outcome"]["enum"] == LOGGED[Outcome]
    tick = HSA_SCHEMAS["hsa.Tick"]["properties"]
    assert tick["solver_status"]["enum"] == LOGGED[FilterStatus]
    assert list(TOPICS) == list(Topic)


def _string_constants(path: Path):
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            yield node.lineno, node.value


def test_no_module_spells_an_outcome_or_an_event_kind():
    words = {m.value for v in (Outcome, EventKind, FilterStatus, Topic) for m in v}
    found = [
        f"{path.relative_to(PACKAGE.parent)}:{line}: {value!r}"
        for path in sorted(PACKAGE.rglob("*.py"))
        if path.name != "vocab.py"
        for line, value in _string_constants(path)
        if value in words
    ]
    assert found == []
