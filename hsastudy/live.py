"""Live device input over UDP: the wire format, the real-time input source, a fake device.

Wire format (little-endian, fixed size, version 1):

  device -> hsastudy  "HSAS" sample, 52 bytes: struct "<4sHHII4dI"
      magic b"HSAS", version u16 = 1, reserved u16 = 0, seq u32 (increasing),
      ack u32 (seq of the newest force packet the device has applied, 0 if none),
      device_time_s f64 (the bridge's monotonic clock), x_m, y_m, z_m f64 (stylus, device frame:
      x right, y up, z toward the user), buttons u32 (1 yaw ccw, 2 yaw cw, 4 inspect)
  hsastudy -> device  "HSAF" force, 36 bytes: struct "<4sHHI3d"
      magic b"HSAF", version u16 = 1, reserved u16 = 0, seq u32 (echo of the sample it answers),
      fx_n, fy_n, fz_n f64 (device frame, already saturated)

Malformed, wrong-version and out-of-order packets are counted and dropped, never raised. The
host binds loopback unless explicitly allowed to bind another address.
"""

from __future__ import annotations

import csv
import gc
import ipaddress
import math
import os
import socket
import statistics
import struct
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from urllib.parse import urlparse

from .errors import HsaStudyError
from .sim import Engine, Sample

SAMPLE = struct.Struct("<4sHHII4dI")
FORCE = struct.Struct("<4sHHI3d")
SAMPLE_MAGIC, FORCE_MAGIC, VERSION = b"HSAS", b"HSAF", 1
PAUSE = object()  # next_sample's answer while the device is lost
SPIN_S = 0.0002  # the last part of each wait is spun, not slept (sleep overshoots ~0.1 ms)
RT_PRIORITY = 10  # SCHED_FIFO priority of the live loop, where permitted


def parse_url(url: str, allow_remote: bool = False) -> tuple[str, int]:
    u = urlparse(url)
    if u.scheme != "udp" or not u.hostname or not u.port:
        raise HsaStudyError(
            f"--device {url!r}: expected udp://HOST:PORT, e.g. udp://127.0.0.1:9870"
        )
    try:
        ip = ipaddress.ip_address(socket.gethostbyname(u.hostname))
    except (OSError, ValueError):
        raise HsaStudyError(f"--device {url!r}: cannot resolve {u.hostname!r}") from None
    if not ip.is_loopback and not allow_remote:
        raise HsaStudyError(
            f"--device {url!r}: {ip} is not a loopback address; pass "
            "--allow-remote to listen on another interface"
        )
    return str(ip), u.port


def pack_sample(seq: int, ack: int, t: float, x: float, y: float, z: float, buttons: int) -> bytes:
    return SAMPLE.pack(SAMPLE_MAGIC, VERSION, 0, seq, ack, t, x, y, z, buttons)


def pack_force(seq: int, f) -> bytes:
    return FORCE.pack(FORCE_MAGIC, VERSION, 0, seq, *f)


@dataclass
class LinkStats:
    accepted: int = 0
    malformed: int = 0
    wrong_version: int = 0
    out_of_order: int = 0
    ticks: int = 0
    overruns: int = 0
    pauses: int = 0
    tick_ms: list = field(default_factory=list)  # work per tick, deadline -> force sent
    rtt_ms: list = field(default_factory=list)

    def summary(self) -> dict:
        q = sorted(self.tick_ms)
        return {
            "accepted": self.accepted,
            "malformed": self.malformed,
            "wrong_version": self.wrong_version,
            "out_of_order": self.out_of_order,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "overrun_pct": 100.0 * self.overruns / max(1, self.ticks),
            "pauses": self.pauses,
            "p99_tick_ms": q[int(0.99 * (len(q) - 1))] if q else float("nan"),
            "median_rtt_ms": statistics.median(self.rtt_ms) if self.rtt_ms else float("nan"),
        }


