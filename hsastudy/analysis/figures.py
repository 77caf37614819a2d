"""The results figures: failures, box panels with significance brackets, rankings, power, sweeps.

Importing it changes nothing global: figures are `matplotlib.figure.Figure` objects (no pyplot,
no backend, no open windows), and the house style is applied inside each drawing function with
`matplotlib.rc_context`, never by editing `rcParams`. Each function writes its file(s) and returns
the Figure, so a test can look at what was drawn. Together with `maps` (the top-down pictures),
the only modules that import matplotlib.

Camera-ready: fonts embedded as TrueType (Type 42, never Type 3: submission systems such as
IEEE PDF eXpress reject Type 3), one colour per condition everywhere (Okabe-Ito, colour-blind
safe), rating axes fixed to their scale, significance marks at the APA thresholds (`brackets`),
and a line saying which participants the data come from, in a strip of its own below every label.
Artists carry a gid ("bracket", "mark", "kind") and each box panel's axes the key of its measure,
so tests and the report can find them.
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path
from typing import Any

import matplotlib
from matplotlib.figure import Figure

from hsastudy.analysis.brackets import Bracket, levels, panel_brackets
from hsastudy.vocab import ParticipantKind

# Fixed metadata so the same data always gives byte-identical files.
PNG_METADATA: dict[str, Any] = {"Software": None}
PDF_METADATA: dict[str, Any] = {"Creator": None, "Producer": None, "CreationDate": None}
PNG_DPI = 300
# zlib level 1 for the PNGs: 3x faster to encode than Pillow's default 6 (258 against 751 ms
# for a 2100 x 1140 group picture) for files 14 % larger; the encoding was a tenth of `figures`.
PNG_PIL: dict[str, Any] = {"compress_level": 1}
STYLE: dict[str, Any] = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.fontsize": 7,
    "svg.hashsalt": "hsastudy",
    "pdf.compression": 6,
    "pdf.fonttype": 42,  # TrueType, not Type 3
    "ps.fonttype": 42,
    "axes.spines.top": False,
    "axes.spines.right": False,
}

# One colour per condition everywhere (Okabe-Ito, colour-blind safe); unknown names get grey.
CONDITION_COLORS = {"NA": "#999999", "HSC": "#0072B2", "SA": "#E69F00", "HSA": "#009E73"}
COLUMN_WIDTH_IN = 3.5  # an IEEE column
# Who the data come from: every figure says it (`kind_of` in paper.py reads the analysis).
MIXED = "mixed"  # an analysis that pools both kinds (on request only)
KIND_TEXT = {
    ParticipantKind.SYNTHETIC: ("synthetic data (simulated participants)", "#b00020"),
    ParticipantKind.REAL: ("real participants", "#555555"),
    MIXED: ("real and synthetic participants pooled", "#b00020"),
}
KIND_STRIP_PT = 12  # the strip below every label that holds the kind line

# Brackets, in points (independent of the panel's data range).
MARK_PT = 7  # font size of a mark
LEVEL_PT = 12.5  # one bracket level: taller than a mark plus a bracket's legs
LEG_PT = 2.5  # a bracket's legs
GAP_PT = 4.0  # between the highest value and the lowest bracket
BOX_AREA_IN = 1.35  # a box panel's data area, without brackets


def styled(draw):
    """Run a drawing function (creation, drawing and saving) inside the house style."""

    @functools.wraps(draw)
    def wrapper(*args, **kwargs):
        with matplotlib.rc_context(STYLE):  # type: ignore[arg-type]  # (its keys: Literals)
            return draw(*args, **kwargs)

    return wrapper


def new_figure(nrows: int = 1, ncols: int = 1, **kwargs):
    """(Figure, axes) like pyplot.subplots, without pyplot's global figure registry."""
    fig = Figure(figsize=kwargs.pop("figsize", None))
    return fig, fig.subplots(nrows, ncols, **kwargs)


def color(condition: str) -> str:
    return CONDITION_COLORS.get(condition, "#555555")


