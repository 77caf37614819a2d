"""`hsastudy run`, `status`, `inspect`, `replay`."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, cast

import typer
from rich.markup import escape
from rich.table import Table

if TYPE_CHECKING:
    from hsastudy.cli.console import OperatorConsole
    from hsastudy.view.window import ParticipantView

from hsastudy.cli.common import InputKind, ProtocolOpt, RootOpt, StudyOpt, context, err, out
from hsastudy.errors import HsaStudyError
from hsastudy.study.attempts import attempt_status
from hsastudy.vocab import AttemptStatus


def run(
    participant: Annotated[str, typer.Argument(help="Participant id (S.. for synthetic).")],
    input_kind: Annotated[
        InputKind, typer.Option("--input", help="Where the stylus samples come from.")
    ] = InputKind.synthetic,
    recording: Annotated[Path | None, typer.Option(help="CSV or MCAP to replay.")] = None,
    trial: Annotated[
        int | None, typer.Option("--trial", min=1, help="Run this trial index.")
    ] = None,
    run_all: Annotated[bool, typer.Option("--all", help="Run every pending trial.")] = False,
    practice: Annotated[
        bool,
        typer.Option(
            "--practice",
            help="Fly the practice flight (no trees, no assistance; as often as wanted; never "
            "analysed).",
        ),
    ] = False,
    again: Annotated[bool, typer.Option(help="Re-run a complete trial as a new attempt.")] = False,
    seed: Annotated[int, typer.Option(min=0, help="Study seed of synthetic participants.")] = 1,
    device: Annotated[str, typer.Option(help="Live device bridge.")] = "udp://127.0.0.1:9870",
    allow_remote: Annotated[
        bool,
        typer.Option(help="Allow a non-loopback address for --device or --foxglove."),
    ] = False,
    wait_device: Annotated[
        float,
        typer.Option(
            min=0.0, max=3600.0, help="Live: seconds to wait for the device bridge, then exit 2."
        ),
    ] = 60.0,
    realtime: Annotated[
        bool, typer.Option(help="Fly recorded or synthetic input at wall-clock pace.")
    ] = False,
    foxglove: Annotated[
        str | None,
        typer.Option(
            metavar="[HOST:]PORT",
            help="Serve the trial live to Foxglove (WebSocket; loopback unless --allow-remote).",
        ),
    ] = None,
    view: Annotated[
        bool, typer.Option(help="Open the participant's view (a window; space bar inspects).")
    ] = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = None,
    study_dir: StudyOpt = None,
):
    """Run a participant's next pending trial (or --trial N, or --all, or --practice) and log
    it to MCAP.

    While it runs, a status console shows the trial (on a terminal a panel, otherwise one line
    per event of the log); --foxglove serves it live to Foxglove with the log's topics.
    """
    from hsastudy.runner import ParticipantRun

    ctx = context(study_dir, protocol, root)
    p, ws = ctx.protocol, ctx.ws
    prun = ParticipantRun(p, ws, participant)  # an id without a schedule is refused here
    if input_kind is InputKind.recorded and recording is None:
        raise typer.BadParameter("--input recorded needs --recording FILE.csv|FILE.mcap")
    if practice and (trial is not None or run_all or again):
        raise typer.BadParameter(
            "--practice flies the practice flight alone: no --trial/--all/--again"
        )
    if trial is not None:
        todo = [trial]
    elif practice:
        todo = []
    else:
        todo = prun.pending()
        if not todo:
            out.print(f"{participant}: every scheduled trial is complete")
            return
        todo = todo if run_all else todo[:1]
    source = InputChoice(input_kind, recording, seed, device, allow_remote, realtime, wait_device)
    with Flight(prun, source, foxglove, view) as flight, flight.held():
        note_kept_attempts(prun, todo)
        if practice:
            flight.practice()
        for index in todo:
            flight.trial(index, again=again)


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
            prun.make_source, live = _source(p, prun.participant, c.kind, c.recording, c.seed,
                                             c.device, c.allow_remote, c.realtime)  # fmt: skip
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


def _source(p, participant, input_kind, recording, seed, device, allow_remote, realtime):
    """(the source factory of each trial, the live input or None)."""
    from hsastudy import demo as study
    from hsastudy.inputs import Paced

    live = None
    if input_kind is InputKind.synthetic:
        make = study.synthetic_source(p, participant, seed)
    elif input_kind is InputKind.recorded:
        make = study.recorded_source(p, cast(Path, recording))  # (None is refused above)
    else:
        from hsastudy.inputs.live import LiveInput

        live = LiveInput(
            device, p.control.dt_s, p.live.device_timeout_s, allow_remote, p.stylus.workspace_m
        )

        def make(layout, row):
            live.restart()
            return live

    if realtime and live is None:
        unpaced = make

        def make(layout, row):
            return Paced(unpaced(layout, row), p.control.dt_s)

    return make, live


def _foxglove_stream(address: str, allow_remote: bool, paced: bool):
    from hsastudy.logs.livestream import LiveStream, parse_address

    stream = LiveStream(*parse_address(address, allow_remote))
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


def status(
    participant: Annotated[
        str | None, typer.Argument(help="One participant (default: all).")
    ] = None,
    protocol: ProtocolOpt = None,
    root: RootOpt = None,
    study: StudyOpt = None,
):
    """Trials done / pending / incomplete per participant, outcomes, questionnaires missing."""
    from hsastudy.ledger import study_indexes
    from hsastudy.study.attempts import practice_flights, trial_status
    from hsastudy.study.surveys import SurveyStore

    ctx = context(study, protocol, root)
    p, ws = ctx.protocol, ctx.ws
    store = SurveyStore(ws)
    ids = [participant] if participant else ws.participants()
    indexes = study_indexes(ws, ids)
    table = Table(
        "participant",
        "practice",
        "done",
        "pending",
        "kept attempts",
        "outcomes",
        "questionnaires missing",
    )
    for pid in ids:
        if pid not in indexes:
            table.add_row(pid, "–", "–", "no schedule", "", "", "")
            continue
        ix = indexes[pid]
        attempts = ix.attempts()
        rows = trial_status(cast(dict, ix.schedule), attempts)  # (study_indexes: scheduled)
        done = [r for r in rows if r["done"]]
        kept = [a for a in attempts if a.status != AttemptStatus.COMPLETE]
        outcomes: dict[str, int] = {}
        for r in done:
            outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
        unrecorded = [a for a in attempts if not a.recorded]
        flown = len(practice_flights(ws.participant_dir(pid)))
        table.add_row(
            pid,
            f"{flown} flown" if flown else "–",
            str(len(done)),
            str(len(rows) - len(done)),
            ", ".join(f"t{a.trial}a{a.attempt} {a.status}" for a in kept) or "–",
            ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())) or "–",
            ", ".join(_missing(store, pid, p.condition_names)) or "–",
        )
        if unrecorded or ix.manifest.problems:
            err.print(
                f"[yellow]note:[/] {pid}: {len(unrecorded)} log(s) not in its manifest"
                f"{'; ' + escape('; '.join(ix.manifest.problems)) if ix.manifest.problems else ''}"
                " (`hsastudy verify` says more; `verify --repair` re-admits them)"
            )
    out.print(table)


def _missing(store, participant: str, conditions: tuple[str, ...]) -> list[str]:
    """The questionnaires missing; a ranking counts only with every criterion answered."""
    from hsastudy.study.surveys import RANK_CRITERIA, ranking_complete

    gaps = store.missing(participant, conditions)
    rank = store.load(participant, "rank")
    if "rank" not in gaps and not ranking_complete(rank):
        answers = (rank or {}).get("answers")
        answered = (
            sum(bool(answers.get(c)) for c in RANK_CRITERIA) if isinstance(answers, dict) else 0
        )
        gaps.append(f"rank ({answered} of {len(RANK_CRITERIA)} criteria)")
    return gaps


def inspect(file: Annotated[Path, typer.Argument(help="A trial log (.mcap).")]):
    """Integrity, who, which condition, outcome, duration, metrics and tick count of a log."""
    from hsastudy.analysis.analyze import log_metrics
    from hsastudy.logs.mcaplog import read_trial

    log = read_trial(file)
    t = log.trial
    status, reason = attempt_status(log.complete, log.outcome, log.problem)
    out.print(f"{escape(str(file))}: {status}{' (' + escape(reason) + ')' if reason else ''}")
    out.print(
        ", ".join(
            f"{k} {escape(str(t.get(k, '?')))}"
            for k in ("participant", "condition", "block", "trial", "attempt")
        )
        + f", input {escape(str((t.get('input') or {}).get('kind', '?')))}"
    )
    out.print(f"outcome {log.outcome or 'none (no trial_end)'}, {log.n_ticks} ticks")
    if log.n_ticks:
        m = log_metrics(log)
        table = Table("metric", "value")
        for k, v in m.items():
            table.add_row(k, f"{v:.6g}" if isinstance(v, float) else str(v))
        out.print(table)
    if not log.complete:  # reported above; still an error for scripts that check the exit code
        raise HsaStudyError(
            f"{file}: truncated ({log.problem}); {log.n_ticks} ticks readable up "
            "to the last complete chunk"
        )


def replay(
    file: Annotated[Path, typer.Argument(help="A trial log (.mcap) to re-simulate.")],
    condition: Annotated[
        str | None, typer.Option(help="Another condition (counterfactual).")
    ] = None,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Write a new log.")] = None,
):
    """Re-simulate a log's recorded device input under its own or another condition."""
    from hsastudy.replay import replay_log

    result = replay_log(file, condition, output)
    line = f"replayed {result['ticks']} ticks under {result['condition']}: {result['outcome']}"
    if result["own_condition"]:
        line += (
            "; every logged position reproduced bit for bit"
            if result["identical"]
            else "; [red]positions differ from the log[/]"
        )
    out.print(line + (f"; wrote {escape(str(output))}" if output else ""))
