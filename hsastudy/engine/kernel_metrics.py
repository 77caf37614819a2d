"""A trial's metrics, accumulated tick by tick, compiled (numba): the one implementation.

SPEC §4, as `analysis.metrics` defines them: only ticks of the trial proper count, from its start
(the first tick with a non-zero desired velocity) to its end, each standing for dt seconds. The
synthetic trial loop (`kernel_pilot.fly_synthetic`) adds each tick as it flies it; a log's ticks
are added by `metrics_of_ticks` (what `analysis.metrics.trial_metrics` calls), so a logged and
an unlogged trial get their metrics from the same code. `analysis.metrics.reference_metrics`
(numpy) is the test reference.

Arrays (`arrays`): the accumulator `acc` (METRICS_ACC), the result (METRICS); trees (n, 2).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hsastudy.engine import arrays

# fmt: off
_A, _M = arrays.METRICS_ACC, arrays.METRICS
A_N, A_V_SUM, A_DIS_SUM, A_CONTACT_TICKS, A_PATH, A_ONSETS, A_INFEASIBLE = (
    _A[n] for n in ("n", "v_sum", "dis_sum", "contact_ticks", "path", "onsets", "infeasible_ticks"))
A_WALL_TICKS, A_WALL_ONSETS, A_PREV_CONTACT, A_PREV_WALL, A_MIN_D2, A_LAST = (
    _A[n] for n in ("wall_ticks", "wall_onsets", "prev_contact", "prev_wall", "min_d2", "last"))
A_SIZE = _A.size
M_DURATION, M_V_AVG, M_T_COLLISION, M_DISAGREEMENT, M_PATH, M_CONTACTS = (
    _M[n] for n in ("duration_s", "v_avg_mps", "t_collision_s", "disagreement", "path_length_m",
                    "contacts"))
M_MIN_CLEARANCE, M_INFEASIBLE, M_TICKS, M_T_WALL, M_WALL_CONTACTS = (
    _M[n] for n in ("min_clearance_m", "infeasible_ticks", "ticks", "t_wall_contact_s",
                    "wall_contacts"))
M_SIZE = _M.size
# fmt: on
_LAYOUT_FINGERPRINT = arrays.FINGERPRINT


@njit(cache=True)
def _compiled_fingerprint():
    """The `arrays.FINGERPRINT` this module was compiled with (see `arrays.check_compiled`)."""
    return _LAYOUT_FINGERPRINT


@njit(cache=True)
def metrics_start(start_x, start_y):
    """A new accumulator; (start_x, start_y): where the UAV is before the first tick (m)."""
    acc = np.zeros(A_SIZE)
    acc[A_MIN_D2] = np.inf
    acc[A_LAST], acc[A_LAST + 1] = start_x, start_y
    return acc


@njit(cache=True)
def metrics_add(acc, started, px, py, vx, vy, dis0, dis1, contact, wall, infeasible, trees):
    """Add one tick: started (the trial has begun, this tick included), the position (m) and
    velocity (m/s) after it, u_ref − u_cbf (m/s²), trunk and wall contact, whether the filter
    braked (infeasible)."""
    if started:
        acc[A_PATH] += math.sqrt((px - acc[A_LAST]) ** 2 + (py - acc[A_LAST + 1]) ** 2)
        acc[A_N] += 1
        first = acc[A_N] == 1
        acc[A_V_SUM] += math.sqrt(vx**2 + vy**2)
        acc[A_DIS_SUM] += math.sqrt(dis0 * dis0 + dis1 * dis1)
        acc[A_CONTACT_TICKS] += contact
        if contact and (first or acc[A_PREV_CONTACT] == 0.0):
            acc[A_ONSETS] += 1
        acc[A_PREV_CONTACT] = contact
        acc[A_WALL_TICKS] += wall
        if wall and (first or acc[A_PREV_WALL] == 0.0):
            acc[A_WALL_ONSETS] += 1
        acc[A_PREV_WALL] = wall
        acc[A_INFEASIBLE] += infeasible
        for q in range(trees.shape[0]):
            d2 = (px - trees[q, 0]) ** 2 + (py - trees[q, 1]) ** 2
            if d2 < acc[A_MIN_D2]:
                acc[A_MIN_D2] = d2
    acc[A_LAST], acc[A_LAST + 1] = px, py


@njit(cache=True)
def metrics_finish(acc, dt, n_trees, r_clear):
    """The metrics (METRICS) of the ticks added, at period dt (s); the clearance is measured to
    n_trees trunks of contact radius r_clear (m): NaN without trunks."""
    out = np.empty(M_SIZE)
    n = acc[A_N]
    out[M_DURATION] = n * dt
    out[M_V_AVG] = acc[A_V_SUM] / n if n else np.nan
    out[M_T_COLLISION] = acc[A_CONTACT_TICKS] * dt
    out[M_DISAGREEMENT] = acc[A_DIS_SUM] / n if n else np.nan
    out[M_PATH] = acc[A_PATH]
    out[M_CONTACTS] = acc[A_ONSETS]
    out[M_MIN_CLEARANCE] = math.sqrt(acc[A_MIN_D2]) - r_clear if n and n_trees else np.nan
    out[M_INFEASIBLE] = acc[A_INFEASIBLE]
    out[M_TICKS] = n
    out[M_T_WALL] = acc[A_WALL_TICKS] * dt
    out[M_WALL_CONTACTS] = acc[A_WALL_ONSETS]
    return out


@njit(cache=True)
def metrics_of_ticks(x2d, pos, vel, dis, contact, wall, infeasible, dt, trees, r_clear,
                     start_x, start_y):  # fmt: skip
    """The metrics (METRICS) of a trial's ticks: x2d, pos, vel, dis = u_ref − u_cbf (n, 2);
    contact, wall, infeasible (n,) float 0/1; the trial starts at the first non-zero x2d."""
    acc = metrics_start(start_x, start_y)
    started = False
    for i in range(pos.shape[0]):
        started = started or x2d[i, 0] != 0.0 or x2d[i, 1] != 0.0
        metrics_add(acc, started, pos[i, 0], pos[i, 1], vel[i, 0], vel[i, 1], dis[i, 0],
                    dis[i, 1], contact[i], wall[i], infeasible[i], trees)  # fmt: skip
    return metrics_finish(acc, dt, trees.shape[0], r_clear)


arrays.check_compiled(globals(), _compiled_fingerprint)
