"""The guarantee: with the ideal plant, SA and HSA never touch a trunk or a wall, for any input.

Checked after every tick on the true state: the clearance |x1 − x_o| − r to every trunk and the
distance of the disc to every wall (r, walls: the contact surfaces) is ≥ the barrier margin −
TOL_M, TOL_M = 1e-6 m (the acceptance of #24; the proof's tolerance is far smaller, CHECK_TOL).
The steps of the proof (docs/safety.md) are tested one by one at the end of this file.
The adversaries ignore the force (a stiff hand), so HSA moves exactly as SA; under NA the same
inputs do hit trunks, which shows the adversaries are real.
"""

import dataclasses
import math
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from hsastudy.engine import cbf, sim
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.layout import generate_layout
from hsastudy.vocab import Outcome
from tests.helpers import PROTOCOL_PATH, random_states

TOL_M = 1e-6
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
    """(min clearance beyond the margin over ticks in m, contact ticks, outcome) of one
    adversarial flight."""
    p = protocol or protocol_mod.load(PROTOCOL_PATH)
    if p.control.velocity_tau_s < dt:  # the protocol rule: the tracker no faster than the loop
        p = dataclasses.replace(p, control=dataclasses.replace(p.control, velocity_tau_s=dt))
    layout = generate_layout(seed, p)
    e = sim.Engine(p, layout, p.condition(condition), dt_s=dt, plant="ideal")
    rng = np.random.default_rng(seed)
    policy = POLICIES[adversary]
    tx, ty = layout.trees[:, 0], layout.trees[:, 1]
    r = p.contact_radius_m
    lo, hi = 0.25, np.array([25.0 - 0.25, 15.0 - 0.25])
    margin = p.control.cbf_margin_m
    h_min, contacts = np.inf, 0
    for k in range(int(round(duration_s / dt))):
        tick, _ = e.step(policy(e, rng, k))
        px, py = tick.pos_m
        h_tree = float(np.sqrt(((px - tx) ** 2 + (py - ty) ** 2).min()) - r)
        h_wall = float(min(px - lo, py - lo, hi[0] - px, hi[1] - py))
        h_min = min(h_min, h_tree - margin, h_wall - margin)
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
    ("dt", "seeds", "duration_s"),
    [(0.01, range(6), 10.0), (0.001, range(2), 3.0), (0.02, range(4), 10.0)],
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
@pytest.mark.parametrize("dt", [0.01, 0.001, 0.02])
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
def test_gains_with_complex_roots_let_the_adversaries_through_the_old_filter(protocol, k1, k2):
    """Why the protocol rules demand k2^2 >= 4 k1: under the condition at the ticks only
    ("continuous"), with complex roots of s^2 + k2 s + k1 h overshoots through zero and SA touches
    trunks. The sampled-data filter ("zoh") does not rest on the gains: the same adversaries keep
    the margin with these gains too."""

    def runs(k1, k2, sampling):
        gains = dataclasses.replace(protocol.control, cbf_k1=k1, cbf_k2=k2, cbf_sampling=sampling)
        p = dataclasses.replace(protocol, control=gains)  # (past the rules)
        return [adversarial_run(s, "SA", a, 0.01, 10.0, p) for s in range(3) for a in ADVERSARIES]

    assert k2 * k2 < 4 * k1
    assert sum(contacts for _, contacts, _ in runs(k1, k2, "continuous")) > 0
    assert all(h >= -TOL_M and contacts == 0 for h, contacts, _ in runs(k1, k2, "zoh"))


# ---- the proof's steps (docs/safety.md), each checked on the exact ZOH path ---------------------
ZOH_DT = (0.001, 0.01, 0.02)


def _zoh_barriers(protocol, layout, dt):
    return cbf.Barriers.for_trial(protocol, layout, dt)


def _path(pos, vel, u, dt, n=64):
    """Points of the exact ZOH path x1(t) = x1 + v t + u t²/2, t in [0, dt], (n, 2)."""
    t = np.linspace(0.0, dt, n)[:, None]
    return pos + vel * t + 0.5 * np.asarray(u) * t * t


