"""The paper's figures: all five groups, brackets exactly where stats says (and drawn clear of
each other, measured from the artists' extents), TrueType fonts, axes on the rating scale,
byte-identical files; the trial maps; the report's numbers."""

import contextlib
import io
import json
import re
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.analysis import stats
from hsastudy.analysis.analyze import survey_statistics
from hsastudy.analysis.brackets import stack
from hsastudy.analysis.formatting import stars
from hsastudy.analysis.paper import GROUPS, draw_group, draw_paper_figures
from hsastudy.study.surveys import (
    POST_QUESTIONS,
    POST_SHORT,
    RANK_CRITERIA,
    TLX_SCALES,
    TLX_TEXT,
)

CONDS = ["NA", "HSC", "SA", "HSA"]


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    """Analysis tables of a made-up 12-participant study with some real effects."""
    d = tmp_path_factory.mktemp("tables")
    rng = np.random.default_rng(0)
    pids = [f"P{i:02d}" for i in range(1, 13)]
    shift = {"NA": 0.0, "HSC": 0.2, "SA": 1.0, "HSA": 1.1}
    means = pd.DataFrame(
        [
            {
                "participant": p,
                "condition": c,
                "measure": m,
                "value": 1 + shift[c] * (m != "v_avg_mps") + rng.normal(0, 0.3),
                "n_trials": 3,
            }
            for p in pids
            for c in CONDS
            for m in ("v_avg_mps", "t_collision_s", "disagreement")
        ]
    )
    means.to_csv(d / "means.csv", index=False)
    measures = {
        m: stats.analyse_measure(
            means[means["measure"] == m], "value", "condition", "participant", CONDS
        )
        for m in ("v_avg_mps", "t_collision_s", "disagreement")
    }
    tlx = pd.DataFrame(
        [
            {
                "participant": p,
                "condition": c,
                "scale": s,
                "value": int(np.clip(50 - 20 * shift[c] + rng.normal(0, 10), 0, 100)),
            }
            for p in pids
            for c in CONDS
            for s in TLX_SCALES
        ]
    )
    post = pd.DataFrame(
        [
            {
                "participant": p,
                "condition": c,
                "question": q,
                "value": (
                    None
                    if q == "q6" and c in ("NA", "SA")
                    else int(np.clip(50 + 20 * shift[c] + rng.normal(0, 10), 0, 100))
                ),
            }
            for p in pids
            for c in CONDS
            for q in POST_QUESTIONS
        ]
    )
    ranks = pd.DataFrame(
        [
            {"participant": p, "criterion": k, "condition": c, "score": s}
            for p in pids
            for k in RANK_CRITERIA
            for c, s in zip(rng.permutation(CONDS), (4, 3, 2, 1), strict=True)
        ]
    )
    for name, t in (("tlx", tlx), ("post", post), ("rankings", ranks)):
        t.to_csv(d / f"{name}.csv", index=False)
    surveys = survey_statistics(tlx, post, ranks, CONDS)
    fails = [
        {"participant": "all", "condition": c, "trials": 48, "failures": f, "timeouts": 0}
        for c, f in zip(CONDS, (26, 8, 0, 0), strict=True)
    ]
    # one measure untestable, as in a study where nobody touched a tree under SA and HSA
    measures["t_collision_s"] = {"error": "not testable: zero variance (every value is 0)"}
    (d / "stats.json").write_text(
        json.dumps(
            {
                "measures": measures,
                **surveys,
                "failures": fails,
                "conditions": CONDS,
                "protocols": ["ab" * 32],
                "excluded": [],
            }
        )
    )
    pd.DataFrame({"participant": pids, "used": True}).to_csv(d / "trials.csv", index=False)
    return d


@pytest.fixture(scope="module")
def drawn(tables, tmp_path_factory):
    """Every group drawn once (in this process, so the Figures can be looked at)."""
    out = tmp_path_factory.mktemp("figures")
    summary = json.loads((tables / "stats.json").read_text())
    figs = {g: draw_group(tables, out, g, "synthetic", summary) for g in GROUPS}
    return out, figs, summary


def _panels(fig) -> dict:
    return {ax.get_gid(): ax for ax in fig.axes if ax.get_gid()}


