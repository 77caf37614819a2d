"""The metrics-only path: synthetic trials, participants and whole studies flown without a log.

A trial here is flown by `kernel_pilot.fly_synthetic` (one compiled loop: the same engine and pilot
steps as a logged `hsastudy run`, so the same trial, bit for bit) and returns the metrics row
`analysis.metrics.log_metrics` gives for its log (the same accumulator, `kernel_metrics`: the
same numbers). A study is the real design: Williams-square
block orders, every participant's skill drawn from the protocol's pilot population, one fresh
layout per trial, all from one study seed (`study_seeds`), so any single study can be flown again
and logged with `hsastudy demo --seed`. Pure library code: no file or terminal I/O.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from hsastudy.engine import arrays, kernel_pilot
from hsastudy.engine.geometry import contact_radius_m
from hsastudy.engine.sim import Engine
from hsastudy.inputs.pilot import Skill, SyntheticPilot, participant_skill
from hsastudy.study import streams
from hsastudy.study.layout import Layout, generate_layout
from hsastudy.study.protocol import Condition, Protocol
from hsastudy.study.schedule import participant_ids, participant_schedule
from hsastudy.vocab import OUTCOME_BY_CODE, AttemptStatus, Outcome


def fly_trial(
    protocol: Protocol, layout: Layout, condition: Condition, skill: Skill, seed: int
) -> dict:
    """One synthetic trial without a log: its metrics row, its outcome and its tick count."""
    engine = Engine(protocol, layout, condition)
    pilot = SyntheticPilot(protocol, layout, skill, seed)
    out = kernel_pilot.fly_synthetic(
        engine.state, engine.params, engine.trees, engine.walls, engine.targets, engine.insp,
        pilot.state, pilot.params, pilot.ring, pilot.leg_target, pilot.leg_start,
        pilot.leg_points, pilot.rng, float(layout.start[0]), float(layout.start[1]),
        contact_radius_m(layout),
    )  # fmt: skip
    metrics, outcome_code, _ = out
    return {**arrays.METRICS.read(metrics), "outcome": OUTCOME_BY_CODE[int(outcome_code)]}


def fly_participant(protocol: Protocol, participant: str, position: int, study_seed: int):
    """Every scheduled trial of one synthetic participant: a list of trials.csv-like rows."""
    schedule = participant_schedule(protocol, participant, position, study_seed)
    skill = participant_skill(protocol, study_seed, participant)
    rows = []
    for t in schedule["trials"]:
        layout = generate_layout(t["layout_seed"], protocol)
        row = fly_trial(
            protocol,
            layout,
            protocol.condition(t["condition"]),
            skill.for_trial(t["index"]),
            t["layout_seed"],
        )
        rows.append(
            {
                "participant": participant,
                "condition": t["condition"],
                "block": t["block"],
                "trial": t["index"],
                "attempt": 1,
                "status": AttemptStatus.COMPLETE,
                "used": True,
                **row,
            }
        )
    return rows


def fly_study(protocol: Protocol, participants: int, study_seed: int) -> pd.DataFrame:
    """A whole synthetic study without logs: the trials table `analysis` would build from its
    logs (one complete attempt per trial), in participant and trial order."""
    rows = []
    for position, pid in enumerate(participant_ids(participants, "S")):
        rows += fly_participant(protocol, pid, position, study_seed)
    return pd.DataFrame(rows)


def study_values(
    protocol: Protocol, participants: int, study_seed: int, measures: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """A synthetic study as the arrays its statistics need: values (participants, conditions,
    measures), each participant's mean over their successful trials in each condition (NaN
    where none succeeded), and crashes (conditions,), the crashed trials per condition.
    Conditions in the protocol's order; the same trials as `fly_study`."""
    conditions = list(protocol.condition_names)
    sums = np.zeros((participants, len(conditions), len(measures)))
    counts = np.zeros((participants, len(conditions), 1))
    crashes = np.zeros(len(conditions), dtype=np.int64)
    for position, pid in enumerate(participant_ids(participants, "S")):
        for row in fly_participant(protocol, pid, position, study_seed):
            c = conditions.index(row["condition"])
            if row["outcome"] == Outcome.SUCCESS:
                sums[position, c] += [row[m] for m in measures]
                counts[position, c] += 1
            crashes[c] += row["outcome"] == Outcome.CRASH
    with np.errstate(invalid="ignore"):
        return sums / counts, crashes


def study_seeds(base_seed: int, n_participants: int, studies: int) -> list[int]:
    """The seeds of `studies` studies of a size: each study its own, from (base, size, index),
    so every study of a power analysis can be flown again on its own (and logged)."""
    return [
        streams.POWER_STUDIES.seed(base_seed, participants=n_participants, study=k)
        for k in range(studies)
    ]
