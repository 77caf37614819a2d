"""The safety filter against a brute-force enumeration of active sets, OSQP, and closed forms."""

import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hsastudy.engine import cbf
from hsastudy.study.layout import generate_layout
from hsastudy.vocab import FilterStatus


def brute_force_qp(A: np.ndarray, b: np.ndarray, u_ref: np.ndarray, tol=1e-9):
    """argmin ½|u − u_ref|² s.t. A u ≥ b by trying every active set of size 0, 1 and 2.

    A test helper, written independently of the module: every candidate solves the KKT
    equations of its active set (all at once, numpy.linalg.solve on stacked 2x2 systems); the
    feasible one with non-negative multipliers is optimal, and the closest is returned.
    Returns None when no candidate is feasible (the constraint set is empty).
    """
    scale = tol * (1 + np.abs(u_ref).sum())
    norms = np.linalg.norm(A, axis=1)

    def feasible(U):  # (k, 2) -> (k,)
        return (U @ A.T - b >= -scale * norms - 1e-12).all(axis=1)

    if feasible(u_ref[None])[0]:
        return u_ref
    viol = b - A @ u_ref
    singles = u_ref + (viol / norms**2)[:, None] * A
    ok = (viol >= 0) & feasible(singles)
    if ok.any():
        cands = singles[ok]
    else:
        i, j = np.array(list(itertools.combinations(range(len(b)), 2))).reshape(-1, 2).T
        M = np.stack([A[i], A[j]], axis=1)  # (k, 2, 2): rows a_i, a_j
        with np.errstate(all="ignore"):
            det = np.linalg.det(M)
        keep = np.abs(det) > 1e-12 * norms[i] * norms[j]
        if not keep.any():
            return None
        M, i, j = M[keep], i[keep], j[keep]
        U = np.linalg.solve(M, np.stack([b[i], b[j]], axis=1)[..., None])[..., 0]
        lam = np.linalg.solve(np.transpose(M, (0, 2, 1)), (U - u_ref)[..., None])[..., 0]
        ok = (lam >= -scale).all(axis=1) & feasible(U)
        if not ok.any():
            return None
        cands = U[ok]
    return cands[np.argmin(((cands - u_ref) ** 2).sum(axis=1))]


def _solve(A, b, u_ref):
    n = np.linalg.norm(A, axis=1)
    u, _ = cbf.solve_halfplanes(A[:, 0] / n, A[:, 1] / n, b / n, u_ref)
    return None if u is None else np.array(u)


halfplanes = st.integers(1, 8).flatmap(
    lambda m: st.tuples(
        st.lists(
            st.tuples(st.floats(-1, 1), st.floats(-1, 1)).filter(
                lambda a: a[0] ** 2 + a[1] ** 2 > 1e-2
            ),
            min_size=m,
            max_size=m,
        ),
        st.lists(st.floats(-50, 50), min_size=m, max_size=m),
        st.tuples(st.floats(-300, 300), st.floats(-300, 300)),
    )
)


@settings(max_examples=500, deadline=None)
@given(halfplanes)
def test_exact_equals_brute_force_on_random_halfplanes(problem):
    A, b, u_ref = np.array(problem[0]), np.array(problem[1]), np.array(problem[2])
    n = np.linalg.norm(A, axis=1)
    cross = np.abs(A[:, None, 0] * A[None, :, 1] - A[:, None, 1] * A[None, :, 0]) / np.outer(n, n)
    # Nearly parallel lines (0 < angle < 1e-3 rad) make the corner ill-conditioned: a 1e-9
    # feasibility tolerance then moves the optimum by tol/angle, so neither answer is "the" one.
    assume(((cross > 1e-3) | (cross == 0) | np.eye(len(b), dtype=bool)).all())
    expected = brute_force_qp(A, b, u_ref)
    got = _solve(A, b, u_ref)
    if expected is None:
        assert got is None
    else:
        assert got is not None
        np.testing.assert_allclose(got, expected, atol=1e-9 * (1 + np.abs(u_ref).sum()))


def random_states(protocol, n, seed):
    """Random UAV states in the free space of real layouts, with random (often unsafe) commands."""
    rng = np.random.default_rng(seed)
    layouts = [generate_layout(s, protocol) for s in range(8)]
    r = protocol.contact_radius_m
    for k in range(n):
        layout = layouts[k % len(layouts)]
        while True:
            pos = rng.uniform([0.3, 0.3], [24.7, 14.7])
            if np.min(np.linalg.norm(layout.trees - pos, axis=1)) > r + 1e-3:
                break
        vel = rng.normal(0, 1.5, 2)
        u_ref = rng.normal(0, 150, 2)
        yield layout, pos, vel, u_ref


