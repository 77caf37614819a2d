"""A synthetic participant: plans a route, flies it with a hand that has delay, noise and a
finite stiffness, and feels the force. Clearly synthetic (ids S01…); a model, not data.

- Route: targets in nearest-neighbour order; each leg a shortest path on an 8-connected grid
  whose free cells keep the UAV's disc `margin` clear of every trunk (Dijkstra, compiled),
  then shortened by line of sight.
- Control: pure pursuit of a look-ahead point with a preferred speed, slowing down to hover over
  each target and pressing inspect there; the yaw buttons turn the camera toward the direction of
  travel. The hand acts on what it saw `reaction_s` ago and adds smooth motor noise.
- Feeling the force: the hand holds the stylus through a compliant arm, a mass-spring-damper
  (ARM_MASS_KG, stiffness k_arm, critically damped) driven by the force; its static deflection is
  F / k_arm. This is the only channel through which haptic feedback changes the command (HSC, HSA).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
from numba import njit

from hsastudy.engine import arrays, kernel_pilot
from hsastudy.inputs import SourceBase
from hsastudy.records import Sample
from hsastudy.study import streams
from hsastudy.study.layout import Layout, block_discs
from hsastudy.study.protocol import Protocol
from hsastudy.study.schedule import participant_number

GRID_M = 0.2  # planning grid cell
YAW_DEADBAND_RAD = math.radians(15)  # heading error the pilot tolerates before turning
HOVER_RADIUS_M = 0.3  # how close the pilot tries to get before pressing inspect
BRAKE_MPS2 = 1.5  # deceleration the pilot plans with when approaching a target
ARM_MASS_KG = 0.2  # effective mass of hand and stylus


@dataclass(frozen=True)
class Skill:
    """One synthetic participant's skill parameters (drawn from the protocol's distributions)."""

    speed_mps: float
    lookahead_m: float
    reaction_s: float
    noise_m: float
    margin_m: float
    arm_stiffness_npm: float
    learning: float

    def for_trial(self, trial_number: int) -> Skill:
        """Adaptation across the session: faster and steadier with practice (trial 1 = as drawn)."""
        k = self.learning * (trial_number - 1)
        return Skill(
            self.speed_mps * (1 + k),
            self.lookahead_m,
            self.reaction_s,
            self.noise_m / (1 + k),
            self.margin_m,
            self.arm_stiffness_npm,
            self.learning,
        )


def participant_skill(protocol: Protocol, study_seed: int, participant: str) -> Skill:
    """The skill of synthetic participant `participant` (S07) of the study of `study_seed`:
    the one place its seed is derived (`streams.SKILL`)."""
    return draw_skill(
        protocol, streams.SKILL.seed(study_seed, participant=participant_number(participant))
    )


def draw_skill(protocol: Protocol, skill_seed: int) -> Skill:
    """A participant's skill from the protocol's [pilot] population (skill_seed:
    `streams.SKILL`'s seed of the participant)."""
    rng = streams.SKILL_DRAWS.generator(skill_seed)
    values = {}
    for f in fields(Skill):
        mean, sd = getattr(protocol.pilot, f.name)
        lo = 0.0 if f.name == "learning" else 0.2 * mean
        values[f.name] = float(max(lo, rng.normal(mean, sd)))
    return Skill(**values)


# ---- route --------------------------------------------------------------------------------
@njit(cache=True)
def _segment_clear(a, b, trees: np.ndarray, clearance: float) -> bool:
    """Whether the segment a-b (m) keeps `clearance` (m) from every trunk centre (n, 2)."""
    abx, aby = b[0] - a[0], b[1] - a[1]
    l2 = abx * abx + aby * aby
    for i in range(trees.shape[0]):
        t = 0.0
        if l2 > 0:
            t = min(max(((trees[i, 0] - a[0]) * abx + (trees[i, 1] - a[1]) * aby) / l2, 0.0), 1.0)
        if math.hypot(trees[i, 0] - (a[0] + t * abx), trees[i, 1] - (a[1] + t * aby)) < clearance:
            return False
    return True


def plan_route(layout: Layout, margin_m: float) -> list[tuple[int, np.ndarray]]:
    """The legs in visiting order: (target index, polyline (k, 2) in m) from the start to the
    first target, then from each target to the next."""
    w, h = layout.arena_m
    trees = np.ascontiguousarray(layout.trees, dtype=float)
    clear = layout.tree_radius_m + layout.uav_radius_m + margin_m
    edge = layout.uav_radius_m + margin_m
    xs, ys = np.arange(GRID_M / 2, w, GRID_M), np.arange(GRID_M / 2, h, GRID_M)
    x_ok = (xs > edge) & (xs < w - layout.uav_radius_m - margin_m)
    free = x_ok[:, None] & ((ys > edge) & (ys < h - layout.uav_radius_m - margin_m))[None, :]
    block_discs(free, xs, ys, trees, clear)
    nx, ny = free.shape

    def cell(p):
        i = min(max(round((p[0] - GRID_M / 2) / GRID_M), 0), nx - 1)
        j = min(max(round((p[1] - GRID_M / 2) / GRID_M), 0), ny - 1)
        if not free[i, j]:  # nearest free cell
            fi, fj = np.nonzero(free)
            k = int(np.argmin((fi - i) ** 2 + (fj - j) ** 2))
            i, j = int(fi[k]), int(fj[k])
        return i * ny + j

    # Nearest-neighbour order of targets, by straight-line distance.
    pos = np.asarray(layout.start[:2], dtype=float)
    remaining = list(range(len(layout.targets)))
    order = []
    while remaining:
        k = min(remaining, key=lambda t: float(np.hypot(*(layout.targets[t] - pos))))
        order.append(k)
        remaining.remove(k)
        pos = layout.targets[k]
    legs = []
    here = np.asarray(layout.start[:2], dtype=float)
    for k in order:
        goal = np.asarray(layout.targets[k], dtype=float)
        path = _grid_path(free, cell(here), cell(goal))
        legs.append((k, _leg(here, goal, path, xs, ys, trees, clear)))
        here = goal
    return legs


STEPS = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)])
STEP_CELLS = np.hypot(STEPS[:, 0], STEPS[:, 1])  # each step's length in cells
DIAGONAL = math.sqrt(2.0)


