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
):
    """Every figure of the paper's results section, as PDF and PNG, in <out>/figures/.

    The data are the lab's participants/ when it holds trials; otherwise the synthetic demo
    study (flown first if absent), and then every figure says "synthetic data".
    """
    if ctx.invoked_subcommand is not None:
        return
    from hsastudy.analysis.analyze import analyse
    from hsastudy.analysis.paper import draw_paper_figures, write_report
    from hsastudy.demo import run_demo

    c = context(study, protocol, root, out_dir)
    p, ws, out_dir = c.protocol, c.ws, c.results
    real = any(ws.has_flown(pid) for pid in ws.participants())
    if real:
        tables = out_dir
        analyse(ws.root, tables, list(p.condition_names))
    else:
        tables = out_dir / "demo"
        if not (tables / "stats.json").exists():
            out.print("no trials in participants/: running the synthetic demo study first")
            run_demo(p, tables)
    draw_paper_figures(tables, out_dir / "figures", synthetic=not real)
    write_report(tables, out_dir / "figures", out_dir / "report.html", synthetic=not real)
    out.print(
        f"figures ({'lab data' if real else 'synthetic data'}) in "
        f"{escape(str(out_dir / 'figures'))}/: failures, metrics, tlx, post, rankings "
        f"(.pdf, .png); report {escape(str(out_dir / 'report.html'))}"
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
    from hsastudy.analysis.figures import trajectory_figure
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
    from hsastudy.analysis.figures import overlay_figure
    from hsastudy.logs.mcaplog import read_trial
    from hsastudy.runner import scan_attempts
    from hsastudy.vocab import AttemptStatus, Outcome

    c = context(study, protocol, root)
    p, ws = c.protocol, c.ws
    output = output or c.results / "figures" / "overlay.png"
    paths: dict[str, list] = {name: [] for name in p.condition_names}
    synthetic = True
    for pid in ws.participants():
        for a in scan_attempts(ws, pid):
            if a.status != AttemptStatus.COMPLETE or a.condition not in paths:
                continue
            log = read_trial(a.path)
            synthetic &= log.trial["input"].get("kind") == "synthetic"
            paths[a.condition].append((log.ticks["pos_m"], log.outcome == Outcome.CRASH))
    if not any(paths.values()):
        raise HsaStudyError(f"no complete trial logs under {ws.root}/")
    overlay_figure(paths, p.uav.start_xy_m, (p.arena.width_m, p.arena.height_m), output, synthetic)
    out.print(f"wrote {escape(str(output))}")
