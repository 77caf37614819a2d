"""The compiled tick against its pure-Python reference: filter, engine, whole trials."""

import numpy as np
import pytest

from hsastudy.analysis.metrics import log_metrics
from hsastudy.batch.simulate import fly_trial
from hsastudy.engine import arrays, cbf, kernel_filter, sim
from hsastudy.engine.reference import ReferenceEngine
from hsastudy.inputs.pilot import SyntheticPilot, draw_skill
from hsastudy.logs.mcaplog import TrialLogWriter, read_trial
from hsastudy.records import TICK_FIELDS
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.layout import generate_layout
from hsastudy.vocab import FilterStatus
from tests.helpers import protocol_text_with, random_states


def _compiled_filter(B, pos, vel, u_ref, dt=0.01):
    return kernel_filter.exact_filter(
        float(pos[0]), float(pos[1]), float(vel[0]), float(vel[1]), float(u_ref[0]),
        float(u_ref[1]), *kernel_filter.filter_arrays(B, dt), *kernel_filter.scratch(B.count),
    )  # fmt: skip


ZOH = {"sampling": "zoh", "dt_s": 0.01, "max_accel_mps2": 20.0}


@pytest.mark.parametrize("sampling", [{}, ZOH], ids=["continuous", "zoh"])
def test_the_compiled_filter_is_the_reference_on_held_out_states(protocol, sampling):
    """Random states in real layouts (often unsafe commands, many corners of two constraints;
    under zoh many answers that fail the check, and brake)."""
    seen = {0: 0, 1: 0, 2: 0, "infeasible": 0}
    barriers = {}
    for layout, pos, vel, u_ref in random_states(protocol, 3000, seed=11):
        B = barriers.setdefault(id(layout), cbf.Barriers.from_layout(layout, 4.0, 4.0, **sampling))
        ref = cbf.ExactFilter(B, 0.01)(pos, vel, u_ref)
        u0, u1, active, h_min, status = _compiled_filter(B, pos, vel, u_ref)
        scale = 1.0 + np.abs(u_ref).sum()
        assert abs(u0 - ref.u[0]) <= 1e-12 * scale and abs(u1 - ref.u[1]) <= 1e-12 * scale
        assert active == ref.active and abs(h_min - ref.h_min) <= 1e-12 * (1 + abs(ref.h_min))
        assert (status == kernel_filter.INFEASIBLE) == (ref.status == FilterStatus.INFEASIBLE)
        seen["infeasible" if status == kernel_filter.INFEASIBLE else active] += 1
    # and states inside two overlapping barriers (after a contact): where no command is safe,
    # both brake
    rng = np.random.default_rng(12)
    trees = np.array([[5.0, 5.0], [6.0, 5.0], [5.5, 5.8]])
    B = cbf.Barriers(trees, 0.75, np.zeros((0, 2)), np.zeros(0), 4.0, 4.0, **sampling)
    for _ in range(1000):
        pos = np.array([5.5, 5.2]) + rng.normal(0, 0.15, 2)
        vel, u_ref = rng.normal(0, 2.0, 2), rng.normal(0, 200, 2)
        ref = cbf.ExactFilter(B, 0.01)(pos, vel, u_ref)
        u0, u1, active, _, status = _compiled_filter(B, pos, vel, u_ref)
        assert (status == kernel_filter.INFEASIBLE) == (ref.status == FilterStatus.INFEASIBLE)
        np.testing.assert_allclose((u0, u1), ref.u, rtol=0, atol=1e-12 * (1 + np.abs(u_ref).sum()))
        seen["infeasible" if status == kernel_filter.INFEASIBLE else active] += 1
    assert seen[2] > 100 and seen[1] > 100 and seen["infeasible"] > 10, seen


def test_the_compiled_filter_brakes_where_no_command_is_safe():
    normals = np.array([[1.0, 0.0], [-1.0, 0.0]])  # x >= 1 and x <= 0: empty
    B = cbf.Barriers(np.zeros((0, 2)), 0.75, normals, np.array([1.0, 0.0]), 4.0, 4.0)
    u0, u1, active, _, status = _compiled_filter(B, (0.5, 0.0), (0.3, -0.4), (1.0, 1.0))
    assert status == kernel_filter.INFEASIBLE and (u0, u1) == pytest.approx((-30.0, 40.0))
    assert active == 0


def _sync(c, r):
    """Put the reference engine's state into the compiled one (field by field, by name)."""
    c.state[:], c.insp[:] = r.kernel_state()


