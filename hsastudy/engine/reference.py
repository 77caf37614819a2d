"""The reference engine: the trial engine in pure Python and numpy.

`sim.Engine` runs the same tick compiled (`kernel`); this one stays as the reference the tests
compare it with, as the engine of the OSQP filter back end, and for logs flown before the
compiled engine existed (hsastudy 0.1), which `replay` must reproduce bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from hsastudy.engine import arrays
from hsastudy.engine.cbf import Barriers, make_filter
from hsastudy.engine.geometry import CONTACT_TOL_M, contact_radius_m
from hsastudy.engine.stylus import (
    body_to_world,
    restoring_force,
    saturate,
    stylus_to_body_velocity,
    world_force_to_device,
)
from hsastudy.records import INSPECT, YAW_CCW, YAW_CW, Event, Sample, Tick, inspect_event_data
from hsastudy.study.layout import Layout
from hsastudy.study.protocol import Condition, Protocol
from hsastudy.vocab import OUTCOME_BY_CODE, EventKind, FilterStatus, Outcome


class ReferenceEngine:
    """One trial in pure Python and numpy: the reference the compiled `sim.Engine` is tested
    against, and the engine of the OSQP filter. Deterministic: same inputs, same ticks.

    State (world frame, SI): px, py (m), vx, vy (m/s), yaw (rad); tick_index counts steps, and
    t_s is the trial time of the next tick. Only the engine's own methods change it.
    """

    kind = "reference"

    def __init__(
        self,
        protocol: Protocol,
        layout: Layout,
        condition: Condition,
        filter_kind: str | None = None,
        plant: str | None = None,
        dt_s: float | None = None,
    ):
        self.p = protocol
        self.layout = layout
        self.condition = condition
        self.dt = dt_s or protocol.control.dt_s
        self.plant = plant or protocol.plant.model
        self.barriers = Barriers.for_trial(
            protocol, layout, self.dt, applied=condition.command == "u_cbf"
        )
        self.filter = make_filter(filter_kind or protocol.control.filter, self.barriers, self.dt)
        # State as Python floats (2-vectors in numpy cost more than they compute).
        self.px, self.py = float(layout.start[0]), float(layout.start[1])
        self.vx = self.vy = 0.0
        self.ax = self.ay = 0.0  # the lag plant's acceleration state
        self._tx = np.ascontiguousarray(self.barriers.trees[:, 0])
        self._ty = np.ascontiguousarray(self.barriers.trees[:, 1])
        self.yaw = float(layout.start[2])
        self.tick_index = 0
        self.start_tick: int | None = None
        self.inspected: list[int] = []
        self.in_contact = False
        self.at_wall = False
        self.outcome: Outcome | None = None
        self._r = contact_radius_m(layout)  # contact: the true surfaces
        self._w, self._h = layout.arena_m
        self._r_uav = layout.uav_radius_m

    @property
    def pos(self) -> np.ndarray:
        """Position x1 (2,), m, world frame (a copy)."""
        return np.array([self.px, self.py])

    @pos.setter
    def pos(self, value) -> None:
        self.px, self.py = float(value[0]), float(value[1])

    @property
    def vel(self) -> np.ndarray:
        """Velocity x2 (2,), m/s, world frame (a copy)."""
        return np.array([self.vx, self.vy])

    @vel.setter
    def vel(self, value) -> None:
        self.vx, self.vy = float(value[0]), float(value[1])

    @property
    def started(self) -> bool:
        return self.start_tick is not None

    @property
    def done(self) -> bool:
        return self.outcome is not None

    @property
    def t_s(self) -> float:
        """Trial time of the tick about to run (0 before the start)."""
        ref = self.start_tick if self.start_tick is not None else self.tick_index
        return (self.tick_index - ref) * self.dt

    def step(self, sample: Sample) -> tuple[Tick, list[Event]]:
        if self.done:
            raise RuntimeError("step() after the trial ended")  # a programming error
        p, events = self.p, []
        sp = p.stylus
        bx, by = stylus_to_body_velocity(
            sample.x_m, sample.z_m, p.kv_per_s, p.dead_zone_m, sp.speed_limit_mps
        )
        if not self.started and (bx != 0.0 or by != 0.0):
            self.start_tick = self.tick_index
            events.append(Event(0.0, EventKind.TRIAL_START))
        t = self.t_s
        yaw = self.yaw
        x2d = body_to_world(bx, by, yaw)
        vel = (self.vx, self.vy)
        tau = p.control.velocity_tau_s  # the velocity tracker's time constant (paper: tau = dt)
        u_ref = ((x2d[0] - vel[0]) / tau, (x2d[1] - vel[1]) / tau)
        res = self.filter((self.px, self.py), vel, u_ref)
        if res.status is FilterStatus.INFEASIBLE:
            events.append(Event(t, EventKind.FILTER_INFEASIBLE, {"h_min": res.h_min}))
        applied = res.u if self.condition.command == "u_cbf" else u_ref
        # Force on the stylus (device frame): restoring force always, haptic term if the
        # condition has it, saturated at the device's limit.
        fx, fy, fz = restoring_force(sample.x_m, sample.z_m, p.dead_zone_m, sp.restoring_force_n)
        if self.condition.haptic:
            kf = p.control.haptic_gain_n_per_mps2
            hx, hy, hz = world_force_to_device(
                kf * (res.u[0] - u_ref[0]), kf * (res.u[1] - u_ref[1]), yaw
            )
            fx, fy, fz = fx + hx, fy + hy, fz + hz
        force = saturate((fx, fy, fz), p.control.force_limit_n)
        # Yaw from the buttons (both or neither: no rotation).
        ccw, cw = bool(sample.buttons & YAW_CCW), bool(sample.buttons & YAW_CW)
        if ccw != cw:
            self.yaw = yaw + (sp.yaw_rate_radps if ccw else -sp.yaw_rate_radps) * self.dt
        self._advance_plant(applied)
        contact, wall, crash_speed = self._resolve_contacts()
        if contact and not self.in_contact:
            events.append(Event(t, EventKind.CONTACT_BEGIN))
        elif self.in_contact and not contact:
            events.append(Event(t, EventKind.CONTACT_END))
        if wall and not self.at_wall:
            events.append(Event(t, EventKind.WALL_CONTACT_BEGIN))
        elif self.at_wall and not wall:
            events.append(Event(t, EventKind.WALL_CONTACT_END))
        self.in_contact, self.at_wall = contact, wall
        if self.started and sample.buttons & INSPECT:
            self._inspect(t, events, sample.buttons)
        if crash_speed is not None and self.started:
            events.append(Event(t, EventKind.CRASH, {"normal_speed_mps": crash_speed}))
            self.outcome = Outcome.CRASH
        elif self.started and len(self.inspected) == len(self.layout.targets) > 0:
            self.outcome = Outcome.SUCCESS
        elif self.started and t + self.dt >= p.trial.timeout_s - 1e-9:
            self.outcome = Outcome.TIMEOUT
        if self.outcome is not None:
            events.append(Event(t, EventKind.TRIAL_END, {"outcome": self.outcome}))
        tick = Tick(
            t_s=t,
            stylus_m=(sample.x_m, sample.y_m, sample.z_m),
            buttons=sample.buttons,
            x2d_mps=x2d,
            pos_m=(self.px, self.py),
            vel_mps=(self.vx, self.vy),
            yaw_rad=self.yaw,
            u_ref=u_ref,
            u_cbf=res.u,
            u_applied=applied,
            force_n=force,
            h_min=res.h_min,
            active=res.active,
            contact=contact,
            solver_status=res.status,
            inspected=tuple(self.inspected),
            wall_contact=wall,
        )
        self.tick_index += 1
        return tick, events

    def hover(self) -> None:
        """Hold the UAV in place (the device is lost): velocity and lag acceleration zero."""
        self.vx = self.vy = 0.0
        self.ax = self.ay = 0.0

    def abort(self, reason: str) -> Event:
        """End the trial as aborted (input ended, device lost too long, operator stop)."""
        self.outcome = Outcome.ABORTED
        return Event(self.t_s, EventKind.TRIAL_END, {"outcome": self.outcome, "reason": reason})

    # ---- internals ------------------------------------------------------------------------
    def _advance_plant(self, u) -> None:
        """Integrate the plant exactly over dt with the input u (m/s², world) held."""
        dt, u0, u1 = self.dt, float(u[0]), float(u[1])
        if self.plant == "ideal":  # the paper's double integrator
            self.px += self.vx * dt + 0.5 * u0 * dt * dt
            self.py += self.vy * dt + 0.5 * u1 * dt * dt
            self.vx += u0 * dt
            self.vy += u1 * dt
            return
        tau = self.p.plant.lag_tau_s  # first-order lag a' = (u − a)/tau on the acceleration
        e = math.exp(-dt / tau)
        kp, kv = tau * (dt - tau * (1 - e)), tau * (1 - e)
        d0, d1 = self.ax - u0, self.ay - u1
        self.px += self.vx * dt + 0.5 * u0 * dt * dt + d0 * kp
        self.py += self.vy * dt + 0.5 * u1 * dt * dt + d1 * kp
        self.vx += u0 * dt + d0 * kv
        self.vy += u1 * dt + d1 * kv
        self.ax, self.ay = u0 + d0 * e, u1 + d1 * e

    def _push_out(self, nx: float, ny: float) -> float:
        """Remove the velocity (and lag acceleration) into a surface of outward normal n.

        Returns the inward normal speed that was removed (m/s, ≥ 0).
        """
        vn = self.vx * nx + self.vy * ny
        an = self.ax * nx + self.ay * ny
        if an < 0:
            self.ax -= an * nx
            self.ay -= an * ny
        if vn >= 0:
            return 0.0
        self.vx -= vn * nx
        self.vy -= vn * ny
        return -vn

    def _resolve_contacts(self) -> tuple[bool, bool, float | None]:
        """Keep the UAV's disc out of trunks and inside the arena.

        A disc that overlaps a trunk (|x1 − x_o| < r − CONTACT_TOL_M) or a wall is moved back
        onto the surface and its inward normal velocity removed. Returns (trunk contact, wall
        contact, crash normal speed or None): only a trunk can crash the UAV.
        """
        contact, wall, worst = False, False, 0.0
        r = self._r
        r_in2 = (r - CONTACT_TOL_M) ** 2
        lo = self._r_uav - CONTACT_TOL_M
        hx, hy = self._w - self._r_uav + CONTACT_TOL_M, self._h - self._r_uav + CONTACT_TOL_M
        for _ in range(3):  # a push out of one trunk may push into a neighbour
            moved = False
            if len(self._tx):
                dist2 = (self.px - self._tx) ** 2 + (self.py - self._ty) ** 2
                if dist2.min() < r_in2:
                    for k in np.flatnonzero(dist2 < r_in2):
                        cx, cy = float(self._tx[k]), float(self._ty[k])
                        dx, dy = self.px - cx, self.py - cy
                        dist = math.hypot(dx, dy)
                        nx, ny = (dx / dist, dy / dist) if dist > 0 else (1.0, 0.0)
                        self.px, self.py = cx + nx * r, cy + ny * r
                        worst = max(worst, self._push_out(nx, ny))
                        contact = moved = True
            for inside, nx, ny in (
                (self.px >= lo, 1.0, 0.0),
                (self.px <= hx, -1.0, 0.0),
                (self.py >= lo, 0.0, 1.0),
                (self.py <= hy, 0.0, -1.0),
            ):
                if inside:
                    continue
                if nx:
                    self.px = self._r_uav if nx > 0 else self._w - self._r_uav
                else:
                    self.py = self._r_uav if ny > 0 else self._h - self._r_uav
                self._push_out(nx, ny)
                wall = moved = True
            if not moved:
                break
        crash = worst if worst > self.p.trial.crash_speed_mps else None
        return contact, wall, crash

    def _inspect(self, t: float, events: list[Event], buttons: int) -> None:
        targets = self.layout.targets
        if not len(targets):
            return
        d = np.hypot(targets[:, 0] - self.px, targets[:, 1] - self.py)
        for k in np.flatnonzero(d <= self.p.targets.inspect_radius_m):
            if int(k) not in self.inspected:
                self.inspected.append(int(k))
                events.append(Event(t, EventKind.INSPECT, inspect_event_data(int(k), buttons)))

    def kernel_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The state as the compiled pilot reads it: (`arrays.ENGINE_STATE`, inspected order)."""
        s = arrays.ENGINE_STATE.pack(
            px=self.px, py=self.py, vx=self.vx, vy=self.vy, ax=self.ax, ay=self.ay,
            yaw=self.yaw, tick_index=self.tick_index,
            start_tick=-1 if self.start_tick is None else self.start_tick,
            in_contact=self.in_contact, at_wall=self.at_wall, n_inspected=len(self.inspected),
            outcome=OUTCOME_BY_CODE.index(self.outcome),
        )  # fmt: skip
        insp = np.full(max(1, len(self.layout.targets)), -1, np.int64)
        insp[: len(self.inspected)] = self.inspected
        return s, insp
