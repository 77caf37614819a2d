"""The paper's results figures from the analysis outputs (never from the MCAP files, never by
analysing again): results/stats.json, means.csv, tlx.csv, post.csv, rankings.csv, trials.csv.

`draw_paper_figures` writes the five groups (failures, metrics, tlx, post, rankings) as PDF and
PNG, and beside them one PNG per panel (figures/panels/GROUP_KEY.png) that the report shows under
its measure. The groups are independent: they are drawn in parallel processes where that pays.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from hsastudy.analysis import figures
from hsastudy.errors import HsaStudyError
from hsastudy.study.surveys import (
    POST_QUESTIONS,
    POST_SHORT,
    RANK_CRITERIA,
    RATING_SCALE,
    TLX_SCALES,
    TLX_TEXT,
)
from hsastudy.vocab import ParticipantKind

GROUPS = ("failures", "metrics", "tlx", "post", "rankings")
# The order the groups are handed to the workers: the longest first (measured, s at load 12:
# post 5.3, tlx 4.4, metrics 4.3, rankings 2.1, failures 1.5), so no long one starts last.
LONGEST_FIRST = ("post", "tlx", "metrics", "rankings", "failures")
ANALYSIS_FILES = ("stats.json", "trials.csv", "means.csv", "tlx.csv", "post.csv", "rankings.csv")
# The task metrics' panel titles and axis labels (analyze.TASK_MEASURES' labels, tested equal:
# here so that drawing needs no statistics library).
TASK_AXES = {
    "v_avg_mps": ("Average speed", "V_avg (m/s)"),
    "t_collision_s": ("Time in contact", "T_collision (s)"),
    "disagreement": ("Disagreement", "Disagreement (m/s²)"),
}
UNTESTED = {"q6": "described, not tested"}  # the paper tests Q1-Q5 and describes Q6


def read_table(tables: Path, name: str) -> pd.DataFrame:
    path = tables / name
    if not path.exists():
        raise HsaStudyError(f"{path} is missing: run `hsastudy analyze` first")
    return pd.read_csv(path, keep_default_na=False, na_values=[""])  # "NA" is a condition


def read_summary(tables: Path) -> dict:
    path = tables / "stats.json"
    if not path.exists():
        raise HsaStudyError(f"{path} is missing: run `hsastudy analyze` first")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError):
        raise HsaStudyError(f"{path} is damaged: run `hsastudy analyze` again") from None


def kind_of(tables: Path, summary: dict | None = None) -> str:
    """Which participants the analysis holds: real, synthetic or mixed (`figures.KIND_TEXT`).
    From the summary's "participants" record where the analysis writes one (its kind "all" is
    a pooled analysis: mixed), else from the ids of the trials it used (S.. synthetic)."""
    summary = summary if summary is not None else read_summary(tables)
    held = (summary.get("participants") or {}).get("kind")
    if held in figures.KIND_TEXT or held == "all":
        return figures.MIXED if held == "all" else str(held)
    trials = read_table(tables, "trials.csv")
    ids = trials.loc[trials["used"].astype(str) == "True", "participant"].astype(str)
    synthetic = ids.str.startswith("S")
    if synthetic.all():
        return ParticipantKind.SYNTHETIC
    return ParticipantKind.REAL if not synthetic.any() else figures.MIXED


def _box_panels(
    table: pd.DataFrame, column: str, items, results: dict, conditions, ylabel: str, scale
) -> list[dict]:
    panels = []
    for key, title in items:
        sub = table[table[column] == key].dropna(subset=["value"])
        values = {
            c: sub.loc[sub["condition"] == c, "value"].astype(float).tolist() for c in conditions
        }
        panels.append(
            {
                "key": key,
                "title": title,
                "ylabel": ylabel,
                "values": values,
                "result": results.get(key, {}),
                "scale": scale,
            }
        )
    return panels


def group_args(tables: Path, group: str, summary: dict) -> tuple:
    """The arguments of one group's drawing function, read from the analysis outputs."""
    conditions = summary["conditions"]
    if group == "failures":
        return (summary["failures"], conditions)
    if group == "metrics":
        items = [(k, TASK_AXES[k][0]) for k in summary["measures"]]
        panels = _box_panels(
            read_table(tables, "means.csv"),
            "measure",
            items,
            summary["measures"],
            conditions,
            "",
            None,
        )
        for p in panels:
            p["ylabel"] = TASK_AXES[p["key"]][1]
        return (panels, conditions)
    if group == "tlx":
        items = [(k, TLX_TEXT[k][0]) for k in TLX_SCALES]
        return (
            _box_panels(
                read_table(tables, "tlx.csv"),
                "scale",
                items,
                summary.get("tlx", {}),
                conditions,
                "rating",
                RATING_SCALE,
            ),
            conditions,
        )
    if group == "post":
        items = [(k, f"{k.upper()}: {POST_SHORT[k]}") for k in POST_QUESTIONS]
        panels = _box_panels(
            read_table(tables, "post.csv"),
            "question",
            items,
            summary.get("post", {}),
            conditions,
            "rating",
            RATING_SCALE,
        )
        for p in panels:
            p["note"] = UNTESTED.get(p["key"])
        return (panels, conditions)
    if group == "rankings":
        return (read_table(tables, "rankings.csv"), list(RANK_CRITERIA), conditions)
    raise HsaStudyError(f"no figure group {group!r} (groups: {', '.join(GROUPS)})")


