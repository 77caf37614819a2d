"""Helpers the test modules share (plain functions; the fixtures are in conftest.py)."""

import json
import math
import re
import shutil
import socket
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hsastudy.study.layout import generate_layout

ROOT = Path(__file__).resolve().parent.parent
PROTOCOL_PATH = ROOT / "protocols" / "hsa2021.toml"
INTEROP = ROOT / "tests" / "interop"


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


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        if not math.isfinite(value):
            raise ValueError(f"{value!r} has no TOML form here")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def protocol_text_with(text: str | None = None, **keys) -> str:
    """The text of a protocol file (default: the shipped one) with keys set, as
    section__key=value (e.g. trial__timeout_s=3.0); every comment and every other line kept.

    Only keys the file has: a key it lacks, or a line that does not parse back to the value
    asked for, is an error here, never a file silently left as it was."""
    text = PROTOCOL_PATH.read_text() if text is None else text
    for name, value in keys.items():
        section, _, key = name.partition("__")
        body = re.search(rf"(?ms)^\[{re.escape(section)}\]\n(.*?)(?=^\[|\Z)", text)
        if body is None:
            raise KeyError(f"the protocol has no section [{section}]")
        line = re.compile(rf"(?m)^({re.escape(key)}\s*=\s*)(\S.*?)(\s+#.*)?$")
        toml = _toml_value(value)
        new, n = line.subn(lambda m, toml=toml: m[1] + toml + (m[3] or ""), body[1], count=1)
        if n != 1:
            raise KeyError(f"the protocol has no key {section}.{key}")
        text = text[: body.start(1)] + new + text[body.end(1) :]
        got = tomllib.loads(text)[section][key]
        if got != (list(value) if isinstance(value, tuple) else value):
            raise ValueError(f"{section}.{key} reads back as {got!r}, not {value!r}")
    return text


def random_states(protocol, n, seed):
    """Random UAV states in the free space of real layouts, with random (often unsafe) commands:
    (layout, pos (2,) m, vel (2,) m/s, u_ref (2,) m/s²), n of them."""
    rng = np.random.default_rng(seed)
    layouts = [generate_layout(s, protocol) for s in range(8)]
    r = protocol.contact_radius_m
    for k in range(n):
        layout = layouts[k % len(layouts)]
        while True:
            pos = rng.uniform([0.3, 0.3], [24.7, 14.7])
            if np.min(np.linalg.norm(layout.trees - pos, axis=1)) > r + 1e-3:
                break
        vel = rng.normal(0, 1.5, 2)
        u_ref = rng.normal(0, 150, 2)
        yield layout, pos, vel, u_ref


def short_trial_study(protocol_with, monkeypatch, timeout_s: float = 3.0) -> Path:
    """A study folder whose trials end after timeout_s (so a wall-clock trial is short), with
    two synthetic participants scheduled; the working directory inside it."""
    proto = protocol_with(trial__timeout_s=timeout_s)
    study = proto.parent / "s"
    assert run_cli("init", study, "--protocol", proto).exit_code == 0
    monkeypatch.chdir(study)
    assert run_cli("schedule", "--participants", "2", "--prefix", "S", "--seed", "1").exit_code == 0
    return study


def held_stylus_csv(path: Path, seconds: float = 120.0) -> Path:
    """A recording of the stylus held 1 mm past the dead zone (z = -11 mm), every 50 ms for
    `seconds`: the UAV flies straight ahead at 0.2 m/s (Kv = 2 (m/s)/cm), so a trial of a few
    seconds stays in the start area (no tree within 2.5 m) and ends by its time-out whichever
    of the samples live timing gives each tick."""
    rows = "".join(f"{k / 20},0,0,-0.011,0\n" for k in range(round(seconds * 20) + 1))
    path.write_text("t_s,x_m,y_m,z_m,buttons\n" + rows)
    return path


def replace_once(text: str, old: str, new: str) -> str:
    """text with its one occurrence of old replaced (for the edits protocol_text_with cannot
    make: a renamed or an unknown key); an error when old is not there exactly once."""
    if text.count(old) != 1:
        raise ValueError(f"{old!r} occurs {text.count(old)} times, not once")
    return text.replace(old, new)
