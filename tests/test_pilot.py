"""The synthetic participant: its parts obey their physics, and the study's pattern emerges."""

import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.engine import arrays, kernel_pilot, sim
from hsastudy.engine.reference import ReferenceEngine
from hsastudy.inputs.pilot import Skill, SyntheticPilot, _grid_path, draw_skill, plan_route
from hsastudy.inputs.pilot_reference import ReferencePilot
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.layout import generate_layout
from hsastudy.vocab import Outcome
from tests.helpers import PROTOCOL_PATH


def test_route_keeps_the_planned_clearance(protocol):
    layout = generate_layout(5, protocol)
    legs = plan_route(layout, margin_m=0.2)
    assert sorted(k for k, _ in legs) == [0, 1, 2, 3]
    clear = 0.5 + 0.25 + 0.2
    for _, path in legs:
        for a, b in zip(path[:-1], path[1:], strict=True):  # sample every segment densely
            for t in np.linspace(0, 1, 50):
                q = a + t * (b - a)
                # the leg's ends are the start and targets, placed >= 1.5 m from trunk centres
                assert np.hypot(*(layout.trees - q).T).min() >= clear - 0.15


@given(
    st.lists(st.lists(st.booleans(), min_size=9, max_size=9), min_size=2, max_size=14),
    st.data(),
)
def test_grid_path_is_a_shortest_path(grid, data):
    """The compiled A* finds a path as short as scipy's Dijkstra on the same 8-connected grid
    (steps of 1 and sqrt 2), made of steps between free neighbours; [dst] when unreachable."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    free = np.array(grid, dtype=bool)
    nx, ny = free.shape
    cells = np.flatnonzero(free)
    if len(cells) == 0:
        return
    src = data.draw(st.sampled_from(cells.tolist()))
    dst = data.draw(st.sampled_from(cells.tolist()))
    rows, cols, weights = [], [], []
    for c in cells:
        i, j = divmod(int(c), ny)
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            a, b = i + di, j + dj
            if 0 <= a < nx and 0 <= b < ny and free[a, b]:
                rows.append(c), cols.append(a * ny + b), weights.append(math.hypot(di, dj))
    graph = coo_matrix((weights, (rows, cols)), shape=(nx * ny, nx * ny)).tocsr()
    shortest = dijkstra(graph, directed=False, indices=src)[dst]
    path = _grid_path(free, src, dst)
    if not np.isfinite(shortest):
        assert path.tolist() == [dst]
        return
    assert path[0] == src and path[-1] == dst and free.ravel()[path].all()
    i, j = np.divmod(path, ny)
    steps = np.abs(np.diff(i)), np.abs(np.diff(j))
    assert (np.maximum(*steps) == 1).all()
    assert np.hypot(*steps).sum() == pytest.approx(shortest, rel=1e-12)


def test_arm_settles_at_force_over_stiffness(protocol):
    """A constant force F deflects the hand's stylus by F / k_arm (static compliance)."""
    skill = Skill(2.0, 1.0, 0.2, 0.0, 0.2, 50.0, 0.0)
    layout = generate_layout(1, protocol)
    reference = ReferencePilot(protocol, layout, skill, seed=0)
    for _ in range(300):  # 3 s of a constant 1 N push to the right, 0.5 N toward the user
        x, z = reference._arm_step(1.0, 0.5)
    assert (x, z) == pytest.approx((1.0 / 50.0, 0.5 / 50.0), rel=1e-3)
    pilot, engine = (
        SyntheticPilot(protocol, layout, skill, seed=0),
        sim.Engine(protocol, layout, protocol.condition("NA")),
    )
    for _ in range(300):
        pilot.feel((1.0, 0.0, 0.5))
        pilot.next_sample(engine)
    arm = pilot.state[kernel_pilot.PS_ARM : kernel_pilot.PS_ARM + 2]
    np.testing.assert_allclose(arm, (x, z), rtol=0, atol=1e-15)  # the same arm, compiled


