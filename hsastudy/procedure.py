"""A participant's whole session in the paper's order, and its journal (`hsastudy session`).

The paper's procedure (section IV): informed consent; instruction on the controls; a practice
flight (no obstacles, no assistance); one block of trials per condition in the Latin-square
order, each followed by the NASA-TLX and the post-condition survey; the final rankings. `steps`
lists them for one schedule.

Whether a step is finished is read from what it leaves behind, not from memory: a trial from its
complete attempt (the ledger), a questionnaire from its stored answer, the practice from a
complete practice log; consent and the instruction, which leave nothing else, from the journal.
So a session killed at any moment (SIGKILL between a trial's end and its journal line included)
resumes at the first unfinished step and never repeats a finished one.

The journal, participants/P07/session.jsonl, is the session's record for the ethics board: one
JSON line per step as it completes or is skipped (with its reason), and each consent answer
(yes/no and the time; no names, nothing typed but the reason of a skip). Each line is written
with fsync; a last line torn by a kill is ignored when read.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np

from hsastudy.errors import HsaStudyError
from hsastudy.infile import check_input_file
from hsastudy.inputs.pilot_surveys import answer_surveys
from hsastudy.logs.mcaplog import read_trial
from hsastudy.runner import ParticipantRun, practice_flights
from hsastudy.study import streams
from hsastudy.study.schedule import participant_number
from hsastudy.study.surveys import SurveyStore, ranking_complete
from hsastudy.vocab import AttemptStatus, Outcome

JOURNAL_NAME = "session.jsonl"
MAX_JOURNAL_BYTES = 16 * 2**20  # ours: a whole session is a few kilobytes


class StepKind(StrEnum):
    """The kinds of a session's steps, in the order of the paper's procedure."""

    CONSENT = "consent"
    INSTRUCTION = "instruction"
    PRACTICE = "practice"
    TRIAL = "trial"
    TLX = "tlx"
    POST = "post"
    RANKING = "ranking"


@dataclass(frozen=True)
class Step:
    """One step of a session. trial: the schedule's trial index (TRIAL); block: 1-based (TRIAL,
    TLX, POST); condition: the block's (for the program only: never shown by `describe`)."""

    kind: StepKind
    block: int | None = None
    trial: int | None = None
    condition: str | None = None

    @property
    def key(self) -> str:
        """The step's name in the journal and for --skip: consent, practice, trial-5, tlx-2,
        post-2, ranking."""
        if self.kind is StepKind.TRIAL:
            return f"trial-{self.trial}"
        if self.kind in (StepKind.TLX, StepKind.POST):
            return f"{self.kind}-{self.block}"
        return str(self.kind)

    def describe(self, n_blocks: int) -> str:
        """What the step is, for the operator and the participant alike (no condition named)."""
        return {
            StepKind.CONSENT: "informed consent",
            StepKind.INSTRUCTION: "instruction on the controls",
            StepKind.PRACTICE: "the practice flight (no trees, no assistance)",
            StepKind.TRIAL: f"block {self.block} of {n_blocks}, trial {self.trial}",
            StepKind.TLX: f"block {self.block} of {n_blocks}: the NASA-TLX",
            StepKind.POST: f"block {self.block} of {n_blocks}: the post-condition survey",
            StepKind.RANKING: "the final rankings",
        }[self.kind]


def steps(schedule: dict) -> list[Step]:
    """Every step of the participant's session, in the paper's order: the blocks in the
    schedule's order, the trials of each block in its order."""
    out = [Step(StepKind.CONSENT), Step(StepKind.INSTRUCTION), Step(StepKind.PRACTICE)]
    for block, condition in enumerate(schedule["block_order"], start=1):
        rows = sorted(
            (t for t in schedule["trials"] if t["block"] == block), key=lambda t: t["index"]
        )
        out += [Step(StepKind.TRIAL, block, t["index"], t["condition"]) for t in rows]
        out += [
            Step(StepKind.TLX, block, None, condition),
            Step(StepKind.POST, block, None, condition),
        ]
    out.append(Step(StepKind.RANKING))
    return out


