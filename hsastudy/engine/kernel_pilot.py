"""The synthetic pilot's compiled step and a whole synthetic trial in one compiled loop (numba).

`pilot_step` is the compiled twin of `inputs.pilot_reference.ReferencePilot.next_sample` (pure
pursuit, reaction delay, motor noise, the compliant arm); the tests compare the two to 1e-12.
`fly_synthetic` runs a whole synthetic trial — pilot step, `kernel.engine_step`, the pilot feels the
force — and returns its metrics (the batch path of `hsastudy power` and `hsastudy sweep`): the very
same step functions, so a trial flown there is bit for bit the trial a logged run flies.

Arrays (their fields: `arrays`): pilot state `ps` (PILOT_STATE), parameters `pp` (PILOT_PARAMS),
the delay ring (d + 1, 5), legs as `leg_target` (L,), `leg_start` (L + 1,) offsets into
`leg_points` (P, 2); the engine's arrays as in `kernel`. Compiled with `cache=True`; the indices
compiled in, and the code of the kernels called, are checked at import (`arrays.check_compiled`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hsastudy.engine import arrays
from hsastudy.engine.kernel import (
    EO_CONTACT,
    EO_FORCE,
    EO_POS,
    EO_SIZE,
    EO_STATUS,
    EO_UCBF,
    EO_UREF,
    EO_VEL,
    EO_WALL,
    EP_DT,
    ES_N_INSPECTED,
    ES_OUTCOME,
    ES_PX,
    ES_PY,
    ES_START,
    ES_VX,
    ES_VY,
    ES_YAW,
    NO_OUTCOME,
    engine_step,
)
from hsastudy.engine.kernel_filter import INFEASIBLE
from hsastudy.engine.kernel_metrics import metrics_add, metrics_finish, metrics_start
from hsastudy.records import INSPECT, YAW_CCW, YAW_CW

# fmt: off
_S, _P = arrays.PILOT_STATE, arrays.PILOT_PARAMS
PS_LEG, PS_K, PS_NOISE, PS_ARM, PS_FORCE = (_S[n] for n in ("leg", "k", "noise", "arm", "force"))
PS_SIZE = _S.size
PP_SPEED, PP_LOOKAHEAD, PP_NOISE_M, PP_K_ARM, PP_DT, PP_KV, PP_DEAD_ZONE = (
    _P[n] for n in ("speed", "lookahead", "noise_m", "k_arm", "dt", "kv", "dead_zone"))
PP_RESTORING, PP_DELAY, PP_ARM_MASS, PP_HOVER_RADIUS, PP_BRAKE, PP_YAW_DEADBAND = (
    _P[n] for n in ("restoring", "delay", "arm_mass", "hover_radius", "brake", "yaw_deadband"))
PP_SIZE = _P.size
# fmt: on
_LAYOUT_FINGERPRINT = arrays.FINGERPRINT


@njit(cache=True)
def _compiled_fingerprint():
    """The `arrays.FINGERPRINT` this module was compiled with (see `arrays.check_compiled`)."""
    return _LAYOUT_FINGERPRINT


# ---- the synthetic pilot's step ---------------------------------------------------------------
@njit(cache=True)
def _desired_velocity(ps, pp, leg_target, leg_start, pts, insp, n_insp, px, py):
    """World velocity the pilot wants now and whether it presses inspect (as
    `ReferencePilot._desired_velocity`)."""
    n_legs = leg_target.shape[0]
    leg = int(ps[PS_LEG])
    while leg < n_legs:
        done = False
        for q in range(n_insp):
            if insp[q] == leg_target[leg]:
                done = True
        if not done:
            break
        leg += 1
    ps[PS_LEG] = leg
    if leg >= n_legs:
        return 0.0, 0.0, False
    a, e = leg_start[leg], leg_start[leg + 1]
    gx, gy = pts[e - 1, 0], pts[e - 1, 1]
    to_goal = math.hypot(gx - px, gy - py)
    if to_goal < pp[PP_HOVER_RADIUS]:
        return 0.8 * (gx - px), 0.8 * (gy - py), True
    n_seg = e - a - 1
    best, best_d, best_t = 0, np.inf, 0.0
    for q in range(n_seg):
        a0, a1 = pts[a + q, 0], pts[a + q, 1]
        ab0, ab1 = pts[a + q + 1, 0] - a0, pts[a + q + 1, 1] - a1
        l2 = max(ab0 * ab0 + ab1 * ab1, 1e-12)
        t = min(max(((px - a0) * ab0 + (py - a1) * ab1) / l2, 0.0), 1.0)
        d = math.hypot(a0 + t * ab0 - px, a1 + t * ab1 - py)
        if d < best_d:
            best, best_d, best_t = q, d, t
    i = best
    seg_len = math.sqrt(max(_sq(pts, a + i), 1e-12))
    ahead = pp[PP_LOOKAHEAD] + best_t * seg_len
    while i < n_seg - 1 and ahead > seg_len:
        ahead -= seg_len
        i += 1
        seg_len = math.sqrt(max(_sq(pts, a + i), 1e-12))
    a0, a1 = pts[a + i, 0], pts[a + i, 1]
    ab0, ab1 = pts[a + i + 1, 0] - a0, pts[a + i + 1, 1] - a1
    f = min(1.0, ahead / seg_len)
    d0, d1 = a0 + f * ab0 - px, a1 + f * ab1 - py
    n = math.hypot(d0, d1)
    if n == 0.0:
        n = 1.0
    speed = min(pp[PP_SPEED], math.sqrt(2 * pp[PP_BRAKE] * max(0.0, to_goal - 0.2)))
    return speed * d0 / n, speed * d1 / n, False


@njit(cache=True)
def _sq(pts, q):
    ab0, ab1 = pts[q + 1, 0] - pts[q, 0], pts[q + 1, 1] - pts[q, 1]
    return ab0 * ab0 + ab1 * ab1


@njit(cache=True)
def pilot_step(ps, pp, ring, leg_target, leg_start, pts, s, insp, noise0, noise1):
    """The stylus sample of the tick about to run (as `ReferencePilot.next_sample`), from the
    engine state `s` (read now; what the pilot acts on is the one seen PP_DELAY ticks ago).
    noise0, noise1: this tick's two standard normal draws. Returns (x_m, z_m, buttons)."""
    k = int(ps[PS_K])
    delay = int(pp[PP_DELAY])
    slot = k % (delay + 1)
    ring[slot, 0], ring[slot, 1] = s[ES_PX], s[ES_PY]
    ring[slot, 2], ring[slot, 3], ring[slot, 4] = s[ES_VX], s[ES_VY], s[ES_YAW]
    seen = (k - delay) % (delay + 1) if k >= delay else 0
    px, py, yaw = ring[seen, 0], ring[seen, 1], ring[seen, 4]
    ps[PS_K] = k + 1
    wx, wy, inspect = _desired_velocity(
        ps, pp, leg_target, leg_start, pts, insp, int(s[ES_N_INSPECTED]), px, py
    )
    buttons = INSPECT if inspect else 0
    speed = math.hypot(wx, wy)
    if speed > 0.3:
        err = math.atan2(wy, wx) - yaw
        err = (err + math.pi) % (2 * math.pi) - math.pi
        if err > pp[PP_YAW_DEADBAND]:
            buttons |= YAW_CCW
        elif err < -pp[PP_YAW_DEADBAND]:
            buttons |= YAW_CW
    c, sn = math.cos(yaw), math.sin(yaw)
    fwd, left = c * wx + sn * wy, -sn * wx + c * wy
    if speed > 1e-6:
        reach = pp[PP_DEAD_ZONE] + speed / pp[PP_KV] + pp[PP_RESTORING] / pp[PP_K_ARM]
        hand_x, hand_z = -left / speed * reach, -fwd / speed * reach
    else:
        hand_x = hand_z = 0.0
    dt = pp[PP_DT]
    a = math.exp(-dt / 0.2)
    g = math.sqrt(1 - a * a) * pp[PP_NOISE_M]
    ps[PS_NOISE] = a * ps[PS_NOISE] + g * noise0
    ps[PS_NOISE + 1] = a * ps[PS_NOISE + 1] + g * noise1
    # the compliant arm: m x'' + b x' + k x = F, critically damped, semi-implicit Euler
    kk, m = pp[PP_K_ARM], pp[PP_ARM_MASS]
    bb = 2.0 * math.sqrt(kk * m)
    x, z, xd, zd = ps[PS_ARM], ps[PS_ARM + 1], ps[PS_ARM + 2], ps[PS_ARM + 3]
    xd += (ps[PS_FORCE] - bb * xd - kk * x) / m * dt
    zd += (ps[PS_FORCE + 1] - bb * zd - kk * z) / m * dt
    x += xd * dt
    z += zd * dt
    ps[PS_ARM], ps[PS_ARM + 1], ps[PS_ARM + 2], ps[PS_ARM + 3] = x, z, xd, zd
    return hand_x + ps[PS_NOISE] + x, hand_z + ps[PS_NOISE + 1] + z, buttons


