from pathlib import Path

import pytest

from hsastudy import protocol as protocol_mod

ROOT = Path(__file__).resolve().parent.parent
PROTOCOL_PATH = ROOT / "protocols" / "hsa2021.toml"


@pytest.fixture(scope="session")
def protocol():
    return protocol_mod.load(PROTOCOL_PATH)
