"""The 3D Systems Touch bridge: OpenHaptics' HD library (libHD) through ctypes, on the wire.

`run_touch_bridge` speaks the same UDP format as the fake device (`wire`): it streams the
stylus (HD_CURRENT_POSITION, mm -> m, minus an origin; HD's frame is the protocol's device frame:
x right, y up, z toward the user) and its two buttons (button 1 -> bit 1, yaw left; button 2 ->
bit 2, yaw right; inspection is the participant's space bar) at `rate_hz`, and applies the
forces hsastudy sends in the device's servo loop (hdScheduleAsynchronous, about 1 kHz):
clamped to the device's nominal continuous force (HD_NOMINAL_MAX_CONTINUOUS_FORCE, or the
Touch's 0.88 N if the library does not report it; the norm is scaled, the direction kept, and
never exceeded), and zero the moment the host has been silent
for `silence_s`. On the way out the force is set to zero before the scheduler stops.

Which library: HSASTUDY_LIBHD (a path), else "libHD.so" as the dynamic loader finds it (the
OpenHaptics SDK for Linux and the Touch device driver install it). pyOpenHaptics is not used:
it loads libHD at import, prints, and re-declares every function's signature on each call,
which a 1 kHz servo callback cannot afford.
"""

from __future__ import annotations

import ctypes
import math
import os
import random
import socket
import time

from hsastudy.errors import HsaStudyError
from hsastudy.inputs.deadline import Deadline
from hsastudy.inputs.live.wire import BridgeLink, pack_sample

LIBRARY_ENV = "HSASTUDY_LIBHD"
# OpenHaptics hdDefines.h
HD_CURRENT_BUTTONS = 0x2000
HD_CURRENT_POSITION = 0x2050
HD_NOMINAL_MAX_CONTINUOUS_FORCE = 0x2604
HD_CURRENT_FORCE = 0x2700
HD_FORCE_OUTPUT = 0x4000
HD_INVALID_HANDLE = 0xFFFFFFFF
HD_CALLBACK_DONE, HD_CALLBACK_CONTINUE = 0, 1
HD_MAX_SCHEDULER_PRIORITY = 0xFFFF
HD_DEVICE_BUTTON_1, HD_DEVICE_BUTTON_2 = 1, 2

INSTALL = (
    "the Touch bridge needs OpenHaptics' libHD: install the OpenHaptics SDK for Linux and the "
    f"Touch device driver (3D Systems), or set {LIBRARY_ENV} to the path of libHD.so"
)


class HDErrorInfo(ctypes.Structure):
    _fields_ = [("errorCode", ctypes.c_uint), ("internalErrorCode", ctypes.c_int),
                ("hHD", ctypes.c_uint)]  # fmt: skip


CALLBACK = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_void_p)
# Calls the bridge makes when the library has them (a reduced stand-in may not): errors are then
# not read, and the device not released at the end.
OPTIONAL = ("hdGetError", "hdUnschedule", "hdDisableDevice")
TOUCH_CONTINUOUS_FORCE_N = 0.88  # the Touch's nominal continuous force (3D Systems' specification)


def load_hd():
    """libHD with the signatures of the calls the bridge makes; HsaStudyError if absent."""
    name = os.environ.get(LIBRARY_ENV) or "libHD.so"
    try:
        hd = ctypes.CDLL(name)
    except OSError:
        raise HsaStudyError(f"{INSTALL} (could not load {name})") from None
    u, i, d = ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_double)
    sig = {
        "hdInitDevice": ([ctypes.c_char_p], u),
        "hdDisableDevice": ([u], None),
        "hdEnable": ([u], None),
        "hdStartScheduler": ([], None),
        "hdStopScheduler": ([], None),
        "hdScheduleAsynchronous": ([CALLBACK, ctypes.c_void_p, ctypes.c_ushort], ctypes.c_ulong),
        "hdUnschedule": ([ctypes.c_ulong], None),
        "hdBeginFrame": ([u], None),
        "hdEndFrame": ([u], None),
        "hdGetDoublev": ([u, d], None),
        "hdGetIntegerv": ([u, ctypes.POINTER(i)], None),
        "hdSetDoublev": ([u, d], None),
        "hdGetError": ([], HDErrorInfo),
    }
    for fn, (args, res) in sig.items():
        try:
            f = getattr(hd, fn)
        except AttributeError:
            if fn in OPTIONAL:
                continue
            raise HsaStudyError(f"{name} has no {fn}: not OpenHaptics' libHD. {INSTALL}") from None
        f.argtypes, f.restype = args, res
    return hd


def _call(hd, fn: str, *args):
    """An optional HD call (OPTIONAL), if the library has it."""
    f = getattr(hd, fn, None)
    return None if f is None else f(*args)


def clamp(force, limit: float) -> tuple[float, float, float]:
    """The force (N) with its norm at most limit (N), direction kept."""
    fx, fy, fz = force
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    if n <= limit or n == 0.0:
        return fx, fy, fz
    k = limit / n
    while math.sqrt((fx * k) ** 2 + (fy * k) ** 2 + (fz * k) ** 2) > limit:  # (rounding)
        k = math.nextafter(k, 0.0)
    return fx * k, fy * k, fz * k


