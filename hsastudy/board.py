"""A running trial's status, for the operator's console and the participant's view: a snapshot
in shared memory.

The trial loop writes a handful of numbers into a shared array as it goes (`StatusSink`, a
`sim.TickSink`: a few stores per tick, no allocation, no system call, never a wait); a console
or a view in another thread or process reads them whenever it likes (`StatusBoard.read`) and
never touches the loop (the view writes back only its own slots: the space bar, its frame
rate). What changes once per trial (who, which trial, the condition) travels separately, before
the trial starts (`TrialInfo`). A reader sees each number as of some tick: the snapshot
is for a display, not a record (the log is the record).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from multiprocessing import shared_memory
from typing import Any

from hsastudy.records import Event, Tick
from hsastudy.vocab import OUTCOME_BY_CODE, EventKind, Outcome


@dataclass(frozen=True)
class Snapshot:
    """The board as read at one moment. Its fields are the slots of the shared array, in order
    (float64 each; `outcome` is stored as its kernel code, `vocab.OUTCOME_BY_CODE`)."""

    trial: int  # generation: 1 + the number of trials begun in this run (0: none yet)
    t_s: float  # trial clock (s)
    inspected: int  # targets inspected so far
    contacts: int  # trunk contacts begun so far
    wall_contacts: int  # arena-wall contacts begun so far
    paused: bool  # while the device is lost (the trial waits)
    pauses: int  # pauses so far
    ended: bool  # once the trial_end event has passed; outcome below
    outcome: str  # "" until the trial ends, then its `vocab.Outcome`
    wall_s: float  # live: the loop's wall clock (s since the first tick)
    sample_age_s: float  # live: age of the newest sample (s; NaN: none)
    accepted: int  # live: samples accepted
    rejected: int  # live: datagrams dropped (malformed, wrong version, out of order, ...)
    lost: int  # live: samples never received (gaps in the sequence)
    link_wall_s: float  # live: the wall clock when the link counters were copied (s)
    overruns: int  # live: ticks over their period
    ticks: int  # ticks run
    x_m: float  # the UAV's pose after the newest tick (world frame)
    y_m: float
    yaw_rad: float
    inspected_mask: int  # bit k: target k inspected (targets.count is at most 20)
    shown: int  # written by the console: the last generation it has finished showing
    closing: bool  # the run is over, the console and the view end
    key_presses: int  # written by the participant's view: space-bar presses so far
    key_down: bool  # written by the view: while the space bar is held
    view_fps: float  # written by the view: frames per second since its first frame
    view_state: int  # written by the view: 0 starting, 1 open, -1 could not open
    foreign: int  # live: of the rejected, datagrams from senders that do not hold the link

    @property
    def inspected_targets(self) -> list[int]:
        """The indices of the targets inspected."""
        return [k for k in range(self.inspected_mask.bit_length()) if self.inspected_mask >> k & 1]


SLOTS = tuple(f.name for f in fields(Snapshot))  # the shared array's slots, in order
# how each slot's float becomes its field (None: as it is; `outcome` is mapped by `read`)
_CAST: dict[str, Callable | None] = {
    f.name: {"int": int, "float": float, "bool": bool}.get(str(f.type)) for f in fields(Snapshot)
}
_AT = {name: i for i, name in enumerate(SLOTS)}
_T, _INSPECTED, _CONTACTS, _WALLS, _PAUSED, _PAUSES, _ENDED, _OUTCOME = (
    _AT[n]
    for n in (
        "t_s",
        "inspected",
        "contacts",
        "wall_contacts",
        "paused",
        "pauses",
        "ended",
        "outcome",
    )
)
_X, _Y, _YAW, _MASK = (_AT[n] for n in ("x_m", "y_m", "yaw_rad", "inspected_mask"))
_FOREIGN = _AT["foreign"]
_WALL_S, _AGE, _ACCEPTED, _REJECTED, _LOST, _LINK_WALL_S, _OVERRUNS, _TICKS = (
    _AT[n]
    for n in ("wall_s", "sample_age_s", "accepted", "rejected", "lost", "link_wall_s",
              "overruns", "ticks")
)  # fmt: skip
LINK_EVERY = 16  # ticks between copies of the link counters


@dataclass(frozen=True)
class TrialInfo:
    """What the console shows about a trial that does not change during it."""

    participant: str
    trial: int
    n_trials: int
    block: int
    condition: str
    attempt: int
    targets: int
    timeout_s: float
    input: str  # "live", "recorded" or "synthetic"

    @classmethod
    def from_record(cls, record: dict, n_trials: int, timeout_s: float) -> TrialInfo:
        """From the attempt's /hsa/trial record (`runner.trial_record`)."""
        return cls(
            participant=record["participant"],
            trial=int(record["trial"]),
            n_trials=n_trials,
            block=int(record["block"]),
            condition=record["condition"],
            attempt=int(record["attempt"]),
            targets=len(record["layout"]["targets"]),
            timeout_s=timeout_s,
            input=str((record.get("input") or {}).get("kind", "?")),
        )


