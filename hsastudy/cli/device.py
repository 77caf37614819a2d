"""`hsastudy device fake|check`: a stand-in device, and checks of a device bridge."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import ProtocolOpt, StudyOpt, context, out

app = typer.Typer(help="A stand-in device, and checks of a device bridge.", no_args_is_help=True)


@app.command("fake")
def device_fake(
    port: Annotated[
        int, typer.Option(min=1, max=65535, help="hsastudy's port on 127.0.0.1.")
    ] = 9870,
    rate: Annotated[float, typer.Option(min=1.0, max=10000.0, help="Samples per second.")] = 100.0,
    recording: Annotated[Path | None, typer.Option(help="CSV to stream (t_s,x_m,...).")] = None,
    duration: Annotated[
        float | None, typer.Option(min=0.0, help="Stop after this many seconds.")
    ] = None,
    forces_out: Annotated[Path | None, typer.Option(help="CSV of the forces received.")] = None,
):
    """Stream a recording (or a scripted motion) to hsastudy and record the forces it sends."""
    from ..inputs.live.fake import run_fake_device
    from ..inputs.recorded import read_csv

    rec = read_csv(recording)[:2] if recording else None
    try:
        counts = run_fake_device("127.0.0.1", port, rate, duration, rec, forces_out)
    except KeyboardInterrupt:
        return
    out.print(
        f"fake device: sent {counts['samples_sent']} samples, received "
        f"{counts['forces_received']} forces"
    )


def _ms(v) -> str:
    return "–" if v is None else f"{v:.3f}"


@app.command("check")
def device_check(
    url: Annotated[str, typer.Argument(help="udp://HOST:PORT to listen on.")] = (
        "udp://127.0.0.1:9870"
    ),
    seconds: Annotated[float, typer.Option(min=0.1, max=3600.0, help="How long to listen.")] = 3.0,
    allow_remote: Annotated[bool, typer.Option(help="Allow a non-loopback address.")] = False,
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
):
    """A few seconds of round trips with a device bridge: rate, loss, latency, a verdict."""
    from ..inputs.live.check import check_device

    p = context(study, protocol).protocol
    r = check_device(url, seconds, p.control.dt_s, allow_remote)
    out.print(
        f"{r['samples']} samples, {r['rate_hz']:.1f} Hz, loss {r['loss_pct']:.2f} %, "
        f"round trip median {_ms(r['rtt_median_ms'])} ms, p99 {_ms(r['rtt_p99_ms'])} ms, "
        f"{r['malformed']} bad packets"
    )
    out.print(f"verdict: {r['verdict']}")
