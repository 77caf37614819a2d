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
survey_app = typer.Typer(
    help="Questionnaires: NASA-TLX, post-condition survey, rankings.", no_args_is_help=True
)
app.add_typer(survey_app, name="survey")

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


InputOpt = Annotated[str, typer.Option("--input", help="synthetic, recorded or live.")]


@app.command()
def run(
    participant: Annotated[str, typer.Argument(help="Participant id (S.. for synthetic).")],
    input_kind: InputOpt = "synthetic",
    recording: Annotated[Path | None, typer.Option(help="CSV or MCAP to replay.")] = None,
    trial: Annotated[int | None, typer.Option("--trial", help="Run this trial index.")] = None,
    run_all: Annotated[bool, typer.Option("--all", help="Run every pending trial.")] = False,
    again: Annotated[bool, typer.Option(help="Re-run a complete trial as a new attempt.")] = False,
    seed: Annotated[int, typer.Option(help="Study seed of synthetic participants.")] = 1,
    device: Annotated[str, typer.Option(help="Live device bridge.")] = "udp://127.0.0.1:9870",
    allow_remote: Annotated[
        bool, typer.Option(help="Allow listening on a non-loopback address.")
    ] = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = Path("participants"),
):
    """Run a participant's next pending trial (or --trial N, or --all) and log it to MCAP."""
    from rich.progress import Progress

    from . import runner, study
    from .mcaplog import read_trial

    p = _load_protocol(protocol)
    ws = Workspace(root)
    if input_kind == "synthetic":
        make = study.synthetic_source(p, participant, seed)
    elif input_kind == "recorded":
        if recording is None:
            raise HsaStudyError("--input recorded needs --recording FILE.csv|FILE.mcap")
        make = study.recorded_source(p, recording)
    elif input_kind == "live":
        from .live import LiveInput

        source = LiveInput(device, p.control.dt_s, p.live.device_timeout_s, allow_remote)

        def make(layout, row):
            source.restart()
            return source
    else:
        raise HsaStudyError(f"--input {input_kind!r}: must be synthetic, recorded or live")
    for a in runner.scan_attempts(ws, participant):
        if a.status in ("incomplete", "aborted", "unreadable"):
            err.print(
                f"[yellow]note:[/] {escape(a.path.name)} is {a.status}"
                f"{' (' + escape(a.problem) + ')' if a.problem else ''}; kept, "
                "the trial runs again as a new attempt"
            )
    if trial is not None:
        todo = [trial]
    else:
        todo = runner.pending_trials(ws, participant)
        if not todo:
            out.print(f"{participant}: every scheduled trial is complete")
            return
        todo = todo if run_all else todo[:1]
    with Progress(console=err, transient=True, disable=len(todo) < 2) as bar:
        task = bar.add_task(f"{participant}", total=len(todo))
        for index in todo:
            path = runner.run_trial(
                p,
                ws,
                participant,
                index,
                make,
                again=again,
                on_status=lambda m: err.print(f"[yellow]{escape(m)}[/]"),
            )
            if input_kind == "live":
                st = source.stats.summary()
                out.print(
                    f"live link: {st['ticks']} ticks, {st['overruns']} overruns "
                    f"({st['overrun_pct']:.3f} %), p99 tick {st['p99_tick_ms']:.3f} ms, "
                    f"dropped {st['malformed'] + st['wrong_version'] + st['out_of_order']}"
                    f" bad packets, {st['pauses']} pauses"
                )
            log = read_trial(path, with_ticks=False)
            out.print(f"{participant} trial {index}: {log.outcome} -> {escape(str(path))}")
            bar.advance(task)


@app.command()
def status(
    participant: Annotated[
        str | None, typer.Argument(help="One participant (default: all).")
    ] = None,
    protocol: ProtocolOpt = None,
    root: RootOpt = Path("participants"),
):
    """Trials done / pending / incomplete per participant, outcomes, questionnaires missing."""
    from . import runner
    from .surveys import SurveyStore

    p = _load_protocol(protocol)
    ws = Workspace(root)
    store = SurveyStore(ws)
    ids = [participant] if participant else ws.participants()
    table = Table(
        "participant", "done", "pending", "kept attempts", "outcomes", "questionnaires missing"
    )
    for pid in ids:
        if not ws.schedule_path(pid).exists():
            table.add_row(pid, "–", "no schedule", "", "", "")
            continue
        attempts = runner.scan_attempts(ws, pid)
        rows = runner.trial_status(ws.read_schedule(pid), attempts)
        done = [r for r in rows if r["done"]]
        kept = [a for a in attempts if a.status != "complete"]
        outcomes = {}
        for r in done:
            outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
        table.add_row(
            pid,
            str(len(done)),
            str(len(rows) - len(done)),
            ", ".join(f"t{a.trial}a{a.attempt} {a.status}" for a in kept) or "–",
            ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())) or "–",
            ", ".join(store.missing(pid, p.condition_names)) or "–",
        )
    out.print(table)


