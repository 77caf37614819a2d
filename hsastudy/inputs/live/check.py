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
    malformed (bad datagrams), the failures (`failures`) and a verdict for the protocol's Δt.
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
    out["failures"] = failures(out, dt_s)
    out["verdict"] = (
        f"ok for Δt = {dt_s:g} s"
        if not out["failures"]
        else f"NOT ok for Δt = {dt_s:g} s: " + "; ".join(out["failures"])
    )
    return out


LOSS_LIMIT_PCT = 1.0  # ours: more lost samples than this is not a usable link
RATE_SHARE = 0.95  # ours: the bridge must send at least this share of the protocol's rate


def failures(figures: dict, dt_s: float) -> list[str]:
    """Each figure of a check (`check_device`) that fails the protocol's Δt, by how much: the
    rate ≥ 95 % of 1/Δt, loss < 1 %, the p99 round trip (force sent -> acknowledged by a
    sample) < Δt, so a force is felt within the tick that made it."""
    need_hz, limit_ms = RATE_SHARE / dt_s, dt_s * 1000.0
    out = []
    if figures["rate_hz"] < need_hz:
        out.append(
            f"rate {figures['rate_hz']:.1f} Hz, {need_hz - figures['rate_hz']:.1f} Hz under the "
            f"{need_hz:.0f} Hz needed"
        )
    if figures["loss_pct"] >= LOSS_LIMIT_PCT:
        out.append(f"loss {figures['loss_pct']:.2f} %, over the {LOSS_LIMIT_PCT:g} % allowed")
    p99 = figures["rtt_p99_ms"]
    if p99 is None:
        out.append("no round trip: the bridge never acknowledged a force")
    elif p99 >= limit_ms:
        out.append(
            f"p99 round trip {p99:.1f} ms, {p99 - limit_ms:.1f} ms over the {limit_ms:.1f} ms "
            "allowed"
        )
    return out
