"""`hsastudy device fake|touch|check`: a stand-in device, the Touch, and checks of a bridge."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from hsastudy.cli.common import ProtocolOpt, StudyOpt, context, err, out

app = typer.Typer(help="A stand-in device, and checks of a device bridge.", no_args_is_help=True)


@app.command("fake")
def device_fake(
    port: Annotated[
        int, typer.Option(min=1, max=65535, help="hsastudy's port on 127.0.0.1.")
    ] = 9870,
    rate: Annotated[
        float,
        typer.Option(
            min=1.0,
            max=10000.0,
            help="Samples per second (1 kHz, as a haptic device's servo loop: a bridge's "
            "period is part of the round trip that `device check` measures).",
        ),
    ] = 1000.0,
    recording: Annotated[Path | None, typer.Option(help="CSV to stream (t_s,x_m,...).")] = None,
    duration: Annotated[
        float | None, typer.Option(min=0.0, help="Stop after this many seconds.")
    ] = None,
    forces_out: Annotated[Path | None, typer.Option(help="CSV of the forces received.")] = None,
):
    """Stream a recording (or a scripted motion) to hsastudy and record the forces it sends."""
    from hsastudy.inputs.live.fake import run_fake_device
    from hsastudy.inputs.recorded import read_csv

    rec = read_csv(recording)[:2] if recording else None

    def announce(address: tuple[str, int], session: int) -> None:
        motion = "the recording" if rec else "a scripted motion"
        until = "Ctrl-C ends it" if duration is None else f"for {duration:g} s"
        out.print(
            f"fake device: {motion} at {rate:g} Hz -> hsastudy at udp://127.0.0.1:{port}; "
            f"forces heard on udp://{address[0]}:{address[1]}, session {session} "
            f"({until})"
        )

    counts = run_fake_device("127.0.0.1", port, rate, duration, rec, forces_out, announce=announce)
    sent, got = counts["samples_sent"], counts["forces_received"]
    out.print(
        f"fake device: {'stopped' if counts['interrupted'] else 'ended'} after "
        f"{counts['seconds']:.1f} s: sent {sent} samples, received {got} forces "
        f"({100.0 * got / max(1, sent):.1f} % answered)"
        + (f"; forces in {forces_out}" if forces_out is not None else "")
    )


@app.command("touch")
def device_touch(
    port: Annotated[
        int, typer.Option(min=1, max=65535, help="hsastudy's port (its --device udp://...).")
    ] = 9870,
    host: Annotated[str, typer.Option(help="hsastudy's address.")] = "127.0.0.1",
    rate: Annotated[
        float, typer.Option(min=50.0, max=2000.0, help="Samples sent per second.")
    ] = 1000.0,
    silence_ms: Annotated[
        float, typer.Option(min=1.0, max=1000.0, help="Host silence (ms) that zeroes the force.")
    ] = 100.0,
    origin_mm: Annotated[
        str, typer.Option(help="The stylus point that is the device frame's zero, X,Y,Z (mm).")
    ] = "0,0,0",
    duration: Annotated[
        float | None, typer.Option(min=0.0, help="Stop after this many seconds.")
    ] = None,
):
    """Drive a 3D Systems Touch (OpenHaptics) as hsastudy's device: stylus and buttons out,
    forces in, clamped to the device's limit, zero when hsastudy goes silent."""
    from hsastudy.inputs.live.touch import load_hd, run_touch_bridge

    try:
        origin = tuple(float(v) / 1000.0 for v in origin_mm.split(","))
    except ValueError:
        origin = ()
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
        raise typer.BadParameter(f"--origin-mm {origin_mm!r}: expected X,Y,Z in millimetres")
    load_hd()  # no OpenHaptics: one line saying what to install, before anything else
    out.print(f"Touch bridge -> udp://{host}:{port} at {rate:g} Hz (Ctrl-C ends it)")
    r = run_touch_bridge(host, port, rate, silence_ms / 1000.0, origin, duration)
    out.print(
        f"Touch bridge: sent {r['samples_sent']} samples, received {r['forces_received']} "
        f"forces, {r['servo_ticks']} servo ticks, force limit {r['force_limit_n']:g} N"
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
    """A few seconds of round trips with a device bridge: rate, loss, latency, a verdict.
    Exits 1 when the verdict is not ok, naming each figure that failed and by how much."""
    from hsastudy.inputs.live.check import check_device

    p = context(study, protocol).protocol
    if allow_remote:
        from hsastudy.inputs.live.wire import parse_url
        from hsastudy.netaddr import interfaces_bound

        ip, port = parse_url(url, allow_remote=True)
        err.print(f"listening on {interfaces_bound(ip)}, port {port}")
    r = check_device(url, seconds, p.control.dt_s, allow_remote)
    out.print(
        f"{r['samples']} samples, {r['rate_hz']:.1f} Hz, loss {r['loss_pct']:.2f} %, "
        f"round trip median {_ms(r['rtt_median_ms'])} ms, p99 {_ms(r['rtt_p99_ms'])} ms, "
        f"{r['malformed']} bad packets"
    )
    if r["failures"]:
        err.print(f"[red]verdict: {escape(r['verdict'])}[/]")
        raise typer.Exit(1)
    out.print(f"verdict: {r['verdict']}")