def test_the_compiled_pilot_is_the_reference_pilot(protocol):
    """Fed the same states and forces, the compiled pilot's samples and its state, every field
    by name, equal the reference's (the motor noise drawn in blocks is the same stream as two
    draws per tick)."""
    worst, ticks, states = 0.0, 0, ([], [])
    for seed in range(3):
        layout = generate_layout(seed, protocol)
        skill = draw_skill(protocol, seed)
        for cond in ("NA", "HSA"):
            engine = ReferenceEngine(protocol, layout, protocol.condition(cond))
            ref = ReferencePilot(protocol, layout, skill, seed)
            comp = SyntheticPilot(protocol, layout, skill, seed)
            while not engine.done:
                a, b = ref.next_sample(engine), comp.next_sample(engine)
                assert a.buttons == b.buttons
                worst = max(worst, abs(a.x_m - b.x_m), abs(a.z_m - b.z_m))
                states[0].append(comp.state.copy())
                states[1].append(ref.kernel_state())
                tick, _ = engine.step(a)
                ref.feel(tick.force_n)
                comp.feel(tick.force_n)
                ticks += 1
    compiled, reference = np.array(states[0]), np.array(states[1])
    ps = arrays.PILOT_STATE
    for name in ps.names:  # the state after each sample, field by field by name
        at = slice(ps[name], ps[name] + ps.width(name))
        worst = max(worst, float(np.abs(compiled[:, at] - reference[:, at]).max()))
    assert ticks > 5000 and worst <= 1e-12


def test_skills_are_seeded_and_differ(protocol):
    a, b = draw_skill(protocol, 1), draw_skill(protocol, 2)
    assert a == draw_skill(protocol, 1) and a != b
    assert a.for_trial(1) == a
    # practice: speed x (1 + learning x (trial - 1)); a drawn learning is clipped at 0 (no
    # forgetting), so some pilots (about 3 % at the shipped 0.0259 ± 0.0142; seed 1) never learn
    skills = [draw_skill(protocol, s) for s in range(1, 41)]
    for k in skills:
        assert k.learning >= 0
        assert k.for_trial(16).speed_mps == pytest.approx(k.speed_mps * (1 + 15 * k.learning))
    assert sum(k.learning > 0 for k in skills) >= 35


def _mini_study(seed: int, participants: int = 2, trials: int = 3):
    p = protocol_mod.load(PROTOCOL_PATH)
    rng = np.random.default_rng(seed)
    out = {c: {"crash": 0, "dis": []} for c in p.condition_names}
    for _ in range(participants):
        skill = draw_skill(p, int(rng.integers(1 << 30)))
        for trial in range(trials):
            layout = generate_layout(int(rng.integers(1 << 30)), p)
            for c in p.condition_names:
                e = sim.Engine(p, layout, p.condition(c))
                pilot = SyntheticPilot(p, layout, skill.for_trial(trial + 1), seed=trial)
                dis = 0.0
                while not e.done:
                    tick, _ = e.step(pilot.next_sample(e))
                    pilot.feel(tick.force_n)
                    dis += math.hypot(tick.u_ref[0] - tick.u_cbf[0], tick.u_ref[1] - tick.u_cbf[1])
                out[c]["crash"] += e.outcome == Outcome.CRASH
                if e.outcome == Outcome.SUCCESS:
                    out[c]["dis"].append(dis / e.tick_index)
    return out


def test_the_papers_pattern_emerges_from_the_physics():
    """Six seeds of 2 pilots x 3 layouts, every layout flown under all four conditions: NA fails
    more than HSC (pooled: a 6-trial mini-study is too small for the direction to hold in each);
    SA and HSA never fail; HSA disagrees less than SA in every seed. Nothing in the pilot knows
    the condition: only the force it feels differs."""
    with ProcessPoolExecutor(2) as pool:
        studies = list(pool.map(_mini_study, range(1, 7)))
    assert sum(s["NA"]["crash"] for s in studies) > sum(s["HSC"]["crash"] for s in studies)
    for s in studies:
        assert s["SA"]["crash"] == 0 and s["HSA"]["crash"] == 0
        assert np.mean(s["HSA"]["dis"]) < np.mean(s["SA"]["dis"])
