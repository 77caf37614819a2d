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
    ],
)
def test_a_quick_command_loads_no_heavy_library(args, tmp_path):
    res = subprocess.run(
        [sys.executable, "-c", PROBE.format(heavy=HEAVY), *args],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert res.stderr.splitlines()[-1] == "loaded:", f"{args}: {res.stderr}"
