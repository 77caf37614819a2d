"""The operator's status console during `hsastudy run`: what the trial is doing, as it flies.

On a terminal: a rich panel refreshed REFRESH_HZ times a second, drawn by a separate process
that reads the trial's `status.StatusBoard` (shared memory), so drawing it costs the control
loop nothing (no lock, no shared interpreter). Otherwise (stdout a pipe or a file): one plain
line per event of the log (`EventLines`), in order, with the event's own trial clock. The
condition is shown: this is the operator's screen, never the participant's.
"""

from __future__ import annotations

import math
import multiprocessing
import multiprocessing.queues
import os
import queue
import signal
import sys
import time
from collections.abc import Callable

from rich.console import Console
from rich.live import Live
from rich.panel import Panel
from rich.table import Table

from hsastudy.board import Snapshot, StatusBoard, TrialInfo
from hsastudy.records import Event
from hsastudy.vocab import EventKind, Outcome

REFRESH_HZ = 4.0
RATE_WINDOW_S = 1.0  # the link's sample rate: samples accepted over at least this long
READY_TIMEOUT_S = 30.0  # the longest a run waits for the panel's process before flying anyway
PAUSE_TEXT = "device lost: trial paused, force zero, UAV holding position"


class EventLines:
    """The plain console (stdout a pipe or a file): one line per event of the trial, in order,
    each with the event's own trial clock (s), as the log has it. A `runner.TrialObserver`: the
    trial loop hands every event to the sink it returns, so no event is merged with another or
    stamped with a later clock (the terminal's panel is drawn from the board, as of some tick).

    write: where each line goes (default: the command's stdout, flushed per line).
    """

    def __init__(self, n_trials: int, timeout_s: float, write: Callable[[str], None] | None = None):
        self.n_trials, self.timeout_s = n_trials, timeout_s
        self.write = write or _print_plain

    def begin(self, record: dict, dt_s: float, start_ns: int) -> TrialLines:
        info = TrialInfo.from_record(record, self.n_trials, self.timeout_s)
        lines = TrialLines(info, self.write, practice=bool(record.get("practice")))
        what = "" if lines.practice else f"block {info.block}, {info.condition}, "
        self.write(
            f"{lines.head} {what}attempt {info.attempt}, {info.input} input, {info.targets} "
            "targets: waiting for the first command"
        )
        return lines


def _print_plain(line: str) -> None:
    from hsastudy.cli.common import out

    out.print(line, markup=False, highlight=False, soft_wrap=True)
    out.file.flush()


class TrialLines:
    """The `sim.TickSink` of `EventLines` for one trial (or a practice flight): ticks are
    ignored, each event is a line (`line`)."""

    def __init__(self, info: TrialInfo, write: Callable[[str], None], practice: bool = False):
        self.info, self.write, self.practice = info, write, practice
        self.head = (
            f"{info.participant} practice flight"
            if practice
            else f"{info.participant} trial {info.trial}/{info.n_trials}"
        )
        self.inspected = self.contacts = self.wall_contacts = self.infeasible = 0

    def tick(self, tick, extra: dict | None = None) -> None:
        pass

    def event(self, event: Event) -> None:
        text = self.line(event)
        if text is not None:
            self.write(f"{self.head} [{event.t_s:7.2f} s] {text}")

    def line(self, event: Event) -> str | None:
        """What an event says (None: a filter_infeasible tick, counted for the end line)."""
        kind, data, n = event.kind, event.data, self.info.targets
        if kind == EventKind.TRIAL_START:
            return "started: the first velocity command"
        if kind == EventKind.INSPECT:
            self.inspected += 1
            how = " (space bar)" if data.get("source") == "keyboard" else ""
            return f"target inspected{how}: targets {self.inspected}/{n}"
        if kind == EventKind.CONTACT_BEGIN:
            self.contacts += 1
            return f"trunk contact {self.contacts} begins"
        if kind == EventKind.CONTACT_END:
            return f"trunk contact {self.contacts} ends"
        if kind == EventKind.WALL_CONTACT_BEGIN:
            self.wall_contacts += 1
            return f"wall contact {self.wall_contacts} begins"
        if kind == EventKind.WALL_CONTACT_END:
            return f"wall contact {self.wall_contacts} ends"
        if kind == EventKind.CRASH:
            return f"crash into a trunk at {data.get('normal_speed_mps', math.nan):.2f} m/s"
        if kind == EventKind.FILTER_INFEASIBLE:
            self.infeasible += 1
            return None
        if kind == EventKind.DEVICE_LOST:
            return PAUSE_TEXT
        if kind == EventKind.DEVICE_REGAINED:
            return "device regained: trial resumed"
        if kind == EventKind.TRIAL_END:
            reason = f" ({data['reason']})" if data.get("reason") else ""
            braked = f", {self.infeasible} braking ticks" if self.infeasible else ""
            return (
                f"ended: {data.get('outcome', Outcome.ABORTED)}{reason}, targets "
                f"{self.inspected}/{n}, {self.contacts} trunk contacts, {self.wall_contacts} wall "
                f"contacts{braked}"
            )
        return str(kind)


