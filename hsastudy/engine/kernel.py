"""The compiled engine step (numba): stylus mapping, force law, exact plant step, contact,
inspection, outcome; the safety filter it calls each tick is `kernel_filter`'s.

`engine_step` is the compiled twin of `reference.ReferenceEngine.step`, which the tests compare
it with (to 1e-12 on recorded and random states). Compiled with `cache=True`: once per machine,
not per run.

Arrays (their fields: `arrays`): engine state `s` (ENGINE_STATE), parameters `prm`
(ENGINE_PARAMS, the filter's first), trees (n, 2), walls (w, 3), targets (k, 2), inspected order
`insp` (k,) int64 (-1 = none), a tick's outputs `o` (ENGINE_OUTPUT), the filter's scratch.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hsastudy.engine import arrays
from hsastudy.engine.geometry import CONTACT_TOL_M, contact_radius_m
from hsastudy.engine.kernel_filter import exact_filter, filter_param_values, scratch
from hsastudy.records import INSPECT, YAW_CCW, YAW_CW
from hsastudy.vocab import OUTCOME_BY_CODE, Outcome

# The integer codes of the outcome (`vocab`: positions in its tuple, None: the trial goes on).
NO_OUTCOME = OUTCOME_BY_CODE.index(None)
SUCCESS = OUTCOME_BY_CODE.index(Outcome.SUCCESS)
CRASH = OUTCOME_BY_CODE.index(Outcome.CRASH)
TIMEOUT = OUTCOME_BY_CODE.index(Outcome.TIMEOUT)
ABORTED = OUTCOME_BY_CODE.index(Outcome.ABORTED)

# fmt: off
# the index constants numba compiles in, each read from its declaration by name
_S, _P, _O = arrays.ENGINE_STATE, arrays.ENGINE_PARAMS, arrays.ENGINE_OUTPUT
ES_PX, ES_PY, ES_VX, ES_VY, ES_AX, ES_AY, ES_YAW = (
    _S[n] for n in ("px", "py", "vx", "vy", "ax", "ay", "yaw"))
ES_TICK, ES_START, ES_IN_CONTACT, ES_OUTCOME, ES_N_INSPECTED, ES_AT_WALL = (
    _S[n] for n in ("tick_index", "start_tick", "in_contact", "outcome", "n_inspected", "at_wall"))
ES_SIZE = _S.size
EP_DT, EP_KV, EP_DEAD_ZONE, EP_SPEED_LIMIT, EP_YAW_RATE, EP_RESTORING = (
    _P[n] for n in ("dt", "kv", "dead_zone", "speed_limit", "yaw_rate", "restoring"))
EP_HAPTIC, EP_COMMAND_CBF, EP_KF, EP_FORCE_LIMIT, EP_LAG, EP_LAG_TAU = (
    _P[n] for n in ("haptic", "command_cbf", "kf", "force_limit", "lag", "lag_tau"))
EP_R_CONTACT, EP_W, EP_H, EP_R_UAV, EP_CRASH_SPEED = (
    _P[n] for n in ("r_contact", "arena_w", "arena_h", "r_uav", "crash_speed"))
EP_TIMEOUT, EP_INSPECT_RADIUS, EP_TAU = (_P[n] for n in ("timeout_s", "inspect_radius", "tau"))
EP_SIZE = _P.size
EO_T, EO_X2D, EO_POS, EO_VEL, EO_YAW, EO_UREF, EO_UCBF, EO_UAPP = (
    _O[n] for n in ("t_s", "x2d_mps", "pos_m", "vel_mps", "yaw_rad", "u_ref", "u_cbf", "u_applied"))
EO_FORCE, EO_HMIN, EO_ACTIVE, EO_CONTACT, EO_STATUS, EO_WALL = (
    _O[n] for n in ("force_n", "h_min", "active", "contact", "solver_status", "wall_contact"))
EO_STARTED_NOW, EO_CONTACT_BEGIN, EO_CONTACT_END, EO_CRASH_SPEED = (
    _O[n] for n in ("started_now", "contact_began", "contact_ended", "crash_speed"))
EO_INSPECTED_NOW, EO_OUTCOME, EO_WALL_BEGIN, EO_WALL_END = (
    _O[n] for n in ("inspected_now", "outcome", "wall_began", "wall_ended"))
EO_SIZE = _O.size
# fmt: on
_LAYOUT_FINGERPRINT = arrays.FINGERPRINT


@njit(cache=True)
def _compiled_fingerprint():
    """The `arrays.FINGERPRINT` this module was compiled with (see `arrays.check_compiled`)."""
    return _LAYOUT_FINGERPRINT


@njit(cache=True)
def _push_out(s, nx, ny):
    """Remove the velocity (and lag acceleration) into a surface of outward normal n; returns
    the inward normal speed removed (as `ReferenceEngine._push_out`)."""
    vn = s[ES_VX] * nx + s[ES_VY] * ny
    an = s[ES_AX] * nx + s[ES_AY] * ny
    if an < 0:
        s[ES_AX] -= an * nx
        s[ES_AY] -= an * ny
    if vn >= 0:
        return 0.0
    s[ES_VX] -= vn * nx
    s[ES_VY] -= vn * ny
    return -vn


@njit(cache=True)
def _resolve_contacts(s, prm, trees):
    """Keep the disc out of trunks and inside the arena: (trunk contact, wall contact, the
    fastest inward speed into a trunk, m/s). Only trunks can crash the UAV."""
    contact, wall, worst = False, False, 0.0
    r = prm[EP_R_CONTACT]
    r_in2 = (r - CONTACT_TOL_M) ** 2
    r_uav = prm[EP_R_UAV]
    w, hgt = prm[EP_W], prm[EP_H]
    lo = r_uav - CONTACT_TOL_M
    hx, hy = w - r_uav + CONTACT_TOL_M, hgt - r_uav + CONTACT_TOL_M
    nt = trees.shape[0]
    inside = np.empty(nt, np.bool_)
    for _ in range(3):  # a push out of one trunk may push into a neighbour
        moved = False
        any_inside = False
        for k in range(nt):
            dx, dy = s[ES_PX] - trees[k, 0], s[ES_PY] - trees[k, 1]
            inside[k] = dx * dx + dy * dy < r_in2
            any_inside = any_inside or inside[k]
        if any_inside:
            for k in range(nt):
                if not inside[k]:
                    continue
                cx, cy = trees[k, 0], trees[k, 1]
                dx, dy = s[ES_PX] - cx, s[ES_PY] - cy
                dist = math.hypot(dx, dy)
                if dist > 0:
                    nx, ny = dx / dist, dy / dist
                else:
                    nx, ny = 1.0, 0.0
                s[ES_PX], s[ES_PY] = cx + nx * r, cy + ny * r
                worst = max(worst, _push_out(s, nx, ny))
                contact = moved = True
        walls_ok = (s[ES_PX] >= lo, s[ES_PX] <= hx, s[ES_PY] >= lo, s[ES_PY] <= hy)
        for side in range(4):
            if walls_ok[side]:
                continue
            nx = 1.0 if side == 0 else (-1.0 if side == 1 else 0.0)
            ny = 1.0 if side == 2 else (-1.0 if side == 3 else 0.0)
            if nx != 0.0:
                s[ES_PX] = r_uav if nx > 0 else w - r_uav
            else:
                s[ES_PY] = r_uav if ny > 0 else hgt - r_uav
            _push_out(s, nx, ny)
            wall = moved = True
        if not moved:
            break
    return contact, wall, worst


@njit(cache=True)
def _advance_plant(s, prm, u0, u1):
    """Integrate the plant exactly over dt with the input held (ideal, or first-order lag)."""
    dt = prm[EP_DT]
    if prm[EP_LAG] == 0.0:
        s[ES_PX] += s[ES_VX] * dt + 0.5 * u0 * dt * dt
        s[ES_PY] += s[ES_VY] * dt + 0.5 * u1 * dt * dt
        s[ES_VX] += u0 * dt
        s[ES_VY] += u1 * dt
        return
    tau = prm[EP_LAG_TAU]
    e = math.exp(-dt / tau)
    kp, kv = tau * (dt - tau * (1 - e)), tau * (1 - e)
    d0, d1 = s[ES_AX] - u0, s[ES_AY] - u1
    s[ES_PX] += s[ES_VX] * dt + 0.5 * u0 * dt * dt + d0 * kp
    s[ES_PY] += s[ES_VY] * dt + 0.5 * u1 * dt * dt + d1 * kp
    s[ES_VX] += u0 * dt + d0 * kv
    s[ES_VY] += u1 * dt + d1 * kv
    s[ES_AX], s[ES_AY] = u0 + d0 * e, u1 + d1 * e


@njit(cache=True)
def engine_step(s, prm, trees, walls, targets, insp, x, y, z, buttons, o, ax, ay, b, h):
    """One tick of the engine (as `sim.ReferenceEngine.step`); the tick's values go to `o`."""
    dt = prm[EP_DT]
    # stylus -> desired body velocity (forward, left): radial dead-zone with offset, speed cap
    fwd, left = -z, -x
    rr = math.hypot(fwd, left)
    dz = prm[EP_DEAD_ZONE]
    if rr <= dz:
        bx, by = 0.0, 0.0
    else:
        speed = min(prm[EP_KV] * (rr - dz), prm[EP_SPEED_LIMIT])
        bx, by = speed * fwd / rr, speed * left / rr
    started_now = False
    if s[ES_START] < 0 and (bx != 0.0 or by != 0.0):
        s[ES_START] = s[ES_TICK]
        started_now = True
    started = s[ES_START] >= 0
    t = (s[ES_TICK] - s[ES_START]) * dt if started else 0.0
    yaw = s[ES_YAW]
    c, sn = math.cos(yaw), math.sin(yaw)
    x2d0, x2d1 = c * bx - sn * by, sn * bx + c * by
    v0, v1 = s[ES_VX], s[ES_VY]
    tau = prm[EP_TAU]  # the velocity tracker's time constant (the paper: tau = dt)
    ur0, ur1 = (x2d0 - v0) / tau, (x2d1 - v1) / tau
    uc0, uc1, active, h_min, status = exact_filter(
        s[ES_PX], s[ES_PY], v0, v1, ur0, ur1, trees, walls, prm, ax, ay, b, h
    )
    if prm[EP_COMMAND_CBF] != 0.0:
        ua0, ua1 = uc0, uc1
    else:
        ua0, ua1 = ur0, ur1
    # force on the stylus (device frame): the restoring force always, the haptic term where
    # the condition has it, saturated at the device's limit
    rxz = math.hypot(x, z)
    if rxz <= dz:
        fx, fy, fz = 0.0, 0.0, 0.0
    else:
        mag = prm[EP_RESTORING]
        fx, fy, fz = -mag * x / rxz, 0.0, -mag * z / rxz
    if prm[EP_HAPTIC] != 0.0:
        kf = prm[EP_KF]
        wx, wy = kf * (uc0 - ur0), kf * (uc1 - ur1)
        f_fwd, f_left = c * wx + sn * wy, -sn * wx + c * wy
        fx, fy, fz = fx + -f_left, fy + 0.0, fz + -f_fwd
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    limit = prm[EP_FORCE_LIMIT]
    if norm > limit:
        k = limit / norm
        fx, fy, fz = fx * k, fy * k, fz * k
    ccw, cw = (buttons & YAW_CCW) != 0, (buttons & YAW_CW) != 0
    if ccw != cw:
        s[ES_YAW] = yaw + (prm[EP_YAW_RATE] if ccw else -prm[EP_YAW_RATE]) * dt
    _advance_plant(s, prm, ua0, ua1)
    contact, wall, worst = _resolve_contacts(s, prm, trees)
    was = s[ES_IN_CONTACT] != 0.0
    was_wall = s[ES_AT_WALL] != 0.0
    s[ES_IN_CONTACT] = 1.0 if contact else 0.0
    s[ES_AT_WALL] = 1.0 if wall else 0.0
    inspected_now = -1
    if started and (buttons & INSPECT) != 0:
        r_insp = prm[EP_INSPECT_RADIUS]
        for k in range(targets.shape[0]):
            d = math.hypot(targets[k, 0] - s[ES_PX], targets[k, 1] - s[ES_PY])
            if d <= r_insp:
                seen = False
                for q in range(int(s[ES_N_INSPECTED])):
                    if insp[q] == k:
                        seen = True
                if not seen:
                    insp[int(s[ES_N_INSPECTED])] = k
                    s[ES_N_INSPECTED] += 1
                    inspected_now = k
    crash = worst > prm[EP_CRASH_SPEED]
    outcome = NO_OUTCOME
    if crash and started:
        outcome = CRASH
    elif started and s[ES_N_INSPECTED] == targets.shape[0] and targets.shape[0] > 0:
        outcome = SUCCESS
    elif started and t + dt >= prm[EP_TIMEOUT] - 1e-9:
        outcome = TIMEOUT
    s[ES_OUTCOME] = outcome
    o[EO_T] = t
    o[EO_X2D], o[EO_X2D + 1] = x2d0, x2d1
    o[EO_POS], o[EO_POS + 1] = s[ES_PX], s[ES_PY]
    o[EO_VEL], o[EO_VEL + 1] = s[ES_VX], s[ES_VY]
    o[EO_YAW] = s[ES_YAW]
    o[EO_UREF], o[EO_UREF + 1] = ur0, ur1
    o[EO_UCBF], o[EO_UCBF + 1] = uc0, uc1
    o[EO_UAPP], o[EO_UAPP + 1] = ua0, ua1
    o[EO_FORCE], o[EO_FORCE + 1], o[EO_FORCE + 2] = fx, fy, fz
    o[EO_HMIN] = h_min
    o[EO_ACTIVE] = active
    o[EO_CONTACT] = 1.0 if contact else 0.0
    o[EO_STATUS] = status
    o[EO_STARTED_NOW] = 1.0 if started_now else 0.0
    o[EO_CONTACT_BEGIN] = 1.0 if contact and not was else 0.0
    o[EO_CONTACT_END] = 1.0 if was and not contact else 0.0
    o[EO_CRASH_SPEED] = worst if crash and started else -1.0
    o[EO_INSPECTED_NOW] = inspected_now
    o[EO_OUTCOME] = outcome
    o[EO_WALL] = 1.0 if wall else 0.0
    o[EO_WALL_BEGIN] = 1.0 if wall and not was_wall else 0.0
    o[EO_WALL_END] = 1.0 if was_wall and not wall else 0.0
    s[ES_TICK] += 1


