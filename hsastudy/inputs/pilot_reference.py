"""The synthetic pilot in pure Python and numpy: the reference for the compiled one.

`pilot.SyntheticPilot` flies with `kernel_pilot.pilot_step`; this class is the same pilot, step for
step, kept so that the tests can hold the compiled one to it (see `pilot` for the model).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from hsastudy.engine import arrays
from hsastudy.inputs import SourceBase
from hsastudy.inputs.pilot import (
    ARM_MASS_KG,
    BRAKE_MPS2,
    HOVER_RADIUS_M,
    YAW_DEADBAND_RAD,
    Skill,
    pilot_description,
    plan_route,
)
from hsastudy.records import INSPECT, YAW_CCW, YAW_CW, Sample
from hsastudy.study import streams
from hsastudy.study.layout import Layout
from hsastudy.study.protocol import Protocol


class ReferencePilot(SourceBase):
    """The synthetic pilot in pure Python: the reference `SyntheticPilot` (compiled) is held to."""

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
        self.rng = streams.MOTOR_NOISE.generator(seed)
        self._seen: deque = deque()
        self._delay_ticks = max(0, round(skill.reaction_s / self.dt))
        self._noise = np.zeros(2)
        self._force = (0.0, 0.0, 0.0)
        self._arm = np.zeros(4)  # stylus deflection by the force: x, z (m) and their rates
        self._hover_ticks = 0
        self._samples = 0
        self.seed = seed

    def describe(self) -> dict:
        return pilot_description(self.seed, self.skill)

    def feel(self, force_n) -> None:
        self._force = force_n

    def next_sample(self, engine) -> Sample | None:
        self._samples += 1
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

    def kernel_state(self) -> np.ndarray:
        """This pilot's state as the compiled one holds it (`arrays.PILOT_STATE`)."""
        return arrays.PILOT_STATE.pack(
            leg=self.leg, k=self._samples, noise=self._noise, arm=self._arm,
            force=(self._force[0], self._force[2]),
        )  # fmt: skip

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

    def _desired_velocity(self, pos: np.ndarray, engine):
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
