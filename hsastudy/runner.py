"""Running a participant: the schedule, the attempt index, the input source, the observers, the log.

`ParticipantRun` is built once per command: it reads the schedule once, holds the participant's
`ledger.AttemptIndex` (files are re-read only when new or changed) and, while entered, the
participant's lock (an flock on participants/P07/.lock, released by the kernel even if the
process is killed: one run per participant at a time). Each `fly` is one trial attempt.

A trial is *done* when it has a complete attempt (`attempts`); an aborted, truncated or
unreadable attempt is kept, reported, and the trial runs again as a new attempt. A complete trial
is re-run only on request (`again`), as a new attempt: nothing is ever overwritten or deleted.
A trial is *finished* only when its log and its manifest entry are both durable (fsync of the
file and of its folder); an entry that cannot be written is an error (the log is kept, and
re-admitted by the next run or `verify --repair`).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import os
import shutil
import signal
from collections.abc import Callable, Iterable, Iterator
from contextlib import ExitStack, contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol as _Protocol

__all__ = [
    "ParticipantRun",
    "PracticeResult",
    "TrialResult",
    "participant_lock",
    "run_trial",
    "scan_attempts",
]

import numpy as np

from hsastudy import __version__
from hsastudy.analysis.metrics import MetricsSummary
from hsastudy.engine import kernel
from hsastudy.engine.engines import make_engine
from hsastudy.engine.sim import InputSource, TickSink, fly
from hsastudy.errors import HsaStudyError
from hsastudy.ledger import Attempt, AttemptIndex
from hsastudy.logs.mcaplog import TrialLogWriter, read_trial
from hsastudy.study import attempts as attempts_mod
from hsastudy.study.attempts import (
    PRACTICE,
    PRACTICE_DIR,
    trial_file_name,
    trial_status,
)
from hsastudy.study.layout import Layout, generate_layout
from hsastudy.study.protocol import Condition, Protocol
from hsastudy.study.schedule import layout_seed
from hsastudy.study.workspace import Workspace, fsync_dir, participant_lock
from hsastudy.vocab import AttemptStatus

SourceFactory = Callable[[Layout, dict], InputSource]  # (layout, schedule row) -> a new source


class TrialObserver(_Protocol):
    """Watches a run's trials as they fly: a status console, a live Foxglove stream."""

    def begin(self, record: dict, dt_s: float, start_ns: int) -> TickSink:
        """A trial attempt starts: its /hsa/trial record, control period (s) and the log's start
        time (ns since the epoch). Returns the sink that sees its ticks and events."""
        ...


# the paper's practice flight, no assistance: the command reaches the UAV and the stylus feels
# no filter (NA's mapping; the restoring force stays, as in every condition)
PRACTICE_CONDITION = Condition(PRACTICE, command="u_ref", haptic=False)


def practice_row(schedule: dict) -> dict:
    """The practice flight as a schedule row (index 0, block 0), its layout seed the study's
    seed for trial index 0 (`schedule.layout_seed`)."""
    return {
        "index": 0,
        "block": 0,
        "trial_in_block": 0,
        "condition": PRACTICE,
        "layout_seed": layout_seed(schedule["study_seed"], schedule["participant"], 0),
    }


def practice_flights(ws: Workspace, participant: str) -> list[Path]:
    """The practice flights on disk, in the order flown (participants/P07/practice/)."""
    return attempts_mod.practice_flights(ws.participant_dir(participant))


def practice_layout(seed: int, protocol: Protocol) -> Layout:
    """The practice arena: the targets and start of a layout drawn from seed, with no trees."""
    return dataclasses.replace(generate_layout(seed, protocol), trees=np.zeros((0, 2)))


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
        "study_id": schedule.get("study_id"),
    }


@dataclass(frozen=True)
class TrialResult:
    """One attempt flown: its log, the attempt as judged and recorded, its /hsa/trial record,
    and the live link's summary (None for other input)."""

    path: Path
    attempt: Attempt
    record: dict
    link: dict | None


@dataclass(frozen=True)
class PracticeResult:
    """One practice flight flown: its log, how it ended, its /hsa/trial record."""

    path: Path
    outcome: str | None
    record: dict