@app.command()
def inspect(file: Annotated[Path, typer.Argument(help="A trial log (.mcap).")]):
    """Integrity, who, which condition, outcome, duration, metrics and tick count of a log."""
    import numpy as np

    from .mcaplog import read_trial
    from .metrics import trial_metrics

    log = read_trial(file)
    t = log.trial
    integrity = "complete" if log.complete else f"truncated ({log.problem})"
    out.print(f"{escape(str(file))}: {integrity}")
    out.print(
        ", ".join(
            f"{k} {escape(str(t.get(k, '?')))}"
            for k in ("participant", "condition", "block", "trial", "attempt")
        )
        + f", input {escape(str((t.get('input') or {}).get('kind', '?')))}"
    )
    out.print(f"outcome {log.outcome or 'none (no trial_end)'}, {log.n_ticks} ticks")
    if log.n_ticks:
        try:
            layout = t["layout"]
            trees = np.asarray(layout["trees"], dtype=float).reshape(-1, 2)
            m = trial_metrics(
                log.ticks,
                t["dt_s"],
                log.solver_status,
                trees,
                layout["tree_radius_m"] + layout["uav_radius_m"],
            )
        except (KeyError, TypeError, ValueError):
            raise HsaStudyError(f"{file}: the /hsa/trial header is malformed") from None
        table = Table("metric", "value")
        for k, v in m.items():
            table.add_row(k, f"{v:.6g}" if isinstance(v, float) else str(v))
        out.print(table)
    if not log.complete:  # reported above; still an error for scripts that check the exit code
        raise HsaStudyError(
            f"{file}: truncated ({log.problem}); {log.n_ticks} ticks readable up "
            "to the last complete chunk"
        )


@app.command()
def replay(
    file: Annotated[Path, typer.Argument(help="A trial log (.mcap) to re-simulate.")],
    condition: Annotated[
        str | None, typer.Option(help="Another condition (counterfactual).")
    ] = None,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Write a new log.")] = None,
):
    """Re-simulate a log's recorded device input under its own or another condition."""
    from .replay import replay_log

    result = replay_log(file, condition, output)
    line = f"replayed {result['ticks']} ticks under {result['condition']}: {result['outcome']}"
    if result["own_condition"]:
        line += (
            "; every logged position reproduced bit for bit"
            if result["identical"]
            else "; [red]positions differ from the log[/]"
        )
    out.print(line + (f"; wrote {escape(str(output))}" if output else ""))


@app.command()
def demo(
    out_dir: Annotated[Path, typer.Option("--out", help="Workspace of the demo study.")] = Path(
        "results/demo"
    ),
    participants: Annotated[int, typer.Option(help="Synthetic participants.")] = 12,
    seed: Annotated[int, typer.Option(help="Study seed.")] = 2021,
    workers: Annotated[int | None, typer.Option(help="Processes (default: every core).")] = None,
    protocol: ProtocolOpt = None,
):
    """The whole synthetic study: schedule, fly every trial in parallel, analyse, draw."""
    import time

    from rich.progress import Progress

    from .study import run_synthetic_study

    p = _load_protocol(protocol)
    root = out_dir / "participants"
    t0 = time.perf_counter()
    with Progress(console=err) as bar:
        task = bar.add_task("synthetic participants", total=participants)
        flown = run_synthetic_study(
            p, root, participants, seed, workers, progress=lambda pid, n: bar.advance(task)
        )
    out.print(f"flew {flown} trials in {time.perf_counter() - t0:.1f} s -> {escape(str(root))}")
    from .analysis import TASK_MEASURES, analyse, collect_trials
    from .stats import fmt_p
    from .study import answer_synthetic_surveys

    trials, _ = collect_trials(root, out_dir / ".cache" / "metrics.json")
    answer_synthetic_surveys(p, root, trials, seed)
    summary = analyse(root, out_dir, list(p.condition_names))
    _print_summary(summary, TASK_MEASURES, fmt_p)
    out.print(
        f"synthetic study done in {time.perf_counter() - t0:.1f} s: logs in "
        f"{escape(str(root))}/, tables in {escape(str(out_dir))}/"
    )


