"""Physics of the engine against closed forms and hand-computed values: every test runs on the
compiled engine and on the pure-Python reference."""

import dataclasses
import math

import numpy as np
import pytest

from hsastudy.engine import cbf, engines, sim, stylus
from hsastudy.study.layout import Layout, empty_layout
from hsastudy.vocab import Outcome

KIND = "compiled"


@pytest.fixture(autouse=True, params=["compiled", "reference"])
def engine_kind(request):
    global KIND
    KIND = request.param
    return request.param


def _engine(protocol, condition="NA", trees=(), targets=(), start=(5.0, 7.5, 0.0), **kw):
    layout = Layout(
        (25.0, 15.0),
        np.array(trees, dtype=float).reshape(-1, 2),
        0.5,
        0.25,
        np.array(targets, dtype=float).reshape(-1, 2),
        start,
    )
    return engines.make_engine(protocol, layout, protocol.condition(condition), kind=KIND, **kw)


def forward(cm):  # stylus pushed forward (away from the user) by `cm`
    return sim.Sample(0.0, 0.0, -cm / 100.0, 0)


def test_dead_zone_offset_and_speed_cap(protocol):
    f = lambda x, z: stylus.stylus_to_body_velocity(x, z, protocol.kv_per_s, 0.01, 3.0)  # noqa: E731
    assert f(0.0, -0.009) == (0.0, 0.0)  # inside the 1 cm dead-zone
    assert f(0.0, -0.01) == (0.0, 0.0)  # on its edge: speed starts at 0 (continuity)
    # 1.5 cm forward: (1.5 - 1) cm * 2 (m/s)/cm = 1 m/s forward
    assert f(0.0, -0.015) == pytest.approx((1.0, 0.0), abs=1e-12)
    # 1.5 cm to the left (x = -1.5 cm): 1 m/s to the left (body +y)
    assert f(-0.015, 0.0) == pytest.approx((0.0, 1.0), abs=1e-12)
    # diagonal 2 cm: radial offset 1 cm -> 2 m/s along the diagonal
    v = f(-0.02 / math.sqrt(2), -0.02 / math.sqrt(2))
    assert v == pytest.approx((math.sqrt(2), math.sqrt(2)), abs=1e-12)
    assert math.hypot(*f(0.0, -0.05)) == pytest.approx(3.0)  # 8 m/s asked, capped at 3


def test_na_reaches_commanded_velocity_in_one_tick(protocol):
    e = _engine(protocol)
    tick, events = e.step(forward(2.0))  # 2 m/s forward = +x at yaw 0
    assert tick.vel_mps == pytest.approx((2.0, 0.0), abs=1e-12)
    assert tick.u_ref == pytest.approx((200.0, 0.0)) and tick.u_applied == tick.u_ref
    assert [ev.kind for ev in events] == ["trial_start"] and tick.t_s == 0.0
    # x1 += x2 dt + u dt²/2 with x2 = 0, u = 200: 0.01 m
    assert tick.pos_m == pytest.approx((5.01, 7.5), abs=1e-12)


def test_trial_starts_at_first_nonzero_desired_velocity(protocol):
    e = _engine(protocol)
    for _ in range(5):
        tick, events = e.step(sim.Sample(0.0, 0.0, -0.005, 0))  # inside the dead-zone
        assert not events and not e.started
    tick, events = e.step(forward(1.2))
    assert e.started and events[0].kind == "trial_start" and tick.t_s == 0.0
    tick, _ = e.step(forward(1.2))
    assert tick.t_s == pytest.approx(0.01)


