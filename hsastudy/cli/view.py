"""`hsastudy view FILE.mcap` (playback in a window) and `hsastudy view snapshot` (a picture)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from typer.core import TyperGroup

from hsastudy.cli.common import ProtocolOpt, StudyOpt, context, err, out
from hsastudy.errors import HsaStudyError
from hsastudy.vocab import Topic


class _PlayByDefault(TyperGroup):
    """`view FILE.mcap` means `view play FILE.mcap`: a name that is not a subcommand plays."""

    def resolve_command(self, ctx: Any, args: list[str]):  # ctx: typer's (vendored) click
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args = ["play", *args]
        return super().resolve_command(ctx, args)


app = typer.Typer(
    cls=_PlayByDefault,
    help="The participant's view: play a trial log back, or take a picture of one moment.",
    no_args_is_help=True,
)


def _size(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"{text!r}: expected WIDTHxHEIGHT, e.g. 1280x720") from None
    if not (160 <= w <= 7680 and 120 <= h <= 4320):
        raise typer.BadParameter(f"{text!r}: 160x120 to 7680x4320 pixels")
    return w, h


def _floats(text: str, n: int | None, what: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise typer.BadParameter(f"{what} {text!r}: expected numbers separated by commas") from None
    if n is not None and len(values) != n:
        raise typer.BadParameter(f"{what} {text!r}: expected {n} numbers")
    if not all(math.isfinite(v) for v in values):
        raise typer.BadParameter(f"{what} {text!r}: expected finite numbers (not nan or inf)")
    return values


def _readable(file: Path):
    """The log, read; a damaged one (a CRC fails) is refused, a truncated one noted."""
    from hsastudy.logs.mcaplog import read_trial

    log = read_trial(file)
    if log.corrupt:
        raise HsaStudyError(f"{file}: damaged (a CRC does not match); not shown")
    if not log.complete:
        err.print(
            f"[yellow]note:[/] {escape(str(file))} is truncated ({escape(str(log.problem))}): "
            f"its {log.n_ticks} readable ticks are shown"
        )
    return log


@app.command("play")
def play(
    file: Annotated[Path, typer.Argument(help="A trial log (.mcap).")],
    size: Annotated[str | None, typer.Option(help="Window size WIDTHxHEIGHT.")] = None,
    foxglove: Annotated[
        str | None,
        typer.Option(metavar="[HOST:]PORT", help="Serve the playback to Foxglove as well."),
    ] = None,
    allow_remote: Annotated[
        bool, typer.Option(help="Allow a non-loopback address for --foxglove.")
    ] = False,
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
):
    """Play a logged trial in the participant's view (space pause, ←/→ seek 5 s, ↑/↓ speed,
    Home restart, Esc quit); --foxglove serves the log's messages as they are played."""
    from hsastudy.logs.mcaplog import raw_messages
    from hsastudy.study.protocol import from_dict
    from hsastudy.view.camera import Camera, ending_text
    from hsastudy.view.window import play_log

    log = _readable(file)
    p = from_dict(log.trial["protocol"]) if "protocol" in log.trial else None
    p = p or context(study, protocol).protocol
    camera = Camera.from_protocol(p, _size(size))
    if foxglove is None:
        frames = play_log(log, camera, p.view.fps)
    else:
        from hsastudy.logs.livestream import LiveStream, LogReplay, parse_address

        messages = raw_messages(file)
        tick_ns = [ns for topic, ns, _ in messages if topic == Topic.TICK]
        with LiveStream(*parse_address(foxglove, allow_remote)) as stream:
            out.print(f"serving the playback to Foxglove at {stream.url}")
            replay = LogReplay(stream, messages)
            frames = play_log(log, camera, p.view.fps, lambda k: replay.advance(tick_ns[k]))
    ending = ending_text(log.events, len(log.trial.get("layout", {}).get("targets", [])))
    out.print(f"{escape(str(file))}: {frames} frames shown; how it ended: {escape(ending)}")


@app.command("snapshot")
def snapshot(
    file: Annotated[Path | None, typer.Argument(help="A trial log (.mcap), with --at.")] = None,
    at: Annotated[float | None, typer.Option(help="Trial time (s) of the log's frame.")] = None,
    layout: Annotated[
        Path | None, typer.Option(help="A layout (JSON, as `layout show --json` writes).")
    ] = None,
    pose: Annotated[str | None, typer.Option(help="X,Y,YAW_RAD (m, m, rad) with --layout.")] = None,
    inspected: Annotated[str | None, typer.Option(help="Inspected targets: I,J,...")] = None,
    size: Annotated[
        str | None, typer.Option(help="WIDTHxHEIGHT (default: the protocol's).")
    ] = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="The picture (.png).")] = Path(
        "view.png"
    ),
    protocol: ProtocolOpt = None,
    study: StudyOpt = None,
):
    """One frame of the participant's view, offscreen (no display needed), inset included."""
    from hsastudy.study.layout import Layout
    from hsastudy.view.camera import Camera, render

    if output.suffix.lower() != ".png":
        raise typer.BadParameter(f"{output}: the picture is a .png")
    if file is not None and layout is None:
        lay, xyyaw, seen, p = _log_frame(file, at, inspected)
    elif layout is not None and file is None:
        if pose is None:
            raise typer.BadParameter("--layout needs --pose X,Y,YAW_RAD")
        try:
            lay = Layout.from_dict(json.loads(layout.read_text()))
        except (ValueError, KeyError, TypeError) as exc:
            raise HsaStudyError(f"{layout}: not a layout ({exc})") from None
        xyyaw = _floats(pose, 3, "--pose")
        seen = [int(v) for v in _floats(inspected, None, "--inspected")] if inspected else []
        p = context(study, protocol).protocol
    else:
        raise typer.BadParameter("give a trial log (FILE.mcap --at T) or --layout and --pose")
    if any(not 0 <= k < len(lay.targets) for k in seen):
        raise typer.BadParameter(f"--inspected: the layout has targets 0..{len(lay.targets) - 1}")
    x, y, yaw = xyyaw
    img = render(Camera.from_protocol(p, _size(size)), lay, x, y, yaw, seen)
    import matplotlib.image

    output.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(output, img)
    out.print(f"wrote {escape(str(output))} ({img.shape[1]}x{img.shape[0]})")


def _log_frame(file: Path, at: float | None, inspected: str | None):
    """(layout, pose, inspected, protocol) of a log at trial time `at`."""
    from hsastudy.study.protocol import from_dict
    from hsastudy.view.camera import LoggedFlight

    if at is None:
        raise typer.BadParameter("a trial log needs --at T_S (trial time, s)")
    if inspected is not None:
        raise typer.BadParameter("--inspected is for --layout; a log knows its inspections")
    log = _readable(file)
    if not log.n_ticks:
        raise HsaStudyError(f"{file}: no ticks: nothing to show")
    flight = LoggedFlight(log.trial, log.ticks, log.events)
    t = flight.t_s
    if not t[0] <= at <= t[-1]:
        raise typer.BadParameter(f"--at {at:g}: the trial runs from {t[0]:g} to {t[-1]:g} s")
    _, pose, seen = flight.frame(at)
    return flight.layout, pose, seen, from_dict(log.trial["protocol"])