@app.command()
def analyze(
    root: RootOpt = Path("participants"),
    out_dir: Annotated[Path, typer.Option("--out", help="Where the tables go.")] = Path("results"),
    protocol: ProtocolOpt = None,
):
    """Metrics and statistics from every trial log: tables, rANOVA, Tukey."""
    from rich.progress import Progress

    from .analysis import TASK_MEASURES, analyse
    from .stats import fmt_p

    p = _load_protocol(protocol)
    with Progress(console=err, transient=True) as bar:
        task = bar.add_task("reading trial logs", total=None)
        summary = analyse(
            root,
            out_dir,
            list(p.condition_names),
            progress=lambda i, n: bar.update(task, completed=i, total=n),
        )
    _print_summary(summary, TASK_MEASURES, fmt_p)
    out.print(
        f"tables in {escape(str(out_dir))}/: trials.csv failures.csv means.csv "
        f"stats.json stats.md stats.tex ({summary['cache']['cached']} of "
        f"{summary['cache']['files']} logs from the cache)"
    )


def _print_summary(summary, measures, fmt_p):
    fails = Table("condition", "trials", "failures", title="failures (crashes)")
    for r in summary["failures"]:
        fails.add_row(r["condition"], str(r["trials"]), str(r["failures"]))
    out.print(fails)
    table = Table(
        "measure",
        "F",
        "p",
        "p (GG)",
        "n",
        "significant pairs (Tukey)",
        title="repeated-measures ANOVA, successful trials",
    )
    for key, r in summary["measures"].items():
        if "anova" not in r:
            table.add_row(measures.get(key, key), "–", "–", "–", "–", escape(r["error"]))
            continue
        a = r["anova"]
        pairs = ", ".join(f"{t['a']}–{t['b']}" for t in r["posthoc"] if t["significant"])
        table.add_row(
            measures.get(key, key),
            f"F({a['df1']},{a['df2']}) = {a['F']:.4g}",
            fmt_p(a["p"]),
            fmt_p(a["p_gg"]),
            str(a["n_subjects"]),
            pairs or "–",
        )
    out.print(table)
    surveys = Table(
        "questionnaire", "F", "p", "n", "significant pairs (Tukey)", title="questionnaires (rANOVA)"
    )
    for group, label in (("tlx", "TLX "), ("post", "")):
        for key, r in summary.get(group, {}).items():
            if "anova" not in r:
                continue
            a = r["anova"]
            pairs = ", ".join(f"{t['a']}–{t['b']}" for t in r["posthoc"] if t["significant"])
            surveys.add_row(
                f"{label}{key}",
                f"F({a['df1']},{a['df2']}) = {a['F']:.4g}",
                fmt_p(a["p"]),
                str(a["n_subjects"]),
                pairs or "–",
            )
    if surveys.row_count:
        out.print(surveys)
    if summary["excluded"]:
        out.print(f"{len(summary['excluded'])} attempt(s) excluded:")
        for e in summary["excluded"][:10]:
            out.print(f"  {escape(e['file'])}: {e['status']} — {escape(str(e['reason']))}")


@app.command("stats")
def stats_command(
    file: Annotated[Path, typer.Argument(help="A tidy (long) CSV table.")],
    dv: Annotated[str, typer.Option(help="Column of the measure.")],
    within: Annotated[str, typer.Option(help="Column of the within-subject factor.")],
    subject: Annotated[str, typer.Option(help="Column of the subject id.")],
    fmt: Annotated[str, typer.Option("--format", help="json, md or tex.")] = "json",
):
    """rANOVA + Tukey (as MATLAB's repeated-measures multcompare) on any long table."""
    import json

    import pandas as pd

    from . import stats

    if fmt not in ("json", "md", "tex"):
        raise HsaStudyError(f"--format {fmt!r}: must be json, md or tex")
    try:  # "NA" is a condition name, not a missing value: only empty cells are missing
        data = pd.read_csv(file, keep_default_na=False, na_values=[""], dtype=str)
    except FileNotFoundError:
        raise HsaStudyError(f"{file}: no such file") from None
    except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
        raise HsaStudyError(f"{file}: not a readable CSV ({type(exc).__name__})") from None
    result = stats.analyse_measure(data, dv, within, subject)
    if fmt == "json":
        print(json.dumps(result, indent=2))
    elif fmt == "md":
        print(stats.markdown({dv: result}), end="")
    else:
        print(stats.latex({dv: result}), end="")


