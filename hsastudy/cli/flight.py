"""Flying trials from the command line: what `run` and `session` set up once around a
`runner.ParticipantRun` (the input source, the operator's console, the participant's view, the
live Foxglove stream) and the lines they print about each attempt."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

from rich.markup import escape

from hsastudy.cli.common import InputKind, err, out
from hsastudy.errors import HsaStudyError
from hsastudy.vocab import AttemptStatus

if TYPE_CHECKING:
    from hsastudy.cli.console import OperatorConsole
    from hsastudy.view.window import ParticipantView


@dataclass(frozen=True)
class InputChoice:
    """Where a run's stylus samples come from, as the command line gave it."""

    kind: InputKind
    recording: Path | None = None
    seed: int = 1
    device: str = "udp://127.0.0.1:9870"
    allow_remote: bool = False
    realtime: bool = False
    wait_device_s: float = 60.0  # live: how long a trial waits for the bridge's hello (ours)


def note_kept_attempts(prun, todo: list[int]) -> None:
    """Mention, once, each kept attempt (aborted, incomplete, ...) of a trial about to fly again:
    an attempt that a later complete one superseded is history, not news."""
    done = {a.trial for a in prun.attempts() if a.status == AttemptStatus.COMPLETE}
    for a in prun.attempts():
        if a.status != AttemptStatus.COMPLETE and a.trial in todo and a.trial not in done:
            err.print(
                f"[yellow]note:[/] {escape(a.path.name)} is {a.status}"
                f"{' (' + escape(a.problem) + ')' if a.problem else ''}; kept, "
                "the trial runs again as a new attempt"
            )


class Flight:
    """What a command that flies trials sets up once around a `ParticipantRun`: the input
    source, the operator's console (a panel on a terminal, else `console.EventLines`), the
    participant's view, the live Foxglove stream, for as long as it is entered. `trial` and
    `practice` fly one attempt each (holding the participant's lock, `held`) and print its
    result line."""

    def __init__(self, prun, choice: InputChoice, foxglove: str | None, view: bool):
        self.prun, self.choice, self.foxglove, self.view = prun, choice, foxglove, view
        self.stack = ExitStack()
        self.live = None
        self.window: ParticipantView | None = None
        self.console: OperatorConsole | None = None

    def __enter__(self) -> Flight:
        from hsastudy.board import TrialBoard
        from hsastudy.cli.console import EventLines, OperatorConsole

        prun, c, p = self.prun, self.choice, self.prun.protocol
        try:
            prun.make_source, live = _source(p, prun.participant, c)
            self.live = live
            if live is not None:
                self.stack.callback(live.close)
            stream = None
            if self.foxglove is not None:
                stream = _foxglove_stream(self.foxglove, c.allow_remote,
                                          paced=c.realtime or live is not None)  # fmt: skip
                self.stack.callback(stream.close)
            board = TrialBoard(None if live is None else live.stats_counters)
            self.stack.callback(board.close)
            observers: list = [board]
            if sys.stdout.isatty():
                self.console = OperatorConsole(board.board, prun.n_trials, p.trial.timeout_s)
                board.readers.append(self.console)
            else:
                observers.append(EventLines(prun.n_trials, p.trial.timeout_s))
            if self.view:
                self.window = _open_view(prun, board, p, live is not None)
            if stream is not None:
                observers.append(stream)
            prun.observers = tuple(observers)
        except BaseException:
            self.stack.close()
            raise
        return self

    @contextmanager
    def held(self) -> Iterator[None]:
        """The participant's lock held (`runner.ParticipantRun`), if it is not held already;
        notes the logs it re-admitted to the manifest."""
        if self.prun.held:
            yield
            return
        with self.prun:
            for a in self.prun.settled:
                err.print(
                    f"[yellow]note:[/] {escape(a.path.name)} ({a.status}) was not in the "
                    "manifest: re-admitted (its own header, CRCs and schedule agree)"
                )
            yield

    def __exit__(self, *exc) -> None:
        self.stack.close()

    def trial(self, index: int, again: bool = False):
        """Fly one scheduled trial; prints and returns its `runner.TrialResult`."""
        self._device_ready()
        with self.held():
            result = self.prun.fly(index, again=again)
        self._after(result.link)
        out.print(
            f"{self.prun.participant} trial {index}: {result.attempt.outcome} -> "
            f"{escape(str(result.path))}",
            soft_wrap=True,
        )
        return result

    def practice(self):
        """Fly the practice flight once; prints and returns its `runner.PracticeResult`."""
        self._device_ready()
        with self.held():
            result = self.prun.fly_practice()
        self._after(None)
        out.print(
            f"{self.prun.participant} practice flight: {result.outcome} -> "
            f"{escape(str(result.path))}",
            soft_wrap=True,
        )
        return result

    def _device_ready(self) -> None:
        """With live input, a trial starts only once a device bridge holds the link: wait for
        its hello (at most `choice.wait_device_s`), else refuse with nothing flown."""
        live, wait = self.live, self.choice.wait_device_s
        if live is None or live.linked:
            return
        err.print(
            f"waiting for the device bridge at {live.url} (at most {wait:g} s): start it, "
            f"e.g. `hsastudy device touch --port {live.port}` or `hsastudy device fake --port "
            f"{live.port}`"
        )
        if not live.wait_for_bridge(wait):
            raise HsaStudyError(
                f"no device bridge said hello at {live.url} in {wait:g} s: nothing was flown "
                "(is the bridge running, with this port?)"
            )
        err.print(f"device bridge linked (session {live.session})")

    def _after(self, link: dict | None) -> None:
        if self.console is not None:
            self.console.shown()
        if link is not None:
            _print_link(link)
        if self.window is not None:
            out.print(f"participant view: {self.window.frames_per_second():.0f} frames/s")


