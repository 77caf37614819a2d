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
import shutil
import signal
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol as _Protocol

from hsastudy import __version__
from hsastudy.engine import kernel
from hsastudy.engine.sim import InputSource, TickSink, fly, make_engine
from hsastudy.errors import HsaStudyError
from hsastudy.logs.mcaplog import TrialLogWriter, read_trial
from hsastudy.study.attempts import (
    assess,
    attempt_status,
    parse_trial_file_name,
    trial_file_name,
)
from hsastudy.study.layout import Layout, generate_layout
from hsastudy.study.protocol import Protocol
from hsastudy.study.workspace import Workspace, file_sha256
from hsastudy.vocab import AttemptStatus


class TrialObserver(_Protocol):
    """Watches a run's trials as they fly: a status console, a live Foxglove stream."""

    def begin(self, record: dict, dt_s: float, start_ns: int) -> TickSink:
        """A trial attempt starts: its /hsa/trial record, control period (s) and the log's start
        time (ns since the epoch). Returns the sink that sees its ticks and events."""
        ...


@dataclass(frozen=True)
class Attempt:
    path: Path
    trial: int
    condition: str
    attempt: int
    status: AttemptStatus
    outcome: str | None
    problem: str | None = None  # why it does not count (empty for a complete attempt)


def scan_attempts(ws: Workspace, participant: str) -> list[Attempt]:
    """Every trial attempt on disk for a participant, in (trial, attempt) order, each checked
    against its name, its folder, the participant's schedule and manifest (`attempts.assess`)."""
    d = ws.trials_dir(participant)
    if not d.is_dir():
        return []
    schedule = ws.read_schedule(participant) if ws.schedule_path(participant).exists() else None
    manifest = ws.read_manifest(participant)
    found = []
    for path in d.glob("*.mcap"):
        parsed = parse_trial_file_name(path.name)
        if parsed is None:
            continue
        trial, condition, attempt = parsed
        try:
            log = read_trial(path, with_ticks=False)
        except HsaStudyError as exc:
            found.append(
                Attempt(path, trial, condition, attempt, AttemptStatus.UNREADABLE, None, str(exc))
            )
            continue
        status, reason = assess(
            header=log.trial,
            complete=log.complete,
            outcome=log.outcome,
            problem=log.problem,
            corrupt=log.corrupt,
            participant=participant,
            file_name=path.name,
            schedule=schedule,
            manifest=manifest,
            sha256=file_sha256(path),
        )
        found.append(Attempt(path, trial, condition, attempt, status, log.outcome, reason))
    return sorted(found, key=lambda a: (a.trial, a.attempt))


def trial_status(schedule: dict, attempts: list[Attempt]) -> list[dict]:
    """Per scheduled trial: done or pending, its final outcome, and every attempt."""
    rows = []
    for t in schedule["trials"]:
        mine = [a for a in attempts if a.trial == t["index"]]
        done = [a for a in mine if a.status == AttemptStatus.COMPLETE]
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
    observers: Iterable[TrialObserver] = (),
) -> Path:
    """Run one scheduled trial as a new attempt and log it. Returns the log's path.

    observers: watchers of the trial (a status console, a live stream), each handed its sink
    when the log has started.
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
        _check_free_space(ws.participant_dir(participant), protocol)
        every = scan_attempts(ws, participant)
        _record_interrupted(ws, participant, every)
        attempts = [a for a in every if a.trial == index]
        if any(a.status == AttemptStatus.COMPLETE for a in attempts) and not again:
            raise HsaStudyError(
                f"{participant} trial {index} is already complete; it runs again only on "
                "request, as a new attempt (the earlier one is kept)",
                remedy="again",
            )
        attempt = max((a.attempt for a in attempts), default=0) + 1
        layout = generate_layout(row["layout_seed"], protocol)
        source = make_source(layout, row)
        engine = make_engine(protocol, layout, protocol.condition(row["condition"]))
        kernel.warm_up()  # the compiled tick loaded now, not on a live trial's first tick
        path = ws.trials_dir(participant) / trial_file_name(index, row["condition"], attempt)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():  # never overwrite
            raise HsaStudyError(f"{path} exists already; nothing was overwritten")
        record = trial_record(protocol, schedule, row, attempt, layout, source)
        record["engine"] = engine.kind
        try:
            with _sigterm_as_interrupt(), _opened_log(path, record, protocol) as log:
                dt = protocol.control.dt_s
                watching = [o.begin(record, dt, log.start_ns) for o in observers]
                with source.pacing():
                    fly(engine, source, (log, *watching), abort_after_s=protocol.live.abort_after_s)
                link = source.link_summary()
                if link is not None:
                    log.metadata("hsa.live", link)
        except OSError as exc:  # disk full, the folder made read-only mid-trial, ...
            raise HsaStudyError(
                f"{path.name}: could not be written ({exc.strerror or exc}); the attempt is kept "
                "as it is (incomplete) and the trial runs again as a new attempt"
            ) from None
        finally:  # closed (or as far as it got): its sha256 goes into the manifest
            _record(ws, participant, path)
    return path


def _record(ws: Workspace, participant: str, path: Path) -> None:
    if not path.exists():
        return
    try:
        log = read_trial(path, with_ticks=False)
        status, _ = attempt_status(log.complete, log.outcome, log.problem)
        ws.record_in_manifest(participant, path, status)
    except (HsaStudyError, OSError):
        pass  # the file is kept either way; an unrecorded attempt is reported, never counted


# A logged tick takes 230-270 bytes (measured on the demo's 192 logs; short trials up to 770
# with the header): twice 300 bytes per tick of the longest trial must be free before it starts.
BYTES_PER_TICK = 300


def bytes_needed(protocol: Protocol) -> int:
    """Free space (bytes) an attempt needs: twice the log of a trial that runs to its time-out."""
    ticks = protocol.trial.timeout_s / protocol.control.dt_s
    return int(2 * BYTES_PER_TICK * ticks) + 1_000_000


def _check_free_space(folder: Path, protocol: Protocol) -> None:
    free = shutil.disk_usage(folder).free
    need = bytes_needed(protocol)
    if free < need:
        raise HsaStudyError(
            f"only {free / 1e6:.1f} MB free in {folder}; an attempt needs {need / 1e6:.1f} MB "
            "(its log, up to the trial's time-out, twice): free some space first; nothing "
            "was written"
        )


@contextmanager
def _opened_log(path: Path, record: dict, protocol: Protocol) -> Iterator[TrialLogWriter]:
    """The attempt's log writer; a file that failed before it held anything is removed (it is
    not an attempt: no 0-byte files pile up when the disk is full)."""
    try:
        writer = TrialLogWriter(path, record, protocol.control.dt_s)
    except OSError:
        path.unlink(missing_ok=True)
        raise
    with writer:
        yield writer


def _record_interrupted(ws: Workspace, participant: str, attempts: list[Attempt]) -> None:
    """Put the attempts that a killed process left behind (never closed, so never recorded) in
    the manifest, as found: from now on they cannot change unnoticed."""
    manifest = ws.read_manifest(participant)
    if manifest is None:
        return
    for a in attempts:
        if a.status == AttemptStatus.INCOMPLETE and a.path.name not in manifest:
            try:
                ws.record_in_manifest(participant, a.path, AttemptStatus.INCOMPLETE)
            except OSError:
                return  # best effort: the attempt is kept and reported either way


def pending_trials(ws: Workspace, participant: str) -> list[int]:
    schedule = ws.read_schedule(participant)
    return [
        r["index"] for r in trial_status(schedule, scan_attempts(ws, participant)) if not r["done"]
    ]
