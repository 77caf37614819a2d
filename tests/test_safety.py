"""The guarantee: with the ideal plant, SA and HSA never touch a trunk or a wall, for any input.

Checked after every tick on the true state: the clearance |x1 − x_o| − r to every trunk and the
distance of the disc to every wall is ≥ −TOL_M, TOL_M = 1e-9 m (the engine's CONTACT_TOL_M:
the filter holds a pushing UAV at the surface asymptotically, so rounding reaches it).
The adversaries ignore the force (a stiff hand), so HSA moves exactly as SA; under NA the same
inputs do hit trunks, which shows the adversaries are real.
"""

import math
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from hsastudy.engine import sim
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.layout import generate_layout
from hsastudy.vocab import Outcome
from tests.helpers import PROTOCOL_PATH

TOL_M = sim.CONTACT_TOL_M
FULL = 0.05  # stylus deflection, m: far past the 3 m/s cap
ADVERSARIES = ("aim", "random_walk", "spin")


def _aim(e, rng, k):
    """Full deflection straight at the nearest trunk (or wall), re-aimed every tick."""
    d = e.barriers.trees - e.pos
    dist = np.hypot(d[:, 0], d[:, 1])
    i = int(np.argmin(dist))
    wx, wy = d[i]
    walls = [(-e.pos[0], 0.0), (25.0 - e.pos[0], 0.0), (0.0, -e.pos[1]), (0.0, 15.0 - e.pos[1])]
    wall = min(walls, key=lambda w: abs(w[0]) + abs(w[1]))
    if abs(wall[0]) + abs(wall[1]) < dist[i] - 0.75:
        wx, wy = wall
    c, s = math.cos(e.yaw), math.sin(e.yaw)
    fwd, left = c * wx + s * wy, -s * wx + c * wy
    n = math.hypot(fwd, left) or 1.0
    return sim.Sample(-FULL * left / n, 0.0, -FULL * fwd / n, 0)


def _random_walk(e, rng, k, state={}):  # noqa: B006  (per-process scratch)
    x, z = state.get(id(e), (0.0, 0.0))
    x, z = np.clip([x + rng.normal(0, 0.004), z + rng.normal(0, 0.004)], -FULL, FULL)
    state[id(e)] = (x, z)
    return sim.Sample(float(x), 0.0, float(z), int(rng.integers(0, 4)))


def _spin(e, rng, k):
    """Full deflection forward while spinning, direction flipping every few seconds."""
    button = sim.YAW_CCW if (k * e.dt) % 6 < 3 else sim.YAW_CW
    return sim.Sample(0.0, 0.0, -FULL, button)


POLICIES = {"aim": _aim, "random_walk": _random_walk, "spin": _spin}


def adversarial_run(
    seed: int, condition: str, adversary: str, dt: float, duration_s: float, protocol=None
):
    """(min clearance over ticks in m, contact ticks, outcome) of one adversarial flight."""
    p = protocol or protocol_mod.load(PROTOCOL_PATH)
    layout = generate_layout(seed, p)
    e = sim.Engine(p, layout, p.condition(condition), dt_s=dt, plant="ideal")
    rng = np.random.default_rng(seed)
    policy = POLICIES[adversary]
    tx, ty = layout.trees[:, 0], layout.trees[:, 1]
    r = p.barrier_radius_m
    lo, hi = 0.25, np.array([25.0 - 0.25, 15.0 - 0.25])
    h_min, contacts = np.inf, 0
    for k in range(int(round(duration_s / dt))):
        tick, _ = e.step(policy(e, rng, k))
        px, py = tick.pos_m
        h_tree = float(np.sqrt(((px - tx) ** 2 + (py - ty) ** 2).min()) - r)
        h_wall = float(min(px - lo, py - lo, hi[0] - px, hi[1] - py))
        h_min = min(h_min, h_tree, h_wall)
        contacts += tick.contact or tick.wall_contact
        if e.done:
            break
    return h_min, contacts, e.outcome


def _runs(seeds, dt, duration_s, condition, adversaries=ADVERSARIES):
    return [
        (s, a, *adversarial_run(s, condition, a, dt, duration_s))
        for s in seeds
        for a in adversaries
    ]


