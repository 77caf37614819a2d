"""The trial engine and the one trial loop.

Pure library code: no file or terminal I/O. One `Engine` advances one trial tick by tick: stylus
mapping, plant, safety filter, contact/crash, targets, force; each `step(sample)` returns a
`Tick` (everything the metrics and the log need) and the events of that tick. Its tick is
compiled (`kernel`); `reference.ReferenceEngine` is the same engine in pure Python, the reference
the tests hold it to; `engines.make_engine` picks one. `fly` runs an
engine against an input source until the trial ends, handing every tick and event to sinks (the
log, a status console, a view): every caller (runner, replay, benchmarks, the live loop) uses it.
Frames: world x along the arena's long side; body x forward (the camera), body y left; device x
right, y up, z toward the user (metres). The flying plane of the stylus is (forward, left) =
(−z, −x).
"""

from __future__ import annotations

from collections.abc import Iterable
from contextlib import AbstractContextManager
from typing import Protocol as _Protocol

import numpy as np

from hsastudy.engine import arrays, kernel, kernel_filter
from hsastudy.engine.cbf import Barriers
from hsastudy.records import (
    INSPECT,
    TICK_FIELDS,
    YAW_CCW,
    YAW_CW,
    Event,
    Pause,
    Sample,
    Tick,
    inspect_event_data,
)
from hsastudy.study.layout import Layout
from hsastudy.study.protocol import Condition, Protocol
from hsastudy.vocab import OUTCOME_BY_CODE, EventKind, FilterStatus, Outcome

__all__ = [
    "INSPECT",
    "YAW_CCW",
    "YAW_CW",
    "Engine",
    "Event",
    "InputSource",
    "Pause",
    "Sample",
    "Tick",
    "TickSink",
    "fly",
]

# The Tick fields the compiled step outputs, by name (the others: the sample's, the inspected
# order); the rest of its outputs are the tick's events. Both read by name (generated code).
TICK_OUTPUTS = tuple(f.name for f in TICK_FIELDS if f.name in arrays.ENGINE_OUTPUT)
_TICK = arrays.ENGINE_OUTPUT.builder(Tick, "stylus_m", "buttons", "inspected")
_EVENT_OUTPUTS = arrays.ENGINE_OUTPUT.reader(
    "t_s", "started_now", "solver_status", "h_min", "contact_began", "contact_ended",
    "wall_began", "wall_ended", "inspected_now", "crash_speed", "outcome",
)  # fmt: skip


