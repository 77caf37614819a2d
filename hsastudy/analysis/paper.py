"""The paper's results figures from the analysis tables (never from the MCAP files)."""

from __future__ import annotations

import json
import os
from html import escape
from pathlib import Path

import pandas as pd

from hsastudy.analysis import figures
from hsastudy.errors import HsaStudyError
from hsastudy.study.surveys import POST_QUESTIONS, RANK_CRITERIA, TLX_SCALES, TLX_TEXT

FIGURES = ("failures", "metrics", "tlx", "post", "rankings")


def _read(tables: Path, name: str) -> pd.DataFrame:
    path = tables / name
    if not path.exists():
        raise HsaStudyError(f"{path} is missing: run `hsastudy analyze` first")
    return pd.read_csv(path, keep_default_na=False, na_values=[""])  # "NA" is a condition


def draw_paper_figures(tables: Path, out: Path, synthetic: bool) -> dict:
    """Write the five figure groups (PDF + PNG). Returns each group's matplotlib Figure."""
    summary = json.loads((tables / "stats.json").read_text())
    conditions = summary["conditions"]
    drawn = {
        "failures": figures.failures_figure(
            summary["failures"], conditions, out / "failures", synthetic
        ),
        "metrics": figures.metrics_figure(
            _read(tables, "means.csv"), summary["measures"], conditions, out / "metrics", synthetic
        ),
    }
    tlx_items = [(k, TLX_TEXT[k][0]) for k in TLX_SCALES]
    drawn["tlx"] = figures.survey_figure(
        _read(tables, "tlx.csv"),
        "scale",
        tlx_items,
        summary.get("tlx", {}),
        conditions,
        out / "tlx",
        synthetic,
    )
    post_items = [(k, k.upper()) for k in POST_QUESTIONS]
    drawn["post"] = figures.survey_figure(
        _read(tables, "post.csv"),
        "question",
        post_items,
        summary.get("post", {}),
        conditions,
        out / "post",
        synthetic,
    )
    drawn["rankings"] = figures.rankings_figure(
        _read(tables, "rankings.csv"), list(RANK_CRITERIA), conditions, out / "rankings", synthetic
    )
    return drawn


def _md_table_to_html(md: str) -> str:
    """The pipe tables of stats.md as HTML (other lines become paragraphs)."""
    out, rows = [], []

    def flush():
        if rows:
            head, *body = rows
            out.append(
                "<table><thead><tr>"
                + "".join(f"<th>{escape(c)}</th>" for c in head)
                + "</tr></thead><tbody>"
                + "".join(
                    "<tr>" + "".join(f"<td>{escape(c)}</td>" for c in r) + "</tr>" for r in body
                )
                + "</tbody></table>"
            )
            rows.clear()

    for line in md.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if not all(set(c) <= set("-: ") for c in cells):
                rows.append(cells)
        else:
            flush()
            if line.strip():
                out.append(f"<p>{escape(line)}</p>")
    flush()
    return "\n".join(out)


def _replication_html(path: Path) -> str:
    """The replication table (finding, paper, ours, reproduced), if the analysis wrote one."""
    if not path.exists():
        return ""
    table = _read(path.parent, path.name)
    rows = []
    for r in table.itertuples():
        yes = str(r.reproduced).lower() == "true"
        mark = f"<td class='{'yes' if yes else 'no'}'>{'yes' if yes else 'no'}</td>"
        cls = " class='modelled'" if r.evidence == "modelled" else ""
        rows.append(
            f"<tr{cls}><td>{escape(str(r.finding))}</td><td>{escape(str(r.paper))}</td>"
            f"<td>{escape(str(r.ours))}</td>{mark}<td>{escape(str(r.evidence))}</td>"
            f"<td>{escape(str(r.note or ''))}</td></tr>"
        )
    head = "".join(f"<th>{c}</th>" for c in ("finding", "paper", "ours", "reproduced",
                                             "evidence", "note"))  # fmt: skip
    return (
        "<h2>Replication of the paper's findings</h2><p>Rows marked <i>modelled</i> come from "
        "the synthetic pilot's questionnaire model: agreement there is built in, not evidence."
        f"</p><table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"
    )


def write_report(tables: Path, figures_dir: Path, path: Path, synthetic: bool) -> Path:
    """results/report.html: the statistics tables and the figures, for co-authors."""
    md = (tables / "stats.md").read_text()
    replication = _replication_html(tables / "replication.csv")
    rel = Path(os.path.relpath(figures_dir, path.parent))
    imgs = "\n".join(
        f'<h2>{name}</h2><img src="{rel / (name + ".png")}" alt="{name}">' for name in FIGURES
    )
    note = "<p class='synthetic'>Synthetic data (hsastudy demo study).</p>" if synthetic else ""
    html = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>hsastudy report</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}
table{{border-collapse:collapse;font-size:13px;margin:1em 0}}
td,th{{border:1px solid #ccc;padding:3px 6px}}img{{max-width:100%}}
.synthetic{{color:#b00020;font-style:italic}}.yes{{color:#1b7f3b}}.no{{color:#b00020}}
.modelled{{color:#777}}</style></head><body>
<h1>hsastudy — results</h1>{note}
{replication}
{_md_table_to_html(md)}
{imgs}
</body></html>
"""
    path.write_text(html, encoding="utf-8")
    return path
