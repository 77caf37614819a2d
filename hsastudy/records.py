"""The small records a trial is made of: device samples, ticks, events, pauses.

`Tick` is the one table of tick fields: each field's metadata gives its JSON kind, its width
and its description, and the log's JSON Schema, encoder and decoder are all made from it
(`mcaplog`), so a field cannot be added in one place and forgotten in another. Frames: world x
along the arena's long side; device x right, y up, z toward the user (metres). SI units.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, fields

from hsastudy.vocab import EventKind, FilterStatus


def finite_or_none(value):
    """value, or None where it is a float that is not finite (NaN, ±inf): what a log's JSON
    holds for a number that has no value (null)."""
    return None if isinstance(value, float) and not math.isfinite(value) else value


YAW_CCW, YAW_CW, INSPECT = 1, 2, 4  # stylus button bits
KEY_INSPECT = 8  # with INSPECT: the inspection came from the keyboard (the view's space bar)


def inspect_event_data(target: int, buttons: int) -> dict:
    """The data of an `inspect` event: the target, and "source": "keyboard" when the key
    pressed it (no source: the stylus button)."""
    if buttons & KEY_INSPECT:
        return {"target": target, "source": "keyboard"}
    return {"target": target}


@dataclass(frozen=True, slots=True)
class Sample:
    """One device sample: stylus position in the device frame (m) and the button bit mask."""

    x_m: float
    y_m: float
    z_m: float
    buttons: int = 0


@dataclass(frozen=True, slots=True)
class Pause:
    """A source's answer while the device is lost: the loop holds the UAV and waits.

    wall_s: the source's wall clock (s since the trial's first tick), which times the pause.
    """

    reason: str
    wall_s: float


@dataclass(frozen=True, slots=True)
class TickField:
    """One field of the /hsa/tick message.

    kind: "float", "int", "bool", "str" or "int_list"; width: 1 for a scalar, the length of a
    fixed vector otherwise, 0 for a variable-length list; choices: a "str" field's only values
    (its `vocab` enum), () for any.
    """

    name: str
    kind: str
    width: int
    description: str
    nullable: bool = False
    since: str | None = None  # the version that added it: older logs lack it
    choices: tuple[str, ...] = ()


def _f(
    kind: str,
    width: int,
    description: str,
    since: str | None = None,
    choices: Iterable[str] = (),
):
    """A tick field's metadata; `since`: the version that added it (older logs lack it, and
    read it as its kind's zero); choices: a "str" field's only values."""
    meta = {"kind": kind, "width": width, "description": description, "since": since}
    meta["choices"] = tuple(choices)
    return field(metadata=meta)


@dataclass(slots=True)
class Tick:
    """One control tick. Vectors are world frame unless named device; SI units."""

    t_s: float = _f("float", 1, "trial time (s) since the trial start, 0 before it")
    stylus_m: tuple[float, float, float] = _f(
        "float", 3, "stylus position (m), device frame: x right, y up, z to the user"
    )
    buttons: int = _f("int", 1, "button bits: 1 yaw ccw, 2 yaw cw, 4 inspect (8: by keyboard)")
    x2d_mps: tuple[float, float] = _f("float", 2, "desired velocity from the stylus (m/s)")
    pos_m: tuple[float, float] = _f("float", 2, "UAV position x1 after the tick (m)")
    vel_mps: tuple[float, float] = _f("float", 2, "UAV velocity x2 after the tick (m/s)")
    yaw_rad: float = _f("float", 1, "UAV yaw after the tick (rad)")
    u_ref: tuple[float, float] = _f("float", 2, "the human's reference command (m/s²)")
    u_cbf: tuple[float, float] = _f("float", 2, "the safety filter's command (m/s²)")
    u_applied: tuple[float, float] = _f("float", 2, "the command sent to the UAV (m/s²)")
    force_n: tuple[float, float, float] = _f("float", 3, "force on the stylus (N), device frame")
    h_min: float = _f("float", 1, "smallest barrier value (m² trunks, m walls; 1e999: none)")
    active: int = _f("int", 1, "constraints active at u_cbf (0, 1 or 2)")
    contact: bool = _f("bool", 1, "the UAV's disc touches a trunk (0.1 logs: a trunk or a wall)")
    solver_status: FilterStatus = _f(
        "str", 1, "solved, infeasible (braking) or solver_failed", choices=FilterStatus
    )
    inspected: tuple[int, ...] = _f("int_list", 0, "indices of the targets inspected so far")
    wall_contact: bool = _f("bool", 1, "the UAV's disc touches an arena wall", since="0.2")


TICK_FIELDS: tuple[TickField, ...] = tuple(
    TickField(
        f.name,
        f.metadata["kind"],
        f.metadata["width"],
        f.metadata["description"],
        since=f.metadata["since"],
        choices=f.metadata["choices"],
    )
    for f in fields(Tick)
)
# Optional fields a source may add to every tick of its trials (see InputSource.tick_extra).
TICK_EXTRAS: tuple[TickField, ...] = (
    TickField("wall_s", "float", 1, "live only: wall-clock time of the tick (s)"),
    TickField("sample_age_s", "float", 1, "live only: age of the sample used (s)", True),
)


@dataclass(frozen=True, slots=True)
class Event:
    """Something that happened at trial time t_s (s); data is JSON-able."""

    t_s: float
    kind: EventKind
    data: dict = field(default_factory=dict)