def _h_min_along(B, points):
    """The smallest checked barrier value over points (n, 2): trunks m², walls m."""
    p = np.asarray(points)[:, None, :]
    trunks = ((p - B.trees[None]) ** 2).sum(axis=2) - B.r_m**2
    walls = p[:, 0] @ B.wall_normals.T - B.wall_offsets
    return float(min(trunks.min(initial=np.inf), walls.min(initial=np.inf)))


def _brake_to_rest(B, pos, vel, dt, max_ticks=100_000):
    """Every ZOH path point of the brake applied from (pos, vel) until the UAV stops, and the
    distance it travelled."""
    pts, start = [], np.array(pos, dtype=float)
    pos, vel = start.copy(), np.array(vel, dtype=float)
    for _ in range(max_ticks):
        if not vel.any():
            break
        u = np.array(B.brake(vel, dt))
        pts.append(_path(pos, vel, u, dt, 8))
        pos, vel = pos + vel * dt + 0.5 * u * dt * dt, vel + u * dt
        if vel @ (vel - u * dt) <= 0:  # stopped (the last tick brakes to exactly zero)
            vel = np.zeros(2)
    return np.concatenate(pts) if pts else start[None], float(np.hypot(*(pos - start)))


def _random_ticks(protocol, n, seed, dt):
    """Random states and commands; every other one close to a trunk, heading at it."""
    rng = np.random.default_rng(seed)
    for k, (layout, pos, vel, u_ref) in enumerate(random_states(protocol, n, seed)):
        B = _zoh_barriers(protocol, layout, dt)
        if k % 2:
            tree = B.trees[k % len(B.trees)]
            ang = rng.uniform(0, 2 * np.pi)
            out = np.array([math.cos(ang), math.sin(ang)])
            pos = tree + out * (B.r_m + rng.uniform(0.0, 0.3))
            vel = -out * rng.uniform(0, 3) + rng.normal(0, 1.0, 2)
        yield B, pos, vel, u_ref


@pytest.mark.parametrize("dt", ZOH_DT)
def test_the_end_of_tick_row_bounds_the_exact_condition_from_below(protocol, dt):
    """Step 1: c(t) = h'' + k2 h' + k1 h of the exact state at t = dt, for u on the QP's end-of-
    tick row (a lower bound of c(dt), affine in u), is >= 0 (to rounding): the bound is sound."""
    checked = 0
    for B, pos, vel, u_ref in _random_ticks(protocol, 400, 3, dt):
        ax, ay, b, _ = B.constraints(pos, vel)
        m = B.count
        rq = B.r_m + B.guard_m
        for i in range(len(B.trees)):
            a = np.array([ax[m + i], ay[m + i]])
            u = u_ref - (a @ u_ref - b[m + i]) * a  # onto the row's line
            d = pos + vel * dt + 0.5 * u * dt * dt - B.trees[i]
            v = vel + u * dt
            c = 2 * v @ v + 2 * d @ u + 2 * B.k2 * d @ v + B.k1 * (d @ d - rq * rq)
            assert c >= -1e-9 * (1 + abs(u).sum() + d @ d), (i, c)
            checked += 1
    assert checked > 10_000


@pytest.mark.parametrize("dt", ZOH_DT)
def test_a_command_that_passes_the_check_is_safe_along_the_tick_and_the_brake(protocol, dt):
    """Step 2: the check is sound. Where it passes, h >= -CHECK_TOL on the exact path of the
    tick (dense samples) and on the whole brake to rest from the next state; random commands
    (many unsafe) make it pass and fail often."""
    passed = failed = 0
    for k, (B, pos, vel, u_ref) in enumerate(_random_ticks(protocol, 600, 4, dt)):
        u = u_ref * (0.02 if k % 2 else 1.0)  # gentle and wild commands
        if not B.tick_is_safe(pos, vel, u):
            failed += 1
            continue
        passed += 1
        assert _h_min_along(B, _path(pos, vel, u, dt)) >= -cbf.CHECK_TOL
        nxt, v = pos + vel * dt + 0.5 * u * dt * dt, vel + u * dt
        pts, travelled = _brake_to_rest(B, nxt, v, dt)
        assert travelled <= B.braking_length(float(np.hypot(*v))) + 1e-12
        assert _h_min_along(B, pts) >= -cbf.CHECK_TOL
    assert passed > 50 and failed > 50, (passed, failed)