class LiveInput:
    """The real-time input source: paces ticks at dt on the wall clock, newest sample wins."""

    kind = "live"

    def __init__(self, url: str, dt_s: float, device_timeout_s: float, allow_remote: bool = False):
        self.host, self.port = parse_url(url, allow_remote)
        self.url = url
        self.dt = dt_s
        self.timeout = device_timeout_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((self.host, self.port))
        except OSError as exc:
            self.sock.close()
            raise HsaStudyError(f"cannot listen on {url}: {exc.strerror}") from None
        self.sock.setblocking(False)
        self.stats = LinkStats()
        self.peer = None
        self.last = None  # (seq, sample, rx_time)
        self._t0 = None
        self._k = 0
        self._deadline = 0.0
        self.paused = False
        self.sample_age_s = float("nan")
        self.wall_s = 0.0

    def describe(self) -> dict:
        return {"kind": "live", "device": self.url, "protocol": "hsastudy-udp-v1"}

    def restart(self) -> None:
        """A new trial on the same link: fresh clock and counters."""
        self.stats = LinkStats()
        self._t0 = None
        self._k = 0

    def close(self) -> None:
        self.sock.close()

    def _drain(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(512)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if len(data) != SAMPLE.size or data[:4] != SAMPLE_MAGIC:
                self.stats.malformed += 1
                continue
            magic, version, _, seq, ack, t, x, y, z, buttons = SAMPLE.unpack(data)
            if version != VERSION:
                self.stats.wrong_version += 1
                continue
            if not all(math.isfinite(v) and abs(v) < 1.0 for v in (x, y, z)):
                self.stats.malformed += 1
                continue
            if self.last is not None and seq <= self.last[0]:
                self.stats.out_of_order += 1
                continue
            self.stats.accepted += 1
            self.peer = addr
            self.last = (seq, Sample(x, y, z, int(buttons) & 7), time.perf_counter(), ack)

    def next_sample(self, engine: Engine):
        now = time.perf_counter()
        if self._t0 is None:
            self._t0 = now
        self._deadline = self._t0 + self._k * self.dt
        wait = self._deadline - now
        if wait > SPIN_S:
            time.sleep(wait - SPIN_S)
        while time.perf_counter() < self._deadline:
            pass
        self._k += 1
        self._drain()
        now = time.perf_counter()
        self.wall_s = now - self._t0
        if self.last is None or now - self.last[2] > self.timeout:
            if not self.paused:
                self.stats.pauses += 1
            self.paused = True
            self.sample_age_s = float("nan") if self.last is None else now - self.last[2]
            return PAUSE
        self.paused = False
        self.sample_age_s = now - self.last[2]
        return self.last[1]

    def feel(self, force_n) -> None:
        f = (0.0, 0.0, 0.0) if self.paused else force_n
        if self.peer is not None:
            try:
                self.sock.sendto(pack_force(self.last[0] if self.last else 0, f), self.peer)
            except OSError:
                pass  # a vanished device must not end the trial
        done = time.perf_counter()
        self.stats.ticks += 1
        work = done - self._deadline
        self.stats.tick_ms.append(work * 1000.0)
        if work > self.dt:
            self.stats.overruns += 1

    def tick_extra(self) -> dict:
        return {"wall_s": self.wall_s, "sample_age_s": self.sample_age_s}


# ---- the fake device --------------------------------------------------------------------------
def scripted_motion(t: float) -> tuple[float, float, float, int]:
    """A slow forward-and-weave stylus motion (m, device frame)."""
    return 0.006 * math.sin(0.7 * t), 0.0, -0.016 - 0.004 * math.sin(0.3 * t), 0


def run_fake_device(
    host: str,
    port: int,
    rate_hz: float,
    duration_s: float | None = None,
    recording=None,
    forces_out=None,
    stop=None,
) -> dict:
    """Stream samples to host:port at rate_hz and record the forces that come back.

    recording: (times, samples) to stream instead of the scripted motion (ends with it).
    forces_out: a CSV path for (t_s, seq, fx_n, fy_n, fz_n) as received. stop: a callable that
    returns True to end early. Returns counts.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    dt = 1.0 / rate_hz
    t0 = time.perf_counter()
    seq, ack, k = 0, 0, 0
    forces = []
    index = 0
    try:
        while True:
            t = k * dt
            if duration_s is not None and t >= duration_s:
                break
            if stop is not None and stop():
                break
            if recording is not None:
                times, samples = recording
                while index + 1 < len(times) and times[index + 1] <= t:
                    index += 1
                if t > times[-1] + dt:
                    break
                s = samples[index]
                x, y, z, b = s.x_m, s.y_m, s.z_m, s.buttons
            else:
                x, y, z, b = scripted_motion(t)
            seq += 1
            try:
                sock.sendto(pack_sample(seq, ack, time.monotonic(), x, y, z, b), (host, port))
            except OSError:
                pass
            while True:
                try:
                    data = sock.recv(512)
                except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                    break
                except OSError:
                    break
                if len(data) == FORCE.size and data[:4] == FORCE_MAGIC:
                    _, _, _, fseq, fx, fy, fz = FORCE.unpack(data)
                    ack = max(ack, fseq)
                    forces.append((time.perf_counter() - t0, fseq, fx, fy, fz))
            k += 1
            wait = t0 + k * dt - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
    finally:
        sock.close()
        if forces_out is not None:
            with open(forces_out, "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["t_s", "seq", "fx_n", "fy_n", "fz_n"])
                w.writerows([(repr(a), b, repr(c), repr(d), repr(e)) for a, b, c, d, e in forces])
    return {"samples_sent": seq, "forces_received": len(forces)}


def check_device(url: str, seconds: float, dt_s: float, allow_remote: bool = False) -> dict:
    """Listen like a trial would for `seconds`, answer with zero forces; rate, loss, latency."""
    src = LiveInput(url, dt_s, device_timeout_s=0.1, allow_remote=allow_remote)
    sent: dict[int, float] = {}
    seqs, rtts = [], []
    t_end = time.perf_counter() + seconds
    last_ack = 0
    try:
        while time.perf_counter() < t_end:
            time.sleep(0.0002)
            before = src.last
            src._drain()
            if src.last is not None and src.last is not before:
                seq, _, rx, ack = src.last
                seqs.append(seq)
                if ack > last_ack and ack in sent:
                    rtts.append((rx - sent[ack]) * 1000.0)
                    last_ack = ack
                src.sock.sendto(pack_force(seq, (0.0, 0.0, 0.0)), src.peer)
                sent[seq] = time.perf_counter()
    finally:
        src.close()
    if len(seqs) < 2:
        raise HsaStudyError(f"no samples from a device on {url} in {seconds:g} s")
    span = seqs[-1] - seqs[0] + 1
    rate = (len(seqs) - 1) / seconds
    rtts.sort()
    out = {
        "samples": len(seqs),
        "rate_hz": rate,
        "loss_pct": 100.0 * (1 - len(seqs) / span),
        "rtt_median_ms": statistics.median(rtts) if rtts else float("nan"),
        "rtt_p99_ms": rtts[int(0.99 * (len(rtts) - 1))] if rtts else float("nan"),
        "malformed": src.stats.malformed + src.stats.wrong_version,
    }
    ok = rate >= 0.95 / dt_s and out["loss_pct"] < 1.0 and (out["rtt_p99_ms"] < dt_s * 1000)
    out["verdict"] = (
        f"ok for Δt = {dt_s:g} s"
        if ok
        else (
            f"NOT ok for Δt = {dt_s:g} s (needs ≥ {0.95 / dt_s:.0f} Hz, < 1 % loss, "
            f"p99 round trip < {dt_s * 1000:.1f} ms)"
        )
    )
    return out


def _spin() -> None:
    while True:
        pass


def bench_live_loop(
    protocol, rate_hz: float = 1000.0, seconds: float = 30.0, busy_core: bool = True
) -> dict:
    """Overruns and tick latency of the live loop at rate_hz against the fake device (in its own
    process), with another process keeping a second core busy."""
    import multiprocessing

    from .layout import generate_layout

    ctx = multiprocessing.get_context("spawn")
    port = _free_port()
    fake = ctx.Process(
        target=run_fake_device, args=("127.0.0.1", port, rate_hz, seconds + 5.0), daemon=True
    )
    busy = ctx.Process(target=_spin, daemon=True) if busy_core else None
    src = LiveInput(f"udp://127.0.0.1:{port}", 1.0 / rate_hz, protocol.live.device_timeout_s)
    fake.start()
    if busy:
        busy.start()
    layout = generate_layout(1, protocol)
    engine = Engine(protocol, layout, protocol.condition("HSA"), dt_s=1.0 / rate_hz)
    try:
        deadline = time.perf_counter() + 10.0
        while src.last is None and time.perf_counter() < deadline:  # the device is up
            src._drain()
            time.sleep(0.01)
        with realtime():
            for _ in range(int(seconds * rate_hz)):
                s = src.next_sample(engine)
                if s is PAUSE:
                    src.feel((0.0, 0.0, 0.0))
                    continue
                if engine.done:
                    break
                tick, _ = engine.step(s)
                src.feel(tick.force_n)
    finally:
        for proc in (fake, busy):
            if proc is not None:
                proc.terminate()
                proc.join(timeout=2)
        src.close()
    return {
        "rate_hz": rate_hz,
        "seconds": seconds,
        "busy_second_core": busy_core,
        **src.stats.summary(),
    }


@contextmanager
def realtime():
    """For the length of a live trial: no garbage-collector pauses (collected afterwards), and
    real-time FIFO scheduling where the OS allows it (root or CAP_SYS_NICE), so a busy machine
    cannot preempt the control loop. Both are undone afterwards."""
    gc.collect()
    gc.disable()
    old_policy = None
    try:
        old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
    except (AttributeError, OSError):
        old_policy = None  # not permitted: run at normal priority
    try:
        yield
    finally:
        if old_policy is not None:
            try:
                os.sched_setscheduler(0, *old_policy)
            except OSError:
                pass
        gc.enable()


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port
