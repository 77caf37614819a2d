"""The one wall-clock pacer: absolute deadlines, caught up after a late tick (a simulated
clock: no real time passes, nothing here depends on the machine's load)."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.inputs import deadline as deadline_mod
from hsastudy.inputs.deadline import Deadline


class FakeTime:
    """perf_counter and sleep on a simulated clock; a sleep may overshoot by `late` s."""

    def __init__(self, start: float = 1000.0):
        self.now = start
        self.late = 0.0
        self.slept: list[float] = []

    def perf_counter(self) -> float:
        self.now += 1e-7  # reading the clock takes a little time: a spin loop ends
        return self.now

    def sleep(self, s: float) -> None:
        assert s > 0
        self.slept.append(s)
        self.now += s + self.late


@pytest.fixture
def clock(monkeypatch):
    fake = FakeTime()
    monkeypatch.setattr(deadline_mod, "time", fake)
    return fake


@given(work=st.lists(st.floats(0.0, 0.05), min_size=1, max_size=60),
       spin=st.sampled_from([0.0, 0.0002]), late=st.sampled_from([0.0, 0.0001]))  # fmt: skip
def test_tick_k_is_never_early_and_deadlines_are_absolute(work, spin, late):
    fake = FakeTime()
    fake.late = late
    deadline_mod.time = fake  # (hypothesis runs the body many times: one fake clock each)
    try:
        d = Deadline(0.01, spin)
        for k, busy in enumerate(work):
            assert d.wait() == k
            assert d.due == pytest.approx(d.t0 + k * 0.01, abs=1e-12)  # never pushed by lateness
            assert fake.now >= d.due  # not before it is due
            fake.now += busy  # the tick's work (up to 5 periods: late ticks)
        assert d.ticks == len(work)
    finally:
        deadline_mod.time = __import__("time")


def test_an_on_time_loop_sleeps_to_each_deadline_and_a_late_one_does_not_sleep(clock):
    d = Deadline(0.01)
    assert d.wait() == 0 and clock.slept == []  # tick 0 at once
    clock.now += 0.002
    d.wait()
    assert clock.slept == [pytest.approx(0.008, abs=1e-6)]  # the rest of the period
    clock.now += 0.035  # 3.5 periods of work: ticks 2, 3 and 4 (due by 0.04) run at once
    for _ in range(3):
        d.wait()
    assert len(clock.slept) == 1
    assert d.wait() == 5  # due at 0.05, on time again: the loop caught up
    assert clock.slept[1] == pytest.approx(0.005, abs=1e-6) and clock.now >= d.t0 + 0.05


def test_the_spin_replaces_the_end_of_the_sleep(clock):
    d = Deadline(0.001, spin_s=0.0002)
    d.wait()
    d.wait()
    assert clock.slept == [pytest.approx(0.0008, abs=1e-6)]  # the last 0.2 ms spun on the clock
    assert clock.now >= d.due


def test_a_period_must_be_positive():
    with pytest.raises(ValueError):
        Deadline(0.0)


def test_a_wait_says_how_late_it_returned(clock):
    d = Deadline(0.01)
    d.wait()
    clock.now += 0.002
    d.wait()  # slept to the deadline: on time (to the clock's reading)
    assert 0 <= d.late_s < 1e-6
    clock.now += 0.035  # the loop stalled 3.5 periods past its next deadline
    d.wait()
    assert d.late_s == pytest.approx(0.01 + 0.035 - 0.02, abs=1e-6)  # woke at 0.045, due 0.02
