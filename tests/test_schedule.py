"""Counterbalancing properties (for every n) and the 12-participant study of the paper."""

import itertools
import json
from collections import Counter

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.errors import HsaStudyError
from hsastudy.study.schedule import (
    check_participant_id,
    cyclic_square,
    layout_seed,
    participant_ids,
    participant_schedule,
    randomize_square,
    williams_square,
)
from hsastudy.study.workspace import Workspace


def _is_latin(rows, n):
    return all(sorted(r) == list(range(n)) for r in rows) and all(
        sorted(col) == sorted(list(range(n)) * (len(rows) // n)) for col in zip(*rows, strict=True)
    )


def _adjacent_pairs(rows):
    return Counter((a, b) for r in rows for a, b in itertools.pairwise(r))


@given(n=st.integers(2, 12))
def test_williams_is_latin_and_carryover_balanced(n):
    rows = williams_square(n)
    assert len(rows) == (n if n % 2 == 0 else 2 * n)
    assert _is_latin(rows, n)
    pairs = _adjacent_pairs(rows)
    expected = 1 if n % 2 == 0 else 2
    assert set(pairs) == {(a, b) for a in range(n) for b in range(n) if a != b}
    assert set(pairs.values()) == {expected}


@given(n=st.integers(2, 12), seed=st.integers(0, 2**32))
def test_randomized_square_keeps_both_properties(n, seed):
    rows, _, _ = randomize_square(williams_square(n), np.random.default_rng(seed))
    assert _is_latin(rows, n)
    assert set(_adjacent_pairs(rows).values()) == {1 if n % 2 == 0 else 2}


@given(n=st.integers(2, 12))
def test_cyclic_is_latin(n):
    assert _is_latin(cyclic_square(n), n)


def test_twelve_participant_study(protocol):
    ids = participant_ids(12)
    schedules = [participant_schedule(protocol, pid, i, 7) for i, pid in enumerate(ids)]
    conds = protocol.condition_names
    # Every condition once per block position in every group of 4 participants.
    for g in range(3):
        group = schedules[4 * g : 4 * g + 4]
        for position in range(4):
            assert sorted(s["block_order"][position] for s in group) == sorted(conds)
    pairs = _adjacent_pairs([s["block_order"] for s in schedules])
    assert len(pairs) == 12 and set(pairs.values()) == {3}
    for s in schedules:
        trials = s["trials"]
        assert len(trials) == 16 and [t["index"] for t in trials] == list(range(1, 17))
        assert Counter(t["condition"] for t in trials) == dict.fromkeys(conds, 4)
        for block in range(1, 5):  # blocked: one condition per block, in the block order
            in_block = [t for t in trials if t["block"] == block]
            assert len(in_block) == 4 and {t["condition"] for t in in_block} == {
                s["block_order"][block - 1]
            }
    seeds = [t["layout_seed"] for s in schedules for t in s["trials"]]
    assert len(set(seeds)) == len(seeds) == 192


def test_seeds_are_reproducible_and_distinct():
    assert layout_seed(7, "P07", 5) == layout_seed(7, "P07", 5)
    assert (
        len(
            {
                layout_seed(7, "P07", 5),
                layout_seed(8, "P07", 5),
                layout_seed(7, "P08", 5),
                layout_seed(7, "P07", 6),
                layout_seed(7, "S07", 5),
            }
        )
        == 5
    )
    assert 0 <= layout_seed(2**40, "P999", 16) < 2**53


def test_schedule_files_are_reproducible(protocol, tmp_path):
    def write(root):
        ids = participant_ids(12)
        Workspace(root).save_schedules(
            [participant_schedule(protocol, pid, i, 7) for i, pid in enumerate(ids)], force=False
        )
        return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    a, b = write(tmp_path / "a"), write(tmp_path / "b")
    assert a == b and len(a) == 13  # 12 schedules, schedule.csv (a manifest comes with a log)


def test_rerun_noop_refuse_force_and_flown(protocol, tmp_path):
    ws = Workspace(tmp_path)
    s7 = [participant_schedule(protocol, pid, i, 7) for i, pid in enumerate(participant_ids(2))]
    s8 = [participant_schedule(protocol, pid, i, 8) for i, pid in enumerate(participant_ids(2))]
    assert set(ws.save_schedules(s7, force=False).values()) == {"written"}
    assert set(ws.save_schedules(s7, force=False).values()) == {"unchanged"}
    with pytest.raises(HsaStudyError, match="--force"):
        ws.save_schedules(s8, force=False)
    (tmp_path / "P01" / "trials").mkdir()
    (tmp_path / "P01" / "trials" / "t01.mcap").write_bytes(b"")
    assert ws.save_schedules(s8, force=True) == {"P01": "kept", "P02": "written"}
    p01 = json.loads((tmp_path / "P01" / "schedule.json").read_text())
    assert p01["study_seed"] == 7


@pytest.mark.parametrize("bad", ["John", "john.doe@lab.org", "P7", "Q07", "P07x", "", "Maria S"])
def test_identifying_ids_refused(bad):
    with pytest.raises(HsaStudyError) as info:
        check_participant_id(bad)
    assert not bad or bad not in str(info.value)  # the error never echoes personal data


def test_schedule_records_the_square(protocol):
    s = participant_schedule(protocol, "P03", 2, 7, randomize=True)
    assert s["square"]["randomized"] and len(s["square"]["label_permutation"]) == 4
    assert s["block_order"] == s["square"]["rows"][2]
    assert s["protocol_hash"] == protocol.hash