class StatusBoard:
    """The shared array. `StatusBoard()` creates it (the run's process); `StatusBoard(name)`
    attaches to it (a console in another process). Close it where it was opened; the creator
    also unlinks it."""

    def __init__(self, name: str | None = None):
        self._owner = name is None
        size = 8 * len(SLOTS)
        self._shm = shared_memory.SharedMemory(name=name, create=self._owner, size=size)
        buf = self._shm.buf
        if buf is None:  # (only once closed)
            raise RuntimeError("the status board's shared memory is closed")
        self.values = buf.cast("d")  # memoryview of len(SLOTS) float64
        if self._owner:
            for i in range(len(SLOTS)):
                self.values[i] = 0.0

    @property
    def name(self) -> str:
        return self._shm.name

    def set(self, slot: str, value: float) -> None:
        self.values[_AT[slot]] = value

    def get(self, slot: str) -> float:
        return self.values[_AT[slot]]

    def read(self) -> Snapshot:
        """Every slot as of now (see the module's docstring)."""
        g: dict[str, Any] = dict(zip(SLOTS, self.values.tolist(), strict=True))
        g["outcome"] = OUTCOME_BY_CODE[int(g["outcome"])] or ""
        return Snapshot(**{k: cast(g[k]) if cast else g[k] for k, cast in _CAST.items()})

    def begin_trial(self) -> int:
        """Zero the trial's slots and start the next generation; returns it."""
        v = self.values
        for slot in SLOTS:
            if slot not in ("trial", "shown", "closing", "key_presses", "key_down", "view_fps",
                            "view_state"):  # fmt: skip
                v[_AT[slot]] = 0.0
        v[_AT["sample_age_s"]] = math.nan
        v[_AT["trial"]] += 1
        return int(v[_AT["trial"]])

    def close(self) -> None:
        self.values.release()
        self._shm.close()
        if self._owner:
            self._shm.unlink()


# link counters: (accepted, rejected, lost, overruns, foreign) of a live source's `LinkStats`,
# or None
LinkCounters = Callable[[], tuple[int, int, int, int, int] | None]


class StatusSink:
    """Writes a trial's ticks and events into the board (a `sim.TickSink`).

    link: the live source's counters (`LinkStats.counters`, read every LINK_EVERY ticks), or
    None for other inputs.
    """

    def __init__(self, board: StatusBoard, link: LinkCounters | None = None):
        self.values = board.values
        self.link = link
        self._n = 0
        self._inspected = 0

    def tick(self, tick: Tick, extra: dict | None = None) -> None:
        v = self.values
        v[_T] = tick.t_s
        v[_X], v[_Y] = tick.pos_m
        v[_YAW] = tick.yaw_rad
        if len(tick.inspected) != self._inspected:
            self._inspected = len(tick.inspected)
            v[_INSPECTED] = self._inspected
            v[_MASK] = sum(1 << k for k in tick.inspected)
        self._n += 1
        v[_TICKS] = self._n
        if extra is not None:
            v[_WALL_S] = extra["wall_s"]
            age = extra["sample_age_s"]
            v[_AGE] = math.nan if age is None else age
        if self.link is not None and self._n % LINK_EVERY == 0:
            self._copy_link()

    def _copy_link(self) -> None:
        counts = self.link() if self.link is not None else None
        if counts is not None:
            v = self.values
            v[_ACCEPTED], v[_REJECTED], v[_LOST], v[_OVERRUNS], v[_FOREIGN] = counts
            v[_LINK_WALL_S] = v[_WALL_S]

    def event(self, event: Event) -> None:
        v = self.values
        kind = event.kind
        if kind == EventKind.CONTACT_BEGIN:
            v[_CONTACTS] += 1
        elif kind == EventKind.WALL_CONTACT_BEGIN:
            v[_WALLS] += 1
        elif kind == EventKind.DEVICE_LOST:
            v[_PAUSED] = 1.0
            v[_PAUSES] += 1
        elif kind == EventKind.DEVICE_REGAINED:
            v[_PAUSED] = 0.0
        elif kind == EventKind.TRIAL_END:
            self._copy_link()
            v[_PAUSED] = 0.0
            v[_OUTCOME] = OUTCOME_BY_CODE.index(event.data.get("outcome", Outcome.ABORTED))
            v[_ENDED] = 1.0


class TrialBoard:
    """The board of one run, as a `runner.TrialObserver`: each trial starts a generation,
    announced to the board's readers (the console, the participant's view: each has
    `announce(generation, record)` and `close()`), and the trial's sink writes it. `close()`
    closes its readers, then the board."""

    def __init__(self, link: LinkCounters | None = None):
        self.board = StatusBoard()
        self.link = link
        self.readers: list = []

    def begin(self, record: dict, dt_s: float, start_ns: int) -> StatusSink:
        gen = self.board.begin_trial()
        x, y, yaw = record["layout"]["start"]  # where the UAV waits for the first tick
        self.board.set("x_m", x)
        self.board.set("y_m", y)
        self.board.set("yaw_rad", yaw)
        for reader in self.readers:
            reader.announce(gen, record)
        return StatusSink(self.board, self.link)

    def close(self) -> None:
        self.board.set("closing", 1.0)
        for reader in self.readers:
            reader.close()
        self.board.close()