def _brackets_drawn(ax) -> list[tuple[str, str, str]]:
    """(a, b, mark) of every bracket an axes draws, read off its artists: a bracket is a line
    with gid "bracket" (x = i, i, j, j at box positions 1..k), its mark the "mark" text whose
    x is the bracket's middle."""
    names = {
        round(t): lab.get_text()
        for t, lab in zip(ax.get_xticks(), ax.get_xticklabels(), strict=True)
    }
    marks = {
        (round(2 * t.xy[0]), t.xy[1]): t.get_text()
        for t in ax.texts
        if t.get_gid() == "mark" and hasattr(t, "xy")
    }
    out = []
    for line in ax.get_lines():
        if line.get_gid() == "bracket":
            x = np.asarray(line.get_xdata(), float)
            a, b = sorted((names[round(x[0])], names[round(x[2])]), key=CONDS.index)
            out.append((a, b, marks[(round(x[0] + x[2]), line.get_ydata()[1])]))
    return sorted(out)


def _expected(result) -> list[tuple[str, str, str]]:
    if "anova" not in result:
        return []
    if not result["significant"]:
        return [(CONDS[0], CONDS[-1], "n.s.")]
    return sorted((t["a"], t["b"], stars(t["p"])) for t in result["posthoc"] if t["significant"])


def test_brackets_exactly_where_the_statistics_say_with_apa_marks(drawn):
    _, figs, summary = drawn
    for group, results in (
        ("metrics", summary["measures"]),
        ("tlx", summary["tlx"]),
        ("post", summary["post"]),
    ):
        panels = _panels(figs[group])
        for key, result in results.items():
            assert _brackets_drawn(panels[key]) == _expected(result), (group, key)
    metrics = _panels(figs["metrics"])
    assert {m for ax in metrics.values() for *_, m in _brackets_drawn(ax)} >= {"***", "n.s."}
    assert _brackets_drawn(_panels(figs["post"])["q6"]) == []  # described, not tested
    notes = [t.get_text() for t in metrics["t_collision_s"].texts if t.get_gid() == "mark"]
    assert notes == ["not testable"]


def _overlap(a, b, pad: float = 0.0) -> bool:
    return a.x0 < b.x1 + pad and b.x0 < a.x1 + pad and a.y0 < b.y1 + pad and b.y0 < a.y1 + pad


def test_no_mark_touches_another_bracket_or_label(drawn):
    """From the drawn artists' bounding boxes (display units): every mark is clear of every
    other bracket, every other mark, every tick label, axis label and title, and sits above
    its own bracket's line; the kind line is clear of everything."""
    _, figs, _ = drawn
    for group, fig in figs.items():
        renderer = fig.canvas.get_renderer()
        texts, marks, brackets = [], [], []
        for ax in fig.axes:
            if not ax.get_visible():
                continue
            texts += [ax.title, ax.xaxis.label, ax.yaxis.label]
            texts += [t for t in ax.get_xticklabels() + ax.get_yticklabels() if t.get_visible()]
            marks += [t for t in ax.texts if t.get_gid() == "mark"]
            brackets += [ln for ln in ax.get_lines() if ln.get_gid() == "bracket"]
        texts = [t for t in texts if t.get_text()]
        boxes = {id(t): t.get_window_extent(renderer) for t in texts + marks}
        lines = {id(ln): ln.get_window_extent(renderer) for ln in brackets}
        for m in marks:
            box = boxes[id(m)]
            assert not any(_overlap(box, boxes[id(t)]) for t in texts), (group, m.get_text())
            assert not any(_overlap(box, boxes[id(o)]) for o in marks if o is not m), group
            if not hasattr(m, "xy"):  # a note ("not testable"): clear of every bracket
                assert not any(_overlap(box, b) for b in lines.values()), group
                continue
            own = [
                ln
                for ln in brackets
                if ln.axes is m.axes
                and abs(np.mean(ln.get_xdata()[1:3]) - m.xy[0]) < 1e-9
                and abs(ln.get_ydata()[1] - m.xy[1]) < 1e-9
            ]
            assert len(own) == 1, (group, m.get_text())
            for ln in brackets:
                if ln is own[0]:
                    assert box.y0 >= lines[id(ln)].y1 - 1e-6, (group, "mark below its bracket")
                else:
                    assert not _overlap(box, lines[id(ln)]), (group, m.get_text())
        (kind,) = [t for t in fig.texts if t.get_gid() == "kind"]
        kbox = kind.get_window_extent(renderer)
        assert kind.get_text().startswith("synthetic data")
        assert not any(_overlap(kbox, boxes[id(t)]) for t in texts + marks), group
        assert not any(
            _overlap(kbox, ax.get_window_extent(renderer)) for ax in fig.axes if ax.get_visible()
        ), group
        assert 0 <= kbox.y0 and kbox.x1 <= fig.bbox.x1 + 1e-6, group  # inside the picture