class ParticipantRun:
    """One participant's run, built once: the schedule (read once), the attempt index, the source
    factory and the observers. Use as a context manager around `fly` (it holds the lock).

    make_source: builds the input source of each trial from its layout and schedule row.
    observers: watchers of each trial (a status console, a live stream), handed their sink when
    the log has started. Both may be set after construction, before `fly`.
    """

    def __init__(
        self,
        protocol: Protocol,
        ws: Workspace,
        participant: str,
        make_source: SourceFactory | None = None,
        observers: Iterable[TrialObserver] = (),
    ):
        self.protocol, self.ws, self.participant = protocol, ws, participant
        self.schedule = ws.read_schedule(participant)
        if not protocol.matches(self.schedule["protocol_hash"]):
            raise HsaStudyError(
                f"{participant}'s schedule was made with protocol "
                f"{self.schedule['protocol_hash'][:12]}, not this one "
                f"({protocol.hash[:12]}); use the same protocol file"
            )
        ws.check_same_study(participant, self.schedule)
        self.rows = {t["index"]: t for t in self.schedule["trials"]}
        self.index = AttemptIndex(ws, participant, self.schedule)
        self.make_source = make_source
        self.observers = tuple(observers)
        self.settled: list[Attempt] = []  # logs the manifest lacked, written when entered
        self._held: ExitStack | None = None

    @property
    def held(self) -> bool:
        """Whether the participant's lock is held (inside `with`)."""
        return self._held is not None

    @property
    def n_trials(self) -> int:
        return len(self.schedule["trials"])

    def attempts(self) -> list[Attempt]:
        """Every attempt on disk, judged, in (trial, attempt) order."""
        return self.index.attempts()

    def trial_status(self) -> list[dict]:
        return trial_status(self.schedule, self.attempts())

    def pending(self) -> list[int]:
        """The scheduled trials without a complete attempt, in schedule order."""
        return [r["index"] for r in self.trial_status() if not r["done"]]

    def __enter__(self) -> ParticipantRun:
        stack = ExitStack()
        stack.enter_context(participant_lock(self.ws, self.participant))
        try:
            _check_free_space(self.ws.participant_dir(self.participant), self.protocol)
            self.settled = self.index.settle()
        except HsaStudyError:
            stack.close()
            raise
        except OSError as exc:
            stack.close()
            raise HsaStudyError(
                f"{self.index.manifest_path}: cannot be written ({exc.strerror or exc}); "
                "it lacks logs that are on disk, and a trial flown now could not be recorded "
                "either: nothing was flown"
            ) from None
        self._held = stack
        return self

    def __exit__(self, *exc) -> None:
        if self._held is not None:
            self._held.close()
            self._held = None

    def fly(self, index: int, again: bool = False) -> TrialResult:
        """Fly one scheduled trial as a new attempt, log it and record it. Refused for a trial
        that is complete already unless again."""
        if self._held is None or self.make_source is None:
            raise HsaStudyError("a ParticipantRun flies inside `with`, with a source factory")
        row = self.rows.get(index)
        if row is None:
            raise HsaStudyError(f"{self.participant} has no trial {index} (1..{self.n_trials})")
        p = self.protocol
        _check_free_space(self.ws.participant_dir(self.participant), p)
        attempts = [a for a in self.attempts() if a.trial == index]
        if any(a.status == AttemptStatus.COMPLETE for a in attempts) and not again:
            raise HsaStudyError(
                f"{self.participant} trial {index} is already complete; it runs again only on "
                "request, as a new attempt (the earlier one is kept)",
                remedy="again",
            )
        attempt = max((a.attempt for a in attempts), default=0) + 1
        layout = generate_layout(row["layout_seed"], p)
        path = self.ws.trials_dir(self.participant) / trial_file_name(index, row["condition"],
                                                                      attempt)  # fmt: skip
        source = self.make_source(layout, row)
        record = trial_record(p, self.schedule, row, attempt, layout, source)
        link = self._fly(path, record, source, layout, p.condition(row["condition"]), p)
        try:
            judged = self.index.record(path)
        except OSError as exc:
            raise HsaStudyError(
                f"{path.name} is kept, but its manifest entry could not be written "
                f"({exc.strerror or exc}), so the trial is not finished; once "
                f"{self.index.manifest_path} can be written, `hsastudy verify --repair` (or the "
                "next run) re-admits it"
            ) from None
        return TrialResult(path, judged, record, link)

    def practice_flights(self) -> list[Path]:
        return practice_flights(self.ws, self.participant)

    def fly_practice(self) -> PracticeResult:
        """Fly the practice flight once more (as often as wanted): the schedule's practice
        layout (the targets of a layout of its own, no trees), no assistance, until every
        target is inspected or `trial.practice_s` after the first command. Logged as
        participants/P07/practice/t00_practice_aN.mcap: outside trials/, so it is never a
        trial attempt (analyze, verify and the manifest are about the scheduled trials)."""
        if self._held is None or self.make_source is None:
            raise HsaStudyError("a ParticipantRun flies inside `with`, with a source factory")
        p = self.protocol
        _check_free_space(self.ws.participant_dir(self.participant), p)
        row = practice_row(self.schedule)
        attempt = len(self.practice_flights()) + 1
        layout = practice_layout(row["layout_seed"], p)
        path = (
            self.ws.participant_dir(self.participant)
            / PRACTICE_DIR
            / trial_file_name(0, PRACTICE, attempt)
        )
        source = self.make_source(layout, row)
        record = trial_record(p, self.schedule, row, attempt, layout, source)
        record["practice"] = True
        timed = dataclasses.replace(
            p, trial=dataclasses.replace(p.trial, timeout_s=p.trial.practice_s)
        )
        self._fly(path, record, source, layout, PRACTICE_CONDITION, timed)
        return PracticeResult(path, read_trial(path, with_ticks=False).outcome, record)

    def _fly(
        self,
        path: Path,
        record: dict,
        source: InputSource,
        layout: Layout,
        condition: Condition,
        p: Protocol,
    ) -> dict | None:
        """Fly one attempt into a new log at path; returns the live link's summary (None for
        other input). p: the protocol the engine flies (the practice's own time limit)."""
        engine = make_engine(p, layout, condition)
        kernel.warm_up()  # the compiled tick loaded now, not on a live trial's first tick
        path.parent.mkdir(parents=True, exist_ok=True)
        record["engine"] = engine.kind
        link = None
        try:
            with _sigterm_as_interrupt(), _opened_log(path, record, p) as log:
                watching = [o.begin(record, p.control.dt_s, log.start_ns) for o in self.observers]
                with source.pacing():
                    fly(engine, source, (log, *watching), abort_after_s=p.live.abort_after_s)
                link = source.link_summary()
                if link is not None:
                    log.metadata("hsa.live", link)
        except OSError as exc:  # disk full, the folder made read-only mid-trial, ...
            self._record_as_found(path)
            raise HsaStudyError(
                f"{path.name}: could not be written ({exc.strerror or exc}); the attempt is kept "
                "as it is (incomplete) and the trial runs again as a new attempt"
            ) from None
        except BaseException:  # Ctrl-C, SIGTERM: the log closed as aborted
            self._record_as_found(path)
            raise
        return link

    def _record_as_found(self, path: Path) -> None:
        """Best effort: an attempt that ended badly goes into the manifest as it is (it is kept
        and reported either way, and settled by the next run). Practice is not in it."""
        if path.exists() and path.parent.name != PRACTICE_DIR:
            with suppress(OSError, HsaStudyError):
                self.index.record(path)


