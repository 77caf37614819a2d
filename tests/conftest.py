from pathlib import Path

import pytest

from hsastudy import protocol as protocol_mod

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
