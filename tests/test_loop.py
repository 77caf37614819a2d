"""The one trial loop (`sim.fly`): pauses, aborts, interrupts, sinks — with scripted sources."""

import numpy as np
import pytest

from hsastudy.engine import sim
from hsastudy.inputs import SourceBase
from hsastudy.records import Pause, Sample
from hsastudy.study.layout import Layout
from hsastudy.vocab import Outcome


class Script(SourceBase):
    """Plays a list of answers: a Sample, a Pause, None (input ended) or an exception."""

    kind = "recorded"

    def __init__(self, answers):
        self.answers = list(answers)
        self.felt = []

    def describe(self):
        return {"kind": "script"}

    def next_sample(self, engine):
        a = self.answers.pop(0) if self.answers else None
        if isinstance(a, BaseException):
            raise a
        return a

    def feel(self, force_n):
        self.felt.append(force_n)


class Keep:
    def __init__(self):
        self.ticks, self.events = [], []

    def tick(self, tick, extra=None):
        self.ticks.append(tick)

    def event(self, event):
        self.events.append(event)


def _engine(protocol):
    layout = Layout((25.0, 15.0), np.zeros((0, 2)), 0.5, 0.25, np.array([[20.0, 7.5]]), (5, 7.5, 0))
    return sim.Engine(protocol, layout, protocol.condition("NA"))


FWD = Sample(0.0, 0.0, -0.02, 0)  # 2 m/s forward


def test_a_pause_hovers_stops_the_clock_and_resumes(protocol):
    e, keep = _engine(protocol), Keep()
    pauses = [Pause("device_lost", 1.0 + 0.01 * k) for k in range(50)]
    src = Script([FWD] * 10 + pauses + [FWD] * 5)
    assert sim.fly(e, src, (keep,)) == Outcome.ABORTED  # the script ends: input_ended
    kinds = [ev.kind for ev in keep.events]
    assert kinds == ["trial_start", "device_lost", "device_regained", "trial_end"]
    lost, regained, end = keep.events[1:]
    assert lost.t_s == regained.t_s == pytest.approx(0.1)  # trial time stood still
    assert lost.data == {"wall_s": 1.0} and end.data["reason"] == "input_ended"
    assert len(keep.ticks) == 15 and src.felt[10:60] == [(0.0, 0.0, 0.0)] * 50
    # hovering: the first tick after the pause starts from rest (u = x2d / dt, x1 += u dt²/2)
    assert keep.ticks[10].u_ref == pytest.approx((200.0, 0.0))
    assert keep.ticks[9].pos_m[0] == pytest.approx(keep.ticks[10].pos_m[0] - 0.01)


def test_a_long_pause_aborts(protocol):
    e, keep = _engine(protocol), Keep()
    long = [Pause("device_lost", 0.01 * k) for k in range(10_000)]
    sim.fly(e, Script([FWD] * 3 + long), (keep,), abort_after_s=2.0)
    end = keep.events[-1]
    assert end.kind == "trial_end" and end.data == {"outcome": "aborted", "reason": "device_lost"}
    assert e.outcome == Outcome.ABORTED and len(keep.ticks) == 3


def test_ctrl_c_ends_the_attempt_aborted_and_is_reraised(protocol):
    e, keep = _engine(protocol), Keep()
    with pytest.raises(KeyboardInterrupt):
        sim.fly(e, Script([FWD] * 4 + [KeyboardInterrupt()]), (keep,))
    assert keep.events[-1].data == {"outcome": "aborted", "reason": "interrupted"}
    assert e.done and len(keep.ticks) == 4


def test_every_sink_sees_every_tick_and_event_in_order(protocol):
    a, b = Keep(), Keep()
    e = _engine(protocol)
    sim.fly(e, Script([FWD] * 30), (a, b))
    assert a.ticks == b.ticks and a.events == b.events and len(a.ticks) == 30
