"""`hsastudy analyze` and `hsastudy stats`."""

from __future__ import annotations

import functools
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from hsastudy.cli.common import (
    OutDirOpt,
    ProtocolOpt,
    RootOpt,
    StudyOpt,
    TableFormat,
    context,
    err,
    out,
)
from hsastudy.errors import HsaStudyError
from hsastudy.infile import check_input_file
from hsastudy.study.workspace import json_text
from hsastudy.vocab import ParticipantKind


def analyze(
    root: RootOpt = None,
    out_dir: OutDirOpt = None,
    protocol: ProtocolOpt = None,
    mixed_protocols: Annotated[
        bool, typer.Option(help="Pool logs flown under different protocols.")
    ] = False,
    synthetic: Annotated[
        bool, typer.Option("--synthetic", help="Analyse the synthetic participants (S..).")
    ] = False,
    pooled: Annotated[
        bool,
        typer.Option(
            "--all", help="Analyse real and synthetic participants together (kind as a column)."
        ),
    ] = False,
    study: StudyOpt = None,
):
    """Metrics and statistics from every trial log: tables, rANOVA, Tukey.

    The real participants (P..) by default; the synthetic ones (S..) with --synthetic, or when
    the study has no real participant; both pooled only with --all.
    """
    from hsastudy.analysis import kinds
    from hsastudy.analysis.analyze import analyse

    if synthetic and pooled:
        raise typer.BadParameter("one of --synthetic and --all", param_hint="'--all'")
    kind = kinds.ALL if pooled else (ParticipantKind.SYNTHETIC if synthetic else None)

    ctx = context(study, protocol, root, out_dir)
    out_dir = ctx.results
    from rich.progress import Progress  # (lazy: rich.progress costs start-up)

    with Progress(console=err, transient=True) as bar:
        task = bar.add_task("reading trial logs", total=None)
        summary = analyse(
            ctx.ws.root,
            out_dir,
            list(ctx.protocol.condition_names),
            progress=lambda i, n: bar.update(task, completed=i, total=n),
            mixed_protocols=mixed_protocols,
            kind=kind,
        )
    note = summary["participants"].get("note")
    if note:
        err.print(f"[yellow]warning:[/] {escape(note)}")
    print_summary(summary)
    out.print(
        f"tables in {escape(str(out_dir))}/: trials.csv failures.csv means.csv "
        f"stats.json stats.md stats.tex ({summary['cache']['cached']} of "
        f"{summary['cache']['files']} logs from the cache)"
    )


def print_summary(summary: dict) -> None:
    """Failures, the task measures' rANOVA and the questionnaires', as rich tables; and why
    replication.csv has no posterior-predictive columns, where it has none."""
    from hsastudy.analysis.analyze import TASK_MEASURES
    from hsastudy.analysis.formatting import f_text, p_value, stars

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
            table.add_row(TASK_MEASURES.get(key, key), "–", "–", "–", "–", escape(r["error"]))
            continue
        a = r["anova"]
        pairs = ", ".join(f"{t['a']}–{t['b']}" for t in r["posthoc"] if t["significant"])
        table.add_row(
            TASK_MEASURES.get(key, key),
            f_text(a),
            p_value(a["p"]),
            f"{p_value(a['p_omnibus'])} {stars(a['p_omnibus'])}",
            str(a["n_subjects"]),
            pairs or "–",
        )
    out.print(table)
    surveys = Table(
        "questionnaire",
        "F",
        "p",
        "p (GG)",
        "n",
        "significant pairs (Tukey)",
        title="questionnaires (rANOVA)",
    )
    for group, label in (("tlx", "TLX "), ("post", "")):
        for key, r in summary.get(group, {}).items():
            if "anova" not in r:
                continue
            a = r["anova"]
            pairs = ", ".join(f"{t['a']}–{t['b']}" for t in r["posthoc"] if t["significant"])
            surveys.add_row(
                f"{label}{key}",
                f_text(a),
                p_value(a["p"]),
                f"{p_value(a['p_omnibus'])} {stars(a['p_omnibus'])}",
                str(a["n_subjects"]),
                pairs or "–",
            )
    if surveys.row_count:
        out.print(surveys)
    if summary["excluded"]:
        out.print(f"{len(summary['excluded'])} attempt(s) excluded:")
        for e in summary["excluded"][:10]:
            out.print(f"  {escape(e['file'])}: {e['status']} — {escape(str(e['reason']))}")
    if summary.get("predictive_stale"):
        err.print(f"[yellow]replication.csv:[/] {escape(summary['predictive_stale'])}")


MAX_TABLE_BYTES = 256 * 2**20  # ours: a study's tables are kilobytes to a few megabytes


class Model(StrEnum):
    ranova = "ranova"
    lmm = "lmm"


def stats_command(
    file: Annotated[Path, typer.Argument(help="A tidy (long) CSV table.")],
    dv: Annotated[str, typer.Option(help="Column of the measure.")],
    within: Annotated[str, typer.Option(help="Column of the within-subject factor.")],
    subject: Annotated[str, typer.Option(help="Column of the subject id.")],
    fmt: Annotated[TableFormat, typer.Option("--format", help="Output format.")] = TableFormat.json,
    model: Annotated[
        Model,
        typer.Option(
            help="ranova: one value per subject and condition (MATLAB's ranova + multcompare); "
            "lmm: every row, y ~ within + (1 | subject) (lme4 + lmerTest + emmeans)."
        ),
    ] = Model.ranova,
):
    """rANOVA + Tukey (as MATLAB's repeated-measures multcompare), or the mixed model, on any
    long table."""
    import pandas as pd

    from hsastudy.analysis import formatting, stats

    check_input_file(file, "a CSV table", MAX_TABLE_BYTES)
    try:  # "NA" is a condition name, not a missing value: only empty cells are missing
        data = pd.read_csv(file, keep_default_na=False, na_values=[""], dtype=str)
    except FileNotFoundError:
        raise HsaStudyError(f"{file}: no such file") from None
    except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
        raise HsaStudyError(f"{file}: not a readable CSV ({type(exc).__name__})") from None
    if model is Model.lmm:
        from hsastudy.analysis import lmm

        result = {"model": "lmm", **lmm.fit(data, dv, within, subject)}
        md, tex = formatting.lmm_markdown, formatting.lmm_latex
    else:
        result = {"model": "ranova", **stats.analyse_measure(data, dv, within, subject)}
        md = functools.partial(formatting.markdown, exploratory=True)
        tex = formatting.latex
    if fmt is TableFormat.json:
        print(json_text(result))
    else:
        print((md if fmt is TableFormat.md else tex)({dv: result}), end="")
