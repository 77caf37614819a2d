"""The `hsastudy` command line: parse, call the library, print. Nothing imports this package.

One module per command group, put together in `root`. This module is the console entry point
and stays tiny: `hsastudy --version` is answered here without loading typer, rich or any
command module (measured: 1.0 s -> the interpreter's own start-up, `make bench`'s
`cli_startup_s`); everything else goes to `root.main`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from hsastudy import __version__


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: user errors become one red line and exit code 2, never a traceback."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args == ["--version"]:
        print(f"hsastudy {__version__}")
        sys.exit(0)
    from hsastudy.cli.root import main as run

    run(args)


def __getattr__(name: str) -> Any:
    """`hsastudy.cli.app` (the typer application, for typer's CliRunner) loaded on first use."""
    if name == "app":
        from hsastudy.cli.root import app

        return app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