def _assert_same(name: str, kind, a: list, b: list, where) -> None:
    """One field over a trial's ticks, a (reference) and b: floats (kind "float") to 1e-12 of
    each tick's size, the rest (bools, ints, enums, lists) equal."""
    if kind == "float":
        x, y = np.array(a, float).reshape(len(a), -1), np.array(b, float).reshape(len(b), -1)
        bad = ~((np.abs(y - x) <= 1e-12 * (1 + np.abs(x).max(axis=1, keepdims=True))) | (x == y))
        assert not bad.any(), (where, name, int(np.argmax(bad.any(axis=1))))
    else:
        assert a == b, (where, name)


@pytest.mark.parametrize(("plant", "seeds"), [("ideal", (0, 4)), ("lag", (8, 9))])
def test_the_compiled_engine_steps_as_the_reference_from_the_same_states(plant, seeds):
    """Every tick of synthetic flights (contacts, crashes, inspections, successes included):
    the compiled step from the reference's state gives the reference's tick, every field by
    name, the reference's state after it, every field by name, and its events. (A crash speed
    of 1 m/s, so that NA flights crash whatever the calibrated population does.)"""
    protocol = protocol_mod.loads(protocol_text_with(trial__crash_speed_mps=1.0))
    fields = [f.name for f in TICK_FIELDS]
    kinds_of = {f.name: f.kind for f in TICK_FIELDS} | {
        s.name: s.kind for s in arrays.ENGINE_STATE.slots
    }
    state = arrays.ENGINE_STATE.read
    ticks, kinds = 0, set()
    for seed in seeds:  # (4 and 8: NA crashes into a trunk)
        layout = generate_layout(seed, protocol)
        for cond in ("NA", "HSC", "HSA"):
            ref = ReferenceEngine(protocol, layout, protocol.condition(cond), plant=plant)
            comp = sim.Engine(protocol, layout, protocol.condition(cond), plant=plant)
            pilot = SyntheticPilot(protocol, layout, draw_skill(protocol, seed), seed)
            rows: tuple[list, list, list, list] = ([], [], [], [])  # ticks, states: ref, comp
            while not ref.done:
                sample = pilot.next_sample(ref)
                _sync(comp, ref)
                a, ea = ref.step(sample)
                b, eb = comp.step(sample)
                pilot.feel(a.force_n)
                rows[0].append([getattr(a, f) for f in fields])
                rows[1].append([getattr(b, f) for f in fields])
                rows[2].append(state(ref.kernel_state()[0]))
                rows[3].append(state(comp.state))
                assert [(e.kind, e.data) for e in ea] == [(e.kind, e.data) for e in eb]
                kinds |= {e.kind for e in ea}
                ticks += 1
            assert comp.outcome == ref.outcome and comp.inspected == ref.inspected
            for i, name in enumerate(fields):  # every Tick field, by name
                a, b = [r[i] for r in rows[0]], [r[i] for r in rows[1]]
                _assert_same(name, kinds_of[name], a, b, (seed, cond))
            for name in arrays.ENGINE_STATE.names:  # every state field after the tick, by name
                ref_values, comp_values = ([r[name] for r in rs] for rs in rows[2:])
                _assert_same(name, kinds_of[name], ref_values, comp_values, (seed, cond))
    assert ticks > 5_000 and {"crash", "inspect", "trial_end", "contact_begin"} <= kinds


def test_a_trial_flown_without_a_log_has_the_metrics_of_its_log(protocol, tmp_path):
    """The metrics-only path (one compiled loop) flies the same trial as a logged run, and
    measures it with the same code: the same numbers, bit for bit."""
    for seed in range(3):
        layout = generate_layout(100 + seed, protocol)
        skill = draw_skill(protocol, seed)
        for cond in protocol.condition_names:
            row = fly_trial(protocol, layout, protocol.condition(cond), skill, seed)
            engine = sim.Engine(protocol, layout, protocol.condition(cond))
            path = tmp_path / f"{seed}_{cond}.mcap"
            header = {"layout": layout.to_dict(), "dt_s": protocol.control.dt_s}
            with TrialLogWriter(path, header, protocol.control.dt_s) as w:
                sim.fly(engine, SyntheticPilot(protocol, layout, skill, seed), (w,))
            expected = log_metrics(read_trial(path))
            assert row["outcome"] == engine.outcome
            for key, want in expected.items():  # the same accumulator: the same numbers
                got = row[key]
                assert (np.isnan(got) and np.isnan(want)) or got == want, key
