"""Forest and target layouts: sampling from a passed-in seed, and the rules a layout must meet.

A layout is drawn by sequential rejection sampling from `streams.FOREST` of its seed (PCG64,
identical on every platform), checked against every rule of the protocol, and redrawn from the same
generator until it passes — so a seed always gives the same layout, byte for byte.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from numba import njit

from hsastudy.errors import HsaStudyError
from hsastudy.study import streams
from hsastudy.study.protocol import Protocol

CANDIDATES_PER_OBJECT = 64  # darts thrown per tree/target before a draw is abandoned


@dataclass(frozen=True, eq=False)
class Layout:
    """One trial's world. Positions in metres, world frame (origin at an arena corner)."""

    arena_m: tuple[float, float]
    trees: np.ndarray  # (n_trees, 2) trunk centres
    tree_radius_m: float
    uav_radius_m: float
    targets: np.ndarray  # (n_targets, 2)
    start: tuple[float, float, float]  # x_m, y_m, yaw_rad

    def to_dict(self) -> dict:
        """The log schema's `layout` object."""
        return {
            "arena_m": list(self.arena_m),
            "trees": self.trees.tolist(),
            "tree_radius_m": self.tree_radius_m,
            "uav_radius_m": self.uav_radius_m,
            "targets": self.targets.tolist(),
            "start": list(self.start),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Layout:
        (w, h), (sx, sy, yaw) = d["arena_m"], d["start"]
        return cls(
            arena_m=(float(w), float(h)),
            trees=np.asarray(d["trees"], dtype=float).reshape(-1, 2),
            tree_radius_m=float(d["tree_radius_m"]),
            uav_radius_m=float(d["uav_radius_m"]),
            targets=np.asarray(d["targets"], dtype=float).reshape(-1, 2),
            start=(float(sx), float(sy), float(yaw)),
        )

    def __eq__(self, other) -> bool:
        return isinstance(other, Layout) and self.to_dict() == other.to_dict()


def empty_layout(protocol: Protocol) -> Layout:
    """The practice arena: no trees, no targets."""
    return Layout(
        arena_m=(protocol.arena.width_m, protocol.arena.height_m),
        trees=np.zeros((0, 2)),
        tree_radius_m=protocol.trees.radius_m,
        uav_radius_m=protocol.uav.radius_m,
        targets=np.zeros((0, 2)),
        start=(*protocol.uav.start_xy_m, protocol.uav.start_yaw_rad),
    )


# ---- rules --------------------------------------------------------------------------------
RULES = {
    "tree_spacing": "trunk centres at least 2 r_tree + min_gap apart",
    "tree_margin": "trunks at least edge_margin inside the arena",
    "start_clear": "no tree or target centre within start_clear_radius of the start",
    "target_trees": "targets at least tree_clearance from every trunk surface",
    "target_edge": "targets at least edge_clearance from the arena edge",
    "target_separation": "targets at least min_separation apart",
    "target_start": "targets at least min_start_distance from the start",
    "reachability": "every target reachable from the start by the UAV's disc",
}


def _pairwise_min(points: np.ndarray) -> float:
    """The smallest distance between two of the points (m; inf for fewer than two)."""
    if len(points) < 2:
        return np.inf
    return float(np.sqrt(_pairwise_min_sq(np.ascontiguousarray(points, dtype=np.float64))))


@njit(cache=True)
def _pairwise_min_sq(points) -> float:
    """min over i < j of dx^2 + dy^2 (the sum numpy's norm takes the root of; the root of
    the minimum is the minimum of the roots). Compiled: with the n x n matrix and triu_indices
    it was a tenth of a metrics-only study (cProfile of fly_study)."""
    best = np.inf
    for i in range(points.shape[0]):
        for j in range(i + 1, points.shape[0]):
            dx, dy = points[i, 0] - points[j, 0], points[i, 1] - points[j, 1]
            d = dx * dx + dy * dy
            if d < best:
                best = d
    return best


def check_layout(layout: Layout, p: Protocol, *, reachability: bool = True) -> list[str]:
    """Names of the RULES the layout breaks (empty when it is valid)."""
    w, h = layout.arena_m
    trees, targets = layout.trees, layout.targets
    start = np.asarray(layout.start[:2])
    broken = []
    if _pairwise_min(trees) < 2 * p.trees.radius_m + p.trees.min_gap_m - 1e-9:
        broken.append("tree_spacing")
    inset = p.trees.radius_m + p.trees.edge_margin_m
    if (
        len(trees)
        and (trees.min(axis=0) < inset - 1e-9).any()
        or len(trees)
        and (trees.max(axis=0) > np.array([w, h]) - inset + 1e-9).any()
    ):
        broken.append("tree_margin")
    objects = np.vstack([trees, targets])
    if len(objects) and np.linalg.norm(objects - start, axis=1).min() < p.uav.start_clear_radius_m:
        broken.append("start_clear")
    if len(targets) and len(trees):
        gap = np.linalg.norm(targets[:, None] - trees[None], axis=-1).min() - p.trees.radius_m
        if gap < p.targets.tree_clearance_m - 1e-9:
            broken.append("target_trees")
    e = p.targets.edge_clearance_m
    if len(targets) and (
        (targets.min(axis=0) < e - 1e-9).any()
        or (targets.max(axis=0) > np.array([w, h]) - e + 1e-9).any()
    ):
        broken.append("target_edge")
    if _pairwise_min(targets) < p.targets.min_separation_m - 1e-9:
        broken.append("target_separation")
    if (
        len(targets)
        and np.linalg.norm(targets - start, axis=1).min() < p.targets.min_start_distance_m - 1e-9
    ):
        broken.append("target_start")
    if reachability and not broken and not all_reachable(layout, p.layout.reachability_cell_m):
        broken.append("reachability")
    return broken


def free_space_grid(layout: Layout, cell_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Configuration space of the UAV's centre on a grid of cell centres.

    Returns (free, xs, ys): free[i, j] is True where a disc of radius uav_radius centred at
    (xs[i], ys[j]) touches no trunk and stays inside the arena.
    """
    w, h = layout.arena_m
    r_uav = layout.uav_radius_m
    xs = np.arange(cell_m / 2, w, cell_m)
    ys = np.arange(cell_m / 2, h, cell_m)
    free = np.ones((len(xs), len(ys)), dtype=bool)
    free[(xs < r_uav) | (xs > w - r_uav), :] = False
    free[:, (ys < r_uav) | (ys > h - r_uav)] = False
    block_discs(free, xs, ys, np.ascontiguousarray(layout.trees, dtype=float),
                 layout.tree_radius_m + r_uav)  # fmt: skip
    return free, xs, ys


@njit(cache=True)
def block_discs(free, xs, ys, centres, r) -> None:
    """Mark every cell centre strictly within r of a centre as blocked, each disc inside its
    bounding box only (xs, ys ascending)."""
    for q in range(centres.shape[0]):
        cx, cy = centres[q, 0], centres[q, 1]
        i0, i1 = np.searchsorted(xs, cx - r), np.searchsorted(xs, cx + r)
        j0, j1 = np.searchsorted(ys, cy - r), np.searchsorted(ys, cy + r)
        for i in range(i0, i1):
            dx = xs[i] - cx
            for j in range(j0, j1):
                dy = ys[j] - cy
                if not dx * dx + dy * dy >= r * r:
                    free[i, j] = False


def all_reachable(layout: Layout, cell_m: float) -> bool:
    """Whether every target lies in the start's 4-connected free component (a conservative test)."""
    free, xs, ys = free_space_grid(layout, cell_m)

    def cell(x, y):
        return min(int(x / cell_m), len(xs) - 1), min(int(y / cell_m), len(ys) - 1)

    cells = np.array([cell(*layout.start[:2]), *(cell(x, y) for x, y in layout.targets)])
    return bool(_all_connected(free, cells.reshape(-1, 2).astype(np.int64)))


@njit(cache=True)
def _all_connected(free, cells) -> bool:
    """Whether cells[1:] (rows of (i, j)) all lie in the 4-connected component of free cells
    that holds cells[0] (False if cells[0] is blocked).

    The free cells of each row i are cut into runs of consecutive j; runs of neighbouring rows
    that share a column are joined (union-find), so the grid is read once."""
    nx, ny = free.shape
    parent = np.empty(nx * (ny // 2 + 1), dtype=np.int64)
    lo = np.empty_like(parent)
    hi = np.empty_like(parent)
    first = np.empty(nx + 1, dtype=np.int64)  # the runs of row i: first[i]:first[i + 1]
    n_runs = 0
    for i in range(nx):
        first[i] = n_runs
        j = 0
        while j < ny:
            if free[i, j]:
                k = j + 1
                while k < ny and free[i, k]:
                    k += 1
                parent[n_runs], lo[n_runs], hi[n_runs] = n_runs, j, k
                n_runs += 1
                j = k + 1
            else:
                j += 1
        if i:  # join each run with the runs of the row before that share a column with it
            p = first[i - 1]
            for r in range(first[i], n_runs):
                while p < first[i] and hi[p] <= lo[r]:
                    p += 1
                q = p
                while q < first[i] and lo[q] < hi[r]:
                    a, b = _root(parent, q), _root(parent, r)
                    if a != b:
                        parent[max(a, b)] = min(a, b)
                    q += 1
    first[nx] = n_runs
    home = -1
    for k in range(cells.shape[0]):
        i, j = cells[k, 0] % nx, cells[k, 1] % ny  # (negative indices as numpy reads them)
        r = first[i]
        while r < first[i + 1] and hi[r] <= j:
            r += 1
        if r == first[i + 1] or lo[r] > j:  # a blocked cell
            return False
        if k == 0:
            home = _root(parent, r)
        elif _root(parent, r) != home:
            return False
    return True


@njit(cache=True)
def _root(parent, r) -> int:
    while parent[r] != r:
        parent[r] = parent[parent[r]]
        r = parent[r]
    return r


# ---- sampling -----------------------------------------------------------------------------
def _place(
    rng: np.random.Generator, n: int, low, high, self_min: float, fixed: np.ndarray, fixed_min
) -> np.ndarray | None:
    """Place n points one at a time, each the first of its batch of CANDIDATES_PER_OBJECT
    uniform darts that lies at least self_min from every point placed before it and at least
    fixed_min[q] from each fixed[q]. None if a point cannot be placed.

    The batches are drawn at once, (n, CANDIDATES_PER_OBJECT, 2): the same numbers, in the
    same order, as one batch per point; when point m fails, the generator is left where one
    batch per point would have left it (after m + 1 batches), so the next draw is unchanged."""
    bits = rng.bit_generator
    if not isinstance(bits, np.random.PCG64):  # (generate_layout's: default_rng is PCG64)
        raise TypeError(f"layouts are drawn with PCG64, not {type(bits).__name__}")
    before = bits.state
    darts = rng.uniform(low, high, size=(n, CANDIDATES_PER_OBJECT, 2))
    placed = np.empty((n, 2))
    m = _place_darts(darts, self_min, fixed, np.asarray(fixed_min, dtype=float), placed)
    if m < n:
        bits.state = before
        bits.advance((m + 1) * CANDIDATES_PER_OBJECT * 2)  # one 64-bit draw per double
        return None
    return placed


@njit(cache=True)
def _place_darts(darts, self_min, fixed, fixed_min, placed) -> int:
    """Fill placed[k] with the first dart of darts[k] that keeps the distances (squared
    distances against squared limits, as numpy would); returns how many points were placed."""
    for k in range(darts.shape[0]):
        found = -1
        for i in range(darts.shape[1]):
            x, y = darts[k, i, 0], darts[k, i, 1]
            ok = True
            for j in range(k):
                dx, dy = x - placed[j, 0], y - placed[j, 1]
                if not dx * dx + dy * dy >= self_min * self_min:
                    ok = False
                    break
            for q in range(fixed.shape[0]):
                if not ok:
                    break
                dx, dy = x - fixed[q, 0], y - fixed[q, 1]
                if not dx * dx + dy * dy >= fixed_min[q] * fixed_min[q]:
                    ok = False
            if ok:
                found = i
                break
        if found < 0:
            return k
        placed[k, 0], placed[k, 1] = darts[k, found, 0], darts[k, found, 1]
    return darts.shape[0]


def _draw(rng: np.random.Generator, p: Protocol) -> tuple[Layout | None, str]:
    """One draw: (layout, "") if it meets every rule, else (None, the first rule it broke)."""
    w, h = p.arena.width_m, p.arena.height_m
    start = np.asarray(p.uav.start_xy_m, dtype=float)[None]
    clear = p.uav.start_clear_radius_m
    spacing = 2 * p.trees.radius_m + p.trees.min_gap_m
    inset = p.trees.radius_m + p.trees.edge_margin_m
    trees = _place(rng, p.trees.count, [inset, inset], [w - inset, h - inset], spacing, start,
                   [clear])  # fmt: skip
    if trees is None:
        return None, "tree_spacing"
    e = p.targets.edge_clearance_m
    target_tree_dist = p.trees.radius_m + p.targets.tree_clearance_m
    near = max(clear, p.targets.min_start_distance_m)
    targets = _place(
        rng, p.targets.count, [e, e], [w - e, h - e], p.targets.min_separation_m,
        np.vstack([trees, start]), [target_tree_dist] * len(trees) + [near],
    )  # fmt: skip
    if targets is None:
        return None, "target_trees"
    layout = Layout(
        arena_m=(w, h),
        trees=trees,
        tree_radius_m=p.trees.radius_m,
        uav_radius_m=p.uav.radius_m,
        targets=targets,
        start=(float(start[0, 0]), float(start[0, 1]), p.uav.start_yaw_rad),
    )
    broken = check_layout(layout, p)
    return (layout, "") if not broken else (None, broken[0])


def generate_layout(seed: int, p: Protocol) -> Layout:
    """The layout of one trial: deterministic in (seed, protocol).

    Raises HsaStudyError naming the rule that failed most if max_attempts draws all fail.
    """
    rng = streams.FOREST.generator(seed)
    failures: Counter[str] = Counter()
    for _ in range(p.layout.max_attempts):
        layout, broken = _draw(rng, p)
        if layout is not None:
            return layout
        failures[broken] += 1
    rule, count = failures.most_common(1)[0]
    raise HsaStudyError(
        f"protocol {p.protocol.name!r} is infeasible: no valid layout in "
        f"{p.layout.max_attempts} draws (seed {seed}); the rule that failed most "
        f"({count} draws): {rule} — {RULES[rule]}"
    )
