"""`hsastudy schedule`, `participant add|list|show`, `layout show`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from hsastudy.cli.common import (
    IdPrefix,
    ProtocolOpt,
    RootOpt,
    SquareKind,
    StudyOpt,
    context,
    one_of,
    out,
)
from hsastudy.errors import HsaStudyError
from hsastudy.study import schedule as schedule_mod
from hsastudy.study.workspace import HANDEDNESS, SEXES

FIGURE_SUFFIXES = (".png", ".pdf", ".svg")

participant_app = typer.Typer(
    help="Add, list or show pseudonymous participants.", no_args_is_help=True
)
layout_app = typer.Typer(help="Look at a trial's forest layout.", no_args_is_help=True)


def schedule(
    participants: Annotated[int, typer.Option(min=1, max=999, help="Number of participants.")] = 12,
    seed: Annotated[
        int | None,
        typer.Option(
            min=0,
            help="Study seed: the same seed gives the same files (default: the seed of the "
            "schedules already written, else a random one, printed and recorded).",
        ),
    ] = None,
    protocol: ProtocolOpt = None,
    square: Annotated[
        SquareKind | None, typer.Option(help="Latin square (default: the protocol's).")
    ] = None,
    randomize_square: Annotated[
        bool,
        typer.Option(
            "--randomize-square", help="Seeded permutation of the square's rows and labels."
        ),
    ] = False,
    prefix: Annotated[
        IdPrefix, typer.Option(help="P for people, S for synthetic participants.")
    ] = IdPrefix.P,
    force: Annotated[
        bool,
        typer.Option(
            help="Replace different schedules (never those of participants who have flown)."
        ),
    ] = False,
    root: RootOpt = None,
    study: StudyOpt = None,
):
    """Write counterbalanced schedules: condition order and one layout seed per trial."""
    ctx = context(study, protocol, root, adopt=True)
    p, root = ctx.protocol, ctx.ws.root
    ids = schedule_mod.participant_ids(participants, prefix.value)
    if seed is None:
        seed = ctx.ws.study_seed()
        if seed is None:
            seed = schedule_mod.draw_study_seed()
            out.print(f"study seed {seed} (drawn; recorded in every schedule)")
    kind = square.value if square else None
    schedules = [
        schedule_mod.participant_schedule(
            p, pid, i, seed, kind, randomize_square, study_id=ctx.ws.study_id
        )
        for i, pid in enumerate(ids)
    ]
    actions = ctx.ws.save_schedules(schedules, force=force)
    table = Table(title=f"study plan — protocol {escape(p.protocol.name)}, seed {seed}")
    table.add_column("participant")
    table.add_column("row", justify="right")
    for b in range(1, len(p.conditions) + 1):
        table.add_column(f"block {b}")
    table.add_column("file")
    for s in schedules:
        table.add_row(
            s["participant"], str(s["square_row"]), *s["block_order"], actions[s["participant"]]
        )
    out.print(table)
    out.print(
        f"{len(schedules)} schedules in {escape(str(root))}/ "
        f"({sum(a == 'written' for a in actions.values())} written); "
        f"study plan {escape(str(root / 'schedule.csv'))}"
    )


@participant_app.command("add")
def participant_add(
    participant: Annotated[str, typer.Argument(help="Pseudonymous id, e.g. P13.")],
    age: Annotated[int | None, typer.Option(min=18, max=100, help="Age in years.")] = None,
    sex: Annotated[
        str | None, typer.Option(callback=one_of(SEXES), help="F, M or X (another answer).")
    ] = None,
    handedness: Annotated[
        str | None,
        typer.Option(callback=one_of(HANDEDNESS), help="left, right or ambidextrous."),
    ] = None,
    root: RootOpt = None,
    study: StudyOpt = None,
):
    """Register a participant (pseudonymous id, optional demographics)."""
    context(study, None, root).ws.add_participant(participant, age, sex, handedness)
    out.print(f"added {participant}")


@participant_app.command("list")
def participant_list(root: RootOpt = None, study: StudyOpt = None):
    """List the participants of the study folder."""
    ws = context(study, None, root).ws
    table = Table("participant", "age", "sex", "handedness", "schedule", "flown")
    for pid in ws.participants():
        info = ws.participant_info(pid)
        table.add_row(
            pid,
            *(str(info.get(k) or "–") for k in ("age", "sex", "handedness")),
            "yes" if ws.schedule_path(pid).exists() else "no",
            "yes" if ws.has_flown(pid) else "no",
        )
    out.print(table)


@participant_app.command("show")
def participant_show(participant: str, root: RootOpt = None, study: StudyOpt = None):
    """Show a participant's details and schedule."""
    ws = context(study, None, root).ws
    info = ws.participant_info(participant)
    out.print(", ".join(f"{k}: {v if v is not None else '–'}" for k, v in info.items()))
    s = ws.read_schedule(participant)
    table = Table("trial", "block", "condition", "in block", "layout seed")
    for t in s["trials"]:
        table.add_row(
            str(t["index"]),
            str(t["block"]),
            t["condition"],
            str(t["trial_in_block"]),
            str(t["layout_seed"]),
        )
    out.print(table)


@layout_app.command("show")
def layout_show(
    participant: str,
    trial: Annotated[int, typer.Argument(help="Trial index (1-based, as in the schedule).")],
    output: Annotated[
        Path | None, typer.Option("-o", "--output", help="PNG or PDF to write.")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the layout as JSON.")] = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = None,
    study: StudyOpt = None,
):
    """Draw (or print) the forest, targets and start pose of one scheduled trial."""
    ctx = context(study, protocol, root)
    p = ctx.protocol
    if output is not None and output.suffix.lower() not in FIGURE_SUFFIXES:
        raise typer.BadParameter(
            f"a layout picture is {', '.join(FIGURE_SUFFIXES)}, not {output.suffix or 'no suffix'}",
            param_hint="'-o'",
        )
    s = ctx.ws.read_schedule(participant)
    rows = [t for t in s["trials"] if t["index"] == trial]
    if not rows:
        raise HsaStudyError(f"{participant} has no trial {trial} (1..{len(s['trials'])})")
    from hsastudy.study.layout import generate_layout

    layout = generate_layout(rows[0]["layout_seed"], p)
    if as_json:
        out.print_json(json.dumps(layout.to_dict()))
    if output is not None or not as_json:
        from hsastudy.analysis.maps import layout_figure

        output = output or Path(f"{participant}_trial{trial:02d}_layout.png")
        layout_figure(
            layout,
            output,
            f"{participant} trial {trial} ({rows[0]['condition']}), seed {rows[0]['layout_seed']}",
            p.targets.inspect_radius_m,
        )
        out.print(f"wrote {escape(str(output))}")
