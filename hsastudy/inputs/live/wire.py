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

The host binds loopback unless another address is explicitly allowed. The link belongs to one
bridge: the first valid sample fixes its address, port and session; datagrams from anything else
are counted and ignored. Only while the link is lost may another bridge take it over, and only
if it shows that it started again: a new session number, or a sequence that starts again.
"""

from __future__ import annotations

import socket
import struct
from urllib.parse import urlparse

from hsastudy.errors import HsaStudyError
from hsastudy.netaddr import listen_ip

SAMPLE = struct.Struct("<4sHHII4dI")
FORCE = struct.Struct("<4sHHI3d")
SAMPLE_MAGIC, FORCE_MAGIC, VERSION = b"HSAS", b"HSAF", 1
RESTART_SEQ = 100  # a sequence number this low, after the link was lost, is a bridge restarting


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


def receive_forces(sock: socket.socket) -> list[tuple[int, float, float, float]]:
    """Every force datagram waiting on a non-blocking socket, as (seq, fx, fy, fz) in arrival
    order (a device bridge's side); datagrams of another size or magic are dropped."""
    got: list[tuple[int, float, float, float]] = []
    while True:
        try:
            data = sock.recv(512)
        except OSError:  # nothing more waiting (BlockingIOError), or no host (refused)
            return got
        if len(data) == FORCE.size and data[:4] == FORCE_MAGIC:
            _, _, _, seq, fx, fy, fz = FORCE.unpack(data)
            got.append((seq, fx, fy, fz))