def test_rating_axes_run_over_the_scale_and_panels_say_what_they_ask(drawn):
    _, figs, _ = drawn
    for group in ("tlx", "post"):
        for key, ax in _panels(figs[group]).items():
            assert ax.spines["left"].get_bounds() == (0, 100), (group, key)
            assert list(ax.get_yticks()) == [0, 20, 40, 60, 80, 100], (group, key)
            assert ax.get_ylim()[0] < 0 < 100 <= ax.get_ylim()[1]
    titles = {ax.get_title() for ax in _panels(figs["post"]).values()}
    assert titles == {f"{k.upper()}: {POST_SHORT[k]}" for k in POST_QUESTIONS}
    assert {ax.get_title() for ax in _panels(figs["tlx"]).values()} == {
        TLX_TEXT[k][0] for k in TLX_SCALES
    }
    (ranks,) = figs["rankings"].axes
    assert ranks.get_ylim() == (1, 4) and list(ranks.get_yticks()) == [1, 2, 3, 4]
    legend = ranks.get_legend().get_window_extent(figs["rankings"].canvas.get_renderer())
    assert legend.x0 >= ranks.get_window_extent().x1  # beside the bars, not on them


def _font_subtypes(path) -> set[str]:
    """Every font's /Subtype in a PDF (pages, their form XObjects, CID descendants)."""
    from pypdf import PdfReader

    found, seen = set(), set()

    def walk(resources):
        resources = resources.get_object() if resources is not None else {}
        for font in (resources.get("/Font") or {}).values():
            font = font.get_object()
            found.add(str(font["/Subtype"]))
            for d in font.get("/DescendantFonts", []):
                found.add(str(d.get_object()["/Subtype"]))
        for x in (resources.get("/XObject") or {}).values():
            x = x.get_object()
            if id(x) not in seen and "/Resources" in x:
                seen.add(id(x))
                walk(x["/Resources"])

    for page in PdfReader(path).pages:
        walk(page.get("/Resources"))
    return found


def test_pdfs_embed_truetype_and_no_type3_font(drawn):
    out, _, _ = drawn
    for group in GROUPS:
        subtypes = _font_subtypes(out / f"{group}.pdf")
        assert "/Type3" not in subtypes and "/CIDFontType2" in subtypes, (group, subtypes)
    # the check itself sees a Type 3 font where matplotlib's default embeds one
    from matplotlib.figure import Figure

    fig = Figure()
    fig.text(0.5, 0.5, "Type 3")
    fig.savefig(out / "type3.pdf")
    assert "/Type3" in _font_subtypes(out / "type3.pdf")


def test_the_embedded_fonts_lack_only_the_layout_tables(tmp_path):
    """figures.save embeds font subsets without GSUB/GPOS/GDEF (a PDF never reads them): the
    same glyphs and text as matplotlib's own subsets, and fontTools is as it was afterwards."""
    from fontTools import subset
    from fontTools.ttLib import TTFont
    from matplotlib.figure import Figure
    from pypdf import PdfReader

    from hsastudy.analysis import figures

    def embedded(path):
        fonts = []
        for font in PdfReader(path).pages[0]["/Resources"]["/Font"].values():
            for d in font.get_object()["/DescendantFonts"]:
                data = d.get_object()["/FontDescriptor"]["/FontFile2"].get_data()
                fonts.append(TTFont(io.BytesIO(data)))
        return fonts

    init = subset.Subsetter.__init__
    texts = {}
    for name, lean in (("stock", False), ("lean", True)):
        fig = Figure()
        fig.text(0.1, 0.5, "Disagreement (m/s²) 0.25 HSA")
        path = tmp_path / f"{name}.pdf"
        with matplotlib_rc(), figures.lean_font_subsets() if lean else contextlib.nullcontext():
            fig.savefig(path, metadata=figures.PDF_METADATA)
        fonts = embedded(path)
        texts[name] = (PdfReader(path).pages[0].extract_text(), [f.getGlyphOrder() for f in fonts])
        has = [bool(set(figures.LAYOUT_TABLES) & set(f.keys())) for f in fonts]
        assert has == [not lean] * len(fonts), (name, has)
    assert texts["lean"] == texts["stock"] and "m/s²" in texts["lean"][0]
    assert subset.Subsetter.__init__ is init