def run_trial(
    protocol: Protocol,
    ws: Workspace,
    participant: str,
    index: int,
    make_source: SourceFactory,
    again: bool = False,
    observers: Iterable[TrialObserver] = (),
) -> Path:
    """Run one scheduled trial as a new attempt and log it (a `ParticipantRun` of one trial).
    Returns the log's path."""
    with ParticipantRun(protocol, ws, participant, make_source, observers) as run:
        return run.fly(index, again).path


def scan_attempts(ws: Workspace, participant: str) -> list[Attempt]:
    """Every trial attempt on disk for a participant, judged (`ledger.AttemptIndex`)."""
    schedule = ws.read_schedule(participant) if ws.schedule_path(participant).exists() else None
    return AttemptIndex(ws, participant, schedule).attempts()


def pending_trials(ws: Workspace, participant: str) -> list[int]:
    """The scheduled trials of a participant without a complete attempt."""
    schedule = ws.read_schedule(participant)
    attempts = AttemptIndex(ws, participant, schedule).attempts()
    return [r["index"] for r in trial_status(schedule, attempts) if not r["done"]]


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
    """The attempt's log: a new file (never one that exists), made durable when it closes (fsync
    of the file and of its folder, also after an abort). A file that failed before it held
    anything is removed (it is not an attempt: no 0-byte files pile up when the disk is full)."""
    try:
        f = open(path, "xb")  # noqa: SIM115  (closed below, after its fsync)
    except FileExistsError:
        raise HsaStudyError(f"{path} exists already; nothing was overwritten") from None
    try:
        try:
            writer = TrialLogWriter(f, record, protocol.control.dt_s, summarize=MetricsSummary())
        except OSError:
            f.close()
            path.unlink(missing_ok=True)
            raise
        with writer:
            yield writer
    finally:
        if not f.closed:
            try:
                f.flush()
                os.fsync(f.fileno())
            finally:
                f.close()
    fsync_dir(path.parent)
