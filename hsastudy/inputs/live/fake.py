"""A stand-in device: the reference bridge, for rehearsals and tests.

It says hello (`wire.BridgeLink`), streams a recording or a scripted stylus motion to hsastudy
at a fixed rate and records the forces it receives (a CSV of t_s, seq, fx_n, fy_n, fz_n).
"""

from __future__ import annotations

import csv
import math
import random
import socket
import time
from collections.abc import Callable

from hsastudy.inputs.deadline import Deadline
from hsastudy.inputs.live.wire import BridgeLink, pack_sample


def scripted_motion(t: float) -> tuple[float, float, float, int]:
    """A slow forward-and-weave stylus motion at t (s): x, y, z (m, device frame), buttons."""
    return 0.006 * math.sin(0.7 * t), 0.0, -0.016 - 0.004 * math.sin(0.3 * t), 0


def run_fake_device(
    host: str,
    port: int,
    rate_hz: float,
    duration_s: float | None = None,
    recording=None,
    forces_out=None,
    stop=None,
    session: int | None = None,
    announce: Callable[[tuple[str, int], int], None] | None = None,
) -> dict:
    """Stream samples to host:port at rate_hz and record the forces that come back.

    recording: (times, samples) to stream instead of the scripted motion (ends with it).
    forces_out: a CSV path for (t_s, seq, fx_n, fy_n, fz_n) as received. stop: a callable that
    returns True to end early. session: the wire's session number (default: a random one, as a
    bridge draws when it starts). announce: called once with the (host, port) the fake sends
    from and hears forces on, and its session. Ctrl-C ends it like a stop. Returns
    {"samples_sent", "forces_received", "seconds", "interrupted"}.
    """
    session = random.randrange(1, 1 << 16) if session is None else session
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    # Room for 1 s of forces at 1 kHz: a bridge the OS does not run for a while (a loaded
    # machine) reads them late rather than losing them (the default holds about 0.3 s).
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    link = BridgeLink(sock, host, port, session)
    if announce is not None:
        announce(sock.getsockname(), session)
    clock = Deadline(1.0 / rate_hz)
    interrupted = False
    seq, ack = 0, 0
    forces = []
    index = 0
    try:
        while True:
            t = clock.wait() * clock.period_s
            if duration_s is not None and t >= duration_s:
                break
            if stop is not None and stop():
                break
            if recording is not None:
                times, samples = recording
                while index + 1 < len(times) and times[index + 1] <= t:
                    index += 1
                if t > times[-1] + clock.period_s:
                    break
                s = samples[index]
                x, y, z, b = s.x_m, s.y_m, s.z_m, s.buttons
            else:
                x, y, z, b = scripted_motion(t)
            # the forces that came in since the last sample first, so that this sample
            # acknowledges them (read after sending, each ack waited a period more: the 20 ms
            # round trip at 100 Hz that `device check` measured was the fake's own)
            for fseq, fx, fy, fz in link.receive():
                ack = max(ack, fseq)
                forces.append((clock.elapsed(), fseq, fx, fy, fz))
            now = time.monotonic()
            link.hello_if_due(now)
            seq += 1
            link.send(pack_sample(seq, ack, now, x, y, z, b, session))
    except KeyboardInterrupt:  # Ctrl-C ends a stand-in device: its summary still counts
        interrupted = True
    finally:
        sock.close()
        if forces_out is not None:
            with open(forces_out, "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["t_s", "seq", "fx_n", "fy_n", "fz_n"])
                w.writerows([(repr(a), b, repr(c), repr(d), repr(e)) for a, b, c, d, e in forces])
    return {
        "samples_sent": seq,
        "forces_received": len(forces),
        "seconds": clock.elapsed(),
        "interrupted": interrupted,
    }