def save(fig: Figure, path: Path, tight: bool = True) -> None:
    """One file, its format from the suffix (PDF, PNG at PNG_DPI, SVG)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = PDF_METADATA if path.suffix == ".pdf" else PNG_METADATA
    if path.suffix == ".svg":
        meta = {"Date": None}
    with lean_font_subsets() if path.suffix == ".pdf" else contextlib.nullcontext():
        fig.savefig(path, dpi=PNG_DPI, bbox_inches="tight" if tight else None, metadata=meta)


# OpenType layout tables: a PDF places every glyph itself and never reads them.
LAYOUT_TABLES = ("GSUB", "GPOS", "GDEF")


@contextlib.contextmanager
def lean_font_subsets():
    """Inside the block, the fonts matplotlib embeds in a PDF (fontTools subsets of the
    TrueType file) leave out the layout tables: subsetting DejaVu Sans took 0.17 s of CPU, 0.05 s
    without decompiling them (a tenth of `figures`: two subsets per PDF, five PDFs), and the
    subset is 14 % smaller. The glyphs, their metrics and the ToUnicode map are unchanged (the
    text still extracts). Nothing is changed outside the block."""
    from fontTools import subset  # type: ignore[import-untyped]

    init = subset.Subsetter.__init__

    def lean(self, options=None):
        init(self, options)
        self.options.drop_tables = [*self.options.drop_tables, *LAYOUT_TABLES]
        self.options.layout_features = []

    subset.Subsetter.__init__ = lean
    try:
        yield
    finally:
        subset.Subsetter.__init__ = init


def save_both(fig: Figure, path_stem: Path, panels_dir: Path | None = None) -> None:
    """PDF and PNG of a figure laid out by `lay_out` (no second layout pass on saving); with
    panels_dir also one PNG per axes that has a gid (STEM_GID.png), cut from the same picture."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.image import imsave

    save(fig, path_stem.with_suffix(".pdf"), tight=False)
    canvas = FigureCanvasAgg(fig)
    fig.set_dpi(PNG_DPI)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    imsave(path_stem.with_suffix(".png"), rgba, format="png", dpi=PNG_DPI, metadata=PNG_METADATA,
           pil_kwargs=dict(PNG_PIL))  # fmt: skip
    if panels_dir is None:
        return
    panels_dir.mkdir(parents=True, exist_ok=True)
    height = rgba.shape[0]
    pad = 4 * PNG_DPI / 72
    for ax in fig.axes:
        if ax.get_gid() and ax.get_visible():
            tight = ax.get_tightbbox(canvas.get_renderer())
            if tight is None:
                continue
            box = tight.padded(pad)
            x0, x1 = max(0, int(box.x0)), min(rgba.shape[1], int(box.x1) + 1)
            y0, y1 = max(0, int(height - box.y1)), min(height, int(height - box.y0) + 1)
            imsave(
                panels_dir / f"{path_stem.name}_{ax.get_gid()}.png",
                rgba[y0:y1, x0:x1],
                format="png",
                dpi=PNG_DPI,
                metadata=PNG_METADATA,
                pil_kwargs=dict(PNG_PIL),
            )


def lay_out(fig: Figure, kind: str | None) -> None:
    """Tight layout above a strip of its own for the kind line, then the line in it: clear of
    every tick label, axis label, title and legend by construction."""
    strip = KIND_STRIP_PT / (fig.get_figheight() * 72) if kind else 0.0
    fig.tight_layout(pad=0.4, rect=(0, strip, 1, 1))
    if kind:
        text, colour = KIND_TEXT[kind]
        fig.text(
            0.995, strip / 2, text, ha="right", va="center", fontsize=6.5, color=colour, gid="kind"
        )


