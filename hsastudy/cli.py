"""The `hsastudy` command line: parse, call the library, print. Nothing imports this module."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from . import __version__
from . import protocol as protocol_mod
from . import schedule as schedule_mod
from .errors import HsaStudyError
from .layout import generate_layout
from .workspace import Workspace

app = typer.Typer(
    help="Run, log and analyse a haptic shared-autonomy teleoperation study.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,  # a traceback must never dump participant data
    add_completion=False,
)
protocol_app = typer.Typer(help="Show or check a study protocol file.", no_args_is_help=True)
app.add_typer(protocol_app, name="protocol")
participant_app = typer.Typer(
    help="Add, list or show pseudonymous participants.", no_args_is_help=True
)
app.add_typer(participant_app, name="participant")
layout_app = typer.Typer(help="Look at a trial's forest layout.", no_args_is_help=True)
app.add_typer(layout_app, name="layout")

out = Console()
err = Console(stderr=True)

RootOpt = Annotated[Path, typer.Option("--root", help="The study's participants folder.")]
ProtocolOpt = Annotated[
    Path | None,
    typer.Option("--protocol", "-p", help="Protocol file (default: protocols/hsa2021.toml)."),
]


def _load_protocol(path: Path | None) -> protocol_mod.Protocol:
    return protocol_mod.load(path or protocol_mod.default_protocol_path())


def _version(value: bool):
    if value:
        out.print(f"hsastudy {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
):
    """Run, log and analyse a haptic shared-autonomy teleoperation study."""


@protocol_app.command("show")
def protocol_show(file: Annotated[Path | None, typer.Argument(help="Protocol file.")] = None):
    """Print the resolved protocol as a table, with its content hash."""
    p = _load_protocol(file)
    table = Table(title=f"protocol {escape(p.protocol.name)}", show_lines=False)
    table.add_column("key")
    table.add_column("value", overflow="fold")
    for section, values in p.to_dict().items():
        for key, value in values.items():
            table.add_row(f"{section}.{key}", escape(str(value)))
    out.print(table)
    out.print(f"barrier radius r = {p.barrier_radius_m:g} m (tree + UAV radius)")
    out.print(f"sha256 {p.hash}")


@protocol_app.command("check")
def protocol_check(file: Annotated[Path, typer.Argument(help="Protocol file to validate.")]):
    """Validate a protocol file: exit 0 if usable, else exit 2 with every broken rule."""
    p = protocol_mod.load(file)
    out.print(
        f"[green]ok[/] {escape(str(file))}: protocol {escape(p.protocol.name)}, "
        f"sha256 {p.hash[:16]}"
    )


@app.command()
def schedule(
    participants: Annotated[int, typer.Option(help="Number of participants.")] = 12,
    seed: Annotated[int, typer.Option(help="Study seed: the same seed gives the same files.")] = 1,
    protocol: ProtocolOpt = None,
    square: Annotated[
        str | None, typer.Option(help="williams or cyclic (default: protocol)")
    ] = None,
    randomize_square: Annotated[
        bool,
        typer.Option(
            "--randomize-square", help="Seeded permutation of the square's rows and labels."
        ),
    ] = False,
    prefix: Annotated[str, typer.Option(help="P for people, S for synthetic participants.")] = "P",
    force: Annotated[
        bool,
        typer.Option(
            help="Replace different schedules (never those of participants who have flown)."
        ),
    ] = False,
    root: RootOpt = Path("participants"),
):
    """Write counterbalanced schedules: condition order and one layout seed per trial."""
    p = _load_protocol(protocol)
    if square is not None and square not in protocol_mod.SQUARES:
        raise HsaStudyError(
            f"--square {square!r}: must be one of {', '.join(protocol_mod.SQUARES)}"
        )
    if seed < 0:
        raise HsaStudyError(f"--seed {seed}: must be >= 0")
    ids = schedule_mod.participant_ids(participants, prefix)
    schedules = [
        schedule_mod.participant_schedule(p, pid, i, seed, square, randomize_square)
        for i, pid in enumerate(ids)
    ]
    actions = Workspace(root).save_schedules(schedules, force=force)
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
    age: Annotated[int | None, typer.Option(help="Age in years.")] = None,
    sex: Annotated[str | None, typer.Option(help="F, M or X.")] = None,
    handedness: Annotated[str | None, typer.Option(help="left, right or ambidextrous.")] = None,
    root: RootOpt = Path("participants"),
):
    """Register a participant (pseudonymous id, optional demographics)."""
    Workspace(root).add_participant(participant, age, sex, handedness)
    out.print(f"added {participant}")


@participant_app.command("list")
def participant_list(root: RootOpt = Path("participants")):
    """List the participants of the study folder."""
    ws = Workspace(root)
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
def participant_show(participant: str, root: RootOpt = Path("participants")):
    """Show a participant's details and schedule."""
    ws = Workspace(root)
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
    root: RootOpt = Path("participants"),
):
    """Draw (or print) the forest, targets and start pose of one scheduled trial."""
    import json

    p = _load_protocol(protocol)
    s = Workspace(root).read_schedule(participant)
    rows = [t for t in s["trials"] if t["index"] == trial]
    if not rows:
        raise HsaStudyError(f"{participant} has no trial {trial} (1..{len(s['trials'])})")
    layout = generate_layout(rows[0]["layout_seed"], p)
    if as_json:
        out.print_json(json.dumps(layout.to_dict()))
    if output is not None or not as_json:
        from .figures import layout_figure

        output = output or Path(f"{participant}_trial{trial:02d}_layout.png")
        layout_figure(
            layout,
            output,
            f"{participant} trial {trial} ({rows[0]['condition']}), seed {rows[0]['layout_seed']}",
            p.targets.inspect_radius_m,
        )
        out.print(f"wrote {escape(str(output))}")


def _not_yet(what: str, issue: int):
    raise HsaStudyError(f"{what} is not there yet (issue {issue}); nothing was done")


@app.command()
def run():
    """Run a participant's next pending trial and log it to MCAP."""
    _not_yet("hsastudy run", 5)


@app.command()
def analyze():
    """Compute the metrics and statistics from every trial log and questionnaire."""
    _not_yet("hsastudy analyze", 9)


def main():
    """Console entry point: user errors become one red line and exit code 2, never a traceback."""
    try:
        app()
    except HsaStudyError as exc:
        for line in str(exc).splitlines() or ["error"]:
            err.print(f"[red]error:[/] {escape(line)}", highlight=False, soft_wrap=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