@dataclass(frozen=True)
class Done:
    """What the study folder holds that finishes steps: the trial indices with a complete
    attempt, (kind, condition) of the stored answers ("tlx"/"post"; ("rank", None) only when
    every criterion is answered), and whether a complete practice flight exists."""

    trials: frozenset[int]
    answers: frozenset[tuple[str, str | None]]
    practice: bool


def finished(step: Step, done: Done, journal: Journal) -> bool:
    """Whether a step needs nothing more: skipped, or its result is on disk (see the module)."""
    if journal.skipped(step.key) is not None:
        return True
    if step.kind is StepKind.CONSENT:
        return journal.consent() is True
    if step.kind is StepKind.INSTRUCTION:
        return journal.done(step.key)
    if step.kind is StepKind.PRACTICE:
        return done.practice or journal.done(step.key)
    if step.kind is StepKind.TRIAL:
        return step.trial in done.trials
    if step.kind is StepKind.TLX:
        return ("tlx", step.condition) in done.answers
    if step.kind is StepKind.POST:
        return ("post", step.condition) in done.answers
    return ("rank", None) in done.answers


def next_step(all_steps: list[Step], done: Done, journal: Journal) -> Step | None:
    """The first unfinished step (None: the session is over)."""
    return next((s for s in all_steps if not finished(s, done, journal)), None)


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


class Journal:
    """participants/P07/session.jsonl: the session's steps as they complete (see the module).

    Entries: {"step": key, "what": "done" | "skipped" | "consent", "at": ISO time, ...}; a
    consent entry has "answer": "yes" | "no", a skipped one its "reason", a done one whatever
    the step left (a log's name, the outcome).
    """

    def __init__(self, path: Path):
        self.path = path
        self.entries: list[dict] = []
        if path.exists():
            self.entries = _read_lines(path)

    def record(self, step: str, what: str, **data) -> dict:
        entry = {"step": step, "what": what, "at": now_iso(), **data}
        line = json.dumps(entry, sort_keys=True) + "\n"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "ab") as f:
            torn = _torn_tail(self.path)
            if torn:  # a line a kill cut short was never written: the new one replaces it
                f.truncate(f.tell() - torn)
            f.write(line.encode())
            f.flush()
            os.fsync(f.fileno())
        self.entries.append(entry)
        return entry

    def done(self, step: str) -> bool:
        return any(e["step"] == step and e["what"] == "done" for e in self.entries)

    def skipped(self, step: str) -> str | None:
        """The reason the step was skipped, or None."""
        for e in self.entries:
            if e["step"] == step and e["what"] == "skipped":
                return str(e.get("reason", ""))
        return None

    def consent(self) -> bool | None:
        """The latest consent answer (None: not asked yet)."""
        answers = [e["answer"] == "yes" for e in self.entries if e["what"] == "consent"]
        return answers[-1] if answers else None


def _torn_tail(path: Path) -> int:
    """The length (bytes) of the file's last line if a kill cut it short (no newline), else 0."""
    data = path.read_bytes()
    return 0 if not data or data.endswith(b"\n") else len(data) - (data.rfind(b"\n") + 1)


def _read_lines(path: Path) -> list[dict]:
    """The journal's entries; a last line torn by a kill is left out, any other damage is an
    error naming the line."""
    check_input_file(path, "a session journal", MAX_JOURNAL_BYTES)  # (a FIFO would block)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise HsaStudyError(f"{path}: not UTF-8 text; not a session journal") from None
    lines = text.split("\n")
    entries = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
            if not isinstance(entry, dict) or not {"step", "what"} <= entry.keys():
                raise ValueError
        except ValueError:
            if number == len(lines):
                continue  # the last line, torn before its newline by a kill
            raise HsaStudyError(
                f"{path}, line {number}: not a journal entry; the journal is kept as it is "
                "(move it aside to start the journal afresh: every trial and answer stays)"
            ) from None
        entries.append(entry)
    return entries


