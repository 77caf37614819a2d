"""The CBF safety filter: second-order exponential barriers for trunks and walls, and the QP.

For the double integrator x1' = x2, x2' = u, each barrier h gives one half-plane constraint on u
(paper, eq. CBF-QP):  Lf²h + LgLf h · u + k1 h + k2 Lf h ≥ 0, written here as  a · u ≥ b.

- trunk o:  h = |x1 − x_o|² − r²,  Lf h = 2 (x1 − x_o)·x2,  Lf²h = 2 |x2|²,  LgLf h = 2 (x1 − x_o)
- wall:     h = n·x1 − c (n the inward normal, c = wall offset + UAV radius),  Lf h = n·x2,
            Lf²h = 0,  LgLf h = n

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
the filter returns the **braking** command u = −x2/Δt (the ideal plant stops in one tick; with
x2 = 0 every trunk constraint reduces to 2(x1 − x_o)·u + k1 h ≥ 0, which u = 0 satisfies, so
the next tick is feasible again) and flags the tick `infeasible`.

Trees are never pruned: with unbounded u a distant trunk's constraint can still bind.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hsastudy.vocab import FilterStatus

FEAS_TOL = 1e-9  # relative: a·u − b ≥ −FEAS_TOL (1 + |b|) counts as satisfied


@dataclass(frozen=True, slots=True)
class FilterResult:
    u: tuple[float, float]  # u_CBF, m/s², world frame
    active: int  # constraints active at the answer (0, 1 or 2; 0 when braking)
    h_min: float  # smallest barrier value this tick (m² for trunks, m for walls)
    status: FilterStatus


class Barriers:
    """The obstacles of one layout, in the form the constraints need."""

    def __init__(
        self,
        trees: np.ndarray,
        r_m: float,
        wall_normals: np.ndarray,
        wall_offsets: np.ndarray,
        k1: float,
        k2: float,
    ):
        self.trees = np.asarray(trees, dtype=float).reshape(-1, 2)  # (n, 2) trunk centres, m
        self.r_m = float(r_m)  # barrier radius: trunk + UAV radius
        self.wall_normals = np.asarray(wall_normals, dtype=float).reshape(-1, 2)  # inward, unit
        self.wall_offsets = np.asarray(wall_offsets, dtype=float)  # n·x1 ≥ offset: inside
        self.k1, self.k2 = float(k1), float(k2)
        self._tx = np.ascontiguousarray(self.trees[:, 0])
        self._ty = np.ascontiguousarray(self.trees[:, 1])
        self._walls = [
            (float(n[0]), float(n[1]), float(c))
            for n, c in zip(self.wall_normals, self.wall_offsets, strict=True)
        ]
        self._wall_ax = self.wall_normals[:, 0].copy()
        self._wall_ay = self.wall_normals[:, 1].copy()

    @classmethod
    def from_layout(
        cls, layout, k1: float, k2: float, walls: bool = True, margin_m: float = 0.0
    ) -> Barriers:
        """Barriers of a layout: trunks at r = tree + UAV radius + margin, walls likewise.

        margin_m keeps the barriers outside the contact surface, so the sampled-data error of a
        CBF enforced only at the ticks cannot reach the trunk.
        """
        w, h = layout.arena_m
        inset = layout.uav_radius_m + margin_m
        if walls:
            normals = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
            offsets = np.array([inset, inset - w, inset, inset - h])
        else:
            normals, offsets = np.zeros((0, 2)), np.zeros(0)
        r = layout.tree_radius_m + layout.uav_radius_m + margin_m
        return cls(layout.trees, r, normals, offsets, k1, k2)

    @property
    def count(self) -> int:
        return len(self.trees) + len(self.wall_offsets)

    def constraints(self, pos, vel):
        """(ax, ay, b, h), each (m,): the half-planes ax·u0 + ay·u1 ≥ b, trunks then walls.

        Rows are scaled to unit normals (a positive scaling: the same half-planes), so slacks
        are distances in m/s². h is the barrier value (m² for trunks, m for walls).
        """
        px, py = float(pos[0]), float(pos[1])
        vx, vy = float(vel[0]), float(vel[1])
        k1, k2 = self.k1, self.k2
        dx = px - self._tx
        dy = py - self._ty
        dist2 = dx * dx + dy * dy
        dist = np.sqrt(dist2)
        h = dist2 - self.r_m * self.r_m
        # b = −(Lf²h + k1 h + k2 Lf h) with Lf h = 2 d·v, Lf²h = 2|v|², divided by |2d|.
        b = (k1 * h + (2.0 * k2) * (dx * vx + dy * vy) + 2.0 * (vx * vx + vy * vy)) / (-2.0 * dist)
        ax, ay = dx / dist, dy / dist
        if self._walls:
            hw = [n0 * px + n1 * py - c for n0, n1, c in self._walls]
            bw = [
                -(k1 * hh + k2 * (n0 * vx + n1 * vy))
                for hh, (n0, n1, _) in zip(hw, self._walls, strict=True)
            ]
            ax = np.concatenate((ax, self._wall_ax))
            ay = np.concatenate((ay, self._wall_ay))
            b = np.concatenate((b, bw))
            h = np.concatenate((h, hw))
        return ax, ay, b, h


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
        return self.solve(ax, ay, b, float(h.min()) if len(h) else np.inf, vel, u_ref)

    def solve(self, ax, ay, b, h_min, vel, u_ref) -> FilterResult:
        u, active = (
            solve_halfplanes(ax, ay, b, u_ref)
            if len(b)
            else ((float(u_ref[0]), float(u_ref[1])), 0)
        )
        if u is None:  # braking: the ideal plant stops in one tick
            brake = (-float(vel[0]) / self.dt_s, -float(vel[1]) / self.dt_s)
            return FilterResult(brake, 0, h_min, FilterStatus.INFEASIBLE)
        return FilterResult(u, active, h_min, FilterStatus.SOLVED)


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
        m = barriers.count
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
                return FilterResult((u0, u1), active, h_min, FilterStatus.SOLVED)
        exact = self.exact.solve(ax, ay, b, h_min, vel, u_ref)
        infeasible = exact.status is FilterStatus.INFEASIBLE
        status = FilterStatus.INFEASIBLE if infeasible else FilterStatus.SOLVER_FAILED
        return FilterResult(exact.u, exact.active, h_min, status)


def make_filter(kind: str, barriers: Barriers, dt_s: float):
    if kind == "exact":
        return ExactFilter(barriers, dt_s)
    if kind == "osqp":
        return OsqpFilter(barriers, dt_s)
    raise ValueError(f"unknown filter {kind!r}")  # the protocol validates this earlier