class Engine:
    """One trial, its tick compiled (`kernel.engine_step`): state, filter and lifecycle.

    The same engine as `reference.ReferenceEngine` (the tests hold them to 1e-12 on the same
    states), with the exact filter. State (world frame, SI): px, py (m), vx, vy (m/s), yaw
    (rad); tick_index counts steps, and t_s is the trial time of the next tick. Only the
    engine's own methods change it. Deterministic: same inputs, same ticks.
    """

    kind = "compiled"

    def __init__(
        self,
        protocol: Protocol,
        layout: Layout,
        condition: Condition,
        filter_kind: str | None = None,
        plant: str | None = None,
        dt_s: float | None = None,
    ):
        if (filter_kind or protocol.control.filter) != "exact":
            raise ValueError("the compiled engine has the exact filter; use make_engine")
        self.p, self.layout, self.condition = protocol, layout, condition
        self.dt = dt_s or protocol.control.dt_s
        self.plant = plant or protocol.plant.model
        self.barriers = Barriers.for_trial(
            protocol, layout, self.dt, applied=condition.command == "u_cbf"
        )
        self.trees, self.walls, _ = kernel_filter.filter_arrays(self.barriers, self.dt)
        self.targets = np.ascontiguousarray(layout.targets, dtype=float).reshape(-1, 2)
        self.insp = np.full(max(1, len(self.targets)), -1, np.int64)
        self.params = kernel.engine_params(
            protocol, layout, condition, self.barriers, self.dt, self.plant
        )
        self.state = np.zeros(kernel.ES_SIZE)
        k = kernel
        self.state[[k.ES_PX, k.ES_PY, k.ES_YAW]] = layout.start
        self.state[k.ES_START] = -1.0
        self._scratch = kernel_filter.scratch(self.barriers.count)
        self._o = np.empty(kernel.EO_SIZE)
        self._inspected: tuple[int, ...] = ()

    # ---- state, read through the compiled arrays -----------------------------------------
    px = property(lambda self: float(self.state[kernel.ES_PX]))
    py = property(lambda self: float(self.state[kernel.ES_PY]))
    vx = property(lambda self: float(self.state[kernel.ES_VX]))
    vy = property(lambda self: float(self.state[kernel.ES_VY]))
    yaw = property(lambda self: float(self.state[kernel.ES_YAW]))
    tick_index = property(lambda self: int(self.state[kernel.ES_TICK]))
    in_contact = property(lambda self: bool(self.state[kernel.ES_IN_CONTACT]))

    @property
    def pos(self) -> np.ndarray:
        """Position x1 (2,), m, world frame (a copy)."""
        return self.state[kernel.ES_PX : kernel.ES_PY + 1].copy()

    @pos.setter
    def pos(self, value) -> None:
        self.state[kernel.ES_PX], self.state[kernel.ES_PY] = float(value[0]), float(value[1])

    @property
    def vel(self) -> np.ndarray:
        """Velocity x2 (2,), m/s, world frame (a copy)."""
        return self.state[kernel.ES_VX : kernel.ES_VY + 1].copy()

    @vel.setter
    def vel(self, value) -> None:
        self.state[kernel.ES_VX], self.state[kernel.ES_VY] = float(value[0]), float(value[1])

    @property
    def start_tick(self) -> int | None:
        start = self.state[kernel.ES_START]
        return None if start < 0 else int(start)

    @start_tick.setter
    def start_tick(self, tick: int | None) -> None:
        self.state[kernel.ES_START] = -1.0 if tick is None else float(tick)

    @property
    def inspected(self) -> list[int]:
        return self.insp[: int(self.state[kernel.ES_N_INSPECTED])].tolist()

    @property
    def started(self) -> bool:
        return self.state[kernel.ES_START] >= 0

    @property
    def outcome(self) -> Outcome | None:
        return OUTCOME_BY_CODE[int(self.state[kernel.ES_OUTCOME])]

    @property
    def done(self) -> bool:
        return self.state[kernel.ES_OUTCOME] != kernel.NO_OUTCOME

    @property
    def t_s(self) -> float:
        """Trial time of the tick about to run (0 before the start)."""
        s = self.state
        return (s[kernel.ES_TICK] - s[kernel.ES_START]) * self.dt if self.started else 0.0

    def kernel_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The compiled state arrays (engine state, inspected order), read by the pilot."""
        return self.state, self.insp

    def step(self, sample: Sample) -> tuple[Tick, list[Event]]:
        if self.done:
            raise RuntimeError("step() after the trial ended")  # a programming error
        # (floats and an int, always: another argument type would compile anew mid-trial)
        x, y, z = float(sample.x_m), float(sample.y_m), float(sample.z_m)
        kernel.engine_step(
            self.state, self.params, self.trees, self.walls, self.targets, self.insp,
            x, y, z, int(sample.buttons), self._o, *self._scratch,
        )  # fmt: skip
        o = self._o.tolist()
        (t, started_now, status, h_min, began, ended, wall_began, wall_ended, target, crash,
         outcome) = _EVENT_OUTPUTS(o)  # fmt: skip
        events = []
        if started_now:
            events.append(Event(0.0, EventKind.TRIAL_START))
        if status is FilterStatus.INFEASIBLE:
            events.append(Event(t, EventKind.FILTER_INFEASIBLE, {"h_min": h_min}))
        if began:
            events.append(Event(t, EventKind.CONTACT_BEGIN))
        elif ended:
            events.append(Event(t, EventKind.CONTACT_END))
        if wall_began:
            events.append(Event(t, EventKind.WALL_CONTACT_BEGIN))
        elif wall_ended:
            events.append(Event(t, EventKind.WALL_CONTACT_END))
        if target >= 0:
            self._inspected = (*self._inspected, target)
            events.append(Event(t, EventKind.INSPECT, inspect_event_data(target, sample.buttons)))
        if crash >= 0:
            events.append(Event(t, EventKind.CRASH, {"normal_speed_mps": crash}))
        if outcome is not None:
            events.append(Event(t, EventKind.TRIAL_END, {"outcome": outcome}))
        tick = _TICK(o, stylus_m=(x, y, z), buttons=sample.buttons, inspected=self._inspected)
        return tick, events

    def hover(self) -> None:
        """Hold the UAV in place (the device is lost): velocity and lag acceleration zero."""
        self.state[[kernel.ES_VX, kernel.ES_VY, kernel.ES_AX, kernel.ES_AY]] = 0.0

    def abort(self, reason: str) -> Event:
        """End the trial as aborted (input ended, device lost too long, operator stop)."""
        self.state[kernel.ES_OUTCOME] = kernel.ABORTED
        return Event(self.t_s, EventKind.TRIAL_END, {"outcome": Outcome.ABORTED, "reason": reason})

    def _advance_plant(self, u) -> None:
        """Integrate the plant exactly over dt with the input u (m/s², world) held."""
        kernel._advance_plant(self.state, self.params, float(u[0]), float(u[1]))


# ---- the trial loop ---------------------------------------------------------------------------
class InputSource(_Protocol):
    """Where a trial's stylus samples come from; every member the trial loop uses.

    `inputs.SourceBase` gives the defaults of the optional parts (no extras, no link, no pacing).
    """

    kind: str  # "recorded" | "synthetic" | "live"

    def describe(self) -> dict:
        """What the log records about this input (no personal data)."""
        ...

    def next_sample(self, engine: Engine) -> Sample | Pause | None:
        """The sample for the tick about to run; a Pause while the device is lost; None when the
        input has ended."""
        ...

    def feel(self, force_n: tuple[float, float, float]) -> None:
        """The force (device frame, N) to put on the stylus after this tick (zero while paused)."""
        ...

    def tick_extra(self) -> dict | None:
        """More fields for this tick's log message (`records.TICK_EXTRAS`), or None."""
        ...

    def link_summary(self) -> dict | None:
        """The device link's statistics after a trial, for the log's metadata, or None."""
        ...

    def pacing(self) -> AbstractContextManager:
        """A context held for the length of the trial (the live loop's real-time scheduling)."""
        ...


