"""Measuring a device bridge before a session: rate, loss, round trip, and a verdict."""

from __future__ import annotations

import statistics
import time
from typing import Any

from hsastudy.errors import HsaStudyError
from hsastudy.inputs.live.source import LiveInput


def check_device(url: str, seconds: float, dt_s: float, allow_remote: bool = False) -> dict:
    """Listen like a trial would for `seconds`, answering each sample with a zero force.

    Returns samples, rate_hz, loss_pct, rtt_median_ms and rtt_p99_ms (None without a round trip),
    malformed (bad datagrams) and a verdict for the protocol's Δt.
    """
    src = LiveInput(url, dt_s, device_timeout_s=0.1, allow_remote=allow_remote)
    sent: dict[int, float] = {}
    seqs: list[int] = []
    rtts: list[float] = []
    t_end = time.perf_counter() + seconds
    last_ack = 0
    try:
        while time.perf_counter() < t_end:
            time.sleep(0.0002)
            for r in src.poll():
                seqs.append(r.seq)
                if r.ack > last_ack and r.ack in sent:
                    rtts.append((r.rx_s - sent[r.ack]) * 1000.0)
                    last_ack = r.ack
                src.send_force(r.seq, (0.0, 0.0, 0.0))
                sent[r.seq] = time.perf_counter()
    finally:
        src.close()
    if len(seqs) < 2:
        raise HsaStudyError(f"no samples from a device on {url} in {seconds:g} s")
    span = seqs[-1] - seqs[0] + 1
    rate = (len(seqs) - 1) / seconds
    rtts.sort()
    out: dict[str, Any] = {
        "samples": len(seqs),
        "rate_hz": rate,
        "loss_pct": 100.0 * (1 - len(seqs) / span),
        "rtt_median_ms": statistics.median(rtts) if rtts else None,
        "rtt_p99_ms": rtts[int(0.99 * (len(rtts) - 1))] if rtts else None,
        "malformed": src.stats.malformed + src.stats.wrong_version,
    }
    p99 = out["rtt_p99_ms"]
    ok = rate >= 0.95 / dt_s and out["loss_pct"] < 1.0 and p99 is not None and p99 < dt_s * 1000
    out["verdict"] = (
        f"ok for Δt = {dt_s:g} s"
        if ok
        else (
            f"NOT ok for Δt = {dt_s:g} s (needs ≥ {0.95 / dt_s:.0f} Hz, < 1 % loss, "
            f"p99 round trip < {dt_s * 1000:.1f} ms)"
        )
    )
    return out