def _open_view(prun, board, p, live: bool):
    """The participant's window, a reader of the board; with live input the space bar
    inspects, as in the paper."""
    from hsastudy.inputs import KeyboardInspect
    from hsastudy.view.camera import Camera
    from hsastudy.view.window import ParticipantView

    window = ParticipantView(board.board, Camera.from_protocol(p), p.view.fps)
    board.readers.append(window)
    if live:
        with_keys = prun.make_source

        def make(layout, row):
            return KeyboardInspect(with_keys(layout, row), window.keys)

        prun.make_source = make
    return window


def _source(p, participant: str, c: InputChoice):
    """(the source factory of each trial, the live input or None)."""
    from hsastudy import demo as study
    from hsastudy.inputs import Paced

    live = None
    if c.kind is InputKind.synthetic:
        make = study.synthetic_source(p, participant, c.seed)
    elif c.kind is InputKind.recorded:
        make = study.recorded_source(p, cast(Path, c.recording))  # (None is refused before)
    else:
        from hsastudy.inputs.live import LiveInput

        live = LiveInput(
            c.device, p.control.dt_s, p.live.device_timeout_s, c.allow_remote,
            p.stylus.workspace_m,
        )  # fmt: skip
        if c.allow_remote:
            from hsastudy.inputs.live.wire import parse_url
            from hsastudy.netaddr import interfaces_bound

            ip, port = parse_url(c.device, allow_remote=True)
            err.print(f"listening for the device on {interfaces_bound(ip)}, port {port}")

        def make(layout, row):
            live.restart()
            return live

    if c.realtime and live is None:
        unpaced = make

        def make(layout, row):
            return Paced(unpaced(layout, row), p.control.dt_s)

    return make, live


def _foxglove_stream(address: str, allow_remote: bool, paced: bool):
    from hsastudy.logs.livestream import LiveStream, parse_address

    ip, port = parse_address(address, allow_remote)
    stream = LiveStream(ip, port)
    if allow_remote:
        from hsastudy.netaddr import interfaces_bound

        err.print(f"the Foxglove stream listens on {interfaces_bound(ip)}")
    err.print(
        f"serving the trial to Foxglove at {stream.url} (open connection: Foxglove "
        "WebSocket; layout: the study folder's foxglove_layout.json, which init copies)"
    )
    if not paced:
        err.print("[yellow]note:[/] without --realtime the trial flies faster than real time")
    return stream


def _print_link(st: dict) -> None:
    p99 = st["p99_tick_ms"]
    out.print(
        f"live link: {st['ticks']} ticks (+{st['paused_ticks']} paused), {st['overruns']} overruns "
        f"({st['overrun_pct']:.3f} %), p99 tick "
        f"{'–' if p99 is None else f'{p99:.3f}'} ms, {st['lost']} lost, "
        f"{st['rejected']} rejected ({st['foreign']} from foreign senders), {st['pauses']} pauses"
    )
