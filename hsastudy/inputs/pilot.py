"""A synthetic participant: plans a route, flies it with a hand that has delay, noise and a
finite stiffness, and feels the force. Clearly synthetic (ids S01…); a model, not data.

- Route: targets in nearest-neighbour order; each leg planned on an 8-connected grid whose free
  cells keep the UAV's disc `margin` clear of every trunk, then shortened by line of sight.
- Control: pure pursuit of a look-ahead point with a preferred speed, slowing down to hover over
  each target and pressing inspect there; the yaw buttons turn the camera toward the direction of
  travel. The hand acts on what it saw `reaction_s` ago and adds smooth motor noise.
- Feeling the force: the hand holds the stylus through a compliant arm, a mass-spring-damper
  (ARM_MASS_KG, stiffness k_arm, critically damped) driven by the force; its static deflection is
  F / k_arm. This is the only channel through which haptic feedback changes the command (HSC, HSA).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, fields

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ..layout import Layout
from ..protocol import Protocol
from ..records import INSPECT, YAW_CCW, YAW_CW, Sample
from ..sim import Engine
from . import SourceBase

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


def draw_skill(protocol: Protocol, participant_seed: int) -> Skill:
    rng = np.random.default_rng(np.random.SeedSequence(participant_seed, spawn_key=(7,)))
    values = {}
    for f in fields(Skill):
        mean, sd = getattr(protocol.pilot, f.name)
        lo = 0.0 if f.name == "learning" else 0.2 * mean
        values[f.name] = float(max(lo, rng.normal(mean, sd)))
    return Skill(**values)


# ---- route --------------------------------------------------------------------------------
def _segment_clear(a, b, trees: np.ndarray, clearance: float) -> bool:
    """Whether the segment a-b keeps `clearance` from every trunk centre."""
    if len(trees) == 0:
        return True
    ab = b - a
    L2 = float(ab @ ab)
    t = np.clip(((trees - a) @ ab) / L2, 0, 1) if L2 > 0 else np.zeros(len(trees))
    closest = a + t[:, None] * ab
    return bool((np.hypot(*(trees - closest).T) >= clearance).all())


def plan_route(layout: Layout, margin_m: float) -> list[tuple[int, np.ndarray]]:
    """The legs in visiting order: (target index, polyline (k, 2) in m) from the start to the
    first target, then from each target to the next."""
    w, h = layout.arena_m
    trees = layout.trees
    clear = layout.tree_radius_m + layout.uav_radius_m + margin_m
    xs, ys = np.arange(GRID_M / 2, w, GRID_M), np.arange(GRID_M / 2, h, GRID_M)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    free = (X > layout.uav_radius_m + margin_m) & (X < w - layout.uav_radius_m - margin_m)
    free &= (Y > layout.uav_radius_m + margin_m) & (Y < h - layout.uav_radius_m - margin_m)
    for cx, cy in trees:
        free &= (X - cx) ** 2 + (Y - cy) ** 2 >= clear * clear
    nx, ny = free.shape
    ids = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, wts = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = free[max(0, -di) : nx - max(0, di), max(0, -dj) : ny - max(0, dj)]
        b = (
            free[max(0, di) :, max(0, dj) :][: a.shape[0], : a.shape[1]]
            if dj >= 0
            else free[di:, : ny + dj][: a.shape[0], : a.shape[1]]
        )
        ia = ids[max(0, -di) : nx - max(0, di), max(0, -dj) : ny - max(0, dj)]
        ib = (
            ids[max(0, di) :, max(0, dj) :][: a.shape[0], : a.shape[1]]
            if dj >= 0
            else ids[di:, : ny + dj][: a.shape[0], : a.shape[1]]
        )
        ok = a & b
        rows.append(ia[ok])
        cols.append(ib[ok])
        wts.append(np.full(int(ok.sum()), GRID_M * math.hypot(di, dj)))
    r, c, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
    graph = coo_matrix((wt, (r, c)), shape=(nx * ny, nx * ny)).tocsr()

    def cell(p):
        i = int(np.clip(round((p[0] - GRID_M / 2) / GRID_M), 0, nx - 1))
        j = int(np.clip(round((p[1] - GRID_M / 2) / GRID_M), 0, ny - 1))
        if not free[i, j]:  # nearest free cell
            fi, fj = np.nonzero(free)
            k = int(np.argmin((fi - i) ** 2 + (fj - j) ** 2))
            i, j = int(fi[k]), int(fj[k])
        return int(ids[i, j])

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
        src, dst = cell(here), cell(goal)
        _, pred = dijkstra(graph, directed=False, indices=src, return_predecessors=True)
        path = [dst]
        while path[-1] != src and pred[path[-1]] >= 0:
            path.append(int(pred[path[-1]]))
        pts = [here] + [np.array([xs[n // ny], ys[n % ny]]) for n in reversed(path)] + [goal]
        # Shortcut by line of sight (keeps the planned clearance).
        short = [pts[0]]
        i = 0
        while i < len(pts) - 1:
            j = len(pts) - 1
            while j > i + 1 and not _segment_clear(pts[i], pts[j], trees, clear):
                j -= 1
            short.append(pts[j])
            i = j
        legs.append((k, np.array(short)))
        here = goal
    return legs


# ---- the hand -----------------------------------------------------------------------------
class SyntheticPilot(SourceBase):
    """An input source that flies the trial like a person would (see module docstring)."""

    kind = "synthetic"

    def __init__(
        self, protocol: Protocol, layout: Layout, skill: Skill, seed: int, dt_s: float | None = None
    ):
        self.p = protocol
        self.skill = skill
        self.dt = dt_s or protocol.control.dt_s
        self.layout = layout
        self.legs = plan_route(layout, skill.margin_m)
        self.leg = 0
        self.rng = np.random.default_rng(seed)
        self._seen: deque = deque()
        self._delay_ticks = max(0, round(skill.reaction_s / self.dt))
        self._noise = np.zeros(2)
        self._force = (0.0, 0.0, 0.0)
        self._arm = np.zeros(4)  # stylus deflection by the force: x, z (m) and their rates
        self._hover_ticks = 0
        self.seed = seed

    def describe(self) -> dict:
        return {
            "kind": "synthetic",
            "model": "hsastudy.inputs.pilot",
            "seed": self.seed,
            "skill": asdict(self.skill),
        }

    def feel(self, force_n) -> None:
        self._force = force_n

    def next_sample(self, engine: Engine) -> Sample | None:
        self._seen.append((engine.px, engine.py, engine.vx, engine.vy, engine.yaw))
        if len(self._seen) > self._delay_ticks + 1:
            self._seen.popleft()
        px, py, vx, vy, yaw = self._seen[0]  # what the pilot saw reaction_s ago
        wx, wy, inspect = self._desired_velocity(np.array([px, py]), engine)
        buttons = INSPECT if inspect else 0
        speed = math.hypot(wx, wy)
        if speed > 0.3:
            err = math.atan2(wy, wx) - yaw
            err = (err + math.pi) % (2 * math.pi) - math.pi
            if err > YAW_DEADBAND_RAD:
                buttons |= YAW_CCW
            elif err < -YAW_DEADBAND_RAD:
                buttons |= YAW_CW
        # World velocity -> body (forward, left) -> stylus plane, past the dead-zone.
        c, s = math.cos(yaw), math.sin(yaw)
        fwd, left = c * wx + s * wy, -s * wx + c * wy
        dz = self.p.dead_zone_m
        if speed > 1e-6:
            # The hand pushes past the wanted deflection by what the constant restoring force
            # takes back (learned in the practice flight), so only new forces disturb it.
            reach = (
                dz
                + speed / self.p.kv_per_s
                + self.p.stylus.restoring_force_n / self.skill.arm_stiffness_npm
            )
            hand_x, hand_z = -left / speed * reach, -fwd / speed * reach
        else:
            hand_x = hand_z = 0.0
        # Smooth motor noise (Ornstein-Uhlenbeck, 0.2 s correlation), then the arm's compliance.
        a = math.exp(-self.dt / 0.2)
        self._noise = a * self._noise + math.sqrt(
            1 - a * a
        ) * self.skill.noise_m * self.rng.standard_normal(2)
        dx, dzf = self._arm_step(self._force[0], self._force[2])
        return Sample(
            float(hand_x + self._noise[0] + dx), 0.0, float(hand_z + self._noise[1] + dzf), buttons
        )

    def _arm_step(self, fx: float, fz: float) -> tuple[float, float]:
        """Advance m x'' + b x' + k x = F one tick (semi-implicit Euler); returns the deflection."""
        k = self.skill.arm_stiffness_npm
        m = ARM_MASS_KG
        b = 2.0 * math.sqrt(k * m)  # critically damped
        x, z, xd, zd = self._arm
        xd += (fx - b * xd - k * x) / m * self.dt
        zd += (fz - b * zd - k * z) / m * self.dt
        x += xd * self.dt
        z += zd * self.dt
        self._arm[:] = (x, z, xd, zd)
        return float(x), float(z)

    def _desired_velocity(self, pos: np.ndarray, engine: Engine):
        """World velocity the pilot wants now, and whether it presses inspect."""
        while self.leg < len(self.legs) and self.legs[self.leg][0] in engine.inspected:
            self.leg += 1
            self._hover_ticks = 0
        if self.leg >= len(self.legs):
            return 0.0, 0.0, False
        target_index, path = self.legs[self.leg]
        goal = path[-1]
        to_goal = float(np.hypot(*(goal - pos)))
        if to_goal < HOVER_RADIUS_M:
            self._hover_ticks += 1
            d = goal - pos
            return 0.8 * d[0], 0.8 * d[1], True
        # Pure pursuit: the point lookahead_m further along the path than the closest point.
        seg_a, seg_b = path[:-1], path[1:]
        ab = seg_b - seg_a
        L2 = np.maximum((ab * ab).sum(1), 1e-12)
        t = np.clip(((pos - seg_a) * ab).sum(1) / L2, 0, 1)
        closest = seg_a + t[:, None] * ab
        i = int(np.argmin(np.hypot(*(closest - pos).T)))
        seg_len = np.sqrt(L2)
        ahead = self.skill.lookahead_m + t[i] * seg_len[i]
        while i < len(seg_len) - 1 and ahead > seg_len[i]:
            ahead -= seg_len[i]
            i += 1
        aim = seg_a[i] + min(1.0, ahead / seg_len[i]) * ab[i]
        d = aim - pos
        n = float(np.hypot(*d)) or 1.0
        speed = min(self.skill.speed_mps, math.sqrt(2 * BRAKE_MPS2 * max(0.0, to_goal - 0.2)))
        return speed * d[0] / n, speed * d[1] / n, False
