"""Every picture hsastudy draws; the only module that imports matplotlib.

Importing it changes nothing global: figures are `matplotlib.figure.Figure` objects (no pyplot,
no backend, no open windows), and the house style is applied inside each drawing function with
`matplotlib.rc_context`, never by editing `rcParams`. Each function writes its file(s) and returns
the Figure, so a test can look at what was drawn.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import matplotlib
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from hsastudy.study.layout import Layout
from hsastudy.vocab import EventKind

# Fixed metadata so the same data always gives byte-identical files.
PNG_METADATA = {"Software": None}
PDF_METADATA = {"Creator": None, "Producer": None, "CreationDate": None}
STYLE = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.fontsize": 7,
    "svg.hashsalt": "hsastudy",
    "pdf.compression": 6,
}


def _styled(draw):
    """Run a drawing function (creation, drawing and saving) inside the house style."""

    @functools.wraps(draw)
    def wrapper(*args, **kwargs):
        with matplotlib.rc_context(STYLE):
            return draw(*args, **kwargs)

    return wrapper


def _figure(nrows: int = 1, ncols: int = 1, **kwargs):
    """(Figure, axes) like pyplot.subplots, without pyplot's global figure registry."""
    fig = Figure(figsize=kwargs.pop("figsize", None))
    return fig, fig.subplots(nrows, ncols, **kwargs)


