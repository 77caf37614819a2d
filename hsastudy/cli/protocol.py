"""`hsastudy protocol show|check`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from hsastudy.cli.common import context, load_protocol, out
from hsastudy.study import protocol as protocol_mod

app = typer.Typer(help="Show or check a study protocol file.", no_args_is_help=True)


@app.command("show")
def protocol_show(file: Annotated[Path | None, typer.Argument(help="Protocol file.")] = None):
    """Print the resolved protocol as a table, with its content hash (default: the study's)."""
    p = load_protocol(file) if file is not None else context(None).protocol
    table = Table(title=f"protocol {escape(p.protocol.name)}", show_lines=False)
    table.add_column("key")
    table.add_column("value", overflow="fold")
    for section, values in p.to_dict().items():
        for key, value in values.items():
            table.add_row(f"{section}.{key}", escape(str(value)))
    out.print(table)
    out.print(
        f"barrier radius r = {p.barrier_radius_m:g} m (tree + UAV radius "
        f"{p.contact_radius_m:g} m + margin {p.control.cbf_margin_m:g} m)"
    )
    out.print(f"sha256 {p.hash}")
    out.print(f"pilot sha256 {p.pilot_hash} (synthetic participants only; not in the hash above)")


@app.command("check")
def protocol_check(file: Annotated[Path, typer.Argument(help="Protocol file to validate.")]):
    """Validate a protocol file: exit 0 if usable, else exit 2 with every broken rule."""
    p = protocol_mod.load(file)
    out.print(
        f"[green]ok[/] {escape(str(file))}: protocol {escape(p.protocol.name)}, "
        f"sha256 {p.hash[:16]}"
    )