class _Servo:
    """What the servo callback and the network loop share (plain attributes: each is replaced
    whole, under the GIL)."""

    def __init__(self, hd, handle: int, limit_n: float, silence_s: float, origin_m):
        self.hd, self.handle = hd, handle
        self.limit_n, self.silence_s, self.origin_m = limit_n, silence_s, origin_m
        self.force = (0.0, 0.0, 0.0)  # newest from the host, device frame (N)
        self.force_seq = 0
        self.force_rx = -math.inf  # time.monotonic() of its arrival
        self.applied_seq = 0  # the newest force seq the servo loop has applied (the wire's ack)
        self.stylus = (0.0, 0.0, 0.0)  # m, device frame, minus the origin
        self.buttons = 0
        self.ticks = 0
        self.error = 0
        self.stopping = False
        self._pos = (ctypes.c_double * 3)()
        self._btn = ctypes.c_int()
        self._f = (ctypes.c_double * 3)()
        self.callback = CALLBACK(self._tick)

    def _tick(self, _data) -> int:
        hd, h = self.hd, self.handle
        hd.hdBeginFrame(h)
        hd.hdGetDoublev(HD_CURRENT_POSITION, self._pos)
        hd.hdGetIntegerv(HD_CURRENT_BUTTONS, ctypes.byref(self._btn))
        fresh = time.monotonic() - self.force_rx < self.silence_s and not self.stopping
        f = clamp(self.force, self.limit_n) if fresh else (0.0, 0.0, 0.0)
        self._f[0], self._f[1], self._f[2] = f
        hd.hdSetDoublev(HD_CURRENT_FORCE, self._f)
        hd.hdEndFrame(h)
        if fresh:
            self.applied_seq = self.force_seq
        ox, oy, oz = self.origin_m
        self.stylus = (self._pos[0] / 1e3 - ox, self._pos[1] / 1e3 - oy, self._pos[2] / 1e3 - oz)
        b = self._btn.value
        self.buttons = (1 if b & HD_DEVICE_BUTTON_1 else 0) | (2 if b & HD_DEVICE_BUTTON_2 else 0)
        self.ticks += 1
        err = _call(hd, "hdGetError")
        if err is not None and err.errorCode != 0:
            self.error = err.errorCode
            return HD_CALLBACK_DONE
        return HD_CALLBACK_CONTINUE


def run_touch_bridge(
    host: str,
    port: int,
    rate_hz: float = 1000.0,
    silence_s: float = 0.1,
    origin_m=(0.0, 0.0, 0.0),
    duration_s: float | None = None,
    stop=None,
) -> dict:
    """Drive the Touch until duration_s, stop() or Ctrl-C: samples to host:port at rate_hz,
    forces from it applied in the servo loop. Returns counts (samples sent, forces received,
    servo ticks, the device's force limit)."""
    hd = load_hd()
    handle = hd.hdInitDevice(None)  # HD_DEFAULT_DEVICE
    err = _call(hd, "hdGetError")
    if handle == HD_INVALID_HANDLE or (err is not None and err.errorCode != 0):
        raise HsaStudyError("the Touch did not initialise: is it connected and calibrated?")
    reported = (ctypes.c_double * 1)(math.nan)
    hd.hdGetDoublev(HD_NOMINAL_MAX_CONTINUOUS_FORCE, reported)
    limit = float(reported[0])
    if not (math.isfinite(limit) and limit > 0):  # the library did not say: the Touch's own
        limit = TOUCH_CONTINUOUS_FORCE_N
    servo = _Servo(hd, handle, limit, silence_s, tuple(origin_m))
    hd.hdEnable(HD_FORCE_OUTPUT)
    hd.hdStartScheduler()
    job = hd.hdScheduleAsynchronous(servo.callback, None, HD_MAX_SCHEDULER_PRIORITY)
    deadline = time.monotonic() + 2.0
    while servo.ticks == 0 and time.monotonic() < deadline:  # no sample before the device is read
        time.sleep(0.001)
    if servo.ticks == 0:
        _call(hd, "hdUnschedule", job)
        hd.hdStopScheduler()
        _call(hd, "hdDisableDevice", handle)
        raise HsaStudyError("the Touch's servo loop did not start (is another program using it?)")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    session = random.randrange(1, 1 << 16)
    link = BridgeLink(sock, host, port, session)
    seq, received = 0, 0
    clock = Deadline(1.0 / rate_hz)
    try:
        while servo.error == 0:
            clock.wait()
            if duration_s is not None and clock.elapsed() >= duration_s:
                break
            if stop is not None and stop():
                break
            seq += 1
            x, y, z = servo.stylus
            now = time.monotonic()
            link.hello_if_due(now)
            link.send(pack_sample(seq, servo.applied_seq, now, x, y, z, servo.buttons, session))
            received += _take_forces(link, servo)
    except KeyboardInterrupt:
        pass
    finally:
        servo.stopping = True  # zero force from the next servo tick on
        time.sleep(0.005)
        _call(hd, "hdUnschedule", job)
        hd.hdStopScheduler()
        _call(hd, "hdDisableDevice", handle)
        sock.close()
    if servo.error:
        raise HsaStudyError(f"the Touch reported HD error 0x{servo.error:04x}; bridge stopped")
    return {"samples_sent": seq, "forces_received": received, "servo_ticks": servo.ticks,
            "force_limit_n": servo.limit_n}  # fmt: skip


def _take_forces(link: BridgeLink, servo: _Servo) -> int:
    """Read every force datagram waiting; each one no older (by seq) than the servo's force
    replaces it (a host faster than the bridge answers one sample more than once)."""
    n = 0
    for fseq, fx, fy, fz in link.receive():
        if not all(math.isfinite(v) for v in (fx, fy, fz)) or fseq < servo.force_seq:
            continue
        servo.force, servo.force_seq, servo.force_rx = (fx, fy, fz), fseq, time.monotonic()
        n += 1
    return n