class ParticipantSession:
    """One participant's session over a `runner.ParticipantRun` (built once: the schedule, the
    attempt index): its steps, its journal, and what is finished (`next`). The command line
    asks, flies and prints; this says what comes next and writes the synthetic answers.
    """

    def __init__(self, prun: ParticipantRun, store: SurveyStore):
        self.prun, self.store = prun, store
        self.participant = prun.participant
        self.schedule = prun.schedule
        self.steps = steps(self.schedule)
        self.n_blocks = len(self.schedule["block_order"])
        self.journal = Journal(prun.ws.participant_dir(self.participant) / JOURNAL_NAME)

    def step(self, key: str) -> Step:
        for s in self.steps:
            if s.key == key:
                return s
        raise HsaStudyError(
            f"{self.participant}'s session has no step {key!r}; its steps are consent, "
            f"instruction, practice, trial-1..trial-{len(self.schedule['trials'])}, "
            f"tlx-1..tlx-{self.n_blocks}, post-1..post-{self.n_blocks}, ranking"
        )

    def done(self) -> Done:
        """What the study folder holds now (every trial, answer and practice flight)."""
        trials = frozenset(r["index"] for r in self.prun.trial_status() if r["done"])
        answers = set()
        for c in self.schedule["block_order"]:
            for kind in ("tlx", "post"):
                if self.store.load(self.participant, kind, c) is not None:
                    answers.add((kind, c))
        if ranking_complete(self.store.load(self.participant, "rank")):
            answers.add(("rank", None))
        practice = any(_complete(p) for p in practice_flights(self.prun.ws, self.participant))
        return Done(trials, frozenset(answers), practice)

    def reconcile(self) -> list[str]:
        """Journal the steps whose results are on disk but not in the journal (a kill between
        a trial's log and its journal line): each gets its "done" line, marked as found on
        resume. Returns their keys."""
        done = self.done()
        found = []
        for step in self.steps:
            key = step.key
            if step.kind in (StepKind.CONSENT, StepKind.INSTRUCTION):
                continue  # (only the journal says these)
            if self.journal.done(key) or self.journal.skipped(key) is not None:
                continue
            if finished(step, done, self.journal):
                self.journal.record(key, "done", found="on resume")
                found.append(key)
        return found

    def next(self) -> Step | None:
        return next_step(self.steps, self.done(), self.journal)

    def synthetic_answers(self, step: Step, study_seed: int) -> dict:
        """A synthetic participant's answers to a questionnaire step, by the pilot's model
        (`inputs.pilot_surveys`) from its own complete trials so far: TLX and post-condition of
        the step's block from the blocks flown up to it, the rankings from every block."""
        from hsastudy.analysis.metrics import log_metrics  # (pandas: only when answering)

        order = self.schedule["block_order"]
        flown = order if step.block is None else order[: step.block]
        per: dict[str, list[tuple[str | None, dict]]] = {}
        for row in self.prun.trial_status():
            if row["condition"] not in flown:
                continue
            done = [a for a in row["attempts"] if a.status == AttemptStatus.COMPLETE]
            if done:
                log = read_trial(done[-1].path)
                m = log_metrics(log) if log.n_ticks else {}
                per.setdefault(row["condition"], []).append((log.outcome, m))
        stats = {}
        for c in flown:
            rows = per.get(c, [])
            ok = [m["v_avg_mps"] for o, m in rows if o == Outcome.SUCCESS and m]
            stats[c] = {
                "crash_rate": float(np.mean([o == Outcome.CRASH for o, _ in rows]))
                if rows
                else 0.0,
                "disagreement": _mean([m.get("disagreement") for _, m in rows]),
                "t_collision": _mean([m.get("t_collision_s") for _, m in rows]),
                "v_avg": float(np.mean(ok)) if ok else float("nan"),
            }
        haptic = {c.name: c.haptic for c in self.prun.protocol.conditions}
        rng = streams.STEP_ANSWERS.generator(
            study_seed,
            participant=participant_number(self.participant),
            step=list(StepKind).index(step.kind),
            block=step.block or 0,
        )
        answers = answer_surveys(stats, haptic, rng)
        if step.kind is StepKind.RANKING:
            return answers["rank"]
        return answers[str(step.kind)][step.condition]


def _mean(values) -> float:
    finite = [float(v) for v in values if v is not None and v == v]
    return sum(finite) / len(finite) if finite else 0.0


def _complete(path: Path) -> bool:
    """Whether a practice log is complete with a final outcome."""
    try:
        log = read_trial(path, with_ticks=False)
    except HsaStudyError:
        return False
    return log.complete and log.outcome is not None and Outcome(log.outcome).final
