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
from dataclasses import dataclass
from multiprocessing import shared_memory

from .records import Event, Tick

# The slots of the shared array (float64 each).
SLOTS = (
    "trial",  # generation: 1 + the number of trials begun in this run (0: none yet)
    "t_s",  # trial clock (s)
    "inspected",  # targets inspected so far
    "contacts",  # trunk contacts begun so far
    "wall_contacts",  # arena-wall contacts begun so far
    "paused",  # 1 while the device is lost (the trial waits)
    "pauses",  # pauses so far
    "ended",  # 1 once the trial_end event has passed; outcome below
    "outcome",  # index into OUTCOMES
    "wall_s",  # live: the loop's wall clock (s since the first tick)
    "sample_age_s",  # live: age of the newest sample (s; NaN: none)
    "accepted",  # live: samples accepted
    "rejected",  # live: datagrams dropped (malformed, wrong version, out of order, ...)
    "lost",  # live: samples never received (gaps in the sequence)
    "link_wall_s",  # live: the wall clock when the link counters were copied (s)
    "overruns",  # live: ticks over their period
    "ticks",  # ticks run
    "x_m",  # the UAV's pose after the newest tick (world frame)
    "y_m",
    "yaw_rad",
    "inspected_mask",  # bit k: target k inspected (targets.count is at most 20)
    "shown",  # written by the console: the last generation it has finished showing
    "closing",  # 1: the run is over, the console and the view end
    "key_presses",  # written by the participant's view: space-bar presses so far
    "key_down",  # written by the view: 1 while the space bar is held
    "view_fps",  # written by the view: frames per second since its first frame
    "view_state",  # written by the view: 0 starting, 1 open, -1 could not open
)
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
_WALL_S, _AGE, _ACCEPTED, _REJECTED, _LOST, _LINK_WALL_S, _OVERRUNS, _TICKS = (
    _AT[n]
    for n in ("wall_s", "sample_age_s", "accepted", "rejected", "lost", "link_wall_s",
              "overruns", "ticks")
)  # fmt: skip
OUTCOMES = ("", "success", "crash", "timeout", "aborted")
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


@dataclass(frozen=True)
class Snapshot:
    """The board as read at one moment (see SLOTS for units)."""

    trial: int
    t_s: float
    inspected: int
    contacts: int
    wall_contacts: int
    paused: bool
    pauses: int
    ended: bool
    outcome: str
    wall_s: float
    sample_age_s: float
    accepted: int
    rejected: int
    lost: int
    link_wall_s: float
    overruns: int
    ticks: int
    x_m: float
    y_m: float
    yaw_rad: float
    inspected_mask: int
    shown: int
    closing: bool
    key_presses: int
    key_down: bool
    view_fps: float
    view_state: int

    @property
    def inspected_targets(self) -> list[int]:
        """The indices of the targets inspected."""
        return [k for k in range(53) if self.inspected_mask >> k & 1]


class StatusBoard:
    """The shared array. `StatusBoard()` creates it (the run's process); `StatusBoard(name)`
    attaches to it (a console in another process). Close it where it was opened; the creator
    also unlinks it."""

    def __init__(self, name: str | None = None):
        self._owner = name is None
        size = 8 * len(SLOTS)
        self._shm = shared_memory.SharedMemory(name=name, create=self._owner, size=size)
        buf = self._shm.buf
        assert buf is not None  # (None only once closed)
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
        v = self.values.tolist()
        g = dict(zip(SLOTS, v, strict=True))
        return Snapshot(
            trial=int(g["trial"]),
            t_s=g["t_s"],
            inspected=int(g["inspected"]),
            contacts=int(g["contacts"]),
            wall_contacts=int(g["wall_contacts"]),
            paused=bool(g["paused"]),
            pauses=int(g["pauses"]),
            ended=bool(g["ended"]),
            outcome=OUTCOMES[int(g["outcome"])],
            wall_s=g["wall_s"],
            sample_age_s=g["sample_age_s"],
            accepted=int(g["accepted"]),
            rejected=int(g["rejected"]),
            lost=int(g["lost"]),
            link_wall_s=g["link_wall_s"],
            overruns=int(g["overruns"]),
            ticks=int(g["ticks"]),
            x_m=g["x_m"],
            y_m=g["y_m"],
            yaw_rad=g["yaw_rad"],
            inspected_mask=int(g["inspected_mask"]),
            shown=int(g["shown"]),
            closing=bool(g["closing"]),
            key_presses=int(g["key_presses"]),
            key_down=bool(g["key_down"]),
            view_fps=g["view_fps"],
            view_state=int(g["view_state"]),
        )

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


# link counters: (accepted, rejected, lost, overruns) of a live source's `LinkStats`, or None
LinkCounters = Callable[[], tuple[int, int, int, int] | None]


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
            v[_ACCEPTED], v[_REJECTED], v[_LOST], v[_OVERRUNS] = counts
            v[_LINK_WALL_S] = v[_WALL_S]

    def event(self, event: Event) -> None:
        v = self.values
        kind = event.kind
        if kind == "contact_begin":
            v[_CONTACTS] += 1
        elif kind == "wall_contact_begin":
            v[_WALLS] += 1
        elif kind == "device_lost":
            v[_PAUSED] = 1.0
            v[_PAUSES] += 1
        elif kind == "device_regained":
            v[_PAUSED] = 0.0
        elif kind == "trial_end":
            self._copy_link()
            v[_PAUSED] = 0.0
            v[_OUTCOME] = OUTCOMES.index(event.data.get("outcome", "aborted"))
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
