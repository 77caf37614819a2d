"""One trial attempt end to end: schedule row + input source + engine + log; resume and locking.

Files: participants/P07/trials/t05_HSA_a1.mcap — trial index, condition, attempt. A trial is
*done* when an attempt ended with a final outcome (success, crash, timeout) and its file is
complete; an aborted or truncated attempt is kept, reported, and the trial runs again as a new
attempt. A complete trial is re-run only on request (`again`), as a new attempt: nothing is ever
overwritten or deleted. One run per participant at a time (an flock on participants/P07/.lock,
released by the kernel even if the process is killed).
"""

from __future__ import annotations

import datetime as _dt
import fcntl
import os
import re
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path

from . import __version__
from .errors import HsaStudyError
from .inputs import InputSource
from .layout import Layout, generate_layout
from .live import realtime
from .mcaplog import TrialLogWriter, read_trial
from .protocol import Protocol
from .sim import ABORTED, Engine, Event
from .workspace import Workspace

FINAL_OUTCOMES = ("success", "crash", "timeout")
TRIAL_FILE = re.compile(r"^t(\d{2})_([A-Za-z0-9_]+)_a(\d+)\.mcap$")


@dataclass(frozen=True)
class Attempt:
    path: Path
    trial: int
    condition: str
    attempt: int
    status: str  # "complete" | "aborted" | "incomplete" | "unreadable"
    outcome: str | None
    problem: str | None = None


def scan_attempts(ws: Workspace, participant: str) -> list[Attempt]:
    """Every trial attempt on disk for a participant, in (trial, attempt) order."""
    d = ws.trials_dir(participant)
    if not d.is_dir():
        return []
    found = []
    for path in d.glob("*.mcap"):
        m = TRIAL_FILE.match(path.name)
        if not m:
            continue
        trial, condition, attempt = int(m[1]), m[2], int(m[3])
        try:
            log = read_trial(path, with_ticks=False)
        except HsaStudyError as exc:
            found.append(Attempt(path, trial, condition, attempt, "unreadable", None, str(exc)))
            continue
        outcome = log.outcome
        if log.complete and outcome in FINAL_OUTCOMES:
            status = "complete"
        elif outcome == ABORTED:
            status = "aborted"
        else:
            status = "incomplete"
        found.append(Attempt(path, trial, condition, attempt, status, outcome, log.problem))
    return sorted(found, key=lambda a: (a.trial, a.attempt))


def trial_status(schedule: dict, attempts: list[Attempt]) -> list[dict]:
    """Per scheduled trial: done or pending, its final outcome, and every attempt."""
    rows = []
    for t in schedule["trials"]:
        mine = [a for a in attempts if a.trial == t["index"]]
        done = [a for a in mine if a.status == "complete"]
        rows.append(
            {
                **t,
                "attempts": mine,
                "done": bool(done),
                "outcome": done[-1].outcome if done else None,
            }
        )
    return rows


@contextmanager
def participant_lock(ws: Workspace, participant: str) -> Iterator[None]:
    path = ws.participant_dir(participant) / ".lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise HsaStudyError(
                f"{participant} is being run by another process; one run per participant at a time"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        yield
    finally:
        os.close(fd)


class Interrupted(Exception):
    """SIGTERM during a trial (treated like Ctrl-C)."""


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    def handler(signum, frame):
        raise Interrupted()

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def trial_record(
    protocol: Protocol,
    schedule: dict,
    row: dict,
    attempt: int,
    layout: Layout,
    source: InputSource,
    condition: str | None = None,
) -> dict:
    """The /hsa/trial message of one attempt."""
    return {
        "participant": schedule["participant"],
        "condition": condition or row["condition"],
        "block": row["block"],
        "trial": row["index"],
        "trial_in_block": row["trial_in_block"],
        "attempt": attempt,
        "layout_seed": row["layout_seed"],
        "layout": layout.to_dict(),
        "protocol": protocol.to_dict(),
        "protocol_hash": protocol.hash,
        "software_version": __version__,
        "input": source.describe(),
        "wall_clock_start": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "dt_s": protocol.control.dt_s,
        "schedule_hash": schedule["schedule_hash"],
    }


