"""Installed like a PyPI tool: the version is the package's own, completion is on, and the
README's install section names every extra the package declares."""

import os
import subprocess
import sys
import tomllib
from importlib import metadata

from hsastudy import __version__
from tests.helpers import ROOT, run_cli


def test_the_version_shown_is_the_installed_package_s():
    res = run_cli("--version")
    assert res.exit_code == 0 and res.stdout.strip() == f"hsastudy {__version__}"
    assert metadata.version("hsastudy") == __version__  # (a stale install: make install)


def test_shell_completion_is_on_and_completes_commands():
    res = run_cli("--help")
    assert "--install-completion" in res.stdout and "--show-completion" in res.stdout
    env = os.environ | {"_HSASTUDY_COMPLETE": "complete_bash", "COMP_WORDS": "hsastudy fig",
                        "COMP_CWORD": "1"}  # fmt: skip
    entry = [os.path.join(os.path.dirname(sys.executable), "hsastudy")]
    done = subprocess.run(entry, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.split() == ["figures"], done.stderr


def test_the_readme_install_section_names_every_extra_and_the_version():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Install\n")[1].split("\n## ")[0]
    for extra in extras:
        assert f"`{extra}`" in section, extra
    assert "pipx install" in section and "pip install ." in section and ".whl" in section
    assert f"hsastudy {__version__}" in section and f"hsastudy-{__version__}-" in section