@pytest.mark.parametrize("dt", ZOH_DT)
def test_the_filter_answer_is_always_safe_from_a_checked_state(protocol, dt):
    """Step 3, the induction: from a state whose braking segment is free (the start at rest, and
    every state the filter leaves), the filter's answer (passed, or the brake) keeps h >= 0 along
    the tick and leaves a state whose braking segment is free again."""
    rng = np.random.default_rng(5)
    flights = 0
    for B, pos, vel, _ in _random_ticks(protocol, 120, 6, dt):
        if not _segment_free(B, pos, vel, dt):
            continue  # not a state the filter leaves
        flights += 1
        _fly_adversary(B, pos, vel, dt, rng, 20)
    assert flights > 50, flights


def _fly_adversary(B, pos, vel, dt, rng, ticks):
    """Full speed at the nearest trunk with a wild command on top, from (pos, vel), checked."""
    f = cbf.ExactFilter(B, dt)
    for k in range(ticks):
        d = B.trees[np.argmin(np.hypot(*(B.trees - pos).T))] - pos
        x2d = 3.0 * d / np.hypot(*d)
        u_ref = (x2d - vel) / 0.01 + rng.normal(0, 100, 2)
        res = f(pos, vel, u_ref)
        assert _h_min_along(B, _path(pos, vel, res.u, dt)) >= -cbf.CHECK_TOL, k
        pos, vel = pos + vel * dt + 0.5 * np.array(res.u) * dt * dt, vel + np.array(res.u) * dt
        assert _segment_free(B, pos, vel, dt), k


def _segment_free(B, pos, vel, dt):
    pts, _ = _brake_to_rest(B, pos, vel, dt)
    return _h_min_along(B, pts) >= -cbf.CHECK_TOL