# ---- parameter arrays, from the protocol (plain Python) ---------------------------------------
def engine_params(protocol, layout, condition, barriers, dt_s: float, plant: str) -> np.ndarray:
    """The engine's parameters (`arrays.ENGINE_PARAMS`, the filter's first) for one trial of a
    protocol, layout, condition and its `cbf.Barriers`."""
    p, c = protocol, protocol.control
    w, h = layout.arena_m
    return _P.pack(
        **filter_param_values(barriers, dt_s),
        kv=p.kv_per_s,
        dead_zone=p.dead_zone_m,
        speed_limit=p.stylus.speed_limit_mps,
        yaw_rate=p.stylus.yaw_rate_radps,
        restoring=p.stylus.restoring_force_n,
        haptic=1.0 if condition.haptic else 0.0,
        command_cbf=1.0 if condition.command == "u_cbf" else 0.0,
        kf=c.haptic_gain_n_per_mps2,
        force_limit=c.force_limit_n,
        lag=0.0 if plant == "ideal" else 1.0,
        lag_tau=p.plant.lag_tau_s,
        r_contact=contact_radius_m(layout),
        arena_w=w,
        arena_h=h,
        r_uav=layout.uav_radius_m,
        crash_speed=p.trial.crash_speed_mps,
        timeout_s=p.trial.timeout_s,
        inspect_radius=p.targets.inspect_radius_m,
        tau=c.velocity_tau_s,
    )


def warm_up() -> None:
    """Compile (or load from the cache) the engine's kernels now, not on a live trial's first
    tick (`runner` calls it before the trial loop)."""
    s = np.zeros(ES_SIZE)
    s[ES_START] = -1.0
    prm = np.ones(EP_SIZE)
    prm[EP_TIMEOUT], prm[EP_CRASH_SPEED] = 1.0, 10.0
    prm[EP_TAU] = 1.0
    trees, walls, targets = np.array([[5.0, 5.0]]), np.zeros((0, 3)), np.array([[2.0, 2.0]])
    insp = np.full(1, -1, np.int64)
    engine_step(s, prm, trees, walls, targets, insp, 0.0, 0.0, -0.02, 0, np.empty(EO_SIZE),
                *scratch(1))  # fmt: skip


arrays.check_compiled(globals(), _compiled_fingerprint)
