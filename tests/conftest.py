import json
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from hsastudy.study import protocol as protocol_mod

ROOT = Path(__file__).resolve().parent.parent
PROTOCOL_PATH = ROOT / "protocols" / "hsa2021.toml"


@pytest.fixture(scope="session")
def protocol():
    return protocol_mod.load(PROTOCOL_PATH)


# CI runs are reproducible (the same examples every run); local runs explore new ones.
import os  # noqa: E402

from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, deadline=None)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


def free_port() -> int:
    """A UDP port on loopback that nothing listens on now."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def run_cli(*args, input: str | None = None):
    """The hsastudy command line in this process (typer's CliRunner): .exit_code, .stdout,
    .stderr. The root group turns user errors into one line and exit 2, as the console does."""
    from typer.testing import CliRunner

    from hsastudy.cli import app

    return CliRunner().invoke(app, [str(a) for a in args], input=input, env={"COLUMNS": "250"})


INTEROP = ROOT / "tests" / "interop"


def node_interop() -> Path:
    """The folder of the independent TypeScript tools (tests/interop), its packages installed
    from its lock file (npm ci) if any is missing; skips the test where node/npm are absent."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node/npm are not installed: the TypeScript tools cannot run")
    wanted = json.loads((INTEROP / "package.json").read_text())["dependencies"]
    if not all((INTEROP / "node_modules" / name / "package.json").exists() for name in wanted):
        res = subprocess.run(
            ["npm", "ci", "--no-audit", "--no-fund"],
            cwd=INTEROP,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert res.returncode == 0, res.stderr
    return INTEROP
