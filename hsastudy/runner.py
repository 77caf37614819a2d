"""One trial attempt end to end: schedule row + input source + the trial loop + log; locking.

A trial is *done* when it has a complete attempt (`attempts`); an aborted, truncated or
unreadable attempt is kept, reported, and the trial runs again as a new attempt. A complete trial
is re-run only on request (`again`), as a new attempt: nothing is ever overwritten or deleted.
One run per participant at a time (an flock on participants/P07/.lock, released by the kernel
even if the process is killed).
"""

from __future__ import annotations

import datetime as _dt
import fcntl
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from . import __version__
from .attempts import COMPLETE, UNREADABLE, attempt_status, parse_trial_file_name, trial_file_name
from .errors import HsaStudyError
from .layout import Layout, generate_layout
from .mcaplog import TrialLogWriter, read_trial
from .protocol import Protocol
from .sim import Engine, InputSource, TickSink, fly
from .workspace import Workspace


@dataclass(frozen=True)
class Attempt:
    path: Path
    trial: int
    condition: str
    attempt: int
    status: str  # one of attempts.STATUSES
    outcome: str | None
    problem: str | None = None


def scan_attempts(ws: Workspace, participant: str) -> list[Attempt]:
    """Every trial attempt on disk for a participant, in (trial, attempt) order."""
    d = ws.trials_dir(participant)
    if not d.is_dir():
        return []
    found = []
    for path in d.glob("*.mcap"):
        parsed = parse_trial_file_name(path.name)
        if parsed is None:
            continue
        trial, condition, attempt = parsed
        try:
            log = read_trial(path, with_ticks=False)
        except HsaStudyError as exc:
            found.append(Attempt(path, trial, condition, attempt, UNREADABLE, None, str(exc)))
            continue
        status, _ = attempt_status(log.complete, log.outcome, log.problem)
        found.append(Attempt(path, trial, condition, attempt, status, log.outcome, log.problem))
    return sorted(found, key=lambda a: (a.trial, a.attempt))


def trial_status(schedule: dict, attempts: list[Attempt]) -> list[dict]:
    """Per scheduled trial: done or pending, its final outcome, and every attempt."""
    rows = []
    for t in schedule["trials"]:
        mine = [a for a in attempts if a.trial == t["index"]]
        done = [a for a in mine if a.status == COMPLETE]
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


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM during a trial is treated like Ctrl-C: the attempt ends aborted, file closed."""

    def handler(signum, frame):
        raise KeyboardInterrupt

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
        "pilot_hash": protocol.pilot_hash,
        "software_version": __version__,
        "input": source.describe(),
        "wall_clock_start": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "dt_s": protocol.control.dt_s,
        "schedule_hash": schedule["schedule_hash"],
    }


def run_trial(
    protocol: Protocol,
    ws: Workspace,
    participant: str,
    index: int,
    make_source: Callable[[Layout, dict], InputSource],
    again: bool = False,
    observers: Iterable[TickSink] = (),
) -> Path:
    """Run one scheduled trial as a new attempt and log it. Returns the log's path.

    observers: more sinks that see every tick and event (a status console, a view).
    """
    schedule = ws.read_schedule(participant)
    if not protocol.matches(schedule["protocol_hash"]):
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
        if any(a.status == COMPLETE for a in attempts) and not again:
            raise HsaStudyError(
                f"{participant} trial {index} is already complete; it runs again only on "
                "request, as a new attempt (the earlier one is kept)",
                remedy="again",
            )
        attempt = max((a.attempt for a in attempts), default=0) + 1
        layout = generate_layout(row["layout_seed"], protocol)
        source = make_source(layout, row)
        engine = Engine(protocol, layout, protocol.condition(row["condition"]))
        path = ws.trials_dir(participant) / trial_file_name(index, row["condition"], attempt)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():  # never overwrite
            raise HsaStudyError(f"{path} exists already; nothing was overwritten")
        record = trial_record(protocol, schedule, row, attempt, layout, source)
        with _sigterm_as_interrupt(), TrialLogWriter(path, record, protocol.control.dt_s) as log:
            with source.pacing():
                fly(engine, source, (log, *observers), abort_after_s=protocol.live.abort_after_s)
            link = source.link_summary()
            if link is not None:
                log.metadata("hsa.live", link)
    return path


def pending_trials(ws: Workspace, participant: str) -> list[int]:
    schedule = ws.read_schedule(participant)
    return [
        r["index"] for r in trial_status(schedule, scan_attempts(ws, participant)) if not r["done"]
    ]