def matplotlib_rc():
    import matplotlib

    from hsastudy.analysis import figures

    return matplotlib.rc_context(figures.STYLE)


def test_every_panel_has_its_own_picture(drawn):
    out, figs, _ = drawn
    for group in ("metrics", "tlx", "post"):
        for key in _panels(figs[group]):
            f = out / "panels" / f"{group}_{key}.png"
            assert f.stat().st_size > 1000, f


@given(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 5)), max_size=15))
def test_stacked_brackets_never_share_a_level_where_they_meet(spans):
    order = list("ABCDEF")
    pairs = list({(order[min(i, j)], order[max(i, j)], "*") for i, j in spans if i != j})
    brackets = stack(pairs, order)
    assert sorted((b.a, b.b) for b in brackets) == sorted((a, b) for a, b, _ in pairs)
    for x in brackets:
        for y in brackets:
            if x is not y and x.i <= y.j and y.i <= x.j:  # they meet (touching ends too)
                assert x.level != y.level
                if (y.j - y.i) < (x.j - x.i):
                    assert x.level > y.level  # the longer one above


def test_importing_figures_changes_no_global_state():
    """Importing analysis.figures and maps (in a fresh interpreter) leaves rcParams and the
    backend as they were."""
    code = (
        "import matplotlib; before = dict(matplotlib.rcParams); "
        "backend = matplotlib.rcParams._get_backend_or_none(); "
        "import hsastudy.analysis.figures, hsastudy.analysis.maps; "
        "after = dict(matplotlib.rcParams); "
        "assert before == after, {k for k in before if before[k] != after[k]}; "
        "assert matplotlib.rcParams._get_backend_or_none() == backend"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_same_tables_give_byte_identical_files(tables, tmp_path):
    """Two processes and one give the same bytes."""
    draw_paper_figures(tables, tmp_path / "a", "real", workers=2)
    draw_paper_figures(tables, tmp_path / "b", "real", workers=1)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.*"))
    assert len(files) == 2 * len(GROUPS) + 15  # PDF + PNG per group, a PNG per panel
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


def test_the_report_is_per_measure_and_has_no_nan_and_no_exponent(tables, drawn, tmp_path):
    """report.md/.html: per measure the omnibus, then its pairs (folded away and exploratory
    when the corrected omnibus is not significant), then its panel; an untestable measure
    says so; no cell holds "nan" or "e+00"."""
    from hsastudy.analysis.report import write_report

    out, _, summary = drawn
    summary = json.loads(json.dumps(summary))
    # the case: uncorrected p = .005, Greenhouse-Geisser p = .067
    q4 = summary["post"]["q4"]
    q4["anova"] |= {"p": 0.005, "p_omnibus": 0.067}
    q4 |= {"significant": False, "exploratory": True}
    for t in q4["posthoc"]:
        t["significant"] = False
    page = write_report(summary, out, tmp_path / "report.html", "synthetic")
    text = page.read_text()
    md = page.with_suffix(".md").read_text()
    cells = re.findall(r"<t[dh]>(.*?)</t[dh]>", text, flags=re.S)
    assert len(cells) > 100
    for cell in cells:
        assert "nan" not in cell.lower() and "e+00" not in cell, cell
    assert "synthetic data (simulated participants)" in text
    section = md.split("### Q4: motion as intended")[1].split("### ")[0]
    assert "**no difference between the conditions**" in section
    assert section.index("rANOVA:") < section.index("<details>") < section.index("post_q4.png")
    assert "exploratory" in section and "\\*" not in section.split("<details>")[1]
    q1 = md.split("### Q1: ease of the task")[1].split("### ")[0]
    assert q1.index("rANOVA:") < q1.index("Tukey pairs") < q1.index("post_q1.png")
    contact = md.split("### Time in contact")[1].split("### ")[0]
    assert "**Not testable**: zero variance" in contact and "Tukey" not in contact
    srcs = re.findall(r'<img src="([^"]+)"', text)
    assert len(srcs) == 2 + 15 and all((tmp_path / s).resolve().exists() for s in srcs)
    assert "<details><summary>" in text and "<table>" in text  # markdown-it rendered it


def test_trial_maps_keep_the_legend_off_the_arena_and_markers_apart(tmp_path):
    from hsastudy.analysis.maps import trajectory_figure
    from hsastudy.study.layout import Layout

    layout = Layout(
        arena_m=(25.0, 15.0),
        trees=np.array([[5.0, 5.0], [20.0, 12.0], [12.0, 1.0]]),
        targets=np.array([[8.0, 8.0], [18.0, 3.0], [22.0, 13.5]]),
        start=(1.5, 7.5, 0.0),
        tree_radius_m=0.5,
        uav_radius_m=0.25,
    )
    pos = np.column_stack([np.linspace(1.5, 12, 50), np.linspace(7.5, 1.6, 50)])
    ticks = {"pos_m": pos, "vel_mps": np.ones((50, 2)), "contact": np.arange(50) > 45}
    events = [{"kind": "inspect", "target": 0}, {"kind": "crash"}]
    fig = trajectory_figure(layout, ticks, "a crash", tmp_path / "t.png", events)
    (ax,) = [a for a in fig.axes if a.get_title() == "a crash"]
    fig.draw_without_rendering()
    legend = ax.get_legend().get_window_extent()
    arena = ax.transData.transform([(0, 0), (25, 15)])
    assert legend.y1 < arena[0][1]  # wholly below the arena
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"target inspected", "target missed", "crash", "tree contact"} <= set(labels)
    style = {ln.get_gid(): (ln.get_marker(), ln.get_markerfacecolor()) for ln in ax.get_lines()}
    crash = style["crash"]
    inspected, missed = style["target:target inspected"], style["target:target missed"]
    assert len({crash, inspected, missed}) == 3 and crash[0] == "X" != inspected[0]
    assert inspected[0] == missed[0] == "D" and inspected[1] != missed[1]