# ---- a held-out adversary, flown as a lab would: a recording, `run`, the logs -----------------
def held_out_recording(path, duration_s: float, rate_hz: float = 1000.0) -> None:
    """A stylus recording written for this check alone (not the falsifier's input, not the
    adversaries above): a full-deflection figure-eight whose phase drifts, hard reversals every
    1.3 s, yaw bursts (0.7 s on, 0.4 s off, alternating direction, both buttons now and then)
    and the inspect button pressed in between. 1 kHz, as a device would stream it."""
    from hsastudy.inputs.recorded import write_csv

    t = np.arange(int(duration_s * rate_hz)) / rate_hz
    drift = 0.3 * np.sin(2 * np.pi * t / 7.0)
    x = np.sin(2 * np.pi * 0.35 * t + drift)
    z = -np.sin(2 * np.pi * 0.7 * t)
    flip = np.where((t // 1.3) % 2 == 0, 1.0, -1.0)
    n = np.maximum(np.hypot(x, z), 1e-9)
    x, z = 0.06 * flip * x / n, 0.06 * flip * z / n  # full deflection (past the 3 m/s cap)
    burst = (t % 1.1) < 0.7
    k = (t // 1.1).astype(int)
    ccw, cw = sim.YAW_CCW, sim.YAW_CW
    yaw = np.where(k % 5 == 4, ccw | cw, np.where(k % 2 == 0, ccw, cw))
    buttons = np.where(burst, yaw, np.where((t % 0.5) < 0.1, sim.INSPECT, 0))
    samples = [
        sim.Sample(float(a), 0.0, float(b), int(c)) for a, b, c in zip(x, z, buttons, strict=True)
    ]
    write_csv(path, t, samples)


def _assisted_trials(study):
    import csv

    with open(study / "participants" / "schedule.csv") as f:
        return [(r["participant"], int(r["index"])) for r in csv.DictReader(f)
                if r["condition"] in ("SA", "HSA")]  # fmt: skip


def fly_held_out(tmp_path, monkeypatch, protocol_file, seed, recording, trials=None):
    """Every SA/HSA trial (or the first `trials`) of a 1-participant schedule flown on the
    recording by `hsastudy run`: [(trial, clearance beyond the margin from the log, contacts)]."""
    from tests.helpers import run_cli
    from tests.test_falsify import log_clearance

    study = tmp_path / f"study_{seed}_{protocol_file.stem}"
    monkeypatch.chdir(tmp_path)
    assert run_cli("init", study, "--protocol", protocol_file).exit_code == 0
    monkeypatch.chdir(study)
    assert (
        run_cli("schedule", "--participants", "1", "--prefix", "S", "--seed", seed).exit_code == 0
    )
    (pid,) = {p for p, _ in _assisted_trials(study)}
    results = []
    for _, trial in _assisted_trials(study)[:trials]:
        res = run_cli("run", pid, "--trial", str(trial), "--input", "recorded", "--recording",
                      recording)  # fmt: skip
        assert res.exit_code == 0, res.stdout + res.stderr
        (log,) = (study / "participants" / pid / "trials").glob(f"t{trial:02d}_*.mcap")
        results.append((trial, *log_clearance(log)))
    return results


@pytest.mark.parametrize(
    ("dt", "trials", "duration_s"), [(0.01, 3, 30.0), (0.001, 1, 6.0), (0.02, 2, 30.0)]
)
def test_held_out_input_keeps_the_margin_in_logged_trials(
    tmp_path, monkeypatch, protocol_with, dt, trials, duration_s
):
    recording = tmp_path / "held_out.csv"
    held_out_recording(recording, duration_s)
    proto = protocol_with(control__dt_s=dt, control__velocity_tau_s=max(dt, 0.01))
    for trial, clearance, contacts in fly_held_out(tmp_path, monkeypatch, proto, 3, recording,
                                                   trials):  # fmt: skip
        assert contacts == 0 and clearance >= -TOL_M, (trial, clearance)


@pytest.mark.slow
def test_held_out_input_keeps_the_margin_on_three_schedules(tmp_path, monkeypatch, protocol_with):
    """The acceptance of #24: every SA/HSA trial of three 1-participant schedules at Δt = 0.01 s,
    and some at 0.001 and 0.02 s, every tick's clearance from the layout in the log."""
    recording = tmp_path / "held_out.csv"
    held_out_recording(recording, 60.0)
    worst = []
    for dt, seeds, trials in ((0.01, (1, 2, 3), None), (0.001, (4,), 2), (0.02, (5,), 4)):
        proto = protocol_with(control__dt_s=dt, control__velocity_tau_s=max(dt, 0.01))
        for seed in seeds:
            worst += fly_held_out(tmp_path, monkeypatch, proto, seed, recording, trials)
    assert len(worst) == 3 * 8 + 2 + 4
    assert all(c == 0 and h >= -TOL_M for _, h, c in worst), min(worst, key=lambda w: w[1])


def test_the_check_guards_only_the_command_the_uav_flies(protocol):
    """Under NA and HSC u_CBF is computed, not flown: it stays the QP's answer (the haptic cue and
    the disagreement measure the filter's correction), where SA and HSA would brake."""
    refused = 0
    for B, pos, vel, u_ref in _random_ticks(protocol, 300, 8, 0.01):
        shown = cbf.Barriers(B.trees, B.r_m, B.wall_normals, B.wall_offsets, B.k1, B.k2, "zoh",
                             0.01, B.max_accel_mps2, applied=False)  # fmt: skip
        flown, cue = (
            cbf.ExactFilter(B, 0.01)(pos, vel, u_ref),
            cbf.ExactFilter(shown, 0.01)(pos, vel, u_ref),
        )
        ax, ay, b, _ = B.constraints(pos, vel)
        qp, _ = cbf.solve_halfplanes(ax, ay, b, u_ref)
        if qp is None:
            continue
        assert cue.u == qp
        if not B.tick_is_safe(pos, vel, qp):
            refused += 1
            assert flown.u == B.brake(vel, 0.01) and flown.u != cue.u
    assert refused > 5, refused
