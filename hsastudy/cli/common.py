"""What every command module shares: the consoles, common options, choices, error wording."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from .. import protocol as protocol_mod
from ..errors import HsaStudyError

out = Console()
err = Console(stderr=True)

RootOpt = Annotated[Path, typer.Option("--root", help="The study's participants folder.")]
ProtocolOpt = Annotated[
    Path | None,
    typer.Option("--protocol", "-p", help="Protocol file (default: protocols/hsa2021.toml)."),
]
OutDirOpt = Annotated[Path, typer.Option("--out", help="Where the tables go.")]

# What the CLI tells a user to pass when the library names a remedy (HsaStudyError.remedy).
REMEDIES = {
    "again": "pass --again to run it once more as a new attempt",
    "force": "pass --force to replace them (participants who have flown are never changed)",
    "replace": "pass --replace to change it (the old answer is kept in the history)",
    "allow_remote": "pass --allow-remote to allow it",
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


class Sex(StrEnum):
    F = "F"
    M = "M"
    X = "X"


class Handedness(StrEnum):
    left = "left"
    right = "right"
    ambidextrous = "ambidextrous"


def load_protocol(path: Path | None) -> protocol_mod.Protocol:
    return protocol_mod.load(path or protocol_mod.default_protocol_path())


def error_message(exc: HsaStudyError) -> str:
    """The library's message with the CLI's flag for its remedy, if it names one."""
    text = str(exc)
    hint = REMEDIES.get(exc.remedy or "")
    return f"{text}; {hint}" if hint else text
