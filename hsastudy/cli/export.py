"""`hsastudy export`: the study as an open data package (Frictionless, Parquet, sha256)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from hsastudy.cli.common import ProtocolOpt, RootOpt, StudyOpt, context, out


def export(
    dest: Annotated[Path, typer.Argument(help="A new folder for the package.")],
    root: RootOpt = None,
    results: Annotated[
        Path | None,
        typer.Option("--results", help="The analysis to export (default: the study's results/)."),
    ] = None,
    logs: Annotated[bool, typer.Option("--logs", help="Include the raw MCAP logs.")] = False,
    workers: Annotated[
        int | None, typer.Option(min=1, help="Processes reading logs (default: every core).")
    ] = None,
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
):
    """An open data package of the study, ready to deposit: datapackage.json (validated),
    the tidy tables with a codebook, the protocol and its hash, every tick as Parquet,
    optionally the logs; every file with its sha256. Refuses anything that looks personal."""
    from hsastudy.analysis.analyze import analyse
    from hsastudy.analysis.export import export_package
    from hsastudy.analysis.paper import analysis_is_current, kind_of

    c = context(study, protocol, root, results)
    if not analysis_is_current(c.ws.root, c.results):
        out.print("the analysis is missing or older than the data: analysing first")
        analyse(c.ws.root, c.results, list(c.protocol.condition_names))
    kind = kind_of(c.results)
    d = export_package(dest, c.ws.root, c.results, c.protocol, kind, logs, workers)
    info = d["hsastudy"]
    out.print(
        f"package in {escape(str(dest))}/ ({kind} data, {info['participants']} participants, "
        f"{info['ticks']} ticks, {len(d['resources'])} files with their sha256): valid "
        "Frictionless Data Package; check with `frictionless validate "
        f"{escape(str(dest / 'datapackage.json'))}` or `sha256sum -c SHA256SUMS`"
    )
