"""`hsastudy demo`: the whole synthetic study on the bundled protocol."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from hsastudy.cli.analysis import print_summary
from hsastudy.cli.common import ProtocolOpt, StudyOpt, context, err, out


def demo(
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", help="Folder of the demo study (default: results/demo)."),
    ] = None,
    participants: Annotated[int, typer.Option(min=1, max=999, help="Synthetic participants.")] = 12,
    seed: Annotated[int, typer.Option(min=0, help="Study seed.")] = 2021,
    workers: Annotated[
        int | None, typer.Option(min=1, help="Processes (default: every core).")
    ] = None,
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
):
    """The whole synthetic study: schedule, fly every trial in parallel, analyse, draw."""
    from hsastudy.demo import run_demo

    ctx = context(study, protocol)
    p = ctx.protocol
    out_dir = out_dir or ctx.results / "demo"
    t0 = time.perf_counter()
    from rich.progress import Progress  # (lazy: rich.progress costs start-up)

    with Progress(console=err) as bar:
        task = bar.add_task("synthetic participants", total=participants)
        result = run_demo(
            p, out_dir, participants, seed, workers, progress=lambda pid, n: bar.advance(task)
        )
    print_summary(result["summary"])
    out.print(
        f"synthetic study done in {time.perf_counter() - t0:.1f} s ({result['flown']} trials "
        f"flown): logs in {escape(str(out_dir / 'participants'))}/, tables in "
        f"{escape(str(out_dir))}/, figures in {escape(str(out_dir / 'figures'))}/, report "
        f"{escape(str(out_dir / 'report.html'))}"
    )