class TickSink(_Protocol):
    """Receives every tick and event of a trial: the log, a status console, a view."""

    def tick(self, tick: Tick, extra: dict | None = None) -> None: ...

    def event(self, event: Event) -> None: ...


def fly(
    engine: Engine,
    source: InputSource,
    sinks: Iterable[TickSink] = (),
    abort_after_s: float = 30.0,
) -> Outcome:
    """Run the engine against an input source until the trial ends; returns the outcome.

    Every tick and event goes to every sink, in order. A source may answer `Pause` (device
    lost): the engine is not stepped (the UAV hovers, trial time stands still), the force is zero,
    device_lost/device_regained are events, and a pause longer than abort_after_s (by the source's
    wall clock) ends the attempt as aborted. An input that ends early, and Ctrl-C
    (KeyboardInterrupt, re-raised), end it as aborted too, with the reason in the trial_end event.
    """
    sinks = tuple(sinks)

    def emit(event: Event) -> None:
        for s in sinks:
            s.event(event)

    paused_at: float | None = None
    try:
        while not engine.done:
            sample = source.next_sample(engine)
            if sample is None:  # the input ended before the trial did
                emit(engine.abort("input_ended"))
                break
            if isinstance(sample, Pause):
                source.feel((0.0, 0.0, 0.0))
                if paused_at is None:
                    paused_at = sample.wall_s
                    engine.hover()
                    emit(Event(engine.t_s, EventKind.DEVICE_LOST, {"wall_s": sample.wall_s}))
                elif sample.wall_s - paused_at > abort_after_s:
                    emit(engine.abort(sample.reason))
                    break
                continue
            if paused_at is not None:
                paused_at = None
                now = source.tick_extra() or {}
                emit(Event(engine.t_s, EventKind.DEVICE_REGAINED, {"wall_s": now.get("wall_s")}))
            tick, events = engine.step(sample)
            source.feel(tick.force_n)
            extra = source.tick_extra()
            for s in sinks:
                s.tick(tick, extra)
            for ev in events:
                emit(ev)
    except KeyboardInterrupt:
        if not engine.done:
            emit(engine.abort("interrupted"))
        raise
    return engine.outcome or Outcome.ABORTED
