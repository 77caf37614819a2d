"""The compiled tick (numba): the safety filter and the engine step (the pilot: `kernel_pilot`).

Each function here is a compiled twin of pure-Python/numpy reference code that stays beside it
and that the tests compare it with (to 1e-12 on recorded and random states): the filter of
`cbf` (constraint build, dual active-set solve) and the engine step of
`reference.ReferenceEngine` (stylus mapping, force law, exact plant step, contact, inspection,
outcome).

Everything is compiled with `cache=True`: once per machine, not per run. Arrays and their layout:

- engine state `s` (ES_* indices), params `prm` (EP_*), trees (n, 2), walls (w, 3) as
  (normal x, normal y, offset), targets (k, 2), inspected order `insp` (k,) int64 (-1 = none)
- a tick's outputs `o` (EO_*), scratch arrays for the constraints (`scratch`)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hsastudy.engine.geometry import CONTACT_TOL_M, contact_radius_m
from hsastudy.vocab import OUTCOME_BY_CODE, STATUS_BY_CODE, FilterStatus, Outcome

FEAS_TOL = 1e-9
CHECK_TOL = 1e-9
MAX_ITERATIONS = 64
# The integer codes of the filter status and the outcome (`vocab`: positions in its tuples;
# OSQP's solver_failed never happens here).
SOLVED = STATUS_BY_CODE.index(FilterStatus.SOLVED)
INFEASIBLE = STATUS_BY_CODE.index(FilterStatus.INFEASIBLE)
NO_OUTCOME = OUTCOME_BY_CODE.index(None)
SUCCESS = OUTCOME_BY_CODE.index(Outcome.SUCCESS)
CRASH = OUTCOME_BY_CODE.index(Outcome.CRASH)
TIMEOUT = OUTCOME_BY_CODE.index(Outcome.TIMEOUT)
ABORTED = OUTCOME_BY_CODE.index(Outcome.ABORTED)
YAW_CCW, YAW_CW, INSPECT = 1, 2, 4

# fmt: off
# the safety filter's parameters: the first entries of the engine's parameters too, so the
# filter reads either array (`filter_params`)
FP_K1, FP_K2, FP_DT, FP_R, FP_ZOH, FP_ACCEL, FP_GUARD, FP_CHECK = 0, 1, 2, 3, 4, 5, 6, 7
FP_SIZE = 8
# engine state
ES_PX, ES_PY, ES_VX, ES_VY, ES_AX, ES_AY, ES_YAW = 0, 1, 2, 3, 4, 5, 6
ES_TICK, ES_START, ES_IN_CONTACT, ES_OUTCOME, ES_N_INSPECTED, ES_AT_WALL = 7, 8, 9, 10, 11, 12
ES_SIZE = 13
# engine parameters
EP_DT = FP_DT
EP_KV, EP_DEAD_ZONE, EP_SPEED_LIMIT, EP_YAW_RATE, EP_RESTORING = 8, 9, 10, 11, 12
EP_HAPTIC, EP_COMMAND_CBF, EP_KF = 13, 14, 15
EP_FORCE_LIMIT, EP_LAG, EP_LAG_TAU, EP_R_CONTACT, EP_W, EP_H = 16, 17, 18, 19, 20, 21
EP_R_UAV, EP_CRASH_SPEED, EP_TIMEOUT, EP_INSPECT_RADIUS, EP_TAU = 22, 23, 24, 25, 26
EP_SIZE = 27
# a tick's outputs (sim.Engine.step unpacks them in this order)
EO_T, EO_X2D, EO_POS, EO_VEL, EO_YAW, EO_UREF, EO_UCBF, EO_UAPP = 0, 1, 3, 5, 7, 8, 10, 12
EO_FORCE, EO_HMIN, EO_ACTIVE, EO_CONTACT, EO_STATUS = 14, 17, 18, 19, 20
EO_STARTED_NOW, EO_CONTACT_BEGIN, EO_CONTACT_END, EO_CRASH_SPEED = 21, 22, 23, 24
EO_INSPECTED_NOW, EO_OUTCOME, EO_WALL, EO_WALL_BEGIN, EO_WALL_END = 25, 26, 27, 28, 29
EO_SIZE = 30
# fmt: on


# ---- the safety filter ------------------------------------------------------------------------
@njit(cache=True)
def constraints(px, py, vx, vy, trees, walls, fp, ax, ay, b, h):
    """Fill ax, ay, b with the QP's unit half-planes ax·u0 + ay·u1 ≥ b (trunks, walls, and under
    zoh both again for the end of the tick) and h (count,) with the checked barriers' values (as
    `cbf.Barriers.constraints`); returns (smallest h, number of rows)."""
    nt, nw = trees.shape[0], walls.shape[0]
    m = nt + nw
    k1, k2, T, g = fp[FP_K1], fp[FP_K2], fp[FP_DT], fp[FP_GUARD]
    zoh = fp[FP_ZOH] != 0.0
    r = fp[FP_R]
    rq = r + g
    cd, cv = 2.0 + 2.0 * k2 * T + k1 * T * T, T * (6.0 + 3.0 * k2 * T + k1 * T * T)
    cw = 1.0 + k2 * T + 0.5 * k1 * T * T
    vv = vx * vx + vy * vy
    h_min = np.inf
    for i in range(nt):
        dx = px - trees[i, 0]
        dy = py - trees[i, 1]
        dist2 = dx * dx + dy * dy
        dist = math.sqrt(dist2)
        dv = dx * vx + dy * vy
        e0 = k1 * (dist2 - rq * rq) + (2.0 * k2) * dv + 2.0 * vv
        b[i] = e0 / (-2.0 * dist)
        ax[i] = dx / dist
        ay[i] = dy / dist
        hh = dist2 - r * r
        h[i] = hh
        if hh < h_min:
            h_min = hh
        if zoh:
            tx, ty = cd * dx + cv * vx, cd * dy + cv * vy
            tn = math.hypot(tx, ty)
            eT = e0 + T * (2.0 * k2 * vv + 2.0 * k1 * dv) + (k1 * T * T) * vv
            ax[m + i], ay[m + i], b[m + i] = tx / tn, ty / tn, -eT / tn
    for j in range(nw):
        n0, n1, c = walls[j, 0], walls[j, 1], walls[j, 2]
        hh = n0 * px + n1 * py - c
        hq = hh - g
        nv = n0 * vx + n1 * vy
        b[nt + j] = -(k1 * hq + k2 * nv)
        ax[nt + j] = n0
        ay[nt + j] = n1
        h[nt + j] = hh
        if hh < h_min:
            h_min = hh
        if zoh:
            q = m + nt + j
            ax[q], ay[q], b[q] = n0, n1, -(k1 * hq + k2 * nv + k1 * T * nv) / cw
    return h_min, (2 * m if zoh else m)


@njit(cache=True)
def braking_length(speed, fp):
    """How far the brake moves the UAV at most from speed (m/s), in m (as `cbf.Barriers`)."""
    return speed * speed / (2.0 * fp[FP_ACCEL]) + 0.5 * speed * fp[FP_DT]


@njit(cache=True)
def brake(vx, vy, fp):
    """The brake (as `cbf.Barriers.brake`)."""
    dt = fp[FP_DT]
    if fp[FP_ZOH] == 0.0:
        return -vx / dt, -vy / dt
    speed = math.hypot(vx, vy)
    if speed == 0.0:
        return 0.0, 0.0
    k = min(fp[FP_ACCEL], speed / dt) / speed
    return -k * vx, -k * vy


@njit(cache=True)
def tick_is_safe(px, py, vx, vy, u0, u1, trees, walls, fp):
    """u held over Δt keeps every checked barrier ≥ −CHECK_TOL along this tick's parabola and the
    braking segment from the next state (as `cbf.Barriers.tick_is_safe`)."""
    T = fp[FP_DT]
    r = fp[FP_R]
    r2 = r * r
    a1x, a1y, a2x, a2y = vx * T, vy * T, 0.5 * u0 * T * T, 0.5 * u1 * T * T
    qx, qy = px + a1x + a2x, py + a1y + a2y
    wx, wy = vx + u0 * T, vy + u1 * T
    speed = math.hypot(wx, wy)
    ell = braking_length(speed, fp)
    if speed > 0:
        ex, ey = wx * ell / speed, wy * ell / speed
    else:
        ex, ey = 0.0, 0.0
    ee = ex * ex + ey * ey
    # no point of either path is farther than this from x1 (a cheap, exact skip)
    reach = r + math.hypot(a1x, a1y) + math.hypot(a2x, a2y) + ell + 1e-6
    reach2 = reach * reach
    for i in range(trees.shape[0]):
        dx, dy = px - trees[i, 0], py - trees[i, 1]
        d2 = dx * dx + dy * dy
        if d2 > reach2:
            continue
        c0 = d2 - r2
        c1 = 2.0 * (dx * a1x + dy * a1y)
        c2 = a1x * a1x + a1y * a1y + 2.0 * (dx * a2x + dy * a2y)
        c3 = 2.0 * (a1x * a2x + a1y * a2y)
        c4 = a2x * a2x + a2y * a2y
        lo = min(c0, c0 + c1 / 4.0, c0 + c1 / 2.0 + c2 / 6.0,
                 c0 + 0.75 * c1 + c2 / 2.0 + c3 / 4.0, c0 + c1 + c2 + c3 + c4)  # fmt: skip
        if lo < -CHECK_TOL:
            return False
        fx, fy = qx - trees[i, 0], qy - trees[i, 1]
        s = 0.0
        if ee > 0:
            s = min(max(-(fx * ex + fy * ey) / ee, 0.0), 1.0)
        gx, gy = fx + s * ex, fy + s * ey
        if gx * gx + gy * gy - r2 < -CHECK_TOL:
            return False
    for j in range(walls.shape[0]):
        n0, n1 = walls[j, 0], walls[j, 1]
        h0 = n0 * px + n1 * py - walls[j, 2]
        w1 = n0 * a1x + n1 * a1y
        w2 = n0 * a2x + n1 * a2y
        lo = min(h0, h0 + 0.5 * w1, h0 + w1 + w2, h0 + w1 + w2 + n0 * ex + n1 * ey)
        if lo < -CHECK_TOL:
            return False
    return True


@njit(cache=True)
def _feasible(ax, ay, b, idx, n, u0, u1, tol):
    for q in range(n):
        k = idx[q]
        if ax[k] * u0 + ay[k] * u1 - b[k] < -tol:
            return False
    return True


@njit(cache=True)
def _small_qp(r0, r1, ax, ay, b, idx, n, out_idx):
    """Exact argmin ½|u − r|² over the n ≤ 3 half-planes idx[:n] (as `cbf._small_qp`).

    Returns (found, u0, u1, n_active); the active constraints go to out_idx."""
    tol = FEAS_TOL * (1.0 + abs(r0) + abs(r1))
    best_d, best_u0, best_u1, best_n = np.inf, 0.0, 0.0, -1
    for p in range(n):
        i = idx[p]
        s = ax[i] * r0 + ay[i] * r1 - b[i]
        if s < 0:
            u0, u1 = r0 - s * ax[i], r1 - s * ay[i]
            if _feasible(ax, ay, b, idx, n, u0, u1, tol):
                d = s * s
                if best_n < 0 or d < best_d:
                    best_d, best_u0, best_u1, best_n = d, u0, u1, 1
                    out_idx[0] = i
    if best_n > 0:
        return True, best_u0, best_u1, best_n
    for p in range(n):
        for q in range(p + 1, n):
            i, j = idx[p], idx[q]
            a0, a1, bi = ax[i], ay[i], b[i]
            c0, c1, bj = ax[j], ay[j], b[j]
            det = a0 * c1 - a1 * c0
            if abs(det) < 1e-12:
                continue
            u0 = (bi * c1 - bj * a1) / det
            u1 = (a0 * bj - c0 * bi) / det
            d0, d1 = u0 - r0, u1 - r1
            li = (d0 * c1 - d1 * c0) / det
            lj = (a0 * d1 - a1 * d0) / det
            if li < -tol or lj < -tol:
                continue
            if _feasible(ax, ay, b, idx, n, u0, u1, tol):
                d = d0 * d0 + d1 * d1
                if best_n < 0 or d < best_d:
                    best_d, best_u0, best_u1, best_n = d, u0, u1, 2
                    out_idx[0], out_idx[1] = i, j
    if best_n < 0:
        return False, 0.0, 0.0, 0
    return True, best_u0, best_u1, best_n


@njit(cache=True)
def _enumerate(ax, ay, b, m, r0, r1):
    """Every 1- and 2-constraint candidate (as `cbf.enumerate_halfplanes`): the fallback."""
    tol = FEAS_TOL * (1.0 + abs(r0) + abs(r1))
    every = np.arange(m)
    if _feasible(ax, ay, b, every, m, r0, r1, tol):
        return True, r0, r1, 0
    best_d, bu0, bu1, found = np.inf, 0.0, 0.0, 0
    for k in range(m):
        s = ax[k] * r0 + ay[k] * r1 - b[k]
        if s < -tol:
            u0, u1 = r0 - s * ax[k], r1 - s * ay[k]
            if _feasible(ax, ay, b, every, m, u0, u1, tol):
                d = (u0 - r0) ** 2 + (u1 - r1) ** 2
                if found == 0 or d < best_d:
                    best_d, bu0, bu1, found = d, u0, u1, 1
    if found:
        return True, bu0, bu1, 1
    for i in range(m):
        for j in range(i + 1, m):
            det = ax[i] * ay[j] - ay[i] * ax[j]
            if abs(det) < 1e-12:
                continue
            u0 = (b[i] * ay[j] - b[j] * ay[i]) / det
            u1 = (ax[i] * b[j] - ax[j] * b[i]) / det
            d0, d1 = u0 - r0, u1 - r1
            li = (d0 * ay[j] - d1 * ax[j]) / det
            lj = (ax[i] * d1 - ay[i] * d0) / det
            if li >= -tol and lj >= -tol and _feasible(ax, ay, b, every, m, u0, u1, tol):
                d = d0 * d0 + d1 * d1
                if found == 0 or d < best_d:
                    best_d, bu0, bu1, found = d, u0, u1, 2
    if found:
        return True, bu0, bu1, 2
    return False, 0.0, 0.0, 0


@njit(cache=True)
def solve_halfplanes(ax, ay, b, r0, r1):
    """argmin ½|u − (r0, r1)|² s.t. ax·u0 + ay·u1 ≥ b (as `cbf.solve_halfplanes`).

    Returns (feasible, u0, u1, n_active)."""
    m = b.shape[0]
    if m == 0:
        return True, r0, r1, 0
    tol = FEAS_TOL * (1.0 + abs(r0) + abs(r1))
    u0, u1 = r0, r1
    working = np.empty(3, np.int64)
    active = np.empty(2, np.int64)
    nw = 0
    for _ in range(MAX_ITERATIONS):
        j, sj = 0, np.inf
        for k in range(m):
            sk = ax[k] * u0 + ay[k] * u1 - b[k]
            if sk < sj:
                j, sj = k, sk
        in_working = False
        for q in range(nw):
            if working[q] == j:
                in_working = True
        if sj >= -tol or in_working:
            return True, u0, u1, nw
        if nw == 0:
            u0, u1 = r0 - sj * ax[j], r1 - sj * ay[j]
            working[0] = j
            nw = 1
            continue
        working[nw] = j
        ok, u0, u1, na = _small_qp(r0, r1, ax, ay, b, working, nw + 1, active)
        if not ok:
            return False, 0.0, 0.0, 0
        for q in range(na):
            working[q] = active[q]
        nw = na
    return _enumerate(ax, ay, b, m, r0, r1)


@njit(cache=True)
def exact_filter(px, py, vx, vy, r0, r1, trees, walls, fp, ax, ay, b, h):
    """u_CBF of one tick (as `cbf.ExactFilter`): (u0, u1, n_active, h_min, status); the brake
    when the constraints cannot all hold or (zoh, u_CBF applied) the answer fails the check.
    fp: the filter's parameters (FP_*; the engine's parameters start with them); ax, ay, b
    (2 m,), h (m,)."""
    h_min, rows = constraints(px, py, vx, vy, trees, walls, fp, ax, ay, b, h)
    ok, u0, u1, na = solve_halfplanes(ax[:rows], ay[:rows], b[:rows], r0, r1)
    if ok and (fp[FP_CHECK] == 0.0 or tick_is_safe(px, py, vx, vy, u0, u1, trees, walls, fp)):
        return u0, u1, na, h_min, SOLVED
    u0, u1 = brake(vx, vy, fp)
    return u0, u1, 0, h_min, INFEASIBLE


def filter_params(barriers, dt_s: float) -> np.ndarray:
    """The filter's parameters (FP_*) of `cbf.Barriers` at control period dt_s."""
    fp = np.zeros(FP_SIZE)
    write_filter_params(fp, barriers, dt_s)
    return fp


