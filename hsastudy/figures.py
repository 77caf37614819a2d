"""Every picture hsastudy draws; the only module that imports matplotlib (Agg, no display)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from .layout import Layout  # noqa: E402

# Fixed metadata so the same data always gives byte-identical files.
PNG_METADATA = {"Software": None}
PDF_METADATA = {"Creator": None, "Producer": None, "CreationDate": None}


def save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = PDF_METADATA if path.suffix == ".pdf" else PNG_METADATA
    fig.savefig(path, dpi=150, bbox_inches="tight", metadata=meta)
    plt.close(fig)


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


def layout_figure(layout: Layout, path: Path, title: str, inspect_radius_m: float | None = None):
    fig, ax = plt.subplots(figsize=(8, 5.2))
    draw_layout(ax, layout, inspect_radius_m=inspect_radius_m)
    ax.set_title(title)
    save(fig, path)