def _ask(prompt: str, parse):
    """Ask until `parse` accepts the answer (it raises ValueError with the reason)."""
    while True:
        try:
            answer = input(prompt)
        except EOFError:
            raise HsaStudyError(
                "input ended before the questionnaire was complete; nothing was saved"
            ) from None
        try:
            return parse(answer)
        except ValueError as exc:
            err.print(f"[yellow]{escape(str(exc))}[/] — please answer again")


def _pick(prompt: str, options: dict, hint: str):
    """Ask until the answer is one of `options` (case-insensitive); returns its value."""

    def parse(answer: str):
        key = answer.strip().lower()
        if key not in options:
            raise ValueError(hint)
        return options[key]

    return _ask(prompt, parse)


def _confirm(shown: str) -> bool:
    out.print(shown)
    yes_no = {"y": True, "yes": True, "n": False, "no": False}
    return _pick("Save these answers? [y/n] ", yes_no, "answer y or n")


def _store(root: Path):
    from .surveys import SurveyStore

    return SurveyStore(Workspace(root))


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


ConditionOpt = Annotated[str, typer.Option("--condition", "-c", help="The block's condition.")]
ValuesOpt = Annotated[str | None, typer.Option(help="Answers without prompts, comma-separated.")]
ReplaceOpt = Annotated[bool, typer.Option(help="Change an existing answer (kept in history).")]


@survey_app.command("tlx")
def survey_tlx(
    participant: str,
    condition: ConditionOpt,
    values: ValuesOpt = None,
    weighted: Annotated[
        bool, typer.Option(help="Also ask the 15 pairwise comparisons (weighted TLX).")
    ] = False,
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = Path("participants"),
):
    """NASA-TLX for one block: six subscales 0-100 (raw TLX unless --weighted)."""
    import itertools

    from .surveys import TLX_SCALES, TLX_TEXT, parse_score

    p = _load_protocol(protocol)
    p.condition(condition)
    if values is not None and weighted:
        raise HsaStudyError(
            "--weighted asks the 15 pairwise comparisons: it needs the "
            "interactive form, not --values"
        )
    if values is not None:
        answers = dict(zip(TLX_SCALES, _values(values, 6, parse_score), strict=True))
        weights = None
    else:
        while True:
            answers = {}
            for key in TLX_SCALES:
                title, question, lo, hi = TLX_TEXT[key]
                out.print(f"[bold]{title}[/]: {question} (0 = {lo}, 100 = {hi})")
                answers[key] = _ask(f"{title} [0-100]: ", parse_score)
            weights = None
            if weighted:
                weights = dict.fromkeys(TLX_SCALES, 0)
                for a, b in itertools.combinations(TLX_SCALES, 2):
                    pick = _pick(
                        f"Which contributed more to workload: 1 = {TLX_TEXT[a][0]}, "
                        f"2 = {TLX_TEXT[b][0]}? ",
                        {"1": a, "2": b},
                        "answer 1 or 2",
                    )
                    weights[pick] += 1
            shown = ", ".join(f"{k} {v}" for k, v in answers.items())
            if _confirm(f"{participant} {condition} TLX: {shown}"):
                break
    extra = {"variant": "weighted" if weights else "raw"}
    if weights:
        extra["weights"] = weights
    action = _store(root).save(participant, "tlx", condition, answers, p.hash, replace, extra)
    out.print(f"TLX {participant} {condition}: {action}")