def save(fig: Figure, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = PDF_METADATA if path.suffix == ".pdf" else PNG_METADATA
    fig.savefig(path, dpi=150, bbox_inches="tight", metadata=meta)


def draw_layout(ax, layout: Layout, *, inspect_radius_m: float | None = None) -> None:
    """Arena, trunks, targets and the start pose, top-down, in metres."""
    w, h = layout.arena_m
    ax.add_patch(Rectangle((0, 0), w, h, fill=False, lw=1.2, color="black"))
    for x, y in layout.trees:
        ax.add_patch(Circle((x, y), layout.tree_radius_m, color="#2e7d32", alpha=0.85, lw=0))
    for i, (x, y) in enumerate(layout.targets):
        if inspect_radius_m:
            ax.add_patch(Circle((x, y), inspect_radius_m, fill=False, color="#c62828", ls="--"))
        ax.plot(x, y, marker="X", color="#c62828", ms=9)
        ax.annotate(f"T{i + 1}", (x, y), xytext=(6, 6), textcoords="offset points", fontsize=8)
    sx, sy, yaw = layout.start
    ax.add_patch(Circle((sx, sy), layout.uav_radius_m, color="#1565c0"))
    heading = (sx + 1.2 * math.cos(yaw), sy + 1.2 * math.sin(yaw))
    ax.annotate(
        "", xy=heading, xytext=(sx, sy), arrowprops={"arrowstyle": "->", "color": "#1565c0"}
    )
    ax.set_xlim(-0.5, w + 0.5)
    ax.set_ylim(-0.5, h + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


@_styled
def layout_figure(
    layout: Layout, path: Path, title: str, inspect_radius_m: float | None = None
) -> Figure:
    fig, ax = _figure(figsize=(8, 5.2))
    draw_layout(ax, layout, inspect_radius_m=inspect_radius_m)
    ax.set_title(title)
    save(fig, path)
    return fig


# ---- the paper's results figures ------------------------------------------------------------
# One colour per condition everywhere (Okabe-Ito, colour-blind safe); unknown names get grey.
CONDITION_COLORS = {"NA": "#999999", "HSC": "#0072B2", "SA": "#E69F00", "HSA": "#009E73"}
COLUMN_WIDTH_IN = 3.5  # an IEEE column


def color(condition: str) -> str:
    return CONDITION_COLORS.get(condition, "#555555")


def _mark_synthetic(fig, synthetic: bool) -> None:
    if synthetic:
        fig.text(
            0.99,
            0.01,
            "synthetic data",
            ha="right",
            va="bottom",
            fontsize=7,
            color="#b00020",
            style="italic",
        )


def significant_pairs(result: dict) -> list[tuple[str, str]]:
    """The Tukey pairs a figure brackets: exactly those stats marked significant."""
    return [(t["a"], t["b"]) for t in result.get("posthoc", []) if t["significant"]]


def _brackets(ax, pairs, conditions, top: float, step: float) -> None:
    """Draw black significance brackets above the boxes (one 4-point line per pair)."""
    pairs = sorted(pairs, key=lambda ab: abs(conditions.index(ab[0]) - conditions.index(ab[1])))
    for level, (a, b) in enumerate(pairs):
        i, j = sorted((conditions.index(a), conditions.index(b)))
        y = top + step * (level + 0.6)
        ax.plot(
            [i + 1, i + 1, j + 1, j + 1],
            [y - step * 0.25, y, y, y - step * 0.25],
            color="black",
            lw=0.8,
        )
        ax.text((i + j) / 2 + 1, y, "*", ha="center", va="bottom", fontsize=8)
    if pairs:
        ax.set_ylim(top=top + step * (len(pairs) + 1))


def box_panel(
    ax, values: dict[str, list[float]], conditions: list[str], result: dict, ylabel: str, title: str
) -> None:
    """One box per condition (in order), brackets over stats' significant pairs."""
    data = [values.get(c, []) for c in conditions]
    bp = ax.boxplot(
        data,
        patch_artist=True,
        widths=0.6,
        medianprops={"color": "black"},
        flierprops={"markersize": 3},
    )
    for patch, c in zip(bp["boxes"], conditions, strict=True):
        patch.set_facecolor(color(c))
        patch.set_alpha(0.85)
    ax.set_xticks(range(1, len(conditions) + 1), conditions)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    flat = [v for d in data for v in d]
    if not flat:
        return
    lo, hi = min(flat), max(flat)
    step = (hi - lo) * 0.12 or 1.0
    _brackets(ax, significant_pairs(result), conditions, hi, step)


@_styled
def failures_figure(
    fails: list[dict], conditions: list[str], path_stem: Path, synthetic: bool
) -> Figure:
    by = {r["condition"]: r for r in fails}
    fig, ax = _figure(figsize=(COLUMN_WIDTH_IN, 2.2))
    counts = [by.get(c, {}).get("failures", 0) for c in conditions]
    bars = ax.bar(conditions, counts, color=[color(c) for c in conditions])
    for bar, c in zip(bars, conditions, strict=True):
        n = by.get(c, {}).get("trials", 0)
        ax.annotate(
            f"{bar.get_height():.0f}/{n}",
            (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            ha="center",
            va="bottom",
            fontsize=7,
        )
    ax.set_ylabel("failed trials (crashes)")
    ax.set_ylim(0, max(counts + [1]) * 1.2)
    ax.set_title("Number of failures")
    _mark_synthetic(fig, synthetic)
    _save_both(fig, path_stem)
    return fig


@_styled
def metrics_figure(
    means, stats_measures: dict, conditions: list[str], path_stem: Path, synthetic: bool
) -> Figure:
    panels = [
        ("v_avg_mps", "V_avg (m/s)", "Average speed"),
        ("t_collision_s", "T_collision (s)", "Time in contact"),
        ("disagreement", "Disagreement (m/s²)", "Disagreement"),
    ]
    fig, axes = _figure(1, 3, figsize=(2 * COLUMN_WIDTH_IN, 2.4))
    for ax, (key, ylabel, title) in zip(axes, panels, strict=True):
        sub = means[means["measure"] == key]
        values = {c: sub.loc[sub["condition"] == c, "value"].tolist() for c in conditions}
        box_panel(ax, values, conditions, stats_measures.get(key, {}), ylabel, title)
    fig.tight_layout()
    _mark_synthetic(fig, synthetic)
    _save_both(fig, path_stem)
    return fig


@_styled
def survey_figure(
    table,
    column: str,
    items: list[tuple[str, str]],
    results: dict,
    conditions: list[str],
    path_stem: Path,
    synthetic: bool,
    ncols: int = 3,
    ylabel: str = "rating (0–100)",
) -> Figure:
    nrows = -(-len(items) // ncols)
    fig, axes = _figure(nrows, ncols, figsize=(2 * COLUMN_WIDTH_IN, 2.2 * nrows), squeeze=False)
    for ax, (key, title) in zip(axes.flat, items, strict=False):
        sub = table[table[column] == key].dropna(subset=["value"])
        present = [c for c in conditions if (sub["condition"] == c).any()]
        values = {
            c: sub.loc[sub["condition"] == c, "value"].astype(float).tolist() for c in present
        }
        box_panel(ax, values, present, results.get(key, {}), ylabel, title)
        ax.set_ylim(bottom=-5)
    for ax in list(axes.flat)[len(items) :]:
        ax.axis("off")
    fig.tight_layout()
    _mark_synthetic(fig, synthetic)
    _save_both(fig, path_stem)
    return fig


@_styled
def rankings_figure(
    ranks, criteria: list[str], conditions: list[str], path_stem: Path, synthetic: bool
) -> Figure:
    fig, ax = _figure(figsize=(COLUMN_WIDTH_IN * 1.4, 2.4))
    width = 0.8 / max(1, len(conditions))
    for k, c in enumerate(conditions):
        means = [
            ranks[(ranks["criterion"] == crit) & (ranks["condition"] == c)]["score"].mean()
            for crit in criteria
        ]
        xs = [i + (k - (len(conditions) - 1) / 2) * width for i in range(len(criteria))]
        ax.bar(xs, means, width, color=color(c), label=c)
    ax.set_xticks(range(len(criteria)), criteria)
    ax.set_ylabel(f"mean score (best = {len(conditions)})")
    ax.set_ylim(0, len(conditions) + 0.5)
    ax.legend(ncols=len(conditions), loc="upper center", frameon=False)
    ax.set_title("Post-experiment rankings")
    _mark_synthetic(fig, synthetic)
    _save_both(fig, path_stem)
    return fig


def _save_both(fig, path_stem: Path) -> None:
    path_stem.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path_stem.with_suffix(".pdf"), bbox_inches="tight", metadata=PDF_METADATA)
    save(fig, path_stem.with_suffix(".png"))


@_styled
def trajectory_figure(
    layout: Layout, ticks: dict, title: str, path: Path, events: list[dict]
) -> Figure:
    """One trial top-down: trees, targets, the path coloured by speed, contacts and crash."""
    import numpy as np

    fig, ax = _figure(figsize=(8, 5.2))
    draw_layout(ax, layout)
    pos, vel = ticks["pos_m"], ticks["vel_mps"]
    speed = np.linalg.norm(vel, axis=1)
    sc = ax.scatter(pos[:, 0], pos[:, 1], c=speed, s=2, cmap="viridis", vmin=0)
    fig.colorbar(sc, ax=ax, label="speed (m/s)", shrink=0.8)
    contact = ticks["contact"].astype(bool)
    ax.plot(pos[contact, 0], pos[contact, 1], "o", ms=4, mfc="none", mec="#d62728", label="contact")
    if any(e["kind"] == EventKind.CRASH for e in events):
        ax.plot(pos[-1, 0], pos[-1, 1], "X", ms=12, color="black", label=EventKind.CRASH)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title)
    save(fig, path)
    return fig


@_styled
def overlay_figure(paths: dict[str, list], start, arena_m, path: Path, synthetic: bool) -> Figure:
    """Every trial's path per condition, one panel each, from the common start pose.

    paths: condition -> [(positions (n, 2), crashed: bool), ...]. Trees differ per trial and are
    not drawn; crashes end in a cross.
    """
    conds = list(paths)
    fig, axes = _figure(1, len(conds), figsize=(2.2 * len(conds), 2.0), squeeze=False, sharey=True)
    w, h = arena_m
    for ax, c in zip(axes[0], conds, strict=True):
        for pos, crashed in paths[c]:
            ax.plot(pos[:, 0], pos[:, 1], color=color(c), lw=0.6, alpha=0.6)
            if crashed:
                ax.plot(pos[-1, 0], pos[-1, 1], "x", color="black", ms=4)
        ax.plot(start[0], start[1], "o", color="#1565c0", ms=4)
        ax.add_patch(Rectangle((0, 0), w, h, fill=False, lw=0.8, color="black"))
        ax.set_xlim(-0.5, w + 0.5)
        ax.set_ylim(-0.5, h + 0.5)
        ax.set_aspect("equal")
        ax.set_title(f"{c} ({len(paths[c])} trials)")
        ax.set_xlabel("x (m)")
    axes[0][0].set_ylabel("y (m)")
    fig.tight_layout()
    _mark_synthetic(fig, synthetic)
    save(fig, path)
    return fig


@_styled
def power_figure(table, path_stem: Path, titles: dict[str, str] | None = None) -> Figure:
    """Power against the number of participants: one panel per measure, one line per effect
    (with its Wilson 95 % interval, nudged sideways so that the bars do not hide each other),
    the conventional 80 % dashed."""
    measures = list(dict.fromkeys(table["measure"]))
    sizes = sorted(table["n_participants"].unique())
    nudge = 0.012 * (max(sizes) - min(sizes) or 1)
    fig, axes = _figure(1, len(measures), figsize=(2 * COLUMN_WIDTH_IN, 2.6), squeeze=False)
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
    fig.legend(
        *axes[0][0].get_legend_handles_labels(),
        loc="lower center",
        ncols=7,
        fontsize=6,
        frameon=False,
    )
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    _mark_synthetic(fig, True)
    _save_both(fig, path_stem)
    return fig


@_styled
def sweep_figure(table, key: str, path_stem: Path) -> Figure:
    """One swept protocol key: each measure's condition means against the key's values
    (averaged over the other swept keys, bars ± 1 sd over the study seeds)."""
    measures = [m for m in ("v_avg_mps", "t_collision_s", "disagreement", "failures",
                            "contact_rate", "min_clearance_m")
                if (table["measure"] == m).any()]  # fmt: skip
    values = list(dict.fromkeys(table[key]))
    cols = min(len(measures), 3)
    rows = -(-len(measures) // cols)
    fig, axes = _figure(rows, cols, figsize=(2 * COLUMN_WIDTH_IN, 2.2 * rows), squeeze=False)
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
    fig.tight_layout()
    _mark_synthetic(fig, True)
    _save_both(fig, path_stem)
    return fig
