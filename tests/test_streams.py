"""The random streams of a study come from one registry, and no two of them share a spawn key."""

import itertools
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.procedure import StepKind
from hsastudy.study import streams
from hsastudy.study.schedule import (
    layout_seed,
    participant_schedule,
    randomize_square,
    williams_square,
)

PACKAGE = Path(streams.__file__).resolve().parent.parent


def test_every_pair_of_streams_of_one_root_is_disjoint_by_construction():
    shared = [
        frozenset({a, b})
        for a, b in itertools.combinations(streams.STREAMS, 2)
        if not streams.disjoint(a, b)
    ]
    assert shared == streams.KNOWN_SHARED  # each named, and none that is not
    assert len({s.name for s in streams.STREAMS}) == len(streams.STREAMS)


def test_disjoint_sees_the_collision_that_was():
    # The Latin square used to be (study seed, (2,)), participant S02's skill (study seed, (n,)).
    old_square = streams.Stream("old square", streams.Root.STUDY, (2,))
    assert not streams.disjoint(old_square, streams.SKILL)
    assert old_square.key() == streams.SKILL.key(participant=2)
    # ... and the pilot's noise is still the forest's own generator, default_rng(layout seed)
    # (KNOWN_SHARED): the registry says so rather than hiding it.
    assert np.array_equal(streams.FOREST.generator(5).random(3), np.random.default_rng(5).random(3))


def _keys_of_a_study(participants: int, trials: int):
    """Every (root, spawn key) a study of this size draws from, with the stream's name."""
    for n in range(1, participants + 1):
        for t in range(trials + 1):
            yield streams.LAYOUT_PERSON, streams.LAYOUT_PERSON.key(participant=n, trial=t)
            yield streams.LAYOUT_SYNTHETIC, streams.LAYOUT_SYNTHETIC.key(participant=n, trial=t)
        yield streams.SKILL, streams.SKILL.key(participant=n)
        yield streams.ANSWERS, streams.ANSWERS.key(participant=n)
        for step in range(len(StepKind)):
            for block in range(11):  # (0: none; at most 10 conditions, one block each)
                key = streams.STEP_ANSWERS.key(participant=n, step=step, block=block)
                yield streams.STEP_ANSWERS, key
    yield streams.SQUARE, streams.SQUARE.key()
    yield streams.FOREST, streams.FOREST.key()  # (MOTOR_NOISE: the same, KNOWN_SHARED)
    yield streams.SKILL_DRAWS, streams.SKILL_DRAWS.key()


def test_no_two_streams_of_a_study_share_a_spawn_key():
    # 999 participants (the widest id, P999) with 100 trials of 4 conditions each (the
    # protocol's bound) and the practice flight.
    seen: dict[tuple, str] = {}
    for stream, key in _keys_of_a_study(999, 400):
        other = seen.setdefault((stream.root, key), stream.name)
        assert other == stream.name, f"{stream.name} and {other} share {key}"


@given(st.integers(0, 2**63), st.integers(1, 999))
def test_the_square_and_every_skill_draw_different_numbers(study_seed, n):
    square = streams.SQUARE.generator(study_seed).integers(0, 2**63, 4)
    skill = streams.SKILL.generator(study_seed, participant=n).integers(0, 2**63, 4)
    assert not np.array_equal(square, skill)


def test_keys_are_checked():
    with pytest.raises(TypeError):
        streams.SKILL.key()
    with pytest.raises(TypeError):
        streams.SKILL.key(participant=1, trial=2)
    with pytest.raises(ValueError):
        streams.SKILL.key(participant=-1)


def test_seeds_handed_on_are_the_words_first_issued():
    # A layout seed: the first 64-bit word of SeedSequence(study, (kind, n, t)), 53 bits (numpy's
    # own derivation, written out: schedules already given out must not change).
    ss = np.random.SeedSequence(7, spawn_key=(0, 7, 5))
    assert layout_seed(7, "P07", 5) == int(ss.generate_state(1, np.uint64)[0]) & (2**53 - 1)
    ss = np.random.SeedSequence(7, spawn_key=(3,))
    assert streams.SKILL.seed(7, participant=3) == int(ss.generate_state(1)[0])  # 32 bits
    ss = np.random.SeedSequence(3, spawn_key=(8, 1))
    assert streams.POWER_STUDIES.seed(3, participants=8, study=1) == int(
        ss.generate_state(1)[0]
    ) & (2**31 - 1)


def test_a_randomized_square_comes_from_the_square_stream(protocol):
    record = participant_schedule(protocol, "P01", 0, 11, randomize=True)["square"]
    _, rows, labels = randomize_square(williams_square(4), streams.SQUARE.generator(11))
    assert (record["row_permutation"], record["label_permutation"]) == (rows, labels)


def test_no_generator_outside_the_registry():
    """Every SeedSequence, spawn key and generator of the package is made in streams.py."""
    for path in PACKAGE.rglob("*.py"):
        if path.name != "streams.py":
            assert not re.search(r"SeedSequence\(|spawn_key|default_rng\(", path.read_text()), path
