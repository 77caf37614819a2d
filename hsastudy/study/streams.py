"""Every random stream of hsastudy, named once: the spawn keys of numpy's `SeedSequence`.

A stream is `SeedSequence(root seed, spawn_key)`. The same root and key give the same numbers,
so two streams that share both are one stream drawn twice: the Latin square's randomisation and
synthetic participant S02's skill once were (both `(study seed, (2,))`). Every draw starts
from a `Stream` of this registry, and `STREAMS` keeps the keys of one root apart by
construction: two templates of the same length differ in a fixed position (`disjoint`, checked
by tests/test_streams.py), but for the one pair named in `KNOWN_SHARED`. PCG64 from a
SeedSequence gives the same numbers on every machine.

Still shared (`KNOWN_SHARED`): the synthetic pilot's motor noise is drawn from
`default_rng(layout seed)`, the very generator its forest was drawn from, so a trial's noise
is a function of its trees. Giving the noise its own key, `(1,)`, is one line here
(`MOTOR_NOISE`), but it changes every synthetic flight: the calibrated pilot population
(docs/calibration.md) and the demo's documented findings would have to be measured again.

The Latin square's stream moved from `(2,)` to `(2, 0, 0)` in 0.2: a square randomised
(`schedule --randomize-square`) by an earlier hsastudy is not the one drawn now. The schedules
written then keep theirs (a participant who has flown is never changed, any other is refused
unless --force); a study that randomised its square should add participants with the version
that began it.

| stream                            | root           | spawn key               |
|-----------------------------------|----------------|-------------------------|
| a person's trial layout           | study seed     | (0, participant, trial) |
| a synthetic participant's layout  | study seed     | (1, participant, trial) |
| the Latin square's randomisation  | study seed     | (2, 0, 0)               |
| a synthetic participant's skill   | study seed     | (participant,)          |
| a synthetic participant's answers | study seed     | (participant, 99)       |
| ... in one step of a session      | study seed     | (participant, 99, step, block) |
| the forest of a trial             | layout seed    | ()                      |
| the synthetic pilot's motor noise | layout seed    | () (shared: see above)  |
| the skill's draws                 | skill seed     | (7,)                    |
| the studies of a power analysis   | power seed     | (participants, study)   |
| the studies of a calibration      | calibration seed | (phase, study)        |
| a calibration's posterior draws   | calibration seed | (2,)                  |
| the falsifier's search            | falsifier seed | ()                      |
| a classic adversary's random walk | adversary seed (0) | ()                  |

participant: the number of the id (P07, S07: 7); trial: its index in the schedule (0 is the
practice flight); step: the session step's kind (its position in `procedure.StepKind`), block:
the step's block (0: none). A seed handed on as an integer (a layout seed, a skill seed, a power
study's seed) is the root of the streams below it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # (numpy is imported where a stream is drawn: checking an id needs none)
    import numpy as np

SEED_BITS = 53  # seeds stay exact in every JSON reader (JavaScript's doubles too)
SEED_MASK = (1 << SEED_BITS) - 1


class Root(StrEnum):
    """The seed a stream is spawned from."""

    STUDY = "study seed"  # `schedule --seed`, recorded in every schedule
    LAYOUT = "layout seed"  # one trial's, in the schedule (LAYOUT_* below)
    SKILL = "skill seed"  # one synthetic participant's (SKILL below)
    POWER = "power seed"  # `power --seed`
    CALIBRATION = "calibration seed"  # `calibrate --seed`
    FALSIFIER = "falsifier seed"  # `falsify --seed`
    ADVERSARY = "adversary seed"  # a classic adversary's random walk: always 0


@dataclass(frozen=True)
class Stream:
    """One named stream: its root and its spawn key's template, a tuple of fixed integers and
    field names (each filled in by `key`)."""

    name: str
    root: Root
    template: tuple[int | str, ...]
    seed_bits: int = SEED_BITS  # the width of `seed` (the widths first issued are kept)

    def key(self, **values: int) -> tuple[int, ...]:
        """The spawn key with the template's fields filled in (every field, nothing else)."""
        fields = {f for f in self.template if isinstance(f, str)}
        if set(values) != fields:
            raise TypeError(f"{self.name}: the key needs {sorted(fields)}, got {sorted(values)}")
        for field, value in values.items():
            if value < 0:
                raise ValueError(f"{self.name}: {field} = {value} is negative")
        return tuple(values[f] if isinstance(f, str) else f for f in self.template)

    def sequence(self, root_seed: int, **values: int) -> np.random.SeedSequence:
        import numpy as np

        return np.random.SeedSequence(root_seed, spawn_key=self.key(**values))

    def generator(self, root_seed: int, **values: int) -> np.random.Generator:
        """A PCG64 generator of the stream."""
        import numpy as np

        return np.random.default_rng(self.sequence(root_seed, **values))

    def seed(self, root_seed: int, **values: int) -> int:
        """The low `seed_bits` bits of the stream's first 64-bit word: the root seed of the
        streams below it (32 bits: the first 32-bit word)."""
        import numpy as np

        words = self.sequence(root_seed, **values).generate_state(1, dtype=np.uint64)
        return int(words[0]) & ((1 << self.seed_bits) - 1)