@pytest.mark.parametrize("plant", ["ideal", "lag"])
def test_constant_input_matches_closed_form(protocol, plant):
    e = _engine(protocol, plant=plant)
    u = np.array([0.7, -0.3])
    e.vel = np.array([0.5, 0.2])
    x0, v0 = e.pos.copy(), e.vel.copy()
    n = 150
    for _ in range(n):
        e._advance_plant(u)
    t, tau = n * e.dt, protocol.plant.lag_tau_s
    if plant == "ideal":
        pos, vel = x0 + v0 * t + 0.5 * u * t * t, v0 + u * t
    else:  # a' = (u - a)/tau from a(0) = 0: a = u (1 - exp(-t/tau))
        ex = math.exp(-t / tau)
        vel = v0 + u * (t - tau * (1 - ex))
        pos = x0 + v0 * t + u * (t * t / 2 - tau * t + tau * tau * (1 - ex))
    np.testing.assert_allclose(e.pos, pos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(e.vel, vel, rtol=0, atol=1e-12)


def test_yaw_rate_and_buttons(protocol):
    e = _engine(protocol)
    for _ in range(100):  # 1 s with the counter-clockwise button
        e.step(sim.Sample(0, 0, 0, sim.YAW_CCW))
    assert e.yaw == pytest.approx(math.pi / 4, abs=1e-12)
    for _ in range(100):
        e.step(sim.Sample(0, 0, 0, sim.YAW_CCW | sim.YAW_CW))  # both: no rotation
    assert e.yaw == pytest.approx(math.pi / 4, abs=1e-12)
    for _ in range(200):
        e.step(sim.Sample(0, 0, 0, sim.YAW_CW))
    assert e.yaw == pytest.approx(-math.pi / 4, abs=1e-12)


def test_forward_after_yaw_flies_along_heading(protocol):
    e = _engine(protocol, start=(5.0, 7.5, math.pi / 2))  # facing +y
    tick, _ = e.step(forward(2.0))
    assert tick.x2d_mps == pytest.approx((0.0, 2.0), abs=1e-12)
    tick, _ = _engine(protocol, start=(5.0, 7.5, math.pi / 2)).step(sim.Sample(-0.02, 0, 0, 0))
    assert tick.x2d_mps == pytest.approx((-2.0, 0.0), abs=1e-12)  # stylus left -> UAV's left = -x


def test_force_mapping_after_90_degree_yaw():
    # Facing +y, a world force toward -y pushes back toward the user: device +z.
    assert stylus.world_force_to_device(0.0, -1.0, math.pi / 2) == pytest.approx((0, 0, 1.0))
    # A world force toward -x is then to the UAV's left: the stylus is pushed left, device -x.
    assert stylus.world_force_to_device(-1.0, 0.0, math.pi / 2) == pytest.approx((-1.0, 0, 0))
    # At yaw 0, world +x is forward: device -z.
    assert stylus.world_force_to_device(2.0, 0.0, 0.0) == pytest.approx((0, 0, -2.0))


def test_restoring_force_without_haptics(protocol):
    for cond in ("NA", "SA"):  # no haptic term: the force is the restoring force alone
        e = _engine(protocol, cond)
        tick, _ = e.step(sim.Sample(0.03, 0.0, -0.04, 0))
        assert tick.force_n == pytest.approx((-0.3 * 0.6, 0.0, 0.3 * 0.8), abs=1e-12)
        tick, _ = e.step(sim.Sample(0.0, 0.0, -0.005, 0))  # inside the dead-zone: nothing
        assert tick.force_n == (0.0, 0.0, 0.0)


def test_haptic_force_is_kf_times_disagreement(protocol):
    # Head-on at a trunk 0.5 m ahead (surface to surface) at 3 m/s, holding 3 m/s (u_ref = 0):
    # the filter brakes to the barrier's closed form; HSC feels it, NA does not.
    c = protocol.control
    assert c.cbf_sampling == "zoh"
    for cond, haptic in (("NA", False), ("HSC", True), ("SA", False), ("HSA", True)):
        e = _engine(protocol, cond, trees=[(6.25, 7.5)], start=(5.0, 7.5, 0.0))
        e.vel = np.array([3.0, 0.0])
        e.start_tick = 0
        tick, _ = e.step(forward(2.5))
        # h = d^2 - r^2, h' = 2 d.v, h'' = 2|v|^2 + 2 d.u >= -k2 h' - k1 h at the tick (d = -1.25,
        # v = 3, on the QP's barrier r = contact + margin + guard), and at its end, d and v
        # carried over dt with u held, the |u|^2 terms dropped (docs/safety.md, zoh):
        #   c(T) >= c(0) + T (6 v u + 2 k2 d u + 2 k2 v^2 + 2 k1 d v) + T^2 ((3 k2 v + k1 d) u
        #           + k1 v^2) + T^3 k1 v u  >= 0
        k1, k2, T = c.cbf_k1, c.cbf_k2, c.dt_s
        r = 0.5 + 0.25 + c.cbf_margin_m + cbf.ZOH_GUARD_M
        d, v = -1.25, 3.0
        h, hd = d**2 - r**2, 2 * d * v
        c0 = 2 * v**2 + k2 * hd + k1 * h  # c(0) = c0 + 2 d u
        slope_t = 2 * d + T * (6 * v + 2 * k2 * d) + T**2 * (3 * k2 * v + k1 * d) + T**3 * k1 * v
        c_t = c0 + T * (2 * k2 * v**2 + 2 * k1 * d * v) + T**2 * k1 * v**2
        u_max = min(c0 / (-2 * d), c_t / -slope_t)  # both rows bound u from above (d < 0)
        assert tick.u_ref == pytest.approx((0.0, 0.0), abs=1e-9)
        assert tick.u_cbf[0] == pytest.approx(u_max, rel=1e-9)
        dux = tick.u_cbf[0] - tick.u_ref[0]
        assert dux < -1.0 and tick.active == 1
        kf = c.haptic_gain_n_per_mps2
        expected_z = 0.3 + (-kf * dux if haptic else 0.0)  # world -x = backward = device +z
        assert tick.force_n[2] == pytest.approx(min(expected_z, 3.3), abs=1e-9)
        applied = tick.u_cbf if cond in ("SA", "HSA") else tick.u_ref
        assert tick.u_applied == applied


def test_force_saturates_at_device_limit():
    assert stylus.saturate((3.0, 0.0, 4.0), 3.3) == pytest.approx((3.3 * 0.6, 0.0, 3.3 * 0.8))


def _fly_into_trunk(protocol, speed_mps):
    e = _engine(protocol, "NA", trees=[(8.0, 7.5)], start=(5.0, 7.5, 0.0))
    cm = 1.0 + speed_mps / 2.0
    ticks, events = [], []
    for _ in range(300):
        tick, ev = e.step(forward(cm))
        ticks.append(tick)
        events += ev
        if e.done:
            break
    return e, ticks, events


def test_crash_above_threshold(protocol):
    e, ticks, events = _fly_into_trunk(protocol, 2.0)
    assert e.outcome == Outcome.CRASH
    crash = [ev for ev in events if ev.kind == "crash"]
    assert len(crash) == 1 and crash[0].data["normal_speed_mps"] == pytest.approx(2.0)


def test_light_contact_below_threshold_never_inside_trunk(protocol):
    e, ticks, events = _fly_into_trunk(protocol, 0.8)
    assert e.outcome is None and not any(ev.kind == "crash" for ev in events)
    assert any(t.contact for t in ticks) and "contact_begin" in [ev.kind for ev in events]
    for t in ticks:  # the disc never overlaps the trunk
        assert math.hypot(t.pos_m[0] - 8.0, t.pos_m[1] - 7.5) >= 0.75 - 1e-12
    assert ticks[-1].vel_mps[0] == pytest.approx(0.0, abs=1e-12)  # normal velocity removed


def test_inspection_and_success(protocol):
    e = _engine(protocol, "NA", targets=[(5.3, 7.5)], start=(5.0, 7.5, 0.0))
    for _ in range(20):  # fly 1 m/s forward until within 0.5 m... already within: press inspect
        tick, events = e.step(sim.Sample(0.0, 0.0, -0.015, sim.INSPECT))
        if e.done:
            break
    assert e.outcome == Outcome.SUCCESS and tick.inspected == (0,)
    assert [ev.kind for ev in events][-2:] == ["inspect", "trial_end"]
    # No inspection outside the radius or without the button.
    e = _engine(protocol, "NA", targets=[(8.0, 7.5)])
    tick, _ = e.step(sim.Sample(0.0, 0.0, -0.015, sim.INSPECT))
    tick, _ = e.step(sim.Sample(0.0, 0.0, -0.015, 0))
    assert tick.inspected == () and not e.done


def test_timeout(protocol):
    short = dataclasses.replace(protocol, trial=dataclasses.replace(protocol.trial, timeout_s=20.0))
    e = _engine(short, "NA", targets=[(20.0, 7.5)])
    n = 0
    while not e.done:
        e.step(sim.Sample(0.0, 0.0, -0.0101, 0))
        n += 1
    assert e.outcome == Outcome.TIMEOUT and n == 2000  # 20 s of 0.01 s ticks, not one more


def test_walls_keep_the_disc_inside(protocol):
    e = _engine(protocol, "NA", start=(24.0, 7.5, 0.0))
    for _ in range(100):
        tick, _ = e.step(forward(1.4))  # 0.8 m/s at the +x wall: light contact
    assert tick.pos_m[0] == pytest.approx(25.0 - 0.25)
    assert tick.wall_contact and not tick.contact  # a wall, not a trunk: never a crash


def test_a_fast_wall_hit_is_no_crash_but_a_fast_trunk_hit_is(protocol):
    """Failures count trunk contacts, the paper's obstacles (SPEC §4); walls are logged apart."""
    e = _engine(protocol, "NA", start=(22.0, 7.5, 0.0))
    kinds = []
    for _ in range(200):  # 3 m/s into the +x wall
        tick, ev = e.step(forward(2.5))
        kinds += [x.kind for x in ev]
    assert e.outcome is None and "crash" not in kinds and "wall_contact_begin" in kinds
    assert "contact_begin" not in kinds and tick.wall_contact


def test_determinism(protocol):
    layout = empty_layout(protocol)
    rng = np.random.default_rng(4)
    samples = [sim.Sample(*rng.normal(0, 0.02, 3), int(rng.integers(0, 8))) for _ in range(500)]

    def run():
        e = engines.make_engine(protocol, layout, protocol.condition("HSA"), kind=KIND)
        return [e.step(s)[0] for s in samples if not e.done]

    assert run() == run()
