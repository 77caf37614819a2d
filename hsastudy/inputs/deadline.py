"""One clock for every loop paced by the wall clock: tick k is due k·period after the first.

The live source, a recorded or synthetic source flown at wall-clock pace, the fake device and
the Touch bridge each run one such loop. Deadlines are absolute (t0 + k·period, never "period
after the last tick"), so a late tick does not push every later one: the loop catches up.
`time.perf_counter` throughout (seconds, monotonic).
"""

from __future__ import annotations

import time


class Deadline:
    """Tick k is due at t0 + k·period_s; t0 is the first `wait()`.

    spin_s: the last part of each wait is spun, not slept (a sleep overshoots by about 0.1 ms;
    the live 1 kHz loop spins its last 0.2 ms). Not thread-safe: one loop owns it.
    """

    def __init__(self, period_s: float, spin_s: float = 0.0):
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")  # a programming error
        self.period_s = period_s
        self.spin_s = spin_s
        self.t0: float | None = None  # perf_counter() of tick 0
        self.due = 0.0  # the deadline of the tick last waited for (perf_counter, s)
        self.ticks = 0  # ticks waited for so far; the next one is due at t0 + ticks·period
        self.late_s = 0.0  # how long after its deadline the last wait returned (s)

    def wait(self) -> int:
        """Block until the next tick is due (at once for the first, and for a late one);
        returns its index k (0, 1, ...)."""
        now = time.perf_counter()
        if self.t0 is None:
            self.t0 = now
        k = self.ticks
        self.due = self.t0 + k * self.period_s
        wait = self.due - now
        if wait > self.spin_s:
            time.sleep(wait - self.spin_s)
        if self.spin_s > 0:
            while time.perf_counter() < self.due:
                pass
        # (a wait that returns more than a period late made its tick overrun before any work:
        # the scheduler or the hypervisor, not the loop; the live loop counts those apart)
        self.late_s = time.perf_counter() - self.due
        self.ticks = k + 1
        return k

    def elapsed(self) -> float:
        """Seconds since tick 0 (0 before the first `wait()`)."""
        return 0.0 if self.t0 is None else time.perf_counter() - self.t0
