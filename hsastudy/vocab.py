"""The study's vocabulary: every word a log, a table or a record spells, once (stdlib only).

Each is a `StrEnum`: a member *is* its string (`Outcome.CRASH == "crash"`, and json/orjson write
it as "crash"), so logs, tables and old files read the same as before there were enums; code
compares and branches on members, never on literals. The compiled kernel cannot hold strings:
its integer codes are positions in `OUTCOME_BY_CODE` and `STATUS_BY_CODE`, so reordering a class
changes the kernel's codes (numba's cache keys on the kernel's own file: touch it too).
orjson writes a member as a value but refuses it as a dict key: key a dict to be logged by
`.value`.
"""

from __future__ import annotations

from enum import StrEnum


class Outcome(StrEnum):
    """How a trial attempt ended (the trial_end event's "outcome")."""

    SUCCESS = "success"  # every target inspected, then the goal reached
    CRASH = "crash"  # a trunk hit faster than the crash speed
    TIMEOUT = "timeout"  # the trial's time ran out
    ABORTED = "aborted"  # ended early: input ended, device lost too long, operator stop

    @property
    def final(self) -> bool:
        """An outcome that completes the trial (an aborted attempt is flown again)."""
        return self is not Outcome.ABORTED


class FilterStatus(StrEnum):
    """The safety filter's answer on one tick (the tick's "solver_status")."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"  # no u satisfies every constraint: braking fallback
    SOLVER_FAILED = "solver_failed"  # OSQP did not solve (or was inaccurate): exact answer used


# The compiled kernel's integer codes: a code is the position in these tuples.
OUTCOME_BY_CODE: tuple[Outcome | None, ...] = (None, *Outcome)  # 0: the trial is running
STATUS_BY_CODE: tuple[FilterStatus, ...] = tuple(FilterStatus)  # (the kernel never fails)


class EventKind(StrEnum):
    """The kinds of the log's /hsa/event messages."""

    TRIAL_START = "trial_start"
    INSPECT = "inspect"
    CONTACT_BEGIN = "contact_begin"
    CONTACT_END = "contact_end"
    WALL_CONTACT_BEGIN = "wall_contact_begin"
    WALL_CONTACT_END = "wall_contact_end"
    CRASH = "crash"
    FILTER_INFEASIBLE = "filter_infeasible"
    DEVICE_LOST = "device_lost"
    DEVICE_REGAINED = "device_regained"
    TRIAL_END = "trial_end"


class Topic(StrEnum):
    """The topics of a trial log and of the live Foxglove stream (`logs.topics`)."""

    TRIAL = "/hsa/trial"
    TICK = "/hsa/tick"
    EVENT = "/hsa/event"
    SCENE = "/scene"
    TF = "/tf"
    UAV_POSE = "/uav/pose"
    PLOT_U_REF = "/plot/u_ref"
    PLOT_U_CBF = "/plot/u_cbf"
    PLOT_FORCE = "/plot/force"


class AttemptStatus(StrEnum):
    """What a trial attempt's file is (`study.attempts.attempt_status`)."""

    COMPLETE = "complete"  # ended with a final outcome
    ABORTED = "aborted"  # ended early (Outcome.ABORTED): the trial is flown again
    INCOMPLETE = "incomplete"  # the file stops before its trial_end (a killed process)
    CORRUPT = "corrupt"
    MISMATCHED = "mismatched"
    UNREADABLE = "unreadable"


class ParticipantKind(StrEnum):
    """Who flew: a person (P.. ids) or a synthetic pilot (S.. ids)."""

    REAL = "real"
    SYNTHETIC = "synthetic"