LAYOUT_PERSON = Stream("a person's trial layout", Root.STUDY, (0, "participant", "trial"))
LAYOUT_SYNTHETIC = Stream("a synthetic trial layout", Root.STUDY, (1, "participant", "trial"))
SQUARE = Stream("the Latin square's randomisation", Root.STUDY, (2, 0, 0))
SKILL = Stream("a synthetic participant's skill", Root.STUDY, ("participant",), seed_bits=32)
ANSWERS = Stream("a synthetic participant's answers", Root.STUDY, ("participant", 99))
STEP_ANSWERS = Stream(
    "a synthetic participant's answers in a session step",
    Root.STUDY,
    ("participant", 99, "step", "block"),
)
FOREST = Stream("the forest of a trial", Root.LAYOUT, ())
MOTOR_NOISE = Stream("the synthetic pilot's motor noise", Root.LAYOUT, ())
SKILL_DRAWS = Stream("the skill's draws", Root.SKILL, (7,))
POWER_STUDIES = Stream(
    "the studies of a power analysis", Root.POWER, ("participants", "study"), seed_bits=31
)
# phase 0: the design, 1: the posterior predictive (batch/calibrate.py)
CALIBRATION_STUDIES = Stream(
    "the studies of a calibration", Root.CALIBRATION, ("phase", "study"), seed_bits=31
)
CALIBRATION_DRAWS = Stream("a calibration's posterior draws", Root.CALIBRATION, (2,))

FALSIFIER_SEARCH = Stream("the falsifier's search", Root.FALSIFIER, ())
ADVERSARY_WALK = Stream("a classic adversary's random walk", Root.ADVERSARY, ())
STREAMS: tuple[Stream, ...] = (
    LAYOUT_PERSON,
    LAYOUT_SYNTHETIC,
    SQUARE,
    SKILL,
    ANSWERS,
    STEP_ANSWERS,
    FOREST,
    MOTOR_NOISE,
    SKILL_DRAWS,
    POWER_STUDIES,
    CALIBRATION_STUDIES,
    FALSIFIER_SEARCH,
    ADVERSARY_WALK,
    CALIBRATION_DRAWS,
)


# Pairs of streams that are one stream today, each named, to be given keys of their own.
# Strict: tests/test_streams.py fails once a pair is disjoint and its line is still here.
KNOWN_SHARED: list[frozenset[Stream]] = [frozenset({FOREST, MOTOR_NOISE})]


def disjoint(a: Stream, b: Stream) -> bool:
    """Whether no filling-in of the two templates gives one key: another root, another length,
    or two different fixed integers in one position."""
    if a.root != b.root or len(a.template) != len(b.template):
        return True
    return any(
        isinstance(x, int) and isinstance(y, int) and x != y
        for x, y in zip(a.template, b.template, strict=True)
    )
