"""The CBF safety filter: second-order exponential barriers for trunks and walls, and the QP.

For the double integrator x1' = x2, x2' = u, each barrier h gives the exponential-CBF condition
(paper, eq. CBF-QP)  c = ḧ + k2 ḣ + k1 h = Lf²h + LgLf h · u + k1 h + k2 Lf h ≥ 0,  a half-plane
a · u ≥ b in u.

- trunk o:  h = |x1 − x_o|² − r²,  Lf h = 2 (x1 − x_o)·x2,  Lf²h = 2 |x2|²,  LgLf h = 2 (x1 − x_o)
- wall:     h = n·x1 − c (n the inward normal, c = wall offset + UAV radius),  Lf h = n·x2,
            Lf²h = 0,  LgLf h = n

Two samplings (`control.cbf_sampling`; the proof is docs/safety.md):

- "continuous" (hsastudy ≤ 0.3): the condition at the tick only. u is held for Δt, so h can dip
  below 0 inside a tick; kept so the falsifier can be pointed at it.
- "zoh" (default): the plant as it is integrated, u held over Δt. (1) The QP holds the condition
  at both ends of the tick, c(0) ≥ 0 and a lower bound of c(Δt) that is affine in u (c(t) is
  convex in u, so its linearisation at u = 0 bounds it from below), on barriers `ZOH_GUARD_M`
  outside the checked ones. (2) The answer is then *checked* on the exact ZOH path: h along the
  parabola of this tick (a polynomial in t: all its Bernstein coefficients ≥ 0 on [0, Δt]) and
  along the straight braking path from the next state (a segment of length
  |v|²/(2 a_max) + |v| Δt/2) must stay ≥ 0. (3) An answer that fails the check, or an empty QP,
  gives the **brake** u = −min(a_max, |x2|/Δt) x2/|x2|: it moves the UAV along the braking segment
  that the previous tick checked, and leaves a shorter segment inside it, so the invariant "the
  braking segment is free" holds at every tick and h ≥ 0 along every path, between ticks too.

u_CBF = argmin ½|u − u_ref|² s.t. every constraint. Two back ends share one interface:

- `ExactFilter` (default): in 2-D the optimum has at most two active constraints, so it is the
  projection of u_ref onto one half-plane or onto the corner of two. A dual active-set method
  finds it (`solve_halfplanes`): start at u_ref, add the most violated constraint to a working set
  of at most two, solve that small QP in closed form, repeat until every constraint holds (KKT
  conditions are sufficient for this convex QP, so that point is the unique optimum). If a small
  QP is empty, so is the whole constraint set. `enumerate_halfplanes` finds the same optimum by
  trying every 1- and 2-constraint candidate: the fallback, and a reference for tests.
- `OsqpFilter`: OSQP 1.x, set up once, updated and warm-started each tick, its status and the
  constraints checked; an unsolved or inaccurate answer is replaced by the exact one.

When the constraints cannot all hold (possible after a light contact, or fast between two trunks),
or (zoh) the answer fails the check, the filter returns the brake and flags the tick `infeasible`.
Under "continuous" the brake is u = −x2/Δt (the ideal plant stops in one tick).

Trees are never pruned: with unbounded u a distant trunk's constraint can still bind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hsastudy.engine.geometry import barrier_radius_m, wall_inset_m
from hsastudy.study.protocol_model import SAMPLINGS
from hsastudy.vocab import FilterStatus

FEAS_TOL = 1e-9  # relative: a·u − b ≥ −FEAS_TOL (1 + |b|) counts as satisfied
# zoh: the QP's barriers sit this far outside the checked ones (m), so that a QP answer on its
# barrier passes the exact check rather than braking (ours, measured: docs/safety.md).
ZOH_GUARD_M = 1e-4
# zoh: h along the checked paths must be ≥ −CHECK_TOL (m² for trunks, m for walls): rounding of
# |x1 − x_o|² at arena scale (~1e-13 m²); 1e-9 m² is 0.7 nm of clearance at r = 0.75 m.
CHECK_TOL = 1e-9


@dataclass(frozen=True, slots=True)
class FilterResult:
    u: tuple[float, float]  # u_CBF, m/s², world frame
    active: int  # constraints active at the answer (0, 1 or 2; 0 when braking)
    h_min: float  # smallest barrier value this tick (m² for trunks, m for walls)
    status: FilterStatus


class Barriers:
    """The obstacles of one layout, in the form the constraints need.

    r_m and wall_offsets are the *checked* barriers (contact surfaces + margin). sampling "zoh"
    needs dt_s (s) and max_accel_mps2 (the brake's deceleration, m/s²).
    """

    def __init__(
        self,
        trees: np.ndarray,
        r_m: float,
        wall_normals: np.ndarray,
        wall_offsets: np.ndarray,
        k1: float,
        k2: float,
        sampling: str = "continuous",
        dt_s: float = 0.0,
        max_accel_mps2: float = np.inf,
        applied: bool = True,
    ):
        if sampling not in SAMPLINGS:
            raise ValueError(f"unknown sampling {sampling!r}")  # the protocol validates it
        self.trees = np.asarray(trees, dtype=float).reshape(-1, 2)  # (n, 2) trunk centres, m
        self.r_m = float(r_m)  # barrier radius: trunk + UAV radius (+ margin)
        self.wall_normals = np.asarray(wall_normals, dtype=float).reshape(-1, 2)  # inward, unit
        self.wall_offsets = np.asarray(wall_offsets, dtype=float)  # n·x1 ≥ offset: inside
        self.k1, self.k2 = float(k1), float(k2)
        self.sampling = sampling
        self.zoh = sampling == "zoh"
        self.dt_s = float(dt_s)
        self.max_accel_mps2 = float(max_accel_mps2)
        if self.zoh and not (self.dt_s > 0 and self.max_accel_mps2 > 0):
            raise ValueError("zoh sampling needs dt_s > 0 and max_accel_mps2 > 0")
        self.guard_m = ZOH_GUARD_M if self.zoh else 0.0
        # the check and its brake guard the command the UAV flies; where u_CBF is only
        # computed (NA, HSC: the haptic cue, the disagreement), it stays the QP's answer
        self.check = self.zoh and applied
        self._tx = np.ascontiguousarray(self.trees[:, 0])
        self._ty = np.ascontiguousarray(self.trees[:, 1])
        self._wall_ax = self.wall_normals[:, 0].copy()
        self._wall_ay = self.wall_normals[:, 1].copy()

    @classmethod
    def from_layout(
        cls,
        layout,
        k1: float,
        k2: float,
        walls: bool = True,
        margin_m: float = 0.0,
        sampling: str = "continuous",
        dt_s: float = 0.0,
        max_accel_mps2: float = np.inf,
        applied: bool = True,
    ) -> Barriers:
        """Barriers of a layout: trunks at r = tree + UAV radius + margin, walls likewise."""
        w, h = layout.arena_m
        inset = wall_inset_m(layout, margin_m)
        if walls:
            normals = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
            offsets = np.array([inset, inset - w, inset, inset - h])
        else:
            normals, offsets = np.zeros((0, 2)), np.zeros(0)
        r = barrier_radius_m(layout, margin_m)
        return cls(
            layout.trees, r, normals, offsets, k1, k2, sampling, dt_s, max_accel_mps2, applied
        )

    @classmethod
    def for_trial(cls, protocol, layout, dt_s: float, applied: bool = True) -> Barriers:
        """The barriers a trial of this protocol flies with, at control period dt_s; applied:
        does the UAV fly u_CBF (SA, HSA)?"""
        c = protocol.control
        return cls.from_layout(
            layout, c.cbf_k1, c.cbf_k2, c.walls_are_barriers, c.cbf_margin_m,
            c.cbf_sampling, dt_s, protocol.plant.max_accel_mps2, applied,
        )  # fmt: skip

    @property
    def count(self) -> int:
        """Barriers (trunks + walls); the QP has `rows` constraints."""
        return len(self.trees) + len(self.wall_offsets)

    @property
    def rows(self) -> int:
        return 2 * self.count if self.zoh else self.count

    def barrier_values(self, pos) -> np.ndarray:
        """h of every checked barrier at pos (m,): m² for trunks, m for walls."""
        px, py = float(pos[0]), float(pos[1])
        h = (px - self._tx) ** 2 + (py - self._ty) ** 2 - self.r_m * self.r_m
        return np.concatenate((h, self._wall_ax * px + self._wall_ay * py - self.wall_offsets))

    def constraints(self, pos, vel):
        """(ax, ay, b, h): the QP's half-planes ax·u0 + ay·u1 ≥ b ((rows,) each: trunks then
        walls, and under zoh the same again for the end of the tick), and h (count,), the
        checked barriers' values (m² for trunks, m for walls).

        Rows are scaled to unit normals (a positive scaling: the same half-planes), so slacks
        are distances in m/s².
        """
        px, py = float(pos[0]), float(pos[1])
        vx, vy = float(vel[0]), float(vel[1])
        k1, k2, g = self.k1, self.k2, self.guard_m
        rq = self.r_m + g
        dx = px - self._tx
        dy = py - self._ty
        dist2 = dx * dx + dy * dy
        dist = np.sqrt(dist2)
        hq = dist2 - rq * rq
        dv, vv = dx * vx + dy * vy, vx * vx + vy * vy
        # c(0) = 2|v|² + 2 d·u + 2 k2 d·v + k1 h:  b = −(2|v|² + 2 k2 d·v + k1 h) / |2d|
        e0 = k1 * hq + (2.0 * k2) * dv + 2.0 * vv
        b = e0 / (-2.0 * dist)
        ax, ay = dx / dist, dy / dist
        nx, ny = self._wall_ax, self._wall_ay
        hw = nx * px + ny * py - (self.wall_offsets + g)
        nv = nx * vx + ny * vy
        ax = np.concatenate((ax, nx))
        ay = np.concatenate((ay, ny))
        b = np.concatenate((b, -(k1 * hw + k2 * nv)))
        if self.zoh:
            T = self.dt_s
            # c(T) ≥ aT·u + eT (the |u|² terms of c(T), all ≥ 0, dropped: docs/safety.md)
            cd, cv = 2.0 + 2.0 * k2 * T + k1 * T * T, T * (6.0 + 3.0 * k2 * T + k1 * T * T)
            tx, ty = cd * dx + cv * vx, cd * dy + cv * vy
            tn = np.hypot(tx, ty)
            eT = e0 + T * (2.0 * k2 * vv + 2.0 * k1 * dv) + (k1 * T * T) * vv
            cw = 1.0 + k2 * T + 0.5 * k1 * T * T
            ax = np.concatenate((ax, tx / tn, nx))
            ay = np.concatenate((ay, ty / tn, ny))
            b = np.concatenate((b, -eT / tn, -(k1 * hw + k2 * nv + k1 * T * nv) / cw))
        return ax, ay, b, self.barrier_values(pos)

    # ---- zoh: the exact check of a command and the brake ---------------------------------
    def brake(self, vel, dt_s: float) -> tuple[float, float]:
        """The brake: u = −min(a_max, |v|/Δt) v/|v| (zoh), u = −v/Δt (continuous)."""
        vx, vy = float(vel[0]), float(vel[1])
        if not self.zoh:
            return -vx / dt_s, -vy / dt_s
        speed = math.hypot(vx, vy)
        if speed == 0.0:
            return 0.0, 0.0
        k = min(self.max_accel_mps2, speed / dt_s) / speed
        return -k * vx, -k * vy

    def braking_length(self, speed: float) -> float:
        """How far the brake, applied from speed (m/s), moves the UAV at most (m)."""
        return speed * speed / (2.0 * self.max_accel_mps2) + 0.5 * speed * self.dt_s

    def tick_is_safe(self, pos, vel, u) -> bool:
        """Does u, held over Δt, keep every checked barrier ≥ −CHECK_TOL along this tick's path
        and along the braking segment from the next state? (zoh; docs/safety.md)"""
        T = self.dt_s
        px, py, vx, vy = float(pos[0]), float(pos[1]), float(vel[0]), float(vel[1])
        u0, u1 = float(u[0]), float(u[1])
        # this tick: x1(sT) = d + s A1 + s² A2, s in [0, 1]
        a1x, a1y, a2x, a2y = vx * T, vy * T, 0.5 * u0 * T * T, 0.5 * u1 * T * T
        qx, qy = px + a1x + a2x, py + a1y + a2y  # the next state
        wx, wy = vx + u0 * T, vy + u1 * T
        speed = math.hypot(wx, wy)
        ell = self.braking_length(speed)
        ex, ey = (wx * ell / speed, wy * ell / speed) if speed > 0 else (0.0, 0.0)
        r2 = self.r_m * self.r_m
        dx, dy = px - self._tx, py - self._ty
        c0 = dx * dx + dy * dy - r2
        c1 = 2.0 * (dx * a1x + dy * a1y)
        c2 = a1x * a1x + a1y * a1y + 2.0 * (dx * a2x + dy * a2y)
        c3 = 2.0 * (a1x * a2x + a1y * a2y)
        c4 = a2x * a2x + a2y * a2y
        bern = np.minimum.reduce(
            [
                c0,
                c0 + c1 / 4.0,
                c0 + c1 / 2.0 + c2 / 6.0,
                c0 + 0.75 * c1 + c2 / 2.0 + c3 / 4.0,
                c0 + c1 + c2 + c3 + c4,
            ]
        )
        if len(bern) and bern.min() < -CHECK_TOL:
            return False
        # the braking segment q + s e, s in [0, 1]: its nearest point to each centre
        fx, fy = qx - self._tx, qy - self._ty
        ee = ex * ex + ey * ey
        s = np.clip(-(fx * ex + fy * ey) / ee, 0.0, 1.0) if ee > 0 else np.zeros_like(fx)
        gx, gy = fx + s * ex, fy + s * ey
        if len(gx) and (gx * gx + gy * gy - r2).min() < -CHECK_TOL:
            return False
        nx, ny, off = self._wall_ax, self._wall_ay, self.wall_offsets
        h0 = nx * px + ny * py - off
        w1 = nx * a1x + ny * a1y
        w2 = nx * a2x + ny * a2y
        walls = np.minimum.reduce(
            [h0, h0 + 0.5 * w1, h0 + w1 + w2, h0 + w1 + w2 + nx * ex + ny * ey]
        )
        return not (len(walls) and walls.min() < -CHECK_TOL)


def _small_qp(r0: float, r1: float, cons: list[tuple[float, float, float]]):
    """Exact argmin ½|u − (r0, r1)|² over at most three half-planes (pure Python floats).

    cons: list of (a0, a1, b) with |a| = 1. Returns (u0, u1, active indices) or None if empty.
    Candidates are the projections onto one line and the corners of two; the feasible one with
    non-negative multipliers is the optimum (KKT is sufficient for this convex QP).
    """
    tol = FEAS_TOL * (1.0 + abs(r0) + abs(r1))
    best: tuple[float, float, float, tuple[int, ...]] | None = None
    n = len(cons)
    for i in range(n):
        a0, a1, b = cons[i]
        s = a0 * r0 + a1 * r1 - b
        if s < 0:  # a violated line: project onto it
            u0, u1 = r0 - s * a0, r1 - s * a1
            if all(c0 * u0 + c1 * u1 - cb >= -tol for c0, c1, cb in cons):
                d = s * s
                if best is None or d < best[0]:
                    best = (d, u0, u1, (i,))
    if best is not None:
        return best[1], best[2], best[3]
    for i in range(n):
        for j in range(i + 1, n):
            a0, a1, bi = cons[i]
            c0, c1, bj = cons[j]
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
            if all(e0 * u0 + e1 * u1 - eb >= -tol for e0, e1, eb in cons):
                d = d0 * d0 + d1 * d1
                if best is None or d < best[0]:
                    best = (d, u0, u1, (i, j))
    return None if best is None else (best[1], best[2], best[3])


MAX_ITERATIONS = 64


def solve_halfplanes(ax: np.ndarray, ay: np.ndarray, b: np.ndarray, u_ref):
    """Exact argmin ½|u − u_ref|² s.t. ax·u0 + ay·u1 ≥ b in 2-D (unit normals (ax, ay)).

    A dual active-set method: start at u_ref; while some constraint is violated, add the most
    violated one to the working set (at most two constraints) and solve that small QP exactly.
    Each step strictly raises the optimum of a QP over a subset of the constraints, so it cannot
    cycle; it stops at a point optimal for a subset and feasible for all, hence optimal. If a
    small QP is empty, so is the whole set.

    Returns ((u0, u1), n_active), or (None, 0) when no u satisfies every constraint.
    """
    r0, r1 = float(u_ref[0]), float(u_ref[1])
    tol = FEAS_TOL * (1.0 + abs(r0) + abs(r1))
    u0, u1 = r0, r1
    working: list[int] = []
    for _ in range(MAX_ITERATIONS):
        slack = ax * u0 + ay * u1 - b
        j = int(slack.argmin())
        sj = float(slack[j])
        if sj >= -tol or j in working:  # feasible (or rounding on the working set itself)
            return (u0, u1), len(working)
        if not working:  # first step: the projection onto the most violated line
            u0, u1 = r0 - sj * float(ax[j]), r1 - sj * float(ay[j])
            working = [j]
            continue
        idx = [*working, j]
        sol = _small_qp(r0, r1, [(float(ax[k]), float(ay[k]), float(b[k])) for k in idx])
        if sol is None:
            return None, 0
        u0, u1 = sol[0], sol[1]
        working = [idx[k] for k in sol[2]]
    return enumerate_halfplanes(np.stack([ax, ay], axis=1), b, np.array([r0, r1]))


def enumerate_halfplanes(An: np.ndarray, bn: np.ndarray, u_ref: np.ndarray):
    """The same optimum by enumeration of every 1- and 2-constraint candidate.

    An (m, 2) unit normals, bn (m,), u_ref (2,). Slower (O(m²) candidates) but without
    iteration; used if the active-set loop ever runs out, and as a reference. Returns
    ((u0, u1), n_active), or (None, 0) when no u satisfies every constraint.
    """
    tol = FEAS_TOL * (1.0 + float(np.abs(u_ref).sum()))
    slack = An @ u_ref - bn
    if (slack >= -tol).all():
        return (float(u_ref[0]), float(u_ref[1])), 0
    cand = [u_ref - slack[k] * An[k] for k in np.flatnonzero(slack < -tol)]
    ok = [c for c in cand if (An @ c - bn >= -tol).all()]
    if ok:
        c = min(ok, key=lambda c: float(((c - u_ref) ** 2).sum()))
        return (float(c[0]), float(c[1])), 1
    best = None
    m = len(bn)
    for i in range(m):
        for j in range(i + 1, m):
            M = np.array([An[i], An[j]])
            if abs(np.linalg.det(M)) < 1e-12:
                continue
            u = np.linalg.solve(M, [bn[i], bn[j]])
            lam = np.linalg.solve(M.T, u - u_ref)
            if (lam >= -tol).all() and (An @ u - bn >= -tol).all():
                d = float(((u - u_ref) ** 2).sum())
                if best is None or d < best[0]:
                    best = (d, u)
    return (None, 0) if best is None else ((float(best[1][0]), float(best[1][1])), 2)


class ExactFilter:
    """The default back end: exact 2-D dual active-set projection (see module docstring)."""

    name = "exact"

    def __init__(self, barriers: Barriers, dt_s: float):
        self.barriers = barriers
        self.dt_s = dt_s

    def __call__(self, pos, vel, u_ref) -> FilterResult:
        ax, ay, b, h = self.barriers.constraints(pos, vel)
        return self.solve(ax, ay, b, float(h.min()) if len(h) else np.inf, pos, vel, u_ref)

    def solve(self, ax, ay, b, h_min, pos, vel, u_ref) -> FilterResult:
        u, active = (
            solve_halfplanes(ax, ay, b, u_ref)
            if len(b)
            else ((float(u_ref[0]), float(u_ref[1])), 0)
        )
        return checked(self.barriers, self.dt_s, u, active, h_min, pos, vel, FilterStatus.SOLVED)


def checked(barriers: Barriers, dt_s, u, active, h_min, pos, vel, status) -> FilterResult:
    """The filter's answer: u if there is one and (zoh, applied) it passes the check, else the
    brake."""
    if u is not None and (not barriers.check or barriers.tick_is_safe(pos, vel, u)):
        return FilterResult((float(u[0]), float(u[1])), active, h_min, status)
    return FilterResult(barriers.brake(vel, dt_s), 0, h_min, FilterStatus.INFEASIBLE)


class OsqpFilter:
    """OSQP 1.x back end, set up once and warm-started; never trusted unchecked.

    Polishing is off: osqp 1.1 prints "Polishing not needed" from C on ticks with no active
    constraint even with verbose=False, and a solver loop must not print.

    Each answer must have status OSQP_SOLVED and satisfy every constraint to CHECK_TOL (m/s²);
    otherwise the exact answer is used and the tick is flagged `solver_failed`.
    """

    name = "osqp"
    CHECK_TOL = 1e-6

    def __init__(self, barriers: Barriers, dt_s: float, eps: float = 1e-6, max_iter: int = 4000):
        import osqp
        from scipy import sparse

        self.exact = ExactFilter(barriers, dt_s)
        self.barriers = barriers
        m = barriers.rows
        # Dense pattern with placeholder ones, so every later Ax update has the same layout
        # (CSC, column-major: column 0 rows 0..m-1, then column 1 — i.e. concat(ax, ay)).
        A = sparse.csc_matrix(
            (np.ones(2 * m), np.tile(np.arange(m), 2), np.array([0, m, 2 * m])), shape=(m, 2)
        )
        self._solver = osqp.OSQP()
        self._solver.setup(
            sparse.csc_matrix(np.eye(2)),
            np.zeros(2),
            A,
            np.zeros(m),
            np.full(m, np.inf),
            verbose=False,
            eps_abs=eps,
            eps_rel=eps,
            polishing=False,
            warm_starting=True,
            max_iter=max_iter,
        )
        self._solved = osqp.SolverStatus.OSQP_SOLVED

    def __call__(self, pos, vel, u_ref) -> FilterResult:
        ax, ay, b, h = self.barriers.constraints(pos, vel)
        h_min = float(h.min()) if len(h) else np.inf
        self._solver.update(q=-np.asarray(u_ref, dtype=float), l=b, Ax=np.concatenate((ax, ay)))
        res = self._solver.solve(raise_error=False)
        if res.info.status_val == self._solved and res.x is not None:
            u0, u1 = float(res.x[0]), float(res.x[1])
            slack = ax * u0 + ay * u1 - b
            if slack.min() >= -self.CHECK_TOL:
                active = min(int((slack <= self.CHECK_TOL).sum()), 2)
                return checked(self.barriers, self.exact.dt_s, (u0, u1), active, h_min, pos,
                               vel, FilterStatus.SOLVED)  # fmt: skip
        exact = self.exact.solve(ax, ay, b, h_min, pos, vel, u_ref)
        infeasible = exact.status is FilterStatus.INFEASIBLE
        status = FilterStatus.INFEASIBLE if infeasible else FilterStatus.SOLVER_FAILED
        return FilterResult(exact.u, exact.active, h_min, status)


def make_filter(kind: str, barriers: Barriers, dt_s: float):
    if kind == "exact":
        return ExactFilter(barriers, dt_s)
    if kind == "osqp":
        return OsqpFilter(barriers, dt_s)
    raise ValueError(f"unknown filter {kind!r}")  # the protocol validates this earlier
