"""What every command module shares: the consoles, common options, choices, error wording."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape

from hsastudy.errors import HsaStudyError
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.folder import StudyFolder, stamped
from hsastudy.study.workspace import Workspace, atomic_write_text

out = Console()
err = Console(stderr=True)

StudyOpt = Annotated[
    Path | None,
    typer.Option("--study", help="The study folder (default: the one this folder is in)."),
]
RootOpt = Annotated[
    Path | None,
    typer.Option(
        "--root", help="A participants folder outside any study folder (default: participants)."
    ),
]
ProtocolOpt = Annotated[
    Path | None,
    typer.Option(
        "--protocol",
        "-p",
        help="Protocol file (default: the study's protocol.toml; outside a study folder "
        "protocols/hsa2021.toml, else the packaged one).",
    ),
]
# The options run and session share: how long a live trial waits for its bridge, and the pace.
WaitDeviceOpt = Annotated[
    float,
    typer.Option(
        min=0.0, max=3600.0, help="Live: seconds to wait for the device bridge, then exit 2."
    ),
]
RealtimeOpt = Annotated[
    bool, typer.Option(help="Fly recorded or synthetic input at wall-clock pace.")
]
OutDirOpt = Annotated[
    Path | None,
    typer.Option("--out", help="Where the tables go (default: the study's results/)."),
]

# What the CLI tells a user to pass when the library names a remedy (HsaStudyError.remedy).
REMEDIES = {
    "again": "pass --again to run it once more as a new attempt",
    "force": "pass --force to replace them (participants who have flown are never changed)",
    "replace": "pass --replace to change it (the old answer is kept in the history)",
    "allow_remote": "pass --allow-remote to allow it",
    "mixed_protocols": "pass --mixed-protocols to pool them",
}


class InputKind(StrEnum):
    synthetic = "synthetic"
    recorded = "recorded"
    live = "live"


class TableFormat(StrEnum):
    json = "json"
    md = "md"
    tex = "tex"


class SquareKind(StrEnum):
    williams = "williams"
    cyclic = "cyclic"


class IdPrefix(StrEnum):
    P = "P"
    S = "S"


def one_of(choices: tuple[str, ...]):
    """An option callback for a personal field: the value must be one of `choices`, and a
    wrong value is never repeated (a mistyped field may hold a name)."""

    def check(value: str | None) -> str | None:
        if value is None or value in choices:
            return value
        raise typer.BadParameter(
            f"must be one of {', '.join(choices)} (what was typed is not repeated: it may be "
            "personal, and it was not stored)"
        )

    return check


def comma_list(text: str, kind: type[int] | type[float], example: str) -> list:
    """The numbers of a comma-separated option, in the order given, each a plain finite int or
    float; an empty item ("4,,5"), a repeat, nan or inf is a BadParameter (never dropped)."""
    what = "whole numbers" if kind is int else "numbers"
    why = f"a comma-separated list of {what}, e.g. {example}"
    items = [v.strip() for v in text.split(",")]
    try:
        values = [kind(v) for v in items if v.isascii() and "_" not in v]
    except ValueError:
        raise typer.BadParameter(why) from None
    if len(values) != len(items) or not all(math.isfinite(v) for v in values):
        raise typer.BadParameter(why)
    if len(set(values)) != len(values):
        raise typer.BadParameter(f"{why}, each once")
    return values


def load_protocol(path: Path | None) -> protocol_mod.Protocol:
    return protocol_mod.load(path or protocol_mod.default_protocol_path())


@dataclass(frozen=True)
class Context:
    """What a command works on: the protocol, the participants folder, the results folder."""

    protocol: protocol_mod.Protocol
    ws: Workspace
    results: Path
    study: StudyFolder | None


def context(
    study: Path | None,
    protocol: Path | None = None,
    root: Path | None = None,
    out_dir: Path | None = None,
    adopt: bool = False,
) -> Context:
    """The study folder given (--study) or the one the working folder is in; else the current
    folder's participants/ (or --root) with -p or the default protocol.

    In a study folder the protocol is the study's own: another -p is refused once a schedule
    exists; before that, `adopt` (the schedule command) makes it the study's protocol.
    """
    folder = StudyFolder.at(study) if study is not None else StudyFolder.find(Path.cwd())
    if folder is None:
        return Context(
            load_protocol(protocol),
            Workspace(root or Path("participants")),
            out_dir or Path("results"),
            None,
        )
    if root is not None and root.resolve() != folder.participants.resolve():
        raise typer.BadParameter(
            f"this is the study folder {folder.root}: its participants are in "
            f"{folder.participants}/ (--root is for folders that are not studies)",
            param_hint="'--root'",
        )
    ws = Workspace(folder.participants)
    own = folder.protocol()
    chosen = own
    if protocol is not None:
        given = protocol_mod.load(protocol)
        if given.hash != own.hash:
            if ws.scheduled():
                raise HsaStudyError(
                    f"this study's protocol is {folder.protocol_path} (sha256 {own.hash[:12]}); "
                    f"{protocol} (sha256 {given.hash[:12]}) is another protocol, refused once a "
                    "schedule exists"
                )
            if adopt:
                text = stamped(protocol.read_text(encoding="utf-8"), folder.study_id)
                atomic_write_text(folder.protocol_path, text)
                err.print(
                    f"[yellow]note:[/] {escape(str(protocol))} is now this study's protocol "
                    f"({escape(str(folder.protocol_path))})"
                )
            chosen = given
    return Context(chosen, ws, out_dir or folder.results, folder)


def error_message(exc: HsaStudyError) -> str:
    """The library's message with the CLI's flag for its remedy, if it names one."""
    text = str(exc)
    hint = REMEDIES.get(exc.remedy or "")
    return f"{text}; {hint}" if hint else text
