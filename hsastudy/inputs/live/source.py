"""The real-time input source: paces ticks at Δt on the wall clock, newest sample wins.

The link belongs to the bridge that shook hands (`wire`: its hello, our welcome). Malformed,
wrong-version, out-of-order, out-of-workspace and foreign datagrams (from anything but that
bridge) are counted and dropped, never raised; a device silent for longer than the protocol's
timeout pauses the trial (`records.Pause`).
"""

from __future__ import annotations

import gc
import math
import os
import socket
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from hsastudy.engine.sim import Engine
from hsastudy.errors import HsaStudyError
from hsastudy.inputs import SourceBase
from hsastudy.inputs.deadline import Deadline
from hsastudy.inputs.live.wire import (
    HANDSHAKE,
    HELLO_MAGIC,
    SAMPLE,
    SAMPLE_MAGIC,
    VERSION,
    pack_force,
    pack_welcome,
    parse_url,
)
from hsastudy.records import Pause, Sample, finite_or_none
from hsastudy.vocab import EventKind

SPIN_S = 0.0002  # the last part of each wait is spun, not slept (sleep overshoots ~0.1 ms)
RT_PRIORITY = 10  # SCHED_FIFO priority of the live loop, where permitted


@dataclass(frozen=True, slots=True)
class Received:
    """One accepted sample datagram: its sequence number, the force it acknowledges, the
    sample, and when it arrived (perf_counter, s)."""

    seq: int
    ack: int
    sample: Sample
    rx_s: float


@dataclass
class LinkStats:
    """Counters of one trial's link; tick_ms is the work per tick, deadline -> force sent."""

    accepted: int = 0
    malformed: int = 0
    wrong_version: int = 0
    out_of_order: int = 0
    out_of_workspace: int = 0
    foreign: int = 0  # samples or hellos from anything but the bridge that holds the link
    restarts: int = 0  # a bridge said hello anew while the link was lost, and took it
    lost: int = 0  # samples never received (gaps in the link's sequence numbers)
    ticks: int = 0  # ticks the engine ran (the log's ticks)
    paused_ticks: int = 0  # periods the loop waited for the lost device (no engine tick)
    overruns: int = 0  # periods (of either kind) whose work took longer than the period
    # ... of which the wait for the deadline itself returned more than a period late (the loop
    # was not running: the OS scheduler, or on a VM the hypervisor's steal, not our work)
    overruns_woken_late: int = 0
    pauses: int = 0
    tick_ms: list = field(default_factory=list)
    rtt_ms: list = field(default_factory=list)

    def rejected(self) -> int:
        """Datagrams received and dropped."""
        return (
            self.malformed + self.wrong_version + self.out_of_order + self.out_of_workspace
            + self.foreign
        )  # fmt: skip

    def counters(self) -> tuple[int, int, int, int, int]:
        """(accepted, rejected, lost, overruns, foreign) so far: cheap, for a status display."""
        return self.accepted, self.rejected(), self.lost, self.overruns, self.foreign

    def summary(self) -> dict:
        """JSON-able counts and percentiles (null where nothing was measured)."""
        q = sorted(self.tick_ms)
        return {
            "accepted": self.accepted,
            "malformed": self.malformed,
            "wrong_version": self.wrong_version,
            "out_of_order": self.out_of_order,
            "out_of_workspace": self.out_of_workspace,
            "foreign": self.foreign,
            "rejected": self.rejected(),
            "restarts": self.restarts,
            "lost": self.lost,
            "ticks": self.ticks,
            "paused_ticks": self.paused_ticks,
            "overruns": self.overruns,
            "overrun_pct": 100.0 * self.overruns / max(1, self.ticks + self.paused_ticks),
            "overruns_woken_late": self.overruns_woken_late,
            "pauses": self.pauses,
            "p99_tick_ms": q[int(0.99 * (len(q) - 1))] if q else None,
            "median_rtt_ms": statistics.median(self.rtt_ms) if self.rtt_ms else None,
        }


