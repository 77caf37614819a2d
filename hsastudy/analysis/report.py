"""results/report.md and report.html: the study's results for co-authors and reviewers.

Built from the analysis outputs (stats.json) and the figures (`paper`), as Markdown, and
rendered to HTML by markdown-it-py (CommonMark with tables). Per measure: the omnibus test with
its correction, then the Tukey pairs if the corrected omnibus is significant (otherwise folded
away and marked exploratory), then the measure's panel. A measure that could not be tested says
so and why. Numbers are formatted for people (`formatting`): no "nan", no "e+00", no float noise.
"""

from __future__ import annotations

import html
import os
from pathlib import Path

from hsastudy import __version__
from hsastudy.analysis import formatting as fm
from hsastudy.analysis.figures import KIND_TEXT
from hsastudy.analysis.paper import TASK_AXES, UNTESTED
from hsastudy.study.surveys import POST_QUESTIONS, POST_SHORT, RANK_TEXT, TLX_SCALES, TLX_TEXT
from hsastudy.vocab import ParticipantKind

CSS = """body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;padding:0 1em;
line-height:1.45;color:#222}table{border-collapse:collapse;font-size:13px;margin:.6em 0}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:left}th{background:#f4f4f4}
img{max-width:100%}img.panel{max-width:420px;display:block}.kind{color:#b00020;font-weight:600}
details{margin:.4em 0 1em}summary{cursor:pointer;color:#555}h3{margin-top:1.6em}"""


def _e(text) -> str:
    """Dynamic text, literal inside Markdown and HTML ("|" is escaped by the table writer)."""
    text = html.escape(str(text), quote=False)
    for ch in "\\*_`[]":
        text = text.replace(ch, "\\" + ch)
    return text


def _table(head: list[str], rows: list[list]) -> list[str]:
    return [*fm.md_table(head, [[_e(c) for c in r] for r in rows]), ""]


def _image(rel: Path, alt: str, panel: bool = True) -> list[str]:
    cls = ' class="panel"' if panel else ""
    return [f'<img src="{html.escape(rel.as_posix())}" alt="{html.escape(alt)}"{cls}>', ""]


def _measure(
    title: str, r: dict, panel: Path | None, lmm: dict | None = None, text: str | None = None
) -> list[str]:
    """One measure: heading, the omnibus with its correction, the pairs, the panel."""
    lines = [f"### {_e(title)}", ""]
    if text:
        lines += [f"*{_e(text)}*", ""]
    if "anova" not in r:
        why = r.get("error", "not testable").removeprefix("not testable: ")
        lines += [f"**Not testable**: {_e(why)}.", ""]
    else:
        a = r["anova"]
        verdict = (
            "the conditions differ"
            if r.get("significant")
            else "no difference between the conditions"
        )
        lines += [
            f"rANOVA: {_e(fm.omnibus_text(a))}; {_e(fm.used_text(a))}. Corrected omnibus: "
            f"**{verdict}** ({_e(fm.stars(a['p_omnibus']))}).",
            "",
        ]
        rows = [row[1:] for row in fm.pair_rows("", r)]
        pairs = _table(fm.PAIRS_HEAD[1:], rows)
        if r.get("significant"):
            lines += ["Tukey pairs (repeated measures, as MATLAB's multcompare):", "", *pairs]
        elif rows:
            lines += [
                "<details><summary>Exploratory Tukey pairs: the corrected omnibus is not "
                "significant, so no pair is evidence of a difference</summary>",
                "",
                *pairs,
                "</details>",
                "",
            ]
    if lmm is not None:
        if "lmm" in lmm:
            m = lmm["lmm"]
            lines += [
                f"Mixed model (every successful trial, Satterthwaite df): "
                f"{_e(fm.f_text(m))}, {_e(fm.p_text(m['p']))}; {m['n_subjects']} "
                f"participants, {m['n_obs']} trials.",
                "",
            ]
        else:
            lines += [f"Mixed model: {_e(lmm.get('error', 'not fitted'))}.", ""]
    if panel is not None:
        lines += _image(panel, title)
    return lines


