"""`hsastudy run`, `status`, `inspect`, `replay`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, cast

import typer
from rich.markup import escape
from rich.table import Table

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
    again: Annotated[bool, typer.Option(help="Re-run a complete trial as a new attempt.")] = False,
    seed: Annotated[int, typer.Option(min=0, help="Study seed of synthetic participants.")] = 1,
    device: Annotated[str, typer.Option(help="Live device bridge.")] = "udp://127.0.0.1:9870",
    allow_remote: Annotated[
        bool,
        typer.Option(help="Allow a non-loopback address for --device or --foxglove."),
    ] = False,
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
    """Run a participant's next pending trial (or --trial N, or --all) and log it to MCAP.

    While it runs, a status console shows the trial (on a terminal a panel, otherwise one line
    per event); --foxglove serves it live to Foxglove with the log's topics.
    """
    from hsastudy.runner import ParticipantRun

    ctx = context(study_dir, protocol, root)
    p, ws = ctx.protocol, ctx.ws
    prun = ParticipantRun(p, ws, participant)  # an id without a schedule is refused here
    if input_kind is InputKind.recorded and recording is None:
        raise typer.BadParameter("--input recorded needs --recording FILE.csv|FILE.mcap")
    for a in prun.attempts():
        if a.status != AttemptStatus.COMPLETE:
            err.print(
                f"[yellow]note:[/] {escape(a.path.name)} is {a.status}"
                f"{' (' + escape(a.problem) + ')' if a.problem else ''}; kept, "
                "the trial runs again as a new attempt"
            )
    if trial is not None:
        todo = [trial]
    else:
        todo = prun.pending()
        if not todo:
            out.print(f"{participant}: every scheduled trial is complete")
            return
        todo = todo if run_all else todo[:1]
    prun.make_source, live = _source(p, participant, input_kind, recording, seed, device,
                                     allow_remote, realtime)  # fmt: skip

    from hsastudy.board import TrialBoard
    from hsastudy.cli.console import OperatorConsole

    stream, board, window = None, None, None
    try:
        if foxglove is not None:
            stream = _foxglove_stream(foxglove, allow_remote, paced=realtime or live is not None)
        board = TrialBoard(None if live is None else live.stats_counters)
        console = OperatorConsole(board.board, prun.n_trials, p.trial.timeout_s)
        board.readers.append(console)
        if view:
            from hsastudy.inputs import KeyboardInspect
            from hsastudy.view.camera import Camera
            from hsastudy.view.window import ParticipantView

            window = ParticipantView(board.board, Camera.from_protocol(p), p.view.fps)
            board.readers.append(window)
            if live is not None:  # the space bar inspects, as in the paper
                with_keys = prun.make_source

                def make(layout, row):
                    return KeyboardInspect(with_keys(layout, row), window.keys)

                prun.make_source = make
        prun.observers = (board,) if stream is None else (board, stream)
        with prun:
            for a in prun.settled:
                err.print(
                    f"[yellow]note:[/] {escape(a.path.name)} ({a.status}) was not in the "
                    "manifest: re-admitted (its own header, CRCs and schedule agree)"
                )
            for index in todo:
                result = prun.fly(index, again=again)
                console.shown()
                if result.link is not None:
                    _print_link(result.link)
                out.print(
                    f"{participant} trial {index}: {result.attempt.outcome} -> "
                    f"{escape(str(result.path))}"
                )
                if window is not None:
                    out.print(f"participant view: {window.frames_per_second():.0f} frames/s")
    finally:
        if board is not None:
            board.close()
        if stream is not None:
            stream.close()
        if live is not None:
            live.close()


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
        "WebSocket; layout: hsastudy/foxglove_layout.json)"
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
        f"dropped {st['malformed'] + st['wrong_version'] + st['out_of_order']}"
        f" bad packets, {st['pauses']} pauses"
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
    from hsastudy.runner import trial_status
    from hsastudy.study.surveys import SurveyStore

    ctx = context(study, protocol, root)
    p, ws = ctx.protocol, ctx.ws
    store = SurveyStore(ws)
    ids = [participant] if participant else ws.participants()
    indexes = study_indexes(ws, ids)
    table = Table(
        "participant", "done", "pending", "kept attempts", "outcomes", "questionnaires missing"
    )
    for pid in ids:
        if pid not in indexes:
            table.add_row(pid, "–", "no schedule", "", "", "")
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
        table.add_row(
            pid,
            str(len(done)),
            str(len(rows) - len(done)),
            ", ".join(f"t{a.trial}a{a.attempt} {a.status}" for a in kept) or "–",
            ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())) or "–",
            ", ".join(store.missing(pid, p.condition_names)) or "–",
        )
        if unrecorded or ix.manifest.problems:
            err.print(
                f"[yellow]note:[/] {pid}: {len(unrecorded)} log(s) not in its manifest"
                f"{'; ' + escape('; '.join(ix.manifest.problems)) if ix.manifest.problems else ''}"
                " (`hsastudy verify` says more; `verify --repair` re-admits them)"
            )
    out.print(table)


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