class LiveInput(SourceBase):
    """Listens on a UDP address; each tick waits for its deadline and uses the newest sample."""

    kind = "live"

    def __init__(
        self,
        url: str,
        dt_s: float,
        device_timeout_s: float,
        allow_remote: bool = False,
        workspace_m: float = 0.2,
        now: Callable[[], float] = time.perf_counter,
    ):
        """now: the clock (s) a sample's arrival and the link's age are judged by (a test's
        own clock; the tick pacing keeps the wall clock)."""
        self.host, self.port = parse_url(url, allow_remote)
        self.now = now
        self.url = url
        self.dt = dt_s
        self.timeout = device_timeout_s
        self.workspace_m = workspace_m
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((self.host, self.port))
        except OSError as exc:
            self.sock.close()
            raise HsaStudyError(f"cannot listen on {url}: {exc.strerror}") from None
        self.sock.setblocking(False)
        self.stats = LinkStats()
        self._fresh = False
        self.peer: tuple[str, int] | None = None  # the bridge that holds the link
        self.session: int | None = None
        self.last: Received | None = None
        self.clock = Deadline(dt_s, SPIN_S)
        self.paused = False
        self.sample_age_s = float("nan")
        self.wall_s = 0.0

    def describe(self) -> dict:
        return {"kind": "live", "device": self.url, "protocol": "hsastudy-udp-v1"}

    def restart(self) -> None:
        """A new trial on the same link: fresh clock and counters. The samples the bridge sent
        between trials are read first and forgotten (counted, they made the next trial's link
        show hundreds of samples lost and a rate of 330 Hz)."""
        self.poll()
        self.stats = LinkStats()
        self._fresh = True  # a gap before the trial's first sample is not the trial's loss
        self.clock = Deadline(self.dt, SPIN_S)

    def close(self) -> None:
        self.sock.close()

    @property
    def address(self) -> tuple[str, int]:
        """The (host, port) this source listens on."""
        return self.sock.getsockname()

    def poll(self) -> list[Received]:
        """Read every datagram waiting; returns the link's accepted samples in arrival order."""
        got: list[Received] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(512)
            except (BlockingIOError, InterruptedError):
                return got
            except OSError:
                return got
            if len(data) == HANDSHAKE.size and data[:4] == HELLO_MAGIC:
                self._hello(data, addr)
                continue
            if len(data) != SAMPLE.size or data[:4] != SAMPLE_MAGIC:
                self.stats.malformed += 1
                continue
            _, version, session, seq, ack, _, x, y, z, buttons = SAMPLE.unpack(data)
            if version != VERSION:
                self.stats.wrong_version += 1
                continue
            if not all(math.isfinite(v) for v in (x, y, z)):
                self.stats.malformed += 1
                continue
            if max(abs(x), abs(y), abs(z)) > self.workspace_m:
                self.stats.out_of_workspace += 1
                continue
            now = self.now()
            if not self._from_the_link(addr, session, seq, now):
                continue
            self.stats.accepted += 1
            if self.last is not None and seq > self.last.seq + 1 and not self._fresh:
                self.stats.lost += seq - self.last.seq - 1
            self._fresh = False
            self.last = Received(seq, ack, Sample(x, y, z, int(buttons) & 7), now)
            got.append(self.last)

    def _hello(self, data: bytes, addr) -> None:
        """A bridge's hello (`wire`): the first one takes the link; the link's own bridge is
        welcomed again; while the link is lost, a bridge saying hello anew takes it over (it
        started again: its samples count from its first); anything else is foreign."""
        _, version, session, nonce = HANDSHAKE.unpack(data)
        if version != VERSION:
            self.stats.wrong_version += 1
            return
        if session == 0:
            self.stats.malformed += 1
            return
        if self.peer is not None and (addr, session) != (self.peer, self.session):
            lost = self.last is None or self.now() - self.last.rx_s > self.timeout
            if not lost:
                self.stats.foreign += 1
                return
            self.stats.restarts += 1
            self.last = None
        self.peer, self.session = addr, session
        try:
            self.sock.sendto(pack_welcome(session, nonce), addr)
        except OSError:
            pass

    def _from_the_link(self, addr, session: int, seq: int, now: float) -> bool:
        """Whether a valid sample belongs to the link: from the bridge that shook hands (its
        address, port and session), in order."""
        if self.peer is None or addr != self.peer or session != self.session:
            self.stats.foreign += 1
            return False
        if self.last is not None and seq <= self.last.seq:
            self.stats.out_of_order += 1
            return False
        return True

    @property
    def linked(self) -> bool:
        """Whether a bridge has shaken hands (it holds the link)."""
        return self.peer is not None

    def wait_for_bridge(self, timeout_s: float) -> bool:
        """Listen until a bridge has shaken hands (at most timeout_s); whether one has."""
        deadline = time.monotonic() + timeout_s
        while not self.linked and time.monotonic() < deadline:
            self.poll()
            time.sleep(0.005)
        return self.linked

    def send_force(self, seq: int, force_n) -> None:
        """Send a force (device frame, N) answering sample `seq` to the device, if one is known."""
        if self.peer is None:
            return
        try:
            self.sock.sendto(pack_force(seq, force_n), self.peer)
        except OSError:
            pass  # a vanished device must not end the trial

    def next_sample(self, engine: Engine) -> Sample | Pause:
        self.clock.wait()
        self.poll()
        now = self.now()
        self.wall_s = self.clock.elapsed()
        if self.last is None or now - self.last.rx_s > self.timeout:
            if not self.paused:
                self.stats.pauses += 1
            self.paused = True
            self.sample_age_s = float("nan") if self.last is None else now - self.last.rx_s
            return Pause(EventKind.DEVICE_LOST, self.wall_s)
        self.paused = False
        self.sample_age_s = now - self.last.rx_s
        return self.last.sample

    def feel(self, force_n) -> None:
        self.send_force(
            self.last.seq if self.last else 0, (0.0, 0.0, 0.0) if self.paused else force_n
        )
        done = time.perf_counter()
        if self.paused:
            self.stats.paused_ticks += 1
        else:
            self.stats.ticks += 1
        work = done - self.clock.due
        self.stats.tick_ms.append(work * 1000.0)
        if work > self.dt:
            self.stats.overruns += 1
            self.stats.overruns_woken_late += self.clock.late_s > self.dt

    def tick_extra(self) -> dict:
        return {"wall_s": self.wall_s, "sample_age_s": finite_or_none(self.sample_age_s)}

    def link_summary(self) -> dict:
        return self.stats.summary()

    def stats_counters(self) -> tuple[int, int, int, int, int]:
        """The current trial's `LinkStats.counters()` (its stats are replaced at each restart)."""
        return self.stats.counters()

    def pacing(self):
        return realtime()