DRAW = {
    "failures": figures.failures_figure,
    "metrics": figures.box_figure,
    "tlx": figures.box_figure,
    "post": figures.box_figure,
    "rankings": figures.rankings_figure,
}


PANELLED = ("metrics", "tlx", "post")  # one PNG per measure for the report


def draw_group(tables: Path, out: Path, group: str, kind: str, summary: dict | None = None):
    """Draw one group (PDF, PNG and its panels' PNGs); returns the Figure."""
    summary = summary if summary is not None else read_summary(tables)
    args = (*group_args(tables, group, summary), out / group, kind)
    if group in PANELLED:
        return DRAW[group](*args, panels_dir=out / "panels")
    return DRAW[group](*args)


def _draw_task(args) -> str:
    tables, out, group, kind = args
    draw_group(tables, out, group, kind)
    return group


def draw_paper_figures(
    tables: Path,
    out: Path,
    kind: str | None = None,
    workers: int = 2,
    progress: Callable[[str], None] | None = None,
) -> list[str]:
    """Write every group from the analysis in `tables` into `out` (the kind line from the
    analysis unless given); `workers` processes (1: in this one). Returns the groups drawn."""
    summary = read_summary(tables)
    kind = kind or kind_of(tables, summary)
    jobs = [(tables, out, g, kind) for g in LONGEST_FIRST]
    if workers <= 1:
        for job in jobs:
            _draw_task(job)
            if progress:
                progress(job[2])
        return list(GROUPS)
    from concurrent.futures import as_completed

    from hsastudy.workers import worker_pool

    with worker_pool(min(workers, len(jobs))) as pool:
        for fut in as_completed([pool.submit(_draw_task, job) for job in jobs]):
            group = fut.result()
            if progress:
                progress(group)
    return list(GROUPS)


def analysis_is_current(root: Path, tables: Path) -> bool:
    """Whether the analysis in `tables` is newer than every trial log and questionnaire under
    root (participants/): a figure must never show an analysis older than the data."""
    stamp = tables / "stats.json"
    if not all((tables / name).exists() for name in ANALYSIS_FILES):
        return False
    made = stamp.stat().st_mtime
    for pattern in ("*/trials/*.mcap", "*/surveys/*.json", "*/schedule.json"):
        if any(p.stat().st_mtime > made for p in root.glob(pattern)):
            return False
    return True