@njit(cache=True)
def _grid_path(free, src: int, dst: int) -> np.ndarray:
    """The cells (flat indices i * ny + j) of a shortest 8-connected path of free cells from
    src to dst, both included (steps of 1 and sqrt(2) cells; a diagonal step needs only its two
    ends free); [dst] when dst cannot be reached.

    A* with the octile distance to dst (a consistent heuristic: the path is a shortest one) on
    a binary heap, stopped when dst is settled. Of equally short paths, the one found first:
    cells settled in order of distance + heuristic, then of index; neighbours in the order of
    STEPS; a cell's predecessor changes only on a strictly shorter distance."""
    nx, ny = free.shape
    dist = np.full(nx * ny, np.inf)
    pred = np.full(nx * ny, -1, dtype=np.int64)
    done = np.zeros(nx * ny, dtype=np.bool_)
    cap = 8 * nx * ny + 1  # every relaxation pushes once at most
    heap_d = np.empty(cap)
    heap_c = np.empty(cap, dtype=np.int64)
    di, dj = dst // ny, dst % ny
    dist[src] = 0.0
    heap_d[0], heap_c[0], size = 0.0, src, 1
    while size:
        c = heap_c[0]
        size -= 1
        _sift_down(heap_d, heap_c, size, heap_d[size], heap_c[size])
        if done[c]:
            continue
        done[c] = True
        if c == dst:
            break
        i, j = c // ny, c % ny
        for s in range(STEPS.shape[0]):
            a, b = i + STEPS[s, 0], j + STEPS[s, 1]
            if 0 <= a < nx and 0 <= b < ny and free[a, b]:
                n = a * ny + b
                nd = dist[c] + STEP_CELLS[s]
                if not done[n] and nd < dist[n]:
                    dist[n], pred[n] = nd, c
                    da, db = abs(a - di), abs(b - dj)
                    h = abs(da - db) + DIAGONAL * min(da, db)  # octile distance to dst
                    _sift_up(heap_d, heap_c, size, nd + h, n)
                    size += 1
    length = 1
    c = dst
    while c != src and pred[c] >= 0:
        c = pred[c]
        length += 1
    path = np.empty(length, dtype=np.int64)
    c = dst
    for k in range(length - 1, -1, -1):
        path[k] = c
        c = pred[c]
    return path


@njit(cache=True, inline="always")
def _before(d1, c1, d2, c2) -> bool:
    return d1 < d2 or (d1 == d2 and c1 < c2)


@njit(cache=True, inline="always")
def _sift_up(heap_d, heap_c, k, d, c) -> None:
    """Insert (d, c) into the heap of size k (it grows to k + 1)."""
    while k:
        parent = (k - 1) // 2
        if not _before(d, c, heap_d[parent], heap_c[parent]):
            break
        heap_d[k], heap_c[k] = heap_d[parent], heap_c[parent]
        k = parent
    heap_d[k], heap_c[k] = d, c


@njit(cache=True, inline="always")
def _sift_down(heap_d, heap_c, size, d, c) -> None:
    """Put (d, c) (the former last item) at the root of the heap of `size` items and restore
    the heap order."""
    k = 0
    while True:
        child = 2 * k + 1
        if child >= size:
            break
        if child + 1 < size and _before(heap_d[child + 1], heap_c[child + 1], heap_d[child],
                                        heap_c[child]):  # fmt: skip
            child += 1
        if not _before(heap_d[child], heap_c[child], d, c):
            break
        heap_d[k], heap_c[k] = heap_d[child], heap_c[child]
        k = child
    if size:
        heap_d[k], heap_c[k] = d, c


