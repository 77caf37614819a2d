"""The UDP wire format between hsastudy and a device bridge (little-endian, fixed size, v1).

  device -> hsastudy  "HSAS" sample, 52 bytes: struct "<4sHHII4dI"
      magic b"HSAS", version u16 = 1, session u16 (a random number the bridge draws when it
      starts, 1-65535; 0 = none, as in bridges written before it), seq u32 (increasing),
      ack u32 (seq of the newest force packet the device has applied, 0 if none),
      device_time_s f64 (the bridge's monotonic clock), x_m, y_m, z_m f64 (stylus, device frame:
      x right, y up, z toward the user), buttons u32 (1 yaw ccw, 2 yaw cw, 4 inspect)
  hsastudy -> device  "HSAF" force, 36 bytes: struct "<4sHHI3d"
      magic b"HSAF", version u16 = 1, reserved u16 = 0, seq u32 (echo of the sample it answers),
      fx_n, fy_n, fz_n f64 (device frame, already saturated)

  device -> hsastudy  "HSAH" hello, 12 bytes: struct "<4sHHI"
      magic b"HSAH", version u16 = 1, session u16 (the bridge's, 1-65535), nonce u32 (random)
  hsastudy -> device  "HSAW" welcome, 12 bytes: struct "<4sHHI"
      magic b"HSAW", version u16 = 1, session u16 and nonce u32 (echoes of the hello's)

The host binds loopback unless another address is explicitly allowed. The link belongs to one
bridge, the one that shook hands: a bridge says hello (every HELLO_EVERY_S until it is welcomed,
then every HELLO_AGAIN_S, so a new `run` finds it), and the first hello fixes the link's
address, port and session, answered by a welcome. Samples from anything else (a sender that
never said hello, another session, another port) are counted as foreign and ignored, whenever
they come: a stray sender cannot move the stylus or take the forces, before the bridge, during
a dropout or after it. Only while the link is lost (no sample for the device time-out) may a
bridge that says hello anew (it started again) take it over.
"""

from __future__ import annotations

import random
import socket
import struct
from urllib.parse import urlparse

from hsastudy.errors import HsaStudyError
from hsastudy.netaddr import listen_ip

SAMPLE = struct.Struct("<4sHHII4dI")
FORCE = struct.Struct("<4sHHI3d")
HANDSHAKE = struct.Struct("<4sHHI")
SAMPLE_MAGIC, FORCE_MAGIC, VERSION = b"HSAS", b"HSAF", 1
HELLO_MAGIC, WELCOME_MAGIC = b"HSAH", b"HSAW"
HELLO_EVERY_S = 0.05  # a bridge's hello, until it is welcomed (ours)
HELLO_AGAIN_S = 0.5  # ... and afterwards, so that the next `run` finds it (ours)


def parse_url(url: str, allow_remote: bool = False) -> tuple[str, int]:
    """(ip, port) of a udp://HOST:PORT address; a non-loopback host only if allow_remote."""
    u = urlparse(url)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme != "udp" or not u.hostname or not port:
        raise HsaStudyError(
            f"device address {url!r}: expected udp://HOST:PORT with a port 1-65535, "
            "e.g. udp://127.0.0.1:9870"
        )
    return listen_ip(u.hostname, f"device address {url!r}", "listening", allow_remote), port


def pack_sample(
    seq: int, ack: int, t: float, x: float, y: float, z: float, buttons: int, session: int = 0
) -> bytes:
    return SAMPLE.pack(SAMPLE_MAGIC, VERSION, session, seq, ack, t, x, y, z, buttons)


def pack_force(seq: int, f) -> bytes:
    return FORCE.pack(FORCE_MAGIC, VERSION, 0, seq, *f)


def pack_hello(session: int, nonce: int) -> bytes:
    return HANDSHAKE.pack(HELLO_MAGIC, VERSION, session, nonce)


def pack_welcome(session: int, nonce: int) -> bytes:
    return HANDSHAKE.pack(WELCOME_MAGIC, VERSION, session, nonce)


class BridgeLink:
    """A device bridge's side of the link (the fake device, the Touch bridge): its hellos, and
    the forces and welcome that come back, on a non-blocking socket.

    session: the bridge's session number (1-65535, drawn when it starts).
    """

    def __init__(self, sock: socket.socket, host: str, port: int, session: int):
        if not 1 <= session <= 0xFFFF:
            raise ValueError(f"session must be 1-65535, got {session}")  # a programming error
        self.sock, self.to, self.session = sock, (host, port), session
        self.nonce = random.randrange(1, 1 << 32)
        self.welcomed = False
        self._next_hello = 0.0

    def hello_if_due(self, now: float) -> None:
        """Say hello if it is time (now: time.monotonic())."""
        if now < self._next_hello:
            return
        self._next_hello = now + (HELLO_AGAIN_S if self.welcomed else HELLO_EVERY_S)
        try:
            self.sock.sendto(pack_hello(self.session, self.nonce), self.to)
        except OSError:
            pass  # no host yet: it is said again

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.to)
        except OSError:
            pass  # no host yet: keep streaming

    def receive(self) -> list[tuple[int, float, float, float]]:
        """Every force datagram waiting, as (seq, fx, fy, fz) in arrival order; a welcome that
        answers this bridge's hello marks it welcomed; anything else is dropped."""
        got: list[tuple[int, float, float, float]] = []
        while True:
            try:
                data = self.sock.recv(512)
            except OSError:  # nothing more waiting (BlockingIOError), or no host (refused)
                return got
            if len(data) == FORCE.size and data[:4] == FORCE_MAGIC:
                _, _, _, seq, fx, fy, fz = FORCE.unpack(data)
                got.append((seq, fx, fy, fz))
            elif len(data) == HANDSHAKE.size and data[:4] == WELCOME_MAGIC:
                _, version, session, nonce = HANDSHAKE.unpack(data)
                if (version, session, nonce) == (VERSION, self.session, self.nonce):
                    self.welcomed = True