@survey_app.command("post")
def survey_post(
    participant: str,
    condition: ConditionOpt,
    values: ValuesOpt = None,
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = Path("participants"),
):
    """Post-condition survey Q1-Q6 (0-100; Q6 only where the condition had haptic feedback)."""
    from .surveys import POST_QUESTIONS, parse_score, validate_post

    p = _load_protocol(protocol)
    haptic = p.condition(condition).haptic
    if values is not None:
        parts = [v.strip() for v in values.split(",")]
        if len(parts) not in (5, 6):
            raise HsaStudyError("--values needs 5 values (Q1-Q5) or 6 (with Q6)")
        try:
            answers = validate_post(dict(zip(POST_QUESTIONS, parts, strict=False)), haptic)
        except ValueError as exc:
            raise HsaStudyError(f"--values: {exc}") from None
    else:
        while True:
            answers = {}
            for key, question in POST_QUESTIONS.items():
                if key == "q6" and not haptic:
                    answers["q6"] = None
                    continue
                out.print(
                    f"[bold]{key.upper()}[/] {question} (0-100"
                    + (", empty if you did not feel any" if key == "q6" else "")
                    + ")"
                )
                parse = (
                    parse_score
                    if key != "q6"
                    else (lambda a: None if not a.strip() else parse_score(a))
                )
                answers[key] = _ask(f"{key.upper()} [0-100]: ", parse)
            shown = ", ".join(f"{k} {'–' if v is None else v}" for k, v in answers.items())
            if _confirm(f"{participant} {condition} post-condition: {shown}"):
                break
    action = _store(root).save(participant, "post", condition, answers, p.hash, replace)
    out.print(f"post-condition {participant} {condition}: {action}")


@survey_app.command("rank")
def survey_rank(
    participant: str,
    values: Annotated[
        str | None,
        typer.Option(help="Five orders best->worst, ';'-separated, e.g. 'HSA,SA,HSC,NA;...'."),
    ] = None,
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = Path("participants"),
):
    """Final rankings: for each of five criteria, the conditions from best to worst."""
    from .surveys import RANK_CRITERIA, RANK_TEXT, validate_ranking

    p = _load_protocol(protocol)
    conds = p.condition_names

    def parse(text):
        return validate_ranking(text.split(","), conds)

    if values is not None:
        orders = [o for o in values.split(";")]
        if len(orders) != len(RANK_CRITERIA):
            raise HsaStudyError(f"--values needs {len(RANK_CRITERIA)} orders separated by ';'")
        try:
            answers = {c: parse(o) for c, o in zip(RANK_CRITERIA, orders, strict=True)}
        except ValueError as exc:
            raise HsaStudyError(f"--values: {exc}") from None
    else:
        while True:
            answers = {}
            for crit in RANK_CRITERIA:
                out.print(
                    f"[bold]{crit}[/]: {RANK_TEXT[crit]} Order {', '.join(conds)} from "
                    "best to worst, comma-separated."
                )
                answers[crit] = _ask(f"{crit}: ", parse)
            shown = "; ".join(f"{k} {','.join(v)}" for k, v in answers.items())
            if _confirm(f"{participant} rankings: {shown}"):
                break
    action = _store(root).save(participant, "rank", None, answers, p.hash, replace)
    out.print(f"rankings {participant}: {action}")


@survey_app.command("import")
def survey_import(
    file: Annotated[Path, typer.Argument(help="CSV in one of the templates.")],
    replace: ReplaceOpt = False,
    protocol: ProtocolOpt = None,
    root: RootOpt = Path("participants"),
):
    """Import a whole study's answers from a CSV (validated all or nothing)."""
    from .surveys import import_rows, read_import

    p = _load_protocol(protocol)
    kind, rows = read_import(file, p)
    counts = import_rows(_store(root), kind, rows, p.hash, replace)
    out.print(f"{kind}: " + ", ".join(f"{v} {k}" for k, v in counts.items()))


figures_app = typer.Typer(
    help="The paper's figures, and trajectory pictures.", invoke_without_command=True
)
app.add_typer(figures_app, name="figures")


@figures_app.callback()
def figures_main(
    ctx: typer.Context,
    root: RootOpt = Path("participants"),
    out_dir: Annotated[Path, typer.Option("--out", help="Where the tables go.")] = Path("results"),
    protocol: ProtocolOpt = None,
):
    """Every figure of the paper's results section, as PDF and PNG, in <out>/figures/.

    The data are the lab's participants/ when it holds trials; otherwise the synthetic demo
    study (flown first if absent), and then every figure says "synthetic data".
    """
    if ctx.invoked_subcommand is not None:
        return
    from .analysis import analyse
    from .paper import draw_paper_figures, write_report
    from .workspace import Workspace as W

    p = _load_protocol(protocol)
    ws = W(root)
    real = any(ws.has_flown(pid) for pid in ws.participants())
    if real:
        tables = out_dir
        analyse(root, tables, list(p.condition_names))
    else:
        tables = out_dir / "demo"
        if not (tables / "stats.json").exists():
            out.print("no trials in participants/: running the synthetic demo study first")
            demo(out_dir=tables, participants=12, seed=2021, workers=None, protocol=protocol)
    draw_paper_figures(tables, out_dir / "figures", synthetic=not real)
    write_report(tables, out_dir / "figures", out_dir / "report.html", synthetic=not real)
    out.print(
        f"figures ({'lab data' if real else 'synthetic data'}) in "
        f"{escape(str(out_dir / 'figures'))}/: failures, metrics, tlx, post, rankings "
        f"(.pdf, .png); report {escape(str(out_dir / 'report.html'))}"
    )