@njit(cache=True)
def _leg(here, goal, path, xs, ys, trees, clear) -> np.ndarray:
    """here, the centres of the path's cells, goal: shortened by line of sight (a point is
    skipped when the segment past it keeps the planned clearance), (k, 2) in m."""
    ny = ys.shape[0]
    pts = np.empty((path.shape[0] + 2, 2))
    pts[0] = here
    for k in range(path.shape[0]):
        pts[k + 1, 0], pts[k + 1, 1] = xs[path[k] // ny], ys[path[k] % ny]
    pts[-1] = goal
    keep = np.empty(pts.shape[0], dtype=np.int64)
    keep[0], n = 0, 1
    i = 0
    while i < pts.shape[0] - 1:
        j = pts.shape[0] - 1
        while j > i + 1 and not _segment_clear(pts[i], pts[j], trees, clear):
            j -= 1
        keep[n] = j
        n += 1
        i = j
    return pts[keep[:n]].copy()


# ---- the hand -----------------------------------------------------------------------------
NOISE_BLOCK = 4096  # motor-noise draws are taken from the generator this many ticks at a time


def pilot_description(seed: int, skill: Skill) -> dict:
    """What a synthetic trial's log records about its pilot (the compiled and the reference one
    alike: one model)."""
    return {"kind": "synthetic", "model": "hsastudy.inputs.pilot", "seed": seed,
            "skill": asdict(skill)}  # fmt: skip


class SyntheticPilot(SourceBase):
    """An input source that flies the trial like a person would (see module docstring); its
    per-tick work compiled (`kernel_pilot.pilot_step`; `pilot_reference.ReferencePilot` is the same
    pilot in pure Python).

    The motor noise is drawn from numpy's generator in blocks: the same numbers, in the same
    order, as one draw of two normals per tick.
    """

    kind = "synthetic"

    def __init__(
        self, protocol: Protocol, layout: Layout, skill: Skill, seed: int, dt_s: float | None = None
    ):
        self.p = protocol
        self.skill = skill
        self.dt = dt_s or protocol.control.dt_s
        self.layout = layout
        self.legs = plan_route(layout, skill.margin_m)
        self.leg_target = np.array([k for k, _ in self.legs], dtype=np.int64)
        sizes = [len(path) for _, path in self.legs]
        self.leg_start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.leg_points = np.ascontiguousarray(
            np.vstack([path for _, path in self.legs]) if self.legs else np.zeros((0, 2))
        )
        delay = max(0, round(skill.reaction_s / self.dt))
        self.params = pilot_params(protocol, skill, self.dt, delay)
        self.state = np.zeros(kernel_pilot.PS_SIZE)
        self.ring = np.zeros((delay + 1, 5))
        self.rng = streams.MOTOR_NOISE.generator(seed)
        self._noise = np.zeros((0, 2))
        self._k = 0
        self.seed = seed

    def describe(self) -> dict:
        return pilot_description(self.seed, self.skill)

    def feel(self, force_n) -> None:
        self.state[kernel_pilot.PS_FORCE] = force_n[0]
        self.state[kernel_pilot.PS_FORCE + 1] = force_n[2]

    def noise(self, n: int) -> np.ndarray:
        """The next n ticks' motor-noise draws, (n, 2) standard normals."""
        return self.rng.standard_normal((n, 2))

    def next_sample(self, engine) -> Sample:
        if self._k == len(self._noise):
            self._noise, self._k = self.noise(NOISE_BLOCK), 0
        n0, n1 = self._noise[self._k]
        self._k += 1
        s, insp = engine.kernel_state()
        x, z, buttons = kernel_pilot.pilot_step(
            self.state, self.params, self.ring, self.leg_target, self.leg_start,
            self.leg_points, s, insp, float(n0), float(n1),
        )  # fmt: skip
        return Sample(x, 0.0, z, buttons)


def pilot_params(protocol: Protocol, skill: Skill, dt_s: float, delay_ticks: int) -> np.ndarray:
    """The compiled pilot's parameters (`arrays.PILOT_PARAMS`)."""
    return arrays.PILOT_PARAMS.pack(
        speed=skill.speed_mps,
        lookahead=skill.lookahead_m,
        noise_m=skill.noise_m,
        k_arm=skill.arm_stiffness_npm,
        dt=dt_s,
        kv=protocol.kv_per_s,
        dead_zone=protocol.dead_zone_m,
        restoring=protocol.stylus.restoring_force_n,
        delay=delay_ticks,
        arm_mass=ARM_MASS_KG,
        hover_radius=HOVER_RADIUS_M,
        brake=BRAKE_MPS2,
        yaw_deadband=YAW_DEADBAND_RAD,
    )