@contextmanager
def realtime() -> Iterator[None]:
    """For the length of a live trial: no garbage-collector pauses (collected afterwards),
    real-time FIFO scheduling where the OS allows it (root or CAP_SYS_NICE), so a busy machine
    cannot preempt the control loop, and, on Linux, the timer slack at 1 ns (a sleep wakes when
    asked, not up to 50 us later, when FIFO is refused). Each is undone afterwards. Measured and
    left out: pinning the loop to its core (it can no longer move away from a core that an
    interrupt or another real-time task holds) and mlockall (0.34 s to lock the process's 360 MB
    before the first tick, for ~300 minor page faults per 30 s trial that cause no overrun)."""
    gc.collect()
    gc.disable()
    old_policy = None
    try:
        old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
    except (AttributeError, OSError):
        old_policy = None  # not permitted: run at normal priority
    undo = _linux_realtime()
    try:
        yield
    finally:
        undo()
        if old_policy is not None:
            try:
                os.sched_setscheduler(0, *old_policy)
            except OSError:
                pass
        gc.enable()


PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30


def _linux_realtime():
    """A 1 ns timer slack where the OS permits it; returns the function that undoes it."""
    if not sys.platform.startswith("linux"):
        return lambda: None
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:
        return lambda: None
    slack = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    slack_set = slack >= 0 and libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0

    def undo() -> None:
        if slack_set:
            libc.prctl(PR_SET_TIMERSLACK, slack, 0, 0, 0)

    return undo