def test_drawing_needs_no_statistics_library_and_agrees_with_the_analysis():
    """figures and the report start without pingouin or scipy (the analysis is read, not
    redone); the labels and alpha they keep for that are the analysis' own."""
    from hsastudy.analysis import formatting
    from hsastudy.analysis.analyze import TASK_MEASURES
    from hsastudy.analysis.paper import TASK_AXES

    assert formatting.ALPHA == stats.ALPHA
    assert {k: label for k, (_, label) in TASK_AXES.items()} == TASK_MEASURES
    code = (
        "import sys, hsastudy.analysis.paper, hsastudy.analysis.report; "
        "print(sorted(m for m in ('pingouin', 'scipy', 'numba') if m in sys.modules))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == "[]", res.stderr


def test_figures_redo_nothing_unless_the_data_are_newer_than_the_analysis(tables, tmp_path):
    import os

    from hsastudy.analysis.paper import analysis_is_current

    root = tmp_path / "participants"
    log = root / "P01" / "trials" / "t01_NA_a1.mcap"
    log.parent.mkdir(parents=True)
    log.write_bytes(b"")
    made = (tables / "stats.json").stat().st_mtime
    os.utime(log, (made - 10, made - 10))
    assert analysis_is_current(root, tables)
    os.utime(log, (made + 10, made + 10))  # a trial flown after the analysis
    assert not analysis_is_current(root, tables)
    assert not analysis_is_current(root, tmp_path)  # no analysis at all


def test_every_group_is_drawn_once_longest_first():
    from hsastudy.analysis.paper import GROUPS, LONGEST_FIRST

    assert sorted(LONGEST_FIRST) == sorted(GROUPS) and len(set(LONGEST_FIRST)) == len(GROUPS)
