"""`hsastudy run`, `status`, `inspect`, `replay`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, cast

import typer
from rich.markup import escape
from rich.table import Table

from hsastudy.cli.common import (
    InputKind,
    ProtocolOpt,
    RealtimeOpt,
    RootOpt,
    StudyOpt,
    WaitDeviceOpt,
    context,
    err,
    out,
)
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
    wait_device: WaitDeviceOpt = 60.0,
    realtime: RealtimeOpt = False,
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
    from hsastudy.cli.flight import Flight, InputChoice, note_kept_attempts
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
    from hsastudy.analysis.metrics import log_metrics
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
