"""The compiled safety filter (numba): the constraint build and the dual active-set solve.

Each function is a compiled twin of the pure-Python/numpy code of `cbf` (constraint build, the
sampled-data check, the brake, `solve_halfplanes`, `ExactFilter`) that the tests compare it with
(to 1e-12 on recorded and random states); `kernel.engine_step` calls `exact_filter` every tick.
Compiled with `cache=True`: once per machine, not per run.

Arrays: trees (n, 2), walls (w, 3) as (normal x, normal y, offset), the filter's parameters `fp`
(`arrays.FILTER_PARAMS`: the first fields of the engine's parameters too, so the filter reads
either array), scratch arrays for the constraints (`scratch`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hsastudy.engine import arrays
from hsastudy.vocab import STATUS_BY_CODE, FilterStatus

FEAS_TOL = 1e-9
CHECK_TOL = 1e-9
MAX_ITERATIONS = 64
# The integer codes of the filter status (`vocab`: positions in its tuple; OSQP's solver_failed
# never happens here).
SOLVED = STATUS_BY_CODE.index(FilterStatus.SOLVED)
INFEASIBLE = STATUS_BY_CODE.index(FilterStatus.INFEASIBLE)

_FP = arrays.FILTER_PARAMS
FP_K1, FP_K2, FP_DT, FP_R = _FP["k1"], _FP["k2"], _FP["dt"], _FP["r"]
FP_ZOH, FP_ACCEL, FP_GUARD, FP_CHECK = _FP["zoh"], _FP["accel"], _FP["guard"], _FP["check"]
_LAYOUT_FINGERPRINT = arrays.FINGERPRINT


@njit(cache=True)
def _compiled_fingerprint():
    """The `arrays.FINGERPRINT` this module was compiled with (see `arrays.check_compiled`)."""
    return _LAYOUT_FINGERPRINT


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
    """The filter's parameters (`arrays.FILTER_PARAMS`) of `cbf.Barriers` at period dt_s."""
    return _FP.pack(**filter_param_values(barriers, dt_s))


def filter_param_values(barriers, dt_s: float) -> dict[str, float]:
    """The filter's parameters of `cbf.Barriers` at control period dt_s, by name."""
    return {
        "k1": barriers.k1,
        "k2": barriers.k2,
        "dt": dt_s,
        "r": barriers.r_m,
        "zoh": 1.0 if barriers.zoh else 0.0,
        "accel": barriers.max_accel_mps2,
        "guard": barriers.guard_m,
        "check": 1.0 if barriers.check else 0.0,
    }


def filter_arrays(barriers, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(trees (n, 2), walls (w, 3) as normal x, normal y, offset, filter params) of
    `cbf.Barriers` for `exact_filter`; its scratch: `scratch(barriers)`."""
    walls = np.column_stack([barriers.wall_normals, barriers.wall_offsets]).reshape(-1, 3)
    trees = np.ascontiguousarray(barriers.trees, dtype=float).reshape(-1, 2)
    return trees, np.ascontiguousarray(walls, dtype=float), filter_params(barriers, dt_s)


def scratch(count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The filter's work arrays (ax, ay, b, h) for `count` barriers (zoh has two rows each)."""
    return np.empty(2 * count), np.empty(2 * count), np.empty(2 * count), np.empty(count)


arrays.check_compiled(globals(), _compiled_fingerprint)
