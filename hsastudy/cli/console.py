"""The operator's status console during `hsastudy run`: what the trial is doing, as it flies.

On a terminal: a rich panel refreshed REFRESH_HZ times a second, drawn by a separate process
that reads the trial's `status.StatusBoard` (shared memory), so drawing it costs the control
loop nothing (no lock, no shared interpreter). Otherwise (stdout a pipe or a file): one plain
line per event (start, target inspected, contact, pause, resume, end), from a thread that polls
the board the same way. The condition is shown: this is the operator's screen, never the
participant's.
"""

from __future__ import annotations

import math
import multiprocessing
import multiprocessing.queues
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import asdict

from rich.console import Console
from rich.live import Live
from rich.panel import Panel
from rich.table import Table

from hsastudy.board import Snapshot, StatusBoard, TrialInfo

REFRESH_HZ = 4.0
RATE_WINDOW_S = 1.0  # the link's sample rate: samples accepted over at least this long
POLL_S = 0.05  # plain lines: how often the board is looked at
READY_TIMEOUT_S = 30.0  # the longest a run waits for the panel's process before flying anyway
PAUSE_TEXT = "device lost: trial paused, force zero, UAV holding position"


def _head(info: TrialInfo, snap: Snapshot) -> str:
    return f"{info.participant} trial {info.trial}/{info.n_trials} [{snap.t_s:6.1f} s]"


def plain_lines(info: TrialInfo, before: Snapshot | None, now: Snapshot) -> list[str]:
    """The event lines between two snapshots of one trial (before None: it has just begun)."""
    head = _head(info, now)
    lines = []
    if before is None:
        lines.append(
            f"{head} started: block {info.block}, {info.condition}, attempt {info.attempt}, "
            f"{info.input} input, targets 0/{info.targets}"
        )
        before = Snapshot(**{**asdict(now), "inspected": 0, "contacts": 0, "wall_contacts": 0,
                             "paused": False, "ended": False})  # fmt: skip
    if now.inspected > before.inspected:
        lines.append(f"{head} target inspected: targets {now.inspected}/{info.targets}")
    if now.contacts > before.contacts:
        lines.append(f"{head} trunk contact: {now.contacts} so far")
    if now.wall_contacts > before.wall_contacts:
        lines.append(f"{head} wall contact: {now.wall_contacts} so far")
    if now.paused and not before.paused:
        lines.append(f"{head} {PAUSE_TEXT}")
    if before.paused and not now.paused and not now.ended:
        lines.append(f"{head} device regained: trial resumed")
    if now.ended and not before.ended:
        lines.append(
            f"{head} ended: {now.outcome}, targets {now.inspected}/{info.targets}, "
            f"{now.contacts} trunk contacts"
        )
    return lines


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
            f"{rate}, newest sample {age} old, {snap.lost} lost, {snap.rejected} rejected, "
            f"{snap.overruns} overruns of {snap.ticks} ticks",
        )
    if snap.paused:
        grid.add_row("[red]PAUSED[/]", f"[red]{PAUSE_TEXT} (pause {snap.pauses})[/]")
    if snap.ended:
        grid.add_row("outcome", snap.outcome)
    return Panel(grid, title="hsastudy run", expand=False)


def watch(board: StatusBoard, infos, on_terminal: bool, console: Console) -> None:
    """The console's loop, until the board says closing: infos yields (generation, TrialInfo)
    pairs as trials begin (a queue); draws panels or prints lines; writes `shown` when the end
    of a trial has been shown."""
    known: dict[int, TrialInfo] = {}
    shown_gen, before, live = 0, None, None
    last_rate: tuple[float, float] | None = None  # (link_wall_s, accepted) a second ago
    rate = None
    period = 1.0 / REFRESH_HZ if on_terminal else POLL_S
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
            if on_terminal:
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
            else:
                for line in plain_lines(info, before, snap):
                    console.print(line, markup=False, highlight=False, soft_wrap=True)
                before = snap
            if snap.ended:
                if live is not None:
                    live.stop()
                    live = None
                shown_gen, before = snap.trial, None
                board.set("shown", shown_gen)
        if snap.closing:
            if live is not None:
                live.stop()
            return
        time.sleep(period)


def _watch_process(board_name: str, infos, parent_pid: int, devnull: bool, ready) -> None:
    """The terminal console's process: leaves Ctrl-C to the run, ends with it; sets ready once
    it is attached to the board (its imports done)."""
    from hsastudy.workers import end_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    end_with_parent(parent_pid)
    board = StatusBoard(board_name)
    file = open(os.devnull, "w") if devnull else sys.stdout  # noqa: SIM115
    ready.set()
    try:
        watch(board, infos, True, Console(file=file, force_terminal=True))
    finally:
        board.close()


class OperatorConsole:
    """The console of one `run`, a reader of its `status.TrialBoard` (which closes it).

    on_terminal: draw the panel (default: whether stdout is a terminal); devnull: draw it into
    nothing (benchmarks).
    """

    def __init__(
        self,
        board: StatusBoard,
        n_trials: int,
        timeout_s: float,
        on_terminal: bool | None = None,
        devnull: bool = False,
    ):
        self.board = board
        self.n_trials = n_trials
        self.timeout_s = timeout_s
        self.on_terminal = sys.stdout.isatty() if on_terminal is None else on_terminal
        # a process on a terminal (the panel must not stall the trial), else a thread
        self.infos: multiprocessing.queues.Queue | queue.Queue
        self._worker: multiprocessing.process.BaseProcess | threading.Thread
        ready = None
        if self.on_terminal:
            ctx = multiprocessing.get_context("spawn")
            self.infos = ctx.Queue()
            ready = ctx.Event()
            self._worker = ctx.Process(
                target=_watch_process,
                args=(board.name, self.infos, os.getpid(), devnull, ready),
                daemon=True,
            )
        else:
            from hsastudy.cli.common import out

            self.infos = queue.Queue()
            self._worker = threading.Thread(
                target=watch, args=(board, self.infos, False, out), daemon=True
            )
        self._worker.start()
        if ready is not None:  # the operator's panel is up before any trial flies (its process
            ready.wait(READY_TIMEOUT_S)  # imports take seconds on a loaded machine)

    def announce(self, generation: int, record: dict) -> None:
        self.infos.put((generation, TrialInfo.from_record(record, self.n_trials, self.timeout_s)))

    def shown(self, timeout_s: float = 1.0) -> None:
        """Wait (at most timeout_s) until the console has shown the end of the last trial, so
        what is printed next comes after it."""
        deadline = time.monotonic() + timeout_s
        want = self.board.get("trial")
        while self.board.get("shown") < want and time.monotonic() < deadline:
            time.sleep(0.01)

    def close(self) -> None:
        """(The board says closing first: `TrialBoard.close`.)"""
        self._worker.join(timeout=3.0)
        if isinstance(self._worker, multiprocessing.process.BaseProcess):
            if self._worker.is_alive():
                self._worker.terminate()
                self._worker.join(timeout=1.0)
        if isinstance(self.infos, multiprocessing.queues.Queue):
            self.infos.close()
