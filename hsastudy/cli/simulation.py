"""`hsastudy power`: the power of the study design, by simulating whole studies on Dask."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape
from rich.table import Table

from hsastudy.cli.common import OutDirOpt, ProtocolOpt, StudyOpt, comma_list, context, err, out
from hsastudy.errors import HsaStudyError

if TYPE_CHECKING:
    from rich.progress import TaskID

SchedulerOpt = Annotated[
    str | None,
    typer.Option(
        help="An external dask scheduler: tcp://HOST:8786, or tls://HOST:PORT with --security. "
        "Default: a local cluster on loopback, over TLS with certificates made for the run."
    ),
]
SecurityOpt = Annotated[
    Path | None,
    typer.Option(help="For a tls:// --scheduler: a TOML file with ca_file, cert_file, key_file."),
]
WorkersOpt = Annotated[
    int | None,
    typer.Option(min=1, help="Local worker processes (default: every core; at most 4 per core)."),
]


def _warn(message: str) -> None:
    err.print(f"[yellow]{escape(message)}[/]")


def sizes_option(text: str) -> list[int]:
    sizes = sorted(comma_list(text, int, "8,12,16"))
    if not sizes or sizes[0] < 3 or sizes[-1] > 999:
        raise typer.BadParameter("participants per study must be between 3 and 999")
    return sizes


def progress_bar():
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TimeRemainingColumn,
    )  # (lazy: rich.progress costs start-up)

    return Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=err,
    )


def power(
    participants: Annotated[
        str, typer.Option("--participants", help="Sample sizes, comma-separated.")
    ] = "8,12,16,24",
    studies: Annotated[
        int, typer.Option(min=1, max=100_000, help="Synthetic studies per sample size.")
    ] = 100,
    alpha: Annotated[float, typer.Option(min=1e-6, max=0.5, help="Significance level.")] = 0.05,
    seed: Annotated[int, typer.Option(min=0, help="Base seed of the studies.")] = 1,
    scheduler: SchedulerOpt = None,
    security: SecurityOpt = None,
    workers: WorkersOpt = None,
    out_dir: OutDirOpt = None,
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
):
    """Power of every task-metric effect by sample size, from simulated studies (Dask)."""
    from hsastudy.batch.executor import check_scheduler, check_workers
    from hsastudy.batch.power import run_power

    sizes = sizes_option(participants)
    check_workers(workers)
    check_scheduler(scheduler, security)
    ctx = context(study, protocol, None, out_dir)
    t0 = time.perf_counter()
    with progress_bar() as bar:
        task = bar.add_task("synthetic studies", total=len(sizes) * studies)
        try:
            table = run_power(
                ctx.protocol,
                sizes,
                studies,
                ctx.results,
                alpha,
                seed,
                scheduler,
                workers,
                progress=lambda i, n: bar.update(task, completed=i, total=n),
                security=security,
                warn=_warn,
            )
        except KeyboardInterrupt:
            err.print(
                "[yellow]interrupted:[/] the studies already done are kept in "
                f"{escape(str(ctx.results / 'power_studies.jsonl'))}; the same command resumes"
            )
            raise typer.Exit(130) from None
    shown = Table("measure", "effect", *(f"n = {n}" for n in sizes), title="power")
    for (measure, effect), rows in table.groupby(["measure", "effect"], sort=False):
        shown.add_row(measure, effect, *(f"{p:.2f}" for p in rows["power"]))
    out.print(shown)
    out.print(
        f"{len(sizes) * studies} studies in {time.perf_counter() - t0:.0f} s: "
        f"{escape(str(ctx.results / 'power.csv'))}, power.md, power.pdf/.png"
    )


def sweep(
    settings: Annotated[
        list[str],
        typer.Option("--set", help="A protocol key and its values: control.cbf_k1=4,16 (repeat)."),
    ],
    seeds: Annotated[int, typer.Option(min=1, max=1000, help="Studies per cell.")] = 3,
    participants: Annotated[int, typer.Option(min=3, max=999, help="Per study.")] = 12,
    alpha: Annotated[float, typer.Option(min=1e-6, max=0.5, help="Significance level.")] = 0.05,
    seed: Annotated[int, typer.Option(min=0, help="Base seed of the studies.")] = 1,
    scheduler: SchedulerOpt = None,
    security: SecurityOpt = None,
    workers: WorkersOpt = None,
    out_dir: Annotated[
        Path | None, typer.Option("--out", help="Folder (default: results/sweep).")
    ] = None,
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
):
    """The synthetic study over a grid of protocol values: every finding per cell (Dask)."""
    from hsastudy.batch.executor import check_scheduler, check_workers
    from hsastudy.batch.sweep import ALL_TASK_FINDINGS, parse_setting, run_sweep

    check_workers(workers)
    check_scheduler(scheduler, security)
    parsed = [parse_setting(s) for s in settings]
    ctx = context(study, protocol, None)
    out_dir = out_dir or ctx.results / "sweep"
    n_cells = 1
    for _, values in parsed:
        n_cells *= len(values)
    t0 = time.perf_counter()
    with progress_bar() as bar:
        task = bar.add_task("cells x seeds", total=n_cells * seeds)
        try:
            table, shares, refused = run_sweep(
                ctx.protocol, parsed, seeds, out_dir, participants, alpha, seed, scheduler,
                workers, progress=lambda i, n: bar.update(task, completed=i, total=n),
                security=security, warn=_warn,
            )  # fmt: skip
        except KeyboardInterrupt:
            err.print(
                "[yellow]interrupted:[/] the studies already done are kept in "
                f"{escape(str(out_dir / 'sweep_cells.jsonl'))}; the same command resumes"
            )
            raise typer.Exit(130) from None
    for cell, why in refused:
        err.print(f"[yellow]skipped[/] {escape(str(cell))}: {escape(why)}")
    best = shares[shares["finding"] == ALL_TASK_FINDINGS].sort_values("reproduced")
    for _, row in best.tail(5).iterrows():
        label = " ".join(f"{k}={row[k]}" for k, _ in parsed)
        out.print(
            f"{label}: all task findings reproduced in {row['reproduced']:.0%} of studies "
            "(SA = HSA = 0 failures, true by construction, not counted)"
        )
    out.print(
        f"{n_cells - len(refused)} cells x {seeds} seeds in {time.perf_counter() - t0:.0f} s: "
        f"{escape(str(out_dir / 'sweep.csv'))} ({len(table)} rows), "
        f"{escape(str(out_dir / 'sweep_replication.csv'))} and a figure per key"
    )


def calibrate(
    budget: Annotated[
        int,
        typer.Option(min=10, max=100_000, help="Whole synthetic studies to fly (design + check)."),
    ] = 400,
    seed: Annotated[int, typer.Option(min=0, help="Base seed of the design and the studies.")] = 1,
    scheduler: SchedulerOpt = None,
    security: SecurityOpt = None,
    workers: WorkersOpt = None,
    out_dir: Annotated[
        Path | None, typer.Option("--out", help="Folder (default: results/calibration).")
    ] = None,
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
):
    """Calibrate the synthetic study's free parameters against the paper's numbers (Dask)."""
    from hsastudy.batch.calibrate import CACHE, run_calibration
    from hsastudy.batch.executor import check_scheduler, check_workers

    check_workers(workers)
    check_scheduler(scheduler, security)
    ctx = context(study, protocol, None)
    out_dir = out_dir or ctx.results / "calibration"
    t0 = time.perf_counter()
    with progress_bar() as bar:
        tasks: dict[str, TaskID] = {}

        def tell(phase: str, done: int, total: int) -> None:
            if phase not in tasks:
                tasks[phase] = bar.add_task(f"{phase} studies", total=total)
            bar.update(tasks[phase], completed=done, total=total)

        try:
            result = run_calibration(ctx.protocol, budget, out_dir, seed, scheduler, workers,
                                     progress=tell, security=security, warn=_warn)  # fmt: skip
        except KeyboardInterrupt:
            err.print(
                "[yellow]interrupted:[/] the studies already done are kept in "
                f"{escape(str(out_dir / CACHE))}; the same command resumes"
            )
            raise typer.Exit(130) from None
    shown = Table("parameter", "median", "90 % interval", "prior", title="posterior")
    for p in result["posterior"]:
        shown.add_row(p["parameter"], f"{p['median']:.4g}", f"{p['q05']:.4g} – {p['q95']:.4g}",
                      f"{p['prior_low']:g} – {p['prior_high']:g}")  # fmt: skip
    out.print(shown)
    shown = Table("number", "paper", "predictive 5–95 %", "percentile", title="predictive")
    for n in result["predictive"]:
        flag = " (by construction)" if n["by_construction"] else ""
        shown.add_row(n["number"] + flag, f"{n['paper']:g}", f"{n['p05']:.3g} – {n['p95']:.3g}",
                      f"{n['percentile']:.0f}")  # fmt: skip
    out.print(shown)
    out.print(
        f"{budget} studies in {time.perf_counter() - t0:.0f} s (effective posterior sample "
        f"{result['effective_sample_size']:.0f}): {escape(str(out_dir / 'calibration.json'))}, "
        "posterior.csv, predictive.csv, predictive.json"
    )
    out.print(
        "to ship it: predictive.json as hsastudy/paper_predictive.json and calibration.json's "
        '"shipped" values into the protocol (docs/calibration.md); the predictive is shown only '
        "for that protocol and this engine"
    )


def _dts_option(text: str) -> tuple[float, ...]:
    dts = tuple(sorted(comma_list(text, float, "0.001,0.01,0.02 (seconds)")))
    if not dts or dts[0] < 1e-4 or dts[-1] > 0.1:
        raise typer.BadParameter("each control period must be between 0.0001 and 0.1 s")
    return dts


def falsify(
    budget: Annotated[
        int, typer.Option(min=1, max=1_000_000, help="Candidate flights (6 s each).")
    ] = 200,
    dt: Annotated[
        str, typer.Option("--dt", help="Control periods to search, s, comma-separated.")
    ] = "0.001,0.01,0.02",
    filter_sampling: Annotated[
        str | None,
        typer.Option(
            "--filter",
            help="zoh | continuous: the filter's sampling (default: the protocol's "
            "control.cbf_sampling).",
        ),
    ] = None,
    plant: Annotated[
        str | None, typer.Option(help="ideal | lag (default: the protocol's plant.model).")
    ] = None,
    participants: Annotated[
        int,
        typer.Option(min=1, max=99, help="Synthetic participants whose SA/HSA trials it flies."),
    ] = 2,
    seed: Annotated[int, typer.Option(min=0, help="Study seed of their schedules.")] = 1,
    scheduler: SchedulerOpt = None,
    security: SecurityOpt = None,
    workers: Annotated[
        int | None,
        typer.Option(min=1, help="Worker processes (default: every core; 1: in this process)."),
    ] = None,
    out_dir: Annotated[
        Path | None, typer.Option("--out", help="Folder (default: results/falsify).")
    ] = None,
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
):
    """Search stylus inputs that bring SA/HSA closest to a trunk or wall (CMA-ES, random shooting
    and the test adversaries); writes the worst input as a recording `run` can replay."""
    import dataclasses

    from hsastudy.batch import falsify as fz
    from hsastudy.batch.executor import check_scheduler, check_workers, parallel_map
    from hsastudy.inputs.recorded import write_csv
    from hsastudy.study.protocol_model import PLANTS, SAMPLINGS
    from hsastudy.study.workspace import write_json

    dts = _dts_option(dt)
    if filter_sampling is not None and filter_sampling not in SAMPLINGS:
        raise typer.BadParameter(f"one of {', '.join(SAMPLINGS)}", param_hint="--filter")
    if plant is not None and plant not in PLANTS:
        raise typer.BadParameter(f"one of {', '.join(PLANTS)}", param_hint="--plant")
    n_workers = check_workers(workers)
    check_scheduler(scheduler, security)
    ctx = context(study, protocol, None)
    p = ctx.protocol
    p = dataclasses.replace(
        p,
        control=dataclasses.replace(
            p.control, cbf_sampling=filter_sampling or p.control.cbf_sampling
        ),
        plant=dataclasses.replace(p.plant, model=plant or p.plant.model),
    )
    out_dir = out_dir or ctx.results / "falsify"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HsaStudyError(f"cannot make {out_dir}: {exc.strerror or exc}") from None
    t0 = time.perf_counter()
    with progress_bar() as bar, parallel_map(scheduler, n_workers, security) as run_map:
        task = bar.add_task("candidate flights", total=budget)
        try:
            found = fz.search(
                p, budget, dts, seed, participants, run_map,
                progress=lambda i, n: bar.update(task, completed=i, total=n), workers=n_workers,
            )  # fmt: skip
        except KeyboardInterrupt:
            err.print("[yellow]interrupted:[/] nothing written")
            raise typer.Exit(130) from None
    case, candidate, flight = found.worst
    times, samples = fz.recording(p, case, candidate)
    recording = out_dir / "worst.csv"
    write_csv(recording, times, samples)
    margin = p.control.cbf_margin_m
    summary = {
        "budget": budget,
        "sampling": p.control.cbf_sampling,
        "plant": p.plant.model,
        "margin_m": margin,
        "study_seed": seed,
        "worst": {
            **dataclasses.asdict(case),
            **dataclasses.asdict(flight),
            "input": candidate if isinstance(candidate, str) else "parametrised",
            "theta": None if isinstance(candidate, str) else [float(v) for v in candidate],
            "recording": recording.name,
        },
        "per_dt": {
            str(d): {**dataclasses.asdict(c), **dataclasses.asdict(f)}
            for d, (c, _, f) in sorted(found.worst_per_dt().items())
        },
    }
    write_json(out_dir / "falsify.json", summary)
    title = f"falsify: {p.control.cbf_sampling} filter, {p.plant.model} plant"
    shown = Table("dt (s)", "flights", "smallest clearance beyond the margin (mm)", "contacts",
                  "brake ticks", title=title)  # fmt: skip
    for d, (_, _, f) in sorted(found.worst_per_dt().items()):
        n = sum(1 for c, _, _ in found.flights if c.dt_s == d)
        total_contacts = sum(fl.contacts for c, _, fl in found.flights if c.dt_s == d)
        brakes = sum(fl.brakes for c, _, fl in found.flights if c.dt_s == d)
        shown.add_row(
            f"{d:g}", str(n), f"{f.clearance_m * 1000:.4f}", str(total_contacts), str(brakes)
        )
    out.print(shown)
    if flight.contacts:
        verdict = "[red]CONTACT[/]"
    elif flight.clearance_m < -1e-6:
        verdict = "[red]inside the margin[/]"
    else:
        verdict = "[green]margin kept[/]"
    out.print(
        f"{verdict}: smallest clearance {flight.clearance_m * 1000:+.4f} mm beyond the "
        f"{margin * 1000:g} mm margin ({case.participant} trial {case.trial} {case.condition}, "
        f"dt = {case.dt_s:g} s, {len(found.flights)} flights in {time.perf_counter() - t0:.0f} s)"
    )
    out.print(
        f"worst input: {escape(str(recording))} (replay: schedule --participants {participants} "
        f"--prefix S --seed {seed}, then run {case.participant} --trial {case.trial} --input "
        f"recorded --recording {escape(str(recording))}, with control.dt_s = {case.dt_s:g})"
    )
