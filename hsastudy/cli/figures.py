"""`hsastudy figures` (the paper's results figures), `figures trials`, `figures overlay`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from hsastudy.cli.common import OutDirOpt, ProtocolOpt, RootOpt, StudyOpt, context, err, out
from hsastudy.errors import HsaStudyError

app = typer.Typer(help="The paper's figures, and trajectory pictures.", invoke_without_command=True)


@app.callback()
def figures_main(
    ctx: typer.Context,
    root: RootOpt = None,
    out_dir: OutDirOpt = None,
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
    workers: Annotated[
        int | None, typer.Option(min=1, help="Processes (default: every core, at most 5).")
    ] = None,
):
    """Every figure of the paper's results section (PDF + PNG) in <out>/figures/, and the
    report (<out>/report.html and .md), drawn from the analysis outputs.

    The data are the lab's participants/ when it holds trials (analysed first only if the
    analysis is missing or older than a log or questionnaire); otherwise the synthetic demo
    study (flown first if absent). Every figure and the report say which participants they
    hold.
    """
    if ctx.invoked_subcommand is not None:
        return
    import os

    from rich.progress import Progress

    from hsastudy.analysis.paper import (
        GROUPS,
        analysis_is_current,
        draw_paper_figures,
        kind_of,
        read_summary,
    )
    from hsastudy.analysis.report import write_report

    c = context(study, protocol, root, out_dir)
    p, ws, results = c.protocol, c.ws, c.results
    if any(ws.has_flown(pid) for pid in ws.participants()):
        tables = results
        if not analysis_is_current(ws.root, tables):
            from hsastudy.analysis.analyze import analyse

            out.print("the analysis is missing or older than the data: analysing first")
            analyse(ws.root, tables, list(p.condition_names))
    else:
        tables = results / "demo"
        if not (tables / "stats.json").exists():
            from hsastudy.demo import run_demo

            out.print("no trials in participants/: running the synthetic demo study first")
            run_demo(p, tables)
    summary = read_summary(tables)
    kind = kind_of(tables, summary)
    figures_dir = results / "figures"
    with Progress(console=err, transient=True) as bar:
        task = bar.add_task("drawing figures", total=len(GROUPS))
        draw_paper_figures(tables, figures_dir, kind, workers or min(5, os.cpu_count() or 1),
                           progress=lambda group: bar.advance(task))  # fmt: skip
    report = write_report(summary, figures_dir, results / "report.html", kind)
    out.print(
        f"figures ({kind} data) in {escape(str(figures_dir))}/: {', '.join(GROUPS)} (.pdf, "
        f".png; one .png per measure in panels/); report {escape(str(report))} (and .md)"
    )


@app.command("trials")
def figures_trials(
    participant: str,
    root: RootOpt = None,
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", help="Folder for the pictures (default: results/figures/trials)."),
    ] = None,
    study: StudyOpt = None,
):
    """Each of a participant's trials top-down: path coloured by speed, contacts, crash."""
    from hsastudy.analysis.maps import trajectory_figure
    from hsastudy.logs.mcaplog import read_trial
    from hsastudy.runner import scan_attempts
    from hsastudy.study.layout import Layout
    from hsastudy.vocab import AttemptStatus

    c = context(study, None, root)
    ws = c.ws
    out_dir = out_dir or c.results / "figures" / "trials"
    attempts = scan_attempts(ws, participant)
    if not attempts:
        raise HsaStudyError(f"{participant} has no trial logs in {ws.root}/")
    for a in attempts:
        if a.status == AttemptStatus.UNREADABLE:
            err.print(f"[yellow]skipped[/] {escape(a.path.name)}: {escape(a.problem or '')}")
            continue
        log = read_trial(a.path)
        target = out_dir / participant / a.path.with_suffix(".png").name
        trajectory_figure(
            Layout.from_dict(log.trial["layout"]),
            log.ticks,
            f"{participant} trial {a.trial} ({a.condition}), attempt {a.attempt}: "
            f"{log.outcome or a.status}",
            target,
            log.events,
        )
    out.print(f"{len(attempts)} pictures in {escape(str(out_dir / participant))}/")


@app.command("overlay")
def figures_overlay(
    root: RootOpt = None,
    output: Annotated[
        Path | None,
        typer.Option("-o", "--output", help="PNG to write (default: results/figures/overlay.png)."),
    ] = None,
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
):
    """All paths per condition, overlaid on the common start pose."""
    from hsastudy.analysis.figures import MIXED
    from hsastudy.analysis.maps import overlay_figure
    from hsastudy.logs.mcaplog import read_trial
    from hsastudy.runner import scan_attempts
    from hsastudy.vocab import AttemptStatus, Outcome, ParticipantKind

    c = context(study, protocol, root)
    p, ws = c.protocol, c.ws
    output = output or c.results / "figures" / "overlay.png"
    paths: dict[str, list] = {name: [] for name in p.condition_names}
    synthetic = set()  # per log: flown by a synthetic participant or not
    for pid in ws.participants():
        for a in scan_attempts(ws, pid):
            if a.status != AttemptStatus.COMPLETE or a.condition not in paths:
                continue
            log = read_trial(a.path)
            synthetic.add(log.trial["input"].get("kind") == ParticipantKind.SYNTHETIC)
            paths[a.condition].append((log.ticks["pos_m"], log.outcome == Outcome.CRASH))
    if not any(paths.values()):
        raise HsaStudyError(f"no complete trial logs under {ws.root}/")
    kinds = {frozenset([True]): ParticipantKind.SYNTHETIC, frozenset([False]): ParticipantKind.REAL}
    kind = kinds.get(frozenset(synthetic), MIXED)
    overlay_figure(paths, p.uav.start_xy_m, (p.arena.width_m, p.arena.height_m), output, kind)
    out.print(f"wrote {escape(str(output))}")
