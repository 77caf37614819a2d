"""`hsastudy session`: a participant's whole session, step by step, resumable (`procedure`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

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
from hsastudy.vocab import ParticipantKind

# an attempt that does not complete (aborted: the input ended, the device was lost too long) is
# flown again as a new attempt; without a person to decide, this many in a row stop the session
MAX_UNATTENDED_ATTEMPTS = 3


def session(
    participant: Annotated[str, typer.Argument(help="Participant id (S.. for synthetic).")],
    input_kind: Annotated[
        InputKind | None,
        typer.Option(
            "--input",
            help="Who flies: live (a person at the device; the default for P.. ids) or "
            "synthetic (the pilot; the default for S.. ids).",
        ),
    ] = None,
    recording: Annotated[Path | None, typer.Option(help="CSV or MCAP to replay.")] = None,
    device: Annotated[str, typer.Option(help="Live device bridge.")] = "udp://127.0.0.1:9870",
    allow_remote: Annotated[
        bool, typer.Option(help="Allow a non-loopback address for --device or --foxglove.")
    ] = False,
    view: Annotated[
        bool,
        typer.Option(help="Keep the participant's window open for the session (space inspects)."),
    ] = False,
    foxglove: Annotated[
        str | None,
        typer.Option(metavar="[HOST:]PORT", help="Serve each trial live to Foxglove."),
    ] = None,
    wait_device: WaitDeviceOpt = 60.0,
    realtime: RealtimeOpt = False,
    skip: Annotated[
        str | None,
        typer.Option(
            metavar="STEP",
            help="Record a stuck step as skipped (with --reason) and stop: consent, "
            "instruction, practice, trial-N, tlx-B, post-B, ranking.",
        ),
    ] = None,
    reason: Annotated[str | None, typer.Option(help="Why the step is skipped.")] = None,
    protocol: ProtocolOpt = None,
    root: RootOpt = None,
    study: StudyOpt = None,
):
    """Walk the experimenter and the participant through the whole session in the paper's
    order: consent, instruction, practice, each block's trials followed by the NASA-TLX and the
    post-condition survey, the final rankings. Each step is recorded as it completes (the
    participant's session.jsonl); run it again after any interruption and it resumes at the
    first unfinished step.

    With --input live the experimenter starts each step (Enter; s skips it with a reason, q
    stops); the questionnaires are typed on this screen and never name a condition. With
    --input synthetic the pilot flies and answers, with no prompt at all.
    """
    from hsastudy.cli.flight import Flight, InputChoice
    from hsastudy.procedure import ParticipantSession, StepKind
    from hsastudy.runner import ParticipantRun
    from hsastudy.study.schedule import participant_kind
    from hsastudy.study.surveys import SurveyStore
    from hsastudy.vocab import AttemptStatus

    ctx = context(study, protocol, root)
    p, ws = ctx.protocol, ctx.ws
    prun = ParticipantRun(p, ws, participant)
    psession = ParticipantSession(prun, SurveyStore(ws))
    if skip is not None:
        _skip(psession, skip, reason)
        return
    if reason is not None:
        raise typer.BadParameter("--reason goes with --skip STEP")
    if input_kind is None:
        input_kind = InputKind.synthetic if participant.startswith("S") else InputKind.live
    if input_kind is InputKind.recorded and recording is None:
        raise typer.BadParameter("--input recorded needs --recording FILE.csv|FILE.mcap")
    attended = input_kind is InputKind.live
    person = participant_kind(participant) is ParticipantKind.REAL
    seed = int(prun.schedule.get("study_seed", 1))
    choice = InputChoice(input_kind, recording, seed, device, allow_remote, realtime, wait_device)
    n = psession.n_blocks
    tries: dict[str, int] = {}
    found = psession.reconcile()
    if found:
        out.print(f"{participant}: recorded as found on resume: {', '.join(found)}")
    with Flight(prun, choice, foxglove, view) as flight:
        while (step := psession.next()) is not None:
            what = step.describe(n)
            out.print(f"[bold]{participant} next: {what}[/]")
            if step.kind is StepKind.CONSENT:
                # a person is always asked, whatever flies (a recording too); a pilot consents
                given = _ask_consent() if attended or person else True
                psession.journal.record(step.key, "consent", answer="yes" if given else "no")
                if not given:
                    out.print(f"{participant}: consent not given; recorded, nothing was flown")
                    raise typer.Exit(1)
                out.print(f"{participant}: consent given (recorded with the time)")
                continue
            if attended:
                go = _start(psession, step, what)
                if go is None:
                    continue  # skipped, with its reason
                if not go:
                    out.print(f"{participant}: stopped before {what}; run it again to resume")
                    return
            if step.kind is StepKind.INSTRUCTION:
                psession.journal.record(step.key, "done")
            elif step.kind is StepKind.PRACTICE:
                flights = []
                while True:
                    flights.append(flight.practice().path.name)
                    if not attended or not _yes("Fly the practice flight again?"):
                        break
                psession.journal.record(step.key, "done", logs=flights)
            elif step.kind is StepKind.TRIAL:
                result = flight.trial(int(step.trial or 0))
                entry = {"log": result.path.name, "outcome": result.attempt.outcome}
                if result.attempt.status == AttemptStatus.COMPLETE:
                    psession.journal.record(step.key, "done", **entry)
                else:
                    psession.journal.record(step.key, "attempt", **entry)
                    tries[step.key] = tries.get(step.key, 0) + 1
                    if not attended and tries[step.key] >= MAX_UNATTENDED_ATTEMPTS:
                        raise HsaStudyError(
                            f"{participant} {step.key}: {tries[step.key]} attempts in a row did "
                            "not complete; see them with `hsastudy status`, then run the session "
                            f"again, or skip it: --skip {step.key} --reason TEXT"
                        )
            else:
                _questionnaire(psession, step, attended, seed, ctx, protocol, root, study)
                psession.journal.record(step.key, "done")
    out.print(f"{participant}: the session is complete (every step recorded in session.jsonl)")


def _skip(psession, key: str, reason: str | None) -> None:
    from hsastudy.procedure import StepKind, finished
    from hsastudy.study.schedule import participant_kind

    step = psession.step(key)
    person = participant_kind(psession.participant) is ParticipantKind.REAL
    if step.kind is StepKind.CONSENT and person:
        raise HsaStudyError(
            f"{psession.participant}: informed consent cannot be skipped; it is asked when the "
            "session runs, and a 'no' ends the session with nothing flown"
        )
    if not reason or not reason.strip():
        raise typer.BadParameter("--skip needs --reason TEXT (it is recorded)")
    if finished(step, psession.done(), psession.journal):
        raise HsaStudyError(f"{psession.participant} {key} is finished already; nothing skipped")
    psession.journal.record(key, "skipped", reason=reason.strip())
    out.print(f"{psession.participant} {key}: skipped ({escape(reason.strip())}), recorded")


def _questionnaire(psession, step, attended: bool, seed: int, ctx, protocol, root, study):
    """Ask (live: the survey commands' prompts, which name blocks, never conditions) or answer
    (synthetic: the pilot's model) a questionnaire step, and store it."""
    from hsastudy.cli import surveys
    from hsastudy.procedure import StepKind

    pid = psession.participant
    # a stored ranking at an unfinished ranking step is partial (some criteria unanswered, e.g.
    # imported): it is completed, and kept in the history, rather than blocking the session
    partial = psession.store.load(pid, "rank") if step.kind is StepKind.RANKING else None
    if attended:
        if step.kind is StepKind.TLX:
            surveys.survey_tlx(pid, block=step.block, protocol=protocol, root=root, study=study)
        elif step.kind is StepKind.POST:
            surveys.survey_post(pid, block=step.block, protocol=protocol, root=root, study=study)
        else:
            replace = partial is not None
            surveys.survey_rank(pid, replace=replace, protocol=protocol, root=root, study=study)
        return
    answers = psession.synthetic_answers(step, seed)
    if partial is not None:
        answers = {**answers, **partial["answers"]}  # the criteria answered stay as they are
    kind = "rank" if step.kind is StepKind.RANKING else str(step.kind)
    extra = {"source": "synthetic (hsastudy.inputs.pilot_surveys)"}
    psession.store.save(pid, kind, step.condition, answers, ctx.protocol.hash,
                        replace=partial is not None, extra=extra)  # fmt: skip
    out.print(f"{pid}: {step.describe(psession.n_blocks)} answered by the synthetic pilot")


def _prompt(text: str) -> str:
    try:
        return typer.prompt(text, default="", show_default=False)
    except typer.Abort:
        raise HsaStudyError(
            "input ended (no terminal?); the session stops here, every finished step is "
            "recorded: run it again to resume"
        ) from None


def _yes(question: str) -> bool:
    while True:
        answer = _prompt(f"{question} [y/n]").strip().lower()
        if answer in ("y", "yes", "n", "no"):
            return answer.startswith("y")
        err.print("answer y or n")


def _ask_consent() -> bool:
    out.print(
        "Has the participant read the information sheet and signed the informed consent form? "
        "(Only the answer and the time are recorded; no names.)"
    )
    return _yes("Consent given?")


def _start(psession, step, what: str) -> bool | None:
    """Wait for the experimenter: True to start the step, False to stop the session (q), None
    once it is recorded as skipped with a reason (s)."""
    while True:
        answer = _prompt(f"Enter starts {what} (s skips it, q stops)").strip().lower()
        if answer == "":
            return True
        if answer == "q":
            return False
        if answer == "s":
            why = _prompt("Why is it skipped? (recorded; no names)").strip()
            if why:
                psession.journal.record(step.key, "skipped", reason=why)
                out.print(f"{step.key}: skipped, recorded")
                return None
            err.print("a skip needs a reason")
            continue
        err.print("press Enter, or s, or q")
