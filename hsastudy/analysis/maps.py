"""Top-down pictures of the arena: a layout, one trial's path, every path of a condition.

The house style and the saving are `figures`' (no global state changes). Markers that mean
different things look different: a crash is a black cross, a target the trial inspected a filled
diamond, one it missed a hollow diamond, a contact an open circle; the legend sits outside the
arena, so it never hides a tree or a target.
"""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle

from hsastudy.analysis.figures import color, lay_out, new_figure, save, styled
from hsastudy.study.layout import Layout
from hsastudy.vocab import EventKind

TREE = "#2e7d32"
START = "#0072B2"
INSPECTED = "#E69F00"
MISSED = "#D55E00"
CONTACT = "#CC79A7"
TARGET_MS = 7


def _target_marker(style: dict) -> dict:
    return {
        "ls": "none",
        "marker": "D",
        "ms": TARGET_MS,
        "mew": 1.3,
        "mfc": style["mfc"],
        "mec": style["mec"],
    }


def draw_layout(
    ax, layout: Layout, *, inspect_radius_m: float | None = None, inspected: set[int] | None = None
) -> list:
    """Arena, trunks, targets and the start pose, top-down, in metres. With `inspected` (the
    target indices a trial inspected) targets are drawn inspected or missed. Returns the legend
    handles of what was drawn."""
    w, h = layout.arena_m
    ax.add_patch(Rectangle((0, 0), w, h, fill=False, lw=1.2, color="black"))
    for x, y in layout.trees:
        ax.add_patch(Circle((x, y), layout.tree_radius_m, color=TREE, alpha=0.85, lw=0))
    handles = [Line2D([], [], ls="none", marker="o", ms=8, color=TREE, alpha=0.85, label="tree")]
    styles = {
        None: {"mfc": "white", "mec": "black", "label": "target"},
        True: {"mfc": INSPECTED, "mec": "black", "label": "target inspected"},
        False: {"mfc": "white", "mec": MISSED, "label": "target missed"},
    }
    used = set()
    for i, (x, y) in enumerate(layout.targets):
        state = None if inspected is None else i in inspected
        style = styles[state]
        used.add(state)
        if inspect_radius_m:
            ax.add_patch(
                Circle((x, y), inspect_radius_m, fill=False, color=MISSED, ls="--", lw=0.6)
            )
        ax.plot(x, y, **_target_marker(style), gid=f"target:{style['label']}")
        ax.annotate(f"T{i + 1}", (x, y), xytext=(6, 5), textcoords="offset points", fontsize=7)
    for state in (None, True, False):
        if state in used:
            s = styles[state]
            handles.append(Line2D([], [], **_target_marker(s), label=s["label"]))
    sx, sy, yaw = layout.start
    ax.add_patch(Circle((sx, sy), layout.uav_radius_m, color=START))
    heading = (sx + 1.2 * math.cos(yaw), sy + 1.2 * math.sin(yaw))
    ax.annotate("", xy=heading, xytext=(sx, sy), arrowprops={"arrowstyle": "->", "color": START})
    handles.append(Line2D([], [], ls="none", marker="o", ms=6, color=START, label="start"))
    ax.set_xlim(-0.5, w + 0.5)
    ax.set_ylim(-0.5, h + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return handles


def _legend_outside(ax, handles) -> None:
    """The legend below the arena, never over it."""
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.11),
        ncols=min(len(handles), 4),
        frameon=False,
    )


@styled
def layout_figure(
    layout: Layout, path: Path, title: str, inspect_radius_m: float | None = None
) -> Figure:
    fig, ax = new_figure(figsize=(8, 5.6))
    _legend_outside(ax, draw_layout(ax, layout, inspect_radius_m=inspect_radius_m))
    ax.set_title(title)
    save(fig, path)
    return fig


@styled
def trajectory_figure(
    layout: Layout, ticks: dict, title: str, path: Path, events: list[dict]
) -> Figure:
    """One trial top-down: trees, targets (inspected or missed), the path coloured by speed,
    contacts and the crash."""
    import numpy as np

    fig, ax = new_figure(figsize=(8, 5.8))
    inspected = {
        int(e["target"]) for e in events if e["kind"] == EventKind.INSPECT and "target" in e
    }
    handles = draw_layout(ax, layout, inspected=inspected)
    pos, vel = ticks["pos_m"], ticks["vel_mps"]
    speed = np.linalg.norm(vel, axis=1)
    sc = ax.scatter(pos[:, 0], pos[:, 1], c=speed, s=2, cmap="viridis", vmin=0)
    fig.colorbar(sc, ax=ax, label="speed (m/s)", shrink=0.8)
    contact = ticks["contact"].astype(bool)
    if contact.any():
        ax.plot(
            pos[contact, 0],
            pos[contact, 1],
            ls="none",
            marker="o",
            ms=4,
            mfc="none",
            mec=CONTACT,
            gid="contact",
        )
        handles.append(
            Line2D(
                [], [], ls="none", marker="o", ms=4, mfc="none", mec=CONTACT, label="tree contact"
            )
        )
    if any(e["kind"] == EventKind.CRASH for e in events):
        ax.plot(
            pos[-1, 0],
            pos[-1, 1],
            ls="none",
            marker="X",
            ms=11,
            mfc="black",
            mec="white",
            mew=0.8,
            gid=EventKind.CRASH,
        )
        handles.append(
            Line2D(
                [], [], ls="none", marker="X", ms=9, mfc="black", mec="white", label=EventKind.CRASH
            )
        )
    _legend_outside(ax, handles)
    ax.set_title(title)
    save(fig, path)
    return fig


@styled
def overlay_figure(paths: dict[str, list], start, arena_m, path: Path, kind: str | None) -> Figure:
    """Every trial's path per condition, one panel each, from the common start pose.

    paths: condition -> [(positions (n, 2), crashed: bool), ...]. Trees differ per trial and are
    not drawn; crashes end in a black cross.
    """
    conds = list(paths)
    fig, axes = new_figure(
        1, len(conds), figsize=(2.2 * len(conds), 2.1), squeeze=False, sharey=True
    )
    w, h = arena_m
    for ax, c in zip(axes[0], conds, strict=True):
        for pos, crashed in paths[c]:
            ax.plot(pos[:, 0], pos[:, 1], color=color(c), lw=0.6, alpha=0.6)
            if crashed:
                ax.plot(pos[-1, 0], pos[-1, 1], "X", color="black", ms=4, gid=EventKind.CRASH)
        ax.plot(start[0], start[1], "o", color=START, ms=4)
        ax.add_patch(Rectangle((0, 0), w, h, fill=False, lw=0.8, color="black"))
        ax.set_xlim(-0.5, w + 0.5)
        ax.set_ylim(-0.5, h + 0.5)
        ax.set_aspect("equal")
        ax.set_title(f"{c} ({len(paths[c])} trials)")
        ax.set_xlabel("x (m)")
    axes[0][0].set_ylabel("y (m)")
    lay_out(fig, kind)
    save(fig, path, tight=False)
    return fig