# ---- a whole synthetic trial, metrics only ---------------------------------------------------
@njit(cache=True)
def fly_synthetic(s, prm, trees, walls, targets, insp, ps, pp, ring, leg_target, leg_start, pts,
                  rng, start_x, start_y, r_clear):  # fmt: skip
    """A synthetic trial flown to its end in one loop (pilot step, engine step, the pilot feels
    the force: `sim.fly` with a SyntheticPilot), its metrics accumulated as it goes
    (`kernel_metrics`). rng: the pilot's numpy Generator; its motor noise is two standard
    normals per tick, drawn as the trial goes (numba's Generator gives numpy's numbers and
    advances the same state). Returns (metrics (`arrays.METRICS`), outcome code, ticks flown
    with the ones before the start)."""
    m = trees.shape[0] + walls.shape[0]
    ax, ay, b, h = np.empty(2 * m), np.empty(2 * m), np.empty(2 * m), np.empty(m)
    o = np.empty(EO_SIZE)
    acc = metrics_start(start_x, start_y)
    k = 0
    while s[ES_OUTCOME] == NO_OUTCOME:
        n0 = rng.standard_normal()
        n1 = rng.standard_normal()
        x, z, buttons = pilot_step(ps, pp, ring, leg_target, leg_start, pts, s, insp, n0, n1)
        engine_step(s, prm, trees, walls, targets, insp, x, 0.0, z, buttons, o, ax, ay, b, h)
        ps[PS_FORCE], ps[PS_FORCE + 1] = o[EO_FORCE], o[EO_FORCE + 2]
        k += 1
        metrics_add(acc, s[ES_START] >= 0, o[EO_POS], o[EO_POS + 1], o[EO_VEL], o[EO_VEL + 1],
                    o[EO_UREF] - o[EO_UCBF], o[EO_UREF + 1] - o[EO_UCBF + 1],
                    o[EO_CONTACT] != 0.0, o[EO_WALL] != 0.0, o[EO_STATUS] == INFEASIBLE,
                    trees)  # fmt: skip
    return metrics_finish(acc, prm[EP_DT], trees.shape[0], r_clear), s[ES_OUTCOME], k


arrays.check_compiled(globals(), _compiled_fingerprint)