# ---- box panels and their brackets -----------------------------------------------------------
def _y_axis(ax, scale: tuple[float, float] | None) -> tuple[float, float]:
    """Fix the y axis: to the scale (e.g. 0-100, its ticks and spine ending there), or to the
    data's own limits. Returns (the axes' bottom, the scale's top)."""
    if scale is not None:
        lo, hi = scale
        step = (hi - lo) / 5 if hi - lo > 10 else 1
        ax.set_yticks([lo + step * k for k in range(round((hi - lo) / step) + 1)])
        bottom, top = lo - 0.04 * (hi - lo), hi
        ax.spines["left"].set_bounds(lo, hi)
    else:
        bottom, top = ax.get_ylim()
        ax.set_yticks([t for t in ax.get_yticks() if bottom <= t <= top])
        ax.spines["left"].set_bounds(bottom, top)
    ax.set_ylim(bottom, top)
    return bottom, top


def _height_pt(ax) -> float:
    return ax.get_position().height * ax.get_figure().get_figheight() * 72


def _top_for(ax, n_levels: int, base: float, scale_top: float) -> float:
    """The axes' top that holds n_levels of brackets above base (a data value), at least the
    scale's top. Needs the layout (the axes' height in points)."""
    bottom, height = ax.get_ylim()[0], _height_pt(ax)
    need = GAP_PT + n_levels * LEVEL_PT if n_levels else 0.0
    if height <= need:
        raise ValueError(f"a panel of {height:.0f} pt cannot hold {n_levels} bracket levels")
    return max(scale_top, base + need * (base - bottom) / (height - need))


def _draw_brackets(ax, brackets: list[Bracket], base: float, top: float) -> None:
    """Set the axes' top, then draw the brackets above base, LEVEL_PT apart, each mark above
    the middle of its bracket."""
    bottom = ax.get_ylim()[0]
    ax.set_ylim(bottom, top)
    per_pt = (top - bottom) / _height_pt(ax)  # data units per point
    for b in brackets:
        y = base + (GAP_PT + b.level * LEVEL_PT) * per_pt
        leg = LEG_PT * per_pt
        ax.plot(
            [b.i + 1, b.i + 1, b.j + 1, b.j + 1],
            [y - leg, y, y, y - leg],
            color="black",
            lw=0.7,
            gid="bracket",
            solid_capstyle="butt",
        )
        ax.annotate(
            b.mark,
            ((b.i + b.j) / 2 + 1, y),
            xytext=(0, 0.6),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=MARK_PT,
            gid="mark",
        )
    lo, hi = ax.spines["left"].get_bounds()  # the label in the middle of the scale's spine
    ax.yaxis.label.set_y(((lo + hi) / 2 - bottom) / (top - bottom))


def box_panel(
    ax, values: dict[str, list[float]], conditions: list[str], ylabel: str, title: str
) -> float:
    """One box per condition, in order (a condition without values keeps its place, marked "no
    answers"). Returns the highest value drawn."""
    data = [values.get(c, []) for c in conditions]
    drawn = [k for k, d in enumerate(data) if d]
    boxes = []  # (matplotlib refuses a boxplot of no boxes: a study without questionnaires)
    if drawn:
        boxes = ax.boxplot(
            [data[k] for k in drawn],
            positions=[k + 1 for k in drawn],
            patch_artist=True,
            widths=0.6,
            medianprops={"color": "black"},
            flierprops={"markersize": 2.5, "markeredgewidth": 0.6},
        )["boxes"]
    for patch, k in zip(boxes, drawn, strict=True):
        patch.set_facecolor(color(conditions[k]))
        patch.set_alpha(0.85)
    for k in set(range(len(conditions))) - set(drawn):
        ax.text(
            k + 1,
            0.04,
            "no answers",
            transform=ax.get_xaxis_transform(),
            ha="center",
            va="bottom",
            rotation=90,
            fontsize=6,
            color="#555555",
        )
    ax.set_xticks(range(1, len(conditions) + 1), conditions)
    ax.set_xlim(0.4, len(conditions) + 0.6)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    flat = [v for d in data for v in d]
    return max(flat) if flat else 0.0


def _panel_height_in(n_levels: int) -> float:
    return BOX_AREA_IN + 0.55 + (GAP_PT + n_levels * LEVEL_PT) / 72 * (n_levels > 0)