def _sweep(protocol, n, seed):
    barriers = {}
    for layout, pos, vel, u_ref in random_states(protocol, n, seed):
        B = barriers.setdefault(id(layout), cbf.Barriers.from_layout(layout, 4.0, 4.0))
        ax, ay, b, _ = B.constraints(pos, vel)
        A = np.stack([ax, ay], axis=1)
        expected = brute_force_qp(A, b, u_ref)
        got, _ = cbf.solve_halfplanes(ax, ay, b, u_ref)
        if expected is None:
            assert got is None
        else:
            np.testing.assert_allclose(got, expected, atol=1e-9 * (1 + np.abs(u_ref).sum()))


def test_exact_equals_brute_force_on_layouts_sample(protocol):
    _sweep(protocol, 2_000, seed=1)


@pytest.mark.slow
def test_exact_equals_brute_force_on_layouts_100k(protocol):
    _sweep(protocol, 100_000, seed=2)


@given(st.floats(-3, 3), st.floats(-3, 3))
def test_safe_command_is_returned_unchanged(vx, vy):
    barriers = cbf.Barriers(np.array([[10.0, 10.0]]), 0.75, np.zeros((0, 2)), np.zeros(0), 4, 4)
    f = cbf.ExactFilter(barriers, 0.01)
    u_ref = np.array([vx, vy])  # far from the only trunk, slow: every constraint holds
    res = f(np.array([2.0, 2.0]), np.array([0.1, 0.0]), u_ref)
    assert res.u == (vx, vy) and res.active == 0 and res.status == FilterStatus.SOLVED


def test_single_trunk_closed_form():
    """Head-on at a trunk: the constraint 2|v|² + 2 d·u + k1 h + 2 k2 d·v ≥ 0 in one dimension."""
    barriers = cbf.Barriers(np.array([[5.0, 0.0]]), 0.75, np.zeros((0, 2)), np.zeros(0), 4.0, 4.0)
    pos, vel = np.array([3.0, 0.0]), np.array([2.0, 0.0])
    res = cbf.ExactFilter(barriers, 0.01)(pos, vel, np.array([100.0, 0.0]))
    d, h = -2.0, 2.0**2 - 0.75**2
    # 2*4 + 2*d*u + 4*h + 2*4*d*2 = 0  ->  u = (8 + 4h - 32) / 4
    u_max = (2 * 4 + 4 * h + 2 * 4 * d * 2) / (-2 * d)
    assert res.u[0] == pytest.approx(u_max, abs=1e-12) and res.u[1] == pytest.approx(0, abs=1e-12)
    assert res.active == 1 and res.h_min == pytest.approx(h)


def test_infeasible_gives_braking():
    # Outside two walls that face each other (x >= 1 and x <= 0): they push u both ways.
    normals = np.array([[1.0, 0.0], [-1.0, 0.0]])
    barriers = cbf.Barriers(np.zeros((0, 2)), 0.75, normals, np.array([1.0, 0.0]), 4.0, 4.0)
    f = cbf.ExactFilter(barriers, 0.01)
    pos, vel = np.array([0.5, 0.0]), np.array([0.3, -0.4])
    ax, ay, b, _ = barriers.constraints(pos, vel)
    assert brute_force_qp(np.stack([ax, ay], 1), b, np.zeros(2)) is None
    res = f(pos, vel, np.array([1.0, 1.0]))
    assert res.status == FilterStatus.INFEASIBLE and res.u == pytest.approx((-30.0, 40.0))


def test_osqp_agrees_where_it_reports_solved(protocol):
    layout = generate_layout(3, protocol)
    B = cbf.Barriers.from_layout(layout, 4.0, 4.0)
    exact = cbf.ExactFilter(B, 0.01)
    osqp_filter = cbf.OsqpFilter(B, 0.01, eps=1e-9, max_iter=20000)
    solved = 0
    for _, pos, vel, u_ref in random_states(protocol, 300, seed=5):
        a, o = exact(pos, vel, u_ref), osqp_filter(pos, vel, u_ref)
        if o.status == FilterStatus.SOLVED:
            solved += 1
            np.testing.assert_allclose(o.u, a.u, atol=1e-4 * (1 + np.abs(u_ref).sum()))
        else:  # never unchecked: the exact answer replaces it
            assert o.u == a.u
    assert solved > 100