def write_filter_params(fp: np.ndarray, barriers, dt_s: float) -> None:
    fp[FP_K1], fp[FP_K2], fp[FP_DT], fp[FP_R] = barriers.k1, barriers.k2, dt_s, barriers.r_m
    fp[FP_ZOH], fp[FP_GUARD] = (1.0 if barriers.zoh else 0.0), barriers.guard_m
    fp[FP_ACCEL] = barriers.max_accel_mps2
    fp[FP_CHECK] = 1.0 if barriers.check else 0.0


def filter_arrays(barriers, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(trees (n, 2), walls (w, 3) as normal x, normal y, offset, filter params) of
    `cbf.Barriers` for `exact_filter`; its scratch: `scratch(barriers)`."""
    walls = np.column_stack([barriers.wall_normals, barriers.wall_offsets]).reshape(-1, 3)
    trees = np.ascontiguousarray(barriers.trees, dtype=float).reshape(-1, 2)
    return trees, np.ascontiguousarray(walls, dtype=float), filter_params(barriers, dt_s)


def scratch(count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The filter's work arrays (ax, ay, b, h) for `count` barriers (zoh has two rows each)."""
    return np.empty(2 * count), np.empty(2 * count), np.empty(2 * count), np.empty(count)


# ---- the engine step --------------------------------------------------------------------------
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
    """The engine's parameters (EP_*, the filter's FP_* first) for one trial of a protocol,
    layout, condition and its `cbf.Barriers`."""
    p, c = protocol, protocol.control
    prm = np.zeros(EP_SIZE)
    write_filter_params(prm, barriers, dt_s)
    prm[EP_KV], prm[EP_DEAD_ZONE] = p.kv_per_s, p.dead_zone_m
    prm[EP_SPEED_LIMIT], prm[EP_YAW_RATE] = p.stylus.speed_limit_mps, p.stylus.yaw_rate_radps
    prm[EP_RESTORING] = p.stylus.restoring_force_n
    prm[EP_HAPTIC] = 1.0 if condition.haptic else 0.0
    prm[EP_COMMAND_CBF] = 1.0 if condition.command == "u_cbf" else 0.0
    prm[EP_KF], prm[EP_FORCE_LIMIT] = c.haptic_gain_n_per_mps2, c.force_limit_n
    prm[EP_LAG], prm[EP_LAG_TAU] = (0.0 if plant == "ideal" else 1.0), p.plant.lag_tau_s
    prm[EP_R_CONTACT] = contact_radius_m(layout)
    prm[EP_W], prm[EP_H] = layout.arena_m
    prm[EP_R_UAV] = layout.uav_radius_m
    prm[EP_CRASH_SPEED], prm[EP_TIMEOUT] = p.trial.crash_speed_mps, p.trial.timeout_s
    prm[EP_INSPECT_RADIUS] = p.targets.inspect_radius_m
    prm[EP_TAU] = c.velocity_tau_s
    return prm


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
