"""`hsastudy survey tlx|post|rank|import`: the questionnaires, asked or given as values."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer

from hsastudy.cli.common import ProtocolOpt, RootOpt, StudyOpt, context, out
from hsastudy.errors import HsaStudyError

app = typer.Typer(
    help="Questionnaires: NASA-TLX, post-condition survey, rankings.", no_args_is_help=True
)

ConditionOpt = Annotated[
    str | None, typer.Option("--condition", "-c", help="The block's condition (or --block).")
]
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


BlockOpt = Annotated[
    int | None, typer.Option("--block", "-b", min=1, help="The block (1-based), instead of -c.")
]


def _block(store, participant: str, condition: str | None, block: int | None, protocol):
    """(condition, block, number of blocks) from exactly one of --condition and --block."""
    from hsastudy.study.surveys import block_of, condition_of_block

    if (condition is None) == (block is None):
        raise typer.BadParameter("give the block's --condition or its --block number, not both")
    schedule = store.ws.read_schedule(participant)
    if condition is not None:
        protocol.condition(condition)
        block = block_of(schedule, condition)
    elif block is not None:  # (exactly one of the two is given)
        condition = condition_of_block(schedule, block)
    return condition, block, len(schedule["block_order"])


def _store(ctx):
    from hsastudy.study.surveys import SurveyStore

    return SurveyStore(ctx.ws)


@app.command("tlx")
def survey_tlx(
    participant: str,
    condition: ConditionOpt = None,
    block: BlockOpt = None,
    values: ValuesOpt = None,
    weighted: Annotated[
        bool, typer.Option(help="Also ask the 15 pairwise comparisons (weighted TLX).")
    ] = False,
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = None,
    study: StudyOpt = None,
):
    """NASA-TLX for one block: six subscales 0-100 (raw TLX unless --weighted)."""
    from hsastudy.study.surveys import TLX_SCALES, TLX_TEXT, parse_score

    ctx = context(study, protocol, root)
    store = _store(ctx)
    condition, b, n = _block(store, participant, condition, block, ctx.protocol)
    if values is not None and weighted:
        raise HsaStudyError(
            "--weighted asks the 15 pairwise comparisons: it needs the "
            "interactive form, not --values"
        )
    weights = None
    if values is not None:
        answers = dict(zip(TLX_SCALES, _values(values, 6, parse_score), strict=True))
    else:
        if not replace:
            store.check_new(participant, "tlx", condition)
        out.print(f"[bold]{participant}, block {b} of {n}: NASA Task Load Index[/]")
        while True:
            answers = {}
            for key in TLX_SCALES:
                title, question, lo, hi = TLX_TEXT[key]
                out.print(f"[bold]{title}[/]: {question} (0 = {lo}, 100 = {hi})")
                answers[key] = _ask(f"{title} [0-100]", parse_score)
            if weighted:
                weights = dict.fromkeys(TLX_SCALES, 0)
                for a, c in itertools.combinations(TLX_SCALES, 2):
                    pick = _ask(
                        f"Which contributed more to workload: 1 = {TLX_TEXT[a][0]}, "
                        f"2 = {TLX_TEXT[c][0]}?",
                        _choice({"1": a, "2": c}, "answer 1 or 2"),
                    )
                    weights[pick] += 1
            shown = ", ".join(f"{k} {v}" for k, v in answers.items())
            if _confirm(f"{participant} block {b} TLX: {shown}"):
                break
    extra: dict = {"variant": "weighted" if weights else "raw"}
    if weights:
        extra["weights"] = weights
    action = store.save(participant, "tlx", condition, answers, ctx.protocol.hash, replace, extra)
    out.print(f"TLX {participant} block {b}: {action}")


@app.command("post")
def survey_post(
    participant: str,
    condition: ConditionOpt = None,
    block: BlockOpt = None,
    values: ValuesOpt = None,
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = None,
    study: StudyOpt = None,
):
    """Post-condition survey Q1-Q6 (0-100), after every block; Q6 empty if no feedback was felt."""
    from hsastudy.study.surveys import POST_QUESTIONS, parse_score, validate_post

    ctx = context(study, protocol, root)
    store = _store(ctx)
    condition, b, n = _block(store, participant, condition, block, ctx.protocol)
    if values is not None:
        parts = [v.strip() for v in values.split(",")]
        if len(parts) not in (5, 6):
            raise HsaStudyError("--values needs 5 values (Q1-Q5) or 6 (Q6 empty: did not feel any)")
        try:
            answers = validate_post(dict(zip(POST_QUESTIONS, parts, strict=False)))
        except ValueError as exc:
            raise HsaStudyError(f"--values: {exc}") from None
    else:
        if not replace:
            store.check_new(participant, "post", condition)
        out.print(f"[bold]{participant}, block {b} of {n}: questions about this block[/]")
        while True:
            answers = {}
            for key, question in POST_QUESTIONS.items():
                q6 = key == "q6"
                hint = ", leave empty if you did not feel any" if q6 else ""
                out.print(f"[bold]{key.upper()}[/] {question} (0-100{hint})")
                parse = (lambda a: None if not a.strip() else parse_score(a)) if q6 else parse_score
                answers[key] = _ask(f"{key.upper()} [0-100]", parse)
            shown = ", ".join(
                f"{k} {'did not feel any' if v is None else v}" for k, v in answers.items()
            )
            if _confirm(f"{participant} block {b}: {shown}"):
                break
    action = store.save(participant, "post", condition, answers, ctx.protocol.hash, replace)
    out.print(f"post-condition survey {participant} block {b}: {action}")


@app.command("rank")
def survey_rank(
    participant: str,
    values: Annotated[
        str | None,
        typer.Option(
            help="Five orders best->worst, ';'-separated: block numbers ('3,1,4,2;...') or "
            "condition names ('HSA,SA,HSC,NA;...')."
        ),
    ] = None,
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = None,
    study: StudyOpt = None,
):
    """Final rankings: for each of five criteria, the blocks from best to worst."""
    from hsastudy.study.surveys import RANK_CRITERIA, RANK_TEXT, validate_ranking

    ctx = context(study, protocol, root)
    store = _store(ctx)
    schedule = store.ws.read_schedule(participant)
    order = schedule["block_order"]
    conds = ctx.protocol.condition_names

    def parse_blocks(text: str):
        """Block numbers, as the participant knows them; what is wrong is said in blocks, never
        in condition codes (the participant sees this message)."""
        parts = [t.strip() for t in text.split(",")]
        if sorted(parts) != [str(i) for i in range(1, len(order) + 1)]:
            raise ValueError(
                f"give the blocks 1-{len(order)} from best to worst, each exactly once "
                f"(for example {','.join(str(i) for i in range(len(order), 0, -1))})"
            )
        return [order[int(t) - 1] for t in parts]

    def parse(text: str):
        """The operator's --values: block numbers or condition names."""
        parts = [t.strip() for t in text.split(",")]
        if all(t.isdigit() for t in parts):
            parts = parse_blocks(text)
        return validate_ranking(parts, conds)

    if values is not None:
        orders = values.split(";")
        if len(orders) != len(RANK_CRITERIA):
            raise HsaStudyError(f"--values needs {len(RANK_CRITERIA)} orders separated by ';'")
        try:
            answers = {c: parse(o) for c, o in zip(RANK_CRITERIA, orders, strict=True)}
        except ValueError as exc:
            raise HsaStudyError(f"--values: {exc}") from None
    else:
        if not replace:
            store.check_new(participant, "rank", None)
        blocks = ", ".join(str(i) for i in range(1, len(order) + 1))
        out.print(f"[bold]{participant}: the final rankings of the blocks {blocks}[/]")
        while True:
            answers = {}
            for crit in RANK_CRITERIA:
                out.print(
                    f"[bold]{crit}[/]: {RANK_TEXT[crit]} Order the blocks {blocks} from best "
                    "to worst, comma-separated."
                )
                answers[crit] = _ask(crit, parse_blocks)
            shown = "; ".join(
                f"{k} {','.join(str(order.index(c) + 1) for c in v)}" for k, v in answers.items()
            )
            if _confirm(f"{participant} rankings (blocks, best first): {shown}"):
                break
    action = store.save(participant, "rank", None, answers, ctx.protocol.hash, replace)
    out.print(f"rankings {participant}: {action}")


@app.command("import")
def survey_import(
    file: Annotated[Path, typer.Argument(help="CSV in one of the templates.")],
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = None,
    study: StudyOpt = None,
):
    """Import a whole study's answers from a CSV (validated all or nothing)."""
    from hsastudy.study.surveys import import_rows, read_import

    ctx = context(study, protocol, root)
    kind, rows = read_import(file, ctx.protocol)
    counts = import_rows(_store(ctx), kind, rows, ctx.protocol.hash, replace)
    out.print(f"{kind}: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