@pytest.mark.parametrize("condition", ["SA", "HSA"])
@pytest.mark.parametrize(
    ("dt", "seeds", "duration_s"), [(0.01, range(6), 10.0), (0.001, range(2), 3.0)]
)
def test_assisted_never_touches_sample(condition, dt, seeds, duration_s):
    for seed, adversary, h_min, contacts, outcome in _runs(seeds, dt, duration_s, condition):
        assert h_min >= -TOL_M, (seed, adversary, h_min)
        assert contacts == 0 and outcome != Outcome.CRASH, (seed, adversary)


@pytest.mark.parametrize("dt", [0.01, 0.001])
def test_unassisted_adversaries_do_hit(dt):
    runs = _runs(range(3), dt, 10.0 if dt == 0.01 else 3.0, "NA", ("aim",))
    if dt == 0.01:
        runs += _runs(range(3), dt, 20.0, "NA", ("spin", "random_walk"))
    for seed, adversary, _, contacts, outcome in runs:
        assert contacts > 0 or outcome == Outcome.CRASH, (seed, adversary)


def test_hsa_moves_exactly_as_sa_for_force_blind_input(protocol):
    p = protocol
    layout = generate_layout(11, p)
    engines = [sim.Engine(p, layout, p.condition(c)) for c in ("SA", "HSA")]
    rng = np.random.default_rng(0)
    for k in range(500):
        sample = _aim(engines[0], rng, k)
        a, b = (e.step(sample)[0] for e in engines)
        assert a.pos_m == b.pos_m and a.u_cbf == b.u_cbf
    assert b.force_n != a.force_n  # but HSA's stylus feels the disagreement


def _sweep_chunk(args):
    seeds, dt, duration_s = args
    worst = (np.inf, None)
    for seed in seeds:
        adversary = ADVERSARIES[seed % 3]
        h_min, contacts, outcome = adversarial_run(seed, "SA", adversary, dt, duration_s)
        if contacts or outcome == Outcome.CRASH or h_min < worst[0]:
            worst = min(
                worst, (h_min if not contacts else -np.inf, (seed, adversary)), key=lambda w: w[0]
            )
    return worst


@pytest.mark.slow
@pytest.mark.parametrize("dt", [0.01, 0.001])
def test_assisted_never_touches_1000_layouts_60s(dt):
    """1,000 random layouts x 60 s, each under one adversary in turn (SA; HSA moves the same)."""
    n = int(os.environ.get("HSA_SAFETY_LAYOUTS", "1000"))
    workers = os.cpu_count() or 1
    chunks = [(range(i, n, workers * 8), dt, 60.0) for i in range(workers * 8)]
    with ProcessPoolExecutor(workers) as pool:
        results = list(pool.map(_sweep_chunk, chunks))
    h_min, where = min(results, key=lambda w: w[0])
    assert h_min >= -TOL_M, where


@pytest.mark.parametrize(("k1", "k2"), [(64.0, 12.0), (16.0, 4.0)])
def test_gains_with_complex_roots_let_the_adversaries_through(protocol, k1, k2):
    """Why the protocol rules demand k2^2 >= 4 k1: with complex roots of s^2 + k2 s + k1, h
    overshoots through zero and SA touches trunks; the real-root gains shipped (and k1 = k2 = 4)
    hold every flight at the 2 mm margin."""
    import dataclasses

    def runs(k1, k2):
        gains = dataclasses.replace(protocol.control, cbf_k1=k1, cbf_k2=k2)  # (past the rules)
        p = dataclasses.replace(protocol, control=gains)
        return [adversarial_run(s, "SA", a, 0.01, 10.0, p) for s in range(3) for a in ADVERSARIES]

    assert k2 * k2 < 4 * k1
    assert sum(contacts for _, contacts, _ in runs(k1, k2)) > 0
    for real in ((protocol.control.cbf_k1, protocol.control.cbf_k2), (4.0, 4.0)):
        assert all(h >= -TOL_M and contacts == 0 for h, contacts, _ in runs(*real)), real
