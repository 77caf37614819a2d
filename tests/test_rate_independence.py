"""The same protocol means the same experiment at another control rate (issue 18).

A stylus stream recorded at 1 kHz (a synthetic participant's hand, flown closed loop) is flown
again, open loop, at dt = 0.01 s and at dt = 0.001 s, changing only `control.dt_s`. With the
velocity tracker's time constant a protocol value of its own (u_ref = (x2d - x2)/tau), the mean
force on the stylus stays within 20 %; with the paper's literal tau = dt it does not (the
tracker's gain 1/dt grows tenfold), which shows the comparison can tell the two apart.
"""

import dataclasses

import numpy as np
import pytest

from hsastudy.engine import sim
from hsastudy.inputs.pilot import SyntheticPilot, draw_skill
from hsastudy.inputs.recorded import RecordedInput
from hsastudy.study.layout import generate_layout

RECORD_DT_S = 0.001


def _with(protocol, **control):
    return dataclasses.replace(protocol, control=dataclasses.replace(protocol.control, **control))


def _record(protocol, seed: int, condition: str):
    """(layout, sample times (n,) s, samples): a closed-loop synthetic flight at 1 kHz."""
    layout = generate_layout(seed, protocol)
    q = _with(protocol, dt_s=RECORD_DT_S)
    engine = sim.Engine(q, layout, q.condition(condition))
    pilot = SyntheticPilot(q, layout, draw_skill(protocol, seed), seed)
    samples = []
    while not engine.done:
        s = pilot.next_sample(engine)
        samples.append(s)
        tick, _ = engine.step(s)
        pilot.feel(tick.force_n)
    return layout, np.arange(len(samples)) * RECORD_DT_S, samples


def _mean_force_n(protocol, layout, times, samples, condition: str, dt_s: float) -> float:
    """Mean |force| on the stylus (N) over the started ticks of the recording flown at dt_s."""
    q = _with(protocol, dt_s=dt_s)
    engine = sim.Engine(q, layout, q.condition(condition))
    source = RecordedInput(times, samples, dt_s, {})
    forces = []
    while not engine.done and (sample := source.next_sample(engine)) is not None:
        tick, _ = engine.step(sample)
        if engine.started:
            forces.append(np.linalg.norm(tick.force_n))
    return float(np.mean(forces))


@pytest.fixture(scope="module")
def recordings(protocol):
    return [_record(protocol, seed, cond) for seed, cond in ((6, "HSA"), (8, "HSC"))]


@pytest.mark.parametrize("condition", ["HSA", "HSC"])
def test_mean_force_does_not_depend_on_the_control_rate(protocol, recordings, condition):
    for layout, times, samples in recordings:
        slow = _mean_force_n(protocol, layout, times, samples, condition, 0.01)
        fast = _mean_force_n(protocol, layout, times, samples, condition, 0.001)
        assert slow > protocol.stylus.restoring_force_n  # the haptic force is there at all
        assert fast / slow == pytest.approx(1.0, abs=0.2)


def test_the_papers_literal_tau_equal_to_dt_does_depend_on_it(protocol, recordings):
    layout, times, samples = recordings[0]
    slow = _mean_force_n(_with(protocol, velocity_tau_s=0.01), layout, times, samples, "HSA", 0.01)
    fast = _mean_force_n(
        _with(protocol, velocity_tau_s=0.001), layout, times, samples, "HSA", 0.001
    )
    assert fast / slow > 1.2


def _haptic_part(protocol, layout, times, samples, condition: str, dt_s: float):
    """(mean haptic force Kf·|u_CBF − u_ref| (N), restoring force excluded and before the
    Touch's saturation; share of ticks with an active constraint) over the started ticks of
    the recording flown at dt_s. The disagreement is the same mean divided by Kf."""
    q = _with(protocol, dt_s=dt_s)
    engine = sim.Engine(q, layout, q.condition(condition))
    source = RecordedInput(times, samples, dt_s, {})
    gaps, active = [], []
    while not engine.done and (sample := source.next_sample(engine)) is not None:
        tick, _ = engine.step(sample)
        if engine.started:
            gaps.append(np.hypot(tick.u_cbf[0] - tick.u_ref[0], tick.u_cbf[1] - tick.u_ref[1]))
            active.append(tick.active > 0)
    return q.control.haptic_gain_n_per_mps2 * float(np.mean(gaps)), float(np.mean(active))


def test_the_haptic_part_depends_on_the_rate_as_documented(protocol, recordings):
    """docs/calibration.md ("The control rate"): the haptic part of the force (and so the
    disagreement) of a 1 kHz HSA recording flown at 1 kHz is 0.72 of its value at 100 Hz
    (0.53 on a second recording), not within 10 %: the filter at 100 Hz holds its input for
    10 ms and acts on more ticks (active share 0.034 -> 0.030 here). Measured at the shipped
    values of the calibration (k1, k2 = 123, 23.1; Kf 0.0145)."""
    layout, times, samples = recordings[0]  # flown closed loop under HSA
    slow, active_slow = _haptic_part(protocol, layout, times, samples, "HSA", 0.01)
    fast, active_fast = _haptic_part(protocol, layout, times, samples, "HSA", 0.001)
    assert fast / slow == pytest.approx(0.72, abs=0.03)
    assert active_fast < active_slow