def panel(info: TrialInfo, snap: Snapshot, rate_hz: float | None) -> Panel:
    """The console's panel for one moment of a trial."""
    grid = Table.grid(padding=(0, 2))
    grid.add_column(style="bold")
    grid.add_column()
    grid.add_row("participant", info.participant)
    grid.add_row(
        "trial",
        f"{info.trial} of {info.n_trials} (attempt {info.attempt}), block {info.block}, "
        f"condition {info.condition}, {info.input} input",
    )
    grid.add_row("clock", f"{snap.t_s:.1f} s of {info.timeout_s:.0f} s")
    grid.add_row("targets", f"{snap.inspected}/{info.targets}")
    grid.add_row("contacts", f"{snap.contacts} trunk, {snap.wall_contacts} wall")
    if info.input == "live":
        age = "–" if math.isnan(snap.sample_age_s) else f"{1e3 * snap.sample_age_s:.1f} ms"
        rate = "–" if rate_hz is None else f"{rate_hz:.0f} Hz"
        grid.add_row(
            "link",
            f"{rate}, newest sample {age} old, {snap.lost} lost, {snap.rejected} rejected "
            f"({snap.foreign} from other senders), {snap.overruns} overruns of {snap.ticks} "
            "ticks",
        )
    if snap.foreign:
        grid.add_row(
            "[yellow]senders[/]",
            f"[yellow]{snap.foreign} datagrams from senders that do not hold the link: refused[/]",
        )
    if snap.paused:
        grid.add_row("[red]PAUSED[/]", f"[red]{PAUSE_TEXT} (pause {snap.pauses})[/]")
    if snap.ended:
        grid.add_row("outcome", snap.outcome)
    return Panel(grid, title="hsastudy run", expand=False)


def watch(board: StatusBoard, infos, console: Console) -> None:
    """The panel's loop, until the board says closing: infos yields (generation, TrialInfo)
    pairs as trials begin (a queue); writes `shown` when the end of a trial has been shown."""
    known: dict[int, TrialInfo] = {}
    shown_gen, live = 0, None
    last_rate: tuple[float, float] | None = None  # (link_wall_s, accepted) a second ago
    rate = None
    while True:
        while True:
            try:
                gen, info = infos.get_nowait()
            except queue.Empty:
                break
            known[gen] = info
        snap = board.read()
        info = known.get(snap.trial)
        if info is not None and snap.trial > shown_gen:
            if live is None:
                live = Live(console=console, auto_refresh=False, transient=False)
                live.start()
                last_rate, rate = None, None
            if last_rate is None:
                last_rate = (snap.link_wall_s, snap.accepted)
            elif snap.link_wall_s - last_rate[0] >= RATE_WINDOW_S:
                rate = (snap.accepted - last_rate[1]) / (snap.link_wall_s - last_rate[0])
                last_rate = (snap.link_wall_s, snap.accepted)
            live.update(panel(info, snap, rate), refresh=True)
            if snap.ended:
                live.stop()
                live = None
                shown_gen = snap.trial
                board.set("shown", shown_gen)
        if snap.closing:
            if live is not None:
                live.stop()
            return
        time.sleep(1.0 / REFRESH_HZ)


def _watch_process(board_name: str, infos, parent_pid: int, devnull: bool, ready) -> None:
    """The panel's process: leaves Ctrl-C to the run, ends with it; sets ready once it is
    attached to the board (its imports done)."""
    from hsastudy.workers import end_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    end_with_parent(parent_pid)
    board = StatusBoard(board_name)
    file = open(os.devnull, "w") if devnull else sys.stdout  # noqa: SIM115
    ready.set()
    try:
        watch(board, infos, Console(file=file, force_terminal=True))
    finally:
        board.close()


class OperatorConsole:
    """The terminal's panel during one `run`, a reader of its `status.TrialBoard` (which closes
    it), drawn by a process of its own (the panel must never stall the trial).

    devnull: draw it into nothing (benchmarks).
    """

    def __init__(self, board: StatusBoard, n_trials: int, timeout_s: float, devnull: bool = False):
        self.board = board
        self.n_trials = n_trials
        self.timeout_s = timeout_s
        ctx = multiprocessing.get_context("spawn")
        self.infos: multiprocessing.queues.Queue = ctx.Queue()
        ready = ctx.Event()
        self._worker = ctx.Process(
            target=_watch_process,
            args=(board.name, self.infos, os.getpid(), devnull, ready),
            daemon=True,
        )
        self._worker.start()
        # the operator's panel is up before any trial flies (its process's imports take
        # seconds on a loaded machine)
        ready.wait(READY_TIMEOUT_S)

    def announce(self, generation: int, record: dict) -> None:
        self.infos.put((generation, TrialInfo.from_record(record, self.n_trials, self.timeout_s)))

    def shown(self, timeout_s: float = 1.0) -> None:
        """Wait (at most timeout_s) until the panel has shown the end of the last trial, so
        what is printed next comes after it."""
        deadline = time.monotonic() + timeout_s
        want = self.board.get("trial")
        while self.board.get("shown") < want and time.monotonic() < deadline:
            time.sleep(0.01)

    def close(self) -> None:
        """(The board says closing first: `TrialBoard.close`.)"""
        self._worker.join(timeout=3.0)
        if self._worker.is_alive():
            self._worker.terminate()
            self._worker.join(timeout=1.0)
        self.infos.close()