@figures_app.command("trials")
def figures_trials(
    participant: str,
    root: RootOpt = Path("participants"),
    out_dir: Annotated[Path, typer.Option("--out", help="Folder for the pictures.")] = Path(
        "results/figures/trials"
    ),
):
    """Each of a participant's trials top-down: path coloured by speed, contacts, crash."""
    from . import runner
    from .figures import trajectory_figure
    from .layout import Layout
    from .mcaplog import read_trial

    ws = Workspace(root)
    attempts = runner.scan_attempts(ws, participant)
    if not attempts:
        raise HsaStudyError(f"{participant} has no trial logs in {root}/")
    for a in attempts:
        if a.status == "unreadable":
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


@figures_app.command("overlay")
def figures_overlay(
    root: RootOpt = Path("participants"),
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG to write.")] = Path(
        "results/figures/overlay.png"
    ),
    protocol: ProtocolOpt = None,
):
    """All paths per condition, overlaid on the common start pose."""
    from . import runner
    from .figures import overlay_figure
    from .mcaplog import read_trial

    p = _load_protocol(protocol)
    ws = Workspace(root)
    paths = {c: [] for c in p.condition_names}
    synthetic = True
    for pid in ws.participants():
        for a in runner.scan_attempts(ws, pid):
            if a.status != "complete" or a.condition not in paths:
                continue
            log = read_trial(a.path)
            synthetic &= log.trial["input"].get("kind") == "synthetic"
            paths[a.condition].append((log.ticks["pos_m"], log.outcome == "crash"))
    if not any(paths.values()):
        raise HsaStudyError(f"no complete trial logs under {root}/")
    overlay_figure(paths, p.uav.start_xy_m, (p.arena.width_m, p.arena.height_m), output, synthetic)
    out.print(f"wrote {escape(str(output))}")


device_app = typer.Typer(
    help="A stand-in device, and checks of a device bridge.", no_args_is_help=True
)
app.add_typer(device_app, name="device")


@device_app.command("fake")
def device_fake(
    port: Annotated[int, typer.Option(help="hsastudy's port on 127.0.0.1.")] = 9870,
    rate: Annotated[float, typer.Option(help="Samples per second.")] = 100.0,
    recording: Annotated[Path | None, typer.Option(help="CSV to stream (t_s,x_m,...).")] = None,
    duration: Annotated[float | None, typer.Option(help="Stop after this many seconds.")] = None,
    forces_out: Annotated[Path | None, typer.Option(help="CSV of the forces received.")] = None,
):
    """Stream a recording (or a scripted motion) to hsastudy and record the forces it sends."""
    from .inputs.recorded import read_csv
    from .live import run_fake_device

    rec = read_csv(recording) if recording else None
    try:
        counts = run_fake_device("127.0.0.1", port, rate, duration, rec, forces_out)
    except KeyboardInterrupt:
        return
    out.print(
        f"fake device: sent {counts['samples_sent']} samples, received "
        f"{counts['forces_received']} forces"
    )


@device_app.command("check")
def device_check(
    url: Annotated[str, typer.Argument(help="udp://HOST:PORT to listen on.")] = (
        "udp://127.0.0.1:9870"
    ),
    seconds: Annotated[float, typer.Option(help="How long to listen.")] = 3.0,
    allow_remote: Annotated[bool, typer.Option(help="Allow a non-loopback address.")] = False,
    protocol: ProtocolOpt = None,
):
    """A few seconds of round trips with a device bridge: rate, loss, latency, a verdict."""
    from .live import check_device

    p = _load_protocol(protocol)
    r = check_device(url, seconds, p.control.dt_s, allow_remote)
    out.print(
        f"{r['samples']} samples, {r['rate_hz']:.1f} Hz, loss {r['loss_pct']:.2f} %, "
        f"round trip median {r['rtt_median_ms']:.3f} ms, p99 {r['rtt_p99_ms']:.3f} ms, "
        f"{r['malformed']} bad packets"
    )
    out.print(f"verdict: {r['verdict']}")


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
