"""The root of the `hsastudy` command line: every command group put together, and every user
error (`HsaStudyError`, a bad option) turned into one red line and exit code 2 — never a
traceback. Loaded by `hsastudy.cli.main` for every command but `--version`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Annotated, Any

import typer
from rich.markup import escape
from typer.core import TyperGroup

from hsastudy import __version__
from hsastudy.cli import (
    analysis,
    demo,
    device,
    export,
    figures,
    participants,
    protocol,
    session,
    simulation,
    study,
    surveys,
    trials,
    view,
)
from hsastudy.cli.common import err, error_message, out
from hsastudy.errors import HsaStudyError


def _fail(message: str) -> None:
    for line in message.splitlines() or ["error"]:
        err.print(f"[red]error:[/] {escape(line)}", highlight=False, soft_wrap=True)


class _Commands(TyperGroup):
    """The root group: every way a command can fail on bad input ends as one red line per
    problem and exit code 2 (1 for an abort), whoever calls it (the console entry point, or
    typer's CliRunner in the tests)."""

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        try:
            code = super().main(args, prog_name, complete_var, False, windows_expand_args, **extra)
        except HsaStudyError as exc:
            _fail(error_message(exc))
            code = 2
        except typer.TyperException as exc:  # a bad option or argument (typer's usage errors)
            message = exc.format_message()
            if message:  # (empty when typer has already shown the help of a bare group)
                _fail(message)
            code = getattr(exc, "exit_code", 2)
        except typer.Abort:
            _fail("aborted by the user")
            code = 1
        except OSError as exc:  # a read-only folder, a full disk, a file that vanished, ...
            where = f"{exc.filename}: " if exc.filename else ""
            _fail(f"{where}{exc.strerror or exc}")
            code = 2
        code = code if isinstance(code, int) else 0
        if not standalone_mode:
            return code
        sys.exit(code)


app = typer.Typer(
    cls=_Commands,
    help="Run, log and analyse a haptic shared-autonomy teleoperation study.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,  # a traceback must never dump participant data
    add_completion=True,  # --install-completion, --show-completion (bash, zsh, fish, PowerShell)
)


def _version(value: bool):
    if value:
        out.print(f"hsastudy {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
):
    """Run, log and analyse a haptic shared-autonomy teleoperation study."""


app.command()(study.init)
app.add_typer(protocol.app, name="protocol")
app.command()(participants.schedule)
app.add_typer(participants.participant_app, name="participant")
app.add_typer(participants.layout_app, name="layout")
app.command()(trials.run)
app.command()(session.session)
app.command()(trials.status)
app.command()(trials.inspect)
app.command()(trials.replay)
app.command()(study.verify)
app.add_typer(surveys.app, name="survey")
app.command()(analysis.analyze)
app.command("stats")(analysis.stats_command)
app.add_typer(figures.app, name="figures")
app.command()(export.export)
app.add_typer(device.app, name="device")
app.add_typer(view.app, name="view")
app.command()(demo.demo)
app.command()(simulation.power)
app.command()(simulation.sweep)
app.command()(simulation.calibrate)
app.command()(simulation.falsify)


def main(argv: Sequence[str] | None = None) -> None:
    """Run the command line: user errors become one red line and exit code 2, never a
    traceback."""
    app(args=list(argv) if argv is not None else None)
