"""The command line starts at once: --version, --help, protocol show and an argument error load
none of the heavy libraries (their imports wait for the commands that use them)."""

import subprocess
import sys

import pytest

HEAVY = ("numba", "scipy", "pandas", "matplotlib", "distributed", "numpy", "pingouin", "mcap")
PROBE = """
import sys
from hsastudy.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print("loaded:" + ",".join(m for m in {heavy!r} if m in sys.modules), file=sys.stderr)
"""


@pytest.mark.parametrize(
    "args",
    [
        ["--version"],
        ["--help"],
        ["protocol", "show"],
        ["run", "--bogus"],
        ["power", "--workers", "0"],
        ["status"],
    ],
)
def test_a_quick_command_loads_no_heavy_library(args, tmp_path):
    res = subprocess.run(
        [sys.executable, "-c", PROBE.format(heavy=HEAVY), *args],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert res.stderr.splitlines()[-1] == "loaded:", f"{args}: {res.stderr}"


def test_version_is_answered_without_the_cli_framework(tmp_path):
    """`hsastudy --version` is answered by the entry point itself: no typer, rich or command
    module is loaded (its wall time is `make bench`'s cli_startup_s, a ratio to `python -c
    pass`), and it prints what the full command line prints."""
    probe = PROBE.format(heavy=("typer", "rich", "click", "hsastudy.cli.root", *HEAVY))
    res = subprocess.run(
        [sys.executable, "-c", probe, "--version"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert res.stderr.splitlines()[-1] == "loaded:", res.stderr
    from hsastudy import __version__

    assert res.stdout == f"hsastudy {__version__}\n"
    full = subprocess.run(
        [sys.executable, "-c", "from hsastudy.cli.root import main; main(['--version'])"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert full.stdout == res.stdout


def test_the_entry_point_exits_0_after_the_version(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "hsastudy", "--version"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert (res.returncode, res.stderr) == (0, "")
