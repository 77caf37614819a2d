"""`hsastudy survey tlx|post|rank|import`: the questionnaires, asked or given as values."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer

from ..errors import HsaStudyError
from ..workspace import Workspace
from .common import ProtocolOpt, RootOpt, load_protocol, out

app = typer.Typer(
    help="Questionnaires: NASA-TLX, post-condition survey, rankings.", no_args_is_help=True
)

ConditionOpt = Annotated[str, typer.Option("--condition", "-c", help="The block's condition.")]
ValuesOpt = Annotated[str | None, typer.Option(help="Answers without prompts, comma-separated.")]
ReplaceOpt = Annotated[bool, typer.Option(help="Change an existing answer (kept in history).")]


def _ask(prompt: str, parse: Callable[[str], object]):
    """typer.prompt until `parse` accepts the answer (its ValueError says why, and it is asked
    again); an empty answer is passed to `parse` too. End of input saves nothing."""

    def value_proc(text: str):
        try:
            return parse(text)
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from None

    try:
        return typer.prompt(prompt, default="", show_default=False, value_proc=value_proc)
    except typer.Abort:
        raise HsaStudyError(
            "input ended before the questionnaire was complete; nothing was saved"
        ) from None


def _choice(options: dict[str, object], hint: str) -> Callable[[str], object]:
    def parse(answer: str):
        key = answer.strip().lower()
        if key not in options:
            raise ValueError(hint)
        return options[key]

    return parse


def _confirm(shown: str) -> bool:
    out.print(shown)
    try:
        return typer.confirm("Save these answers?")
    except typer.Abort:
        raise HsaStudyError(
            "input ended before the answers were confirmed; nothing was saved"
        ) from None


def _store(root: Path):
    from ..surveys import SurveyStore

    return SurveyStore(Workspace(root))


def _values(text: str, n: int, parse) -> list:
    parts = [v.strip() for v in text.split(",")]
    if len(parts) != n:
        raise HsaStudyError(f"--values needs {n} comma-separated values, got {len(parts)}")
    out_values = []
    for i, v in enumerate(parts, start=1):
        try:
            out_values.append(parse(v))
        except ValueError as exc:
            raise HsaStudyError(f"--values item {i}: {exc}") from None
    return out_values


@app.command("tlx")
def survey_tlx(
    participant: str,
    condition: ConditionOpt,
    values: ValuesOpt = None,
    weighted: Annotated[
        bool, typer.Option(help="Also ask the 15 pairwise comparisons (weighted TLX).")
    ] = False,
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = Path("participants"),
):
    """NASA-TLX for one block: six subscales 0-100 (raw TLX unless --weighted)."""
    from ..surveys import TLX_SCALES, TLX_TEXT, parse_score

    p = load_protocol(protocol)
    p.condition(condition)
    if values is not None and weighted:
        raise HsaStudyError(
            "--weighted asks the 15 pairwise comparisons: it needs the "
            "interactive form, not --values"
        )
    weights = None
    if values is not None:
        answers = dict(zip(TLX_SCALES, _values(values, 6, parse_score), strict=True))
    else:
        while True:
            answers = {}
            for key in TLX_SCALES:
                title, question, lo, hi = TLX_TEXT[key]
                out.print(f"[bold]{title}[/]: {question} (0 = {lo}, 100 = {hi})")
                answers[key] = _ask(f"{title} [0-100]", parse_score)
            if weighted:
                weights = dict.fromkeys(TLX_SCALES, 0)
                for a, b in itertools.combinations(TLX_SCALES, 2):
                    pick = _ask(
                        f"Which contributed more to workload: 1 = {TLX_TEXT[a][0]}, "
                        f"2 = {TLX_TEXT[b][0]}?",
                        _choice({"1": a, "2": b}, "answer 1 or 2"),
                    )
                    weights[pick] += 1
            shown = ", ".join(f"{k} {v}" for k, v in answers.items())
            if _confirm(f"{participant} {condition} TLX: {shown}"):
                break
    extra: dict = {"variant": "weighted" if weights else "raw"}
    if weights:
        extra["weights"] = weights
    action = _store(root).save(participant, "tlx", condition, answers, p.hash, replace, extra)
    out.print(f"TLX {participant} {condition}: {action}")


@app.command("post")
def survey_post(
    participant: str,
    condition: ConditionOpt,
    values: ValuesOpt = None,
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = Path("participants"),
):
    """Post-condition survey Q1-Q6 (0-100; Q6 only where the condition had haptic feedback)."""
    from ..surveys import POST_QUESTIONS, parse_score, validate_post

    p = load_protocol(protocol)
    haptic = p.condition(condition).haptic
    if values is not None:
        parts = [v.strip() for v in values.split(",")]
        if len(parts) not in (5, 6):
            raise HsaStudyError("--values needs 5 values (Q1-Q5) or 6 (with Q6)")
        try:
            answers = validate_post(dict(zip(POST_QUESTIONS, parts, strict=False)), haptic)
        except ValueError as exc:
            raise HsaStudyError(f"--values: {exc}") from None
    else:
        while True:
            answers = {}
            for key, question in POST_QUESTIONS.items():
                if key == "q6" and not haptic:
                    answers["q6"] = None
                    continue
                out.print(
                    f"[bold]{key.upper()}[/] {question} (0-100"
                    + (", empty if you did not feel any" if key == "q6" else "")
                    + ")"
                )
                parse = (
                    parse_score
                    if key != "q6"
                    else (lambda a: None if not a.strip() else parse_score(a))
                )
                answers[key] = _ask(f"{key.upper()} [0-100]", parse)
            shown = ", ".join(f"{k} {'–' if v is None else v}" for k, v in answers.items())
            if _confirm(f"{participant} {condition} post-condition: {shown}"):
                break
    action = _store(root).save(participant, "post", condition, answers, p.hash, replace)
    out.print(f"post-condition {participant} {condition}: {action}")


@app.command("rank")
def survey_rank(
    participant: str,
    values: Annotated[
        str | None,
        typer.Option(help="Five orders best->worst, ';'-separated, e.g. 'HSA,SA,HSC,NA;...'."),
    ] = None,
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = Path("participants"),
):
    """Final rankings: for each of five criteria, the conditions from best to worst."""
    from ..surveys import RANK_CRITERIA, RANK_TEXT, validate_ranking

    p = load_protocol(protocol)
    conds = p.condition_names

    def parse(text: str):
        return validate_ranking(text.split(","), conds)

    if values is not None:
        orders = values.split(";")
        if len(orders) != len(RANK_CRITERIA):
            raise HsaStudyError(f"--values needs {len(RANK_CRITERIA)} orders separated by ';'")
        try:
            answers = {c: parse(o) for c, o in zip(RANK_CRITERIA, orders, strict=True)}
        except ValueError as exc:
            raise HsaStudyError(f"--values: {exc}") from None
    else:
        while True:
            answers = {}
            for crit in RANK_CRITERIA:
                out.print(
                    f"[bold]{crit}[/]: {RANK_TEXT[crit]} Order {', '.join(conds)} from "
                    "best to worst, comma-separated."
                )
                answers[crit] = _ask(crit, parse)
            shown = "; ".join(f"{k} {','.join(v)}" for k, v in answers.items())
            if _confirm(f"{participant} rankings: {shown}"):
                break
    action = _store(root).save(participant, "rank", None, answers, p.hash, replace)
    out.print(f"rankings {participant}: {action}")


@app.command("import")
def survey_import(
    file: Annotated[Path, typer.Argument(help="CSV in one of the templates.")],
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = Path("participants"),
):
    """Import a whole study's answers from a CSV (validated all or nothing)."""
    from ..surveys import import_rows, read_import

    p = load_protocol(protocol)
    kind, rows = read_import(file, p)
    counts = import_rows(_store(root), kind, rows, p.hash, replace)
    out.print(f"{kind}: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