def report_markdown(summary: dict, figures_rel: Path, kind: str) -> str:
    """The whole report as Markdown; images relative to the report (figures_rel)."""
    conditions = summary["conditions"]
    text, _ = KIND_TEXT[kind]
    protocols = ", ".join(h[:12] for h in summary.get("protocols", [])) or "unknown"
    lines = [
        "# hsastudy: results",
        "",
        f'<p class="kind">Data: {html.escape(text)}.</p>',
        "",
        f"Protocol {_e(protocols)}; hsastudy {__version__}. Statistics as in `stats.json`: "
        "one-way repeated-measures ANOVA per measure, decided by the Greenhouse-Geisser-"
        "corrected p; Tukey pairs (MATLAB's repeated-measures multcompare) only after a "
        "significant omnibus. Marks: \\*\\*\\* p < .001, \\*\\* p < .01, \\* p < .05.",
        "",
    ]
    if kind != ParticipantKind.REAL:
        lines += [
            "Questionnaire and ranking answers of synthetic participants come from a "
            "model of their own trials: agreement with the paper there is built in, not "
            "evidence.",
            "",
        ]
    replication = summary.get("replication", [])
    if replication:
        lines += ["## Replication of the paper's findings", ""]
        lines += _table(
            ["finding", "paper", "ours", "reproduced", "evidence", "by construction",
             "paper's percentile (posterior predictive 5–95 %)", "η²p paper / ours",
             "TOST (bound, p)", "note"],
            [
                [r["finding"], r["paper"], r["ours"], r["reproduced"], r["evidence"],
                 r.get("by_construction") or "", _predictive_cell(r),
                 " / ".join(_number(r.get(k), ".2f") for k in ("np2_paper", "np2_ours")
                            if _number(r.get(k), ".2f")),
                 (f"±{_number(r.get('tost_bound'), 'g')}, p = {_number(r.get('tost_p'), '.3g')}"
                  if _number(r.get("tost_p"), "g") else ""),
                 r.get("note") or ""]
                for r in replication
            ],
        )  # fmt: skip
    lines += ["## Failures", ""]
    lines += _table(
        ["condition", "failed trials (crashes)", "time-outs"],
        [
            [f["condition"], f"{f['failures']} of {f['trials']}", f["timeouts"]]
            for f in summary["failures"]
        ],
    )
    lines += _image(figures_rel / "failures.png", "Number of failures", panel=False)
    lines += ["## Task metrics (successful trials)", ""]
    for key, r in summary["measures"].items():
        title = ": ".join(TASK_AXES.get(key, (key, key)))
        lines += _measure(
            title,
            r,
            figures_rel / "panels" / f"metrics_{key}.png",
            summary.get("lmm", {}).get(key, {}),
        )
    lines += ["## NASA-TLX (raw, 0–100)", ""]
    for key in TLX_SCALES:
        if key in summary.get("tlx", {}):
            name, question = TLX_TEXT[key][:2]
            lines += _measure(
                name, summary["tlx"][key], figures_rel / "panels" / f"tlx_{key}.png", text=question
            )
    lines += ["## Post-condition survey (0–100)", ""]
    for key in POST_QUESTIONS:
        title = f"{key.upper()}: {POST_SHORT[key]}"
        panel = figures_rel / "panels" / f"post_{key}.png"
        if key in summary.get("post", {}):
            lines += _measure(title, summary["post"][key], panel, text=POST_QUESTIONS[key])
        elif key in UNTESTED:
            lines += [
                f"### {_e(title)}",
                "",
                f"*{_e(POST_QUESTIONS[key])}*",
                "",
                f"{UNTESTED[key].capitalize()} (as in the paper). No answer = did not "
                "feel any feedback.",
                "",
            ]
            q6 = summary.get("q6", {})
            lines += _table(
                ["condition", "mean answer", "answered", "did not feel any"],
                [
                    [
                        c,
                        fm.fixed((q6.get(c) or {}).get("mean"), 1),
                        (q6.get(c) or {}).get("answered", 0),
                        (q6.get(c) or {}).get("did_not_feel", 0),
                    ]
                    for c in conditions
                ],
            )
            lines += _image(panel, title)
    lines += _rankings(summary, conditions, figures_rel)
    excluded = summary.get("excluded", [])
    if excluded:
        lines += ["## Excluded attempts", ""]
        lines += _table(
            ["file", "status", "reason"],
            [[e["file"], e["status"], e.get("reason") or ""] for e in excluded],
        )
    return "\n".join(lines).rstrip() + "\n"


def _rankings(summary: dict, conditions: list[str], figures_rel: Path) -> list[str]:
    lines = ["## Rankings", "", f"Mean rank score: {len(conditions)} = ranked first, 1 = last.", ""]
    rows = []
    for crit, entry in summary.get("rankings", {}).items():
        f = entry.get("friedman")
        test = (
            f"χ²({f['df']}) = {fm.fixed(f['chi2'])}, {fm.p_text(f['p'])}, Kendall's W = "
            f"{fm.unit(f['kendall_w'])}"
            if f
            else "not tested"
        )
        means = [fm.fixed(entry["mean_score"].get(c), 2) for c in conditions]
        rows.append([f"{crit}: {RANK_TEXT.get(crit, '')}", *means, entry["n_subjects"], test])
    lines += _table(["criterion", *conditions, "n", "Friedman"], rows)
    return lines + _image(figures_rel / "rankings.png", "Post-experiment rankings", panel=False)


def render_html(markdown: str, title: str = "hsastudy report") -> str:
    """The Markdown as an HTML page (markdown-it-py: CommonMark, tables, inline HTML)."""
    from markdown_it import MarkdownIt

    body = MarkdownIt("commonmark", {"html": True}).enable("table").render(markdown)
    return (
        f'<!doctype html>\n<html lang="en"><head><meta charset="utf-8"><title>{_e(title)}'
        f"</title>\n<style>{CSS}</style></head><body>\n{body}</body></html>\n"
    )


def write_report(summary: dict, figures_dir: Path, path: Path, kind: str) -> Path:
    """Write report.md and report.html (path, any suffix) beside each other; returns the HTML."""
    from hsastudy.study.workspace import atomic_write_text

    rel = Path(os.path.relpath(figures_dir, path.parent))
    md = report_markdown(summary, rel, kind)
    atomic_write_text(path.with_suffix(".md"), md)
    atomic_write_text(path.with_suffix(".html"), render_html(md))
    return path.with_suffix(".html")


def _number(x, spec: str) -> str:
    """x formatted, or "" for a missing value (None, NaN, not a number)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return ""
    return "" if v != v else format(v, spec)


def _predictive_cell(row: dict) -> str:
    """The paper's value's percentile among whole synthetic studies, with their 5–95 % range."""
    pct = _number(row.get("pp_percentile"), ".0f")
    if not pct:
        return ""
    return f"{pct} ({_number(row.get('pp_p05'), '.3g')} – {_number(row.get('pp_p95'), '.3g')})"