@styled
def box_figure(
    panels: list[dict],
    conditions: list[str],
    path_stem: Path,
    kind: str | None,
    panels_dir: Path | None = None,
    ncols: int = 3,
) -> Figure:
    """Box panels with brackets. Each panel: key, title, ylabel, values {condition: [...]},
    result (`stats.analyse_measure`; {} when the measure is not tested), scale (or None) and
    an optional note. Brackets sit above the highest value, or above the scale where there is
    one; the panels of a row that share a scale share its height too."""
    brackets = [panel_brackets(p["result"], conditions) for p in panels]
    ncols = min(ncols, len(panels))
    nrows = -(-len(panels) // ncols)
    rows = [range(r * ncols, min(len(panels), (r + 1) * ncols)) for r in range(nrows)]
    heights = [_panel_height_in(max(levels(brackets[k]) for k in row)) for row in rows]
    fig, axes = new_figure(
        nrows,
        ncols,
        figsize=(2 * COLUMN_WIDTH_IN, sum(heights)),
        squeeze=False,
        gridspec_kw={"height_ratios": heights},
    )
    axes = list(axes.flat)
    bases, scale_tops = [], []
    for ax, p in zip(axes, panels, strict=False):
        highest = box_panel(ax, p["values"], conditions, p["ylabel"], p["title"])
        _, scale_top = _y_axis(ax, p.get("scale"))
        bases.append(scale_top if p.get("scale") else highest)
        scale_tops.append(scale_top)
        ax.set_gid(p["key"])
        note = "not testable" if "error" in p["result"] else p.get("note")
        if note:
            ax.text(
                0.5,
                0.98,
                note,
                transform=ax.transAxes,
                ha="center",
                va="top",
                fontsize=MARK_PT,
                color="#555555",
                gid="mark",
            )
    for ax in axes[len(panels) :]:
        ax.set_visible(False)
    lay_out(fig, kind)
    for row in rows:
        tops = [_top_for(axes[k], levels(brackets[k]), bases[k], scale_tops[k]) for k in row]
        shared = max((t for k, t in zip(row, tops, strict=True) if panels[k].get("scale")),
                     default=0.0)  # fmt: skip
        for k, top in zip(row, tops, strict=True):
            _draw_brackets(
                axes[k], brackets[k], bases[k], shared if panels[k].get("scale") else top
            )
    save_both(fig, path_stem, panels_dir)
    return fig


# ---- the paper's figures -----------------------------------------------------------------------
@styled
def failures_figure(
    fails: list[dict], conditions: list[str], path_stem: Path, kind: str | None
) -> Figure:
    by = {r["condition"]: r for r in fails}
    fig, ax = new_figure(figsize=(COLUMN_WIDTH_IN, 2.2))
    counts = [by.get(c, {}).get("failures", 0) for c in conditions]
    bars = ax.bar(conditions, counts, color=[color(c) for c in conditions])
    for bar, c in zip(bars, conditions, strict=True):
        n = by.get(c, {}).get("trials", 0)
        ax.annotate(
            f"{bar.get_height():.0f}/{n}",
            (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            xytext=(0, 1.5),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=7,
        )
    ax.set_ylabel("failed trials (crashes)")
    ax.set_ylim(0, max(counts + [1]) * 1.2)
    ax.set_title("Number of failures")
    lay_out(fig, kind)
    save_both(fig, path_stem)
    return fig


@styled
def rankings_figure(
    ranks, criteria: list[str], conditions: list[str], path_stem: Path, kind: str | None
) -> Figure:
    """Mean rank score per criterion and condition, on the scale itself: 1 (always ranked last)
    to k (always first); bars rise from 1, and the dashed line is no preference ((k + 1)/2)."""
    k = len(conditions)
    fig, ax = new_figure(figsize=(COLUMN_WIDTH_IN * 1.6, 2.3))
    width = 0.8 / max(1, k)
    for n, c in enumerate(conditions):
        means = [
            ranks[(ranks["criterion"] == crit) & (ranks["condition"] == c)]["score"].mean()
            for crit in criteria
        ]
        xs = [i + (n - (k - 1) / 2) * width for i in range(len(criteria))]
        ax.bar(xs, [m - 1 for m in means], width, bottom=1, color=color(c), label=c)
    ax.axhline((k + 1) / 2, color="#555555", lw=0.7, ls="--", label="no preference")
    ax.set_xticks(range(len(criteria)), criteria)
    ax.set_ylabel(f"mean rank score ({k} = best)")
    ax.set_yticks(range(1, k + 1))
    ax.set_ylim(1, k)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.set_title("Post-experiment rankings")
    lay_out(fig, kind)
    save_both(fig, path_stem)
    return fig


# ---- simulation studies ------------------------------------------------------------------------
@styled
def power_figure(table, path_stem: Path, titles: dict[str, str] | None = None) -> Figure:
    """Power against the number of participants: one panel per measure, one line per effect
    (with its Wilson 95 % interval, nudged sideways so that the bars do not hide each other),
    the conventional 80 % dashed."""
    measures = list(dict.fromkeys(table["measure"]))
    sizes = sorted(table["n_participants"].unique())
    nudge = 0.012 * (max(sizes) - min(sizes) or 1)
    fig, axes = new_figure(1, len(measures), figsize=(2 * COLUMN_WIDTH_IN, 2.8), squeeze=False)
    for ax, measure in zip(axes[0], measures, strict=True):
        sub = table[table["measure"] == measure]
        groups = list(sub.groupby("effect", sort=False))
        for k, (effect, rows) in enumerate(groups):
            rows = rows.sort_values("n_participants")
            n = rows["n_participants"].to_numpy() + (k - (len(groups) - 1) / 2) * nudge
            pw = rows["power"].to_numpy()
            err = [pw - rows["ci_low"].to_numpy(), rows["ci_high"].to_numpy() - pw]
            style = {"color": "black", "lw": 1.4} if effect == "rANOVA" else {"lw": 0.8}
            ax.errorbar(n, pw, yerr=err, marker="o", ms=2.5, capsize=1.5, label=effect, **style)
        ax.axhline(0.8, color="#888888", ls="--", lw=0.8)
        ax.set_ylim(-0.03, 1.03)
        ax.set_xticks(sizes)
        ax.set_xlabel("participants")
        ax.set_title((titles or {}).get(measure, measure))
    axes[0][0].set_ylabel("power")
    axes[0][-1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=6, frameon=False)
    lay_out(fig, ParticipantKind.SYNTHETIC)
    save_both(fig, path_stem)
    return fig


@styled
def sweep_figure(table, key: str, path_stem: Path) -> Figure:
    """One swept protocol key: each measure's condition means against the key's values
    (averaged over the other swept keys, bars ± 1 sd over the study seeds)."""
    measures = [m for m in ("v_avg_mps", "t_collision_s", "disagreement", "failures",
                            "contact_rate", "min_clearance_m")
                if (table["measure"] == m).any()]  # fmt: skip
    values = list(dict.fromkeys(table[key]))
    cols = min(len(measures), 3)
    rows = -(-len(measures) // cols)
    fig, axes = new_figure(rows, cols, figsize=(2 * COLUMN_WIDTH_IN, 2.2 * rows), squeeze=False)
    for ax in axes.flat[len(measures) :]:
        ax.set_visible(False)
    for ax, m in zip(axes.flat, measures, strict=False):
        sub = table[table["measure"] == m]
        for c in dict.fromkeys(sub["condition"]):
            per_seed = sub[sub["condition"] == c].groupby([key, "seed"], sort=False)["value"].mean()
            mean = [per_seed.loc[v].mean() for v in values]
            sd = [per_seed.loc[v].std(ddof=1) if len(per_seed.loc[v]) > 1 else 0.0 for v in values]
            ax.errorbar(range(len(values)), mean, yerr=sd, marker="o", ms=3, capsize=2,
                        color=color(c), label=c)  # fmt: skip
        ax.set_xticks(range(len(values)), values, rotation=30 if len(values) > 4 else 0)
        ax.set_xlabel(key)
        ax.set_title(m)
    axes[0][0].legend(fontsize=6, frameon=False)
    lay_out(fig, ParticipantKind.SYNTHETIC)
    save_both(fig, path_stem)
    return fig
