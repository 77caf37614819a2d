"""`hsastudy init` (a study folder) and `hsastudy verify` (its logs' integrity)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from hsastudy.cli.common import RootOpt, StudyOpt, context, out


def init(
    folder: Annotated[Path, typer.Argument(help="The new study folder (new or empty).")],
    protocol: Annotated[
        Path | None,
        typer.Option("--protocol", "-p", help="Protocol to copy in (default: the packaged one)."),
    ] = None,
):
    """Make a study folder: its own protocol, participants/, results/, templates, .gitignore."""
    from hsastudy.study.folder import init_study

    study = init_study(folder, protocol)
    p = study.protocol()
    out.print(
        f"study folder {escape(str(folder))}: protocol {escape(p.protocol.name)} "
        f"(sha256 {p.hash[:12]}) in {escape(str(study.protocol_path))}; participants/, "
        "results/, templates/, .gitignore, README.md"
    )
    out.print(
        f"next: cd {escape(str(folder))} && hsastudy schedule --participants "
        f"{p.design.participants}"
    )


def verify(
    repair: Annotated[
        bool,
        typer.Option(
            help="Re-admit into the manifest every log it lacks that nothing contradicts "
            "(nothing is ever removed)."
        ),
    ] = False,
    root: RootOpt = None,
    study: StudyOpt = None,
):
    """Check every trial log (read and hashed) against its manifest, file name and schedule.

    Exits 1 when a problem is found (each is named), 0 when there is none.
    """
    from hsastudy.ledger import verify_study

    ctx = context(study, None, root)
    findings = verify_study(ctx.ws, ctx.protocol, repair=repair)
    problems = [f for f in findings if f.problem]
    if findings:
        table = Table("participant", "file", "finding", title="verify")
        for f in findings:
            mark = "[red]problem[/]" if f.problem else "note"
            table.add_row(f.participant, escape(f.file or "–"), f"{mark}: {escape(f.what)}")
        out.print(table)
    n_files = sum(
        1 for pid in ctx.ws.participants() if ctx.ws.trials_dir(pid).is_dir()
        for _ in ctx.ws.trials_dir(pid).iterdir()
    )  # fmt: skip
    if problems:
        out.print(f"[red]{len(problems)} problem(s)[/] in {ctx.ws.root}/ ({n_files} files)")
        raise typer.Exit(1)
    out.print(f"ok: {n_files} files in {escape(str(ctx.ws.root))}/, no problem")