def fly(
    engine: Engine,
    source: InputSource,
    log: TrialLogWriter | None,
    on_tick: Callable | None = None,
    abort_after_s: float = 30.0,
    on_status: Callable[[str], None] | None = None,
) -> str:
    """Run the engine against an input source until the trial ends; returns the outcome.

    A live source may answer PAUSE (device lost): the engine is not stepped (the UAV holds
    position, trial time stands still), the force is zero, device_lost/device_regained are
    logged, and a pause longer than abort_after_s ends the attempt as aborted.
    """
    from .live import PAUSE

    paused_at = None
    extra = getattr(source, "tick_extra", None)

    def note(kind: str, message: str) -> None:
        if log:
            log.event(Event(engine.t_s, kind, {"wall_s": getattr(source, "wall_s", None)}))
        if on_status:
            on_status(message)

    while not engine.done:
        sample = source.next_sample(engine)
        if sample is None:  # the input ended before the trial did
            _end(engine, log, "input_ended")
            break
        if sample is PAUSE:
            source.feel((0.0, 0.0, 0.0))
            now = time.monotonic()
            if paused_at is None:
                paused_at = now
                engine.vx = engine.vy = 0.0  # hover in place while the operator is told
                note("device_lost", "device lost: trial paused, force zero, UAV holding position")
            elif now - paused_at > abort_after_s:
                _end(engine, log, "device_lost")
                break
            continue
        if paused_at is not None:
            paused_at = None
            note("device_regained", "device regained: trial resumed")
        tick, events = engine.step(sample)
        source.feel(tick.force_n)
        if log:
            log.tick(tick, extra=extra() if extra else None)
            for ev in events:
                log.event(ev)
        if on_tick:
            on_tick(tick)
    return engine.outcome


def _end(engine: Engine, log: TrialLogWriter | None, reason: str) -> None:
    ev = engine.abort()
    if log:
        log.event(Event(ev.t_s, ev.kind, {**ev.data, "reason": reason}))


def run_trial(
    protocol: Protocol,
    ws: Workspace,
    participant: str,
    index: int,
    make_source: Callable[[Layout, dict], InputSource],
    again: bool = False,
    on_status: Callable[[str], None] | None = None,
) -> Path:
    """Run one scheduled trial as a new attempt and log it. Returns the log's path."""
    schedule = ws.read_schedule(participant)
    if schedule["protocol_hash"] != protocol.hash:
        raise HsaStudyError(
            f"{participant}'s schedule was made with protocol "
            f"{schedule['protocol_hash'][:12]}, not this one "
            f"({protocol.hash[:12]}); use the same protocol file"
        )
    rows = [t for t in schedule["trials"] if t["index"] == index]
    if not rows:
        raise HsaStudyError(f"{participant} has no trial {index} (1..{len(schedule['trials'])})")
    row = rows[0]
    with participant_lock(ws, participant):
        attempts = [a for a in scan_attempts(ws, participant) if a.trial == index]
        if any(a.status == "complete" for a in attempts) and not again:
            raise HsaStudyError(
                f"{participant} trial {index} is already complete; pass --again "
                "to run it once more as a new attempt (the earlier one is kept)"
            )
        attempt = max((a.attempt for a in attempts), default=0) + 1
        layout = generate_layout(row["layout_seed"], protocol)
        source = make_source(layout, row)
        engine = Engine(protocol, layout, protocol.condition(row["condition"]))
        path = ws.trials_dir(participant) / f"t{index:02d}_{row['condition']}_a{attempt}.mcap"
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():  # never overwrite
            raise HsaStudyError(f"{path} exists already; nothing was overwritten")
        record = trial_record(protocol, schedule, row, attempt, layout, source)
        with _sigterm_as_interrupt(), TrialLogWriter(path, record, protocol.control.dt_s) as log:
            try:
                with realtime() if source.kind == "live" else nullcontext():
                    fly(
                        engine,
                        source,
                        log,
                        abort_after_s=protocol.live.abort_after_s,
                        on_status=on_status,
                    )
                stats = getattr(source, "stats", None)
                if stats is not None and hasattr(stats, "summary"):
                    log.metadata("hsa.live", stats.summary())
            except (KeyboardInterrupt, Interrupted):
                ev = engine.abort()
                log.event(Event(ev.t_s, ev.kind, {**ev.data, "reason": "interrupted"}))
                raise
    return path


def pending_trials(ws: Workspace, participant: str) -> list[int]:
    schedule = ws.read_schedule(participant)
    return [
        r["index"] for r in trial_status(schedule, scan_attempts(ws, participant)) if not r["done"]
    ]
