import itertools
import os

import pytest
from hypothesis import settings

from hsastudy.study import protocol as protocol_mod
from tests.helpers import PROTOCOL_PATH, protocol_text_with

# CI runs are reproducible (the same examples every run); local runs explore new ones.
settings.register_profile("ci", derandomize=True, deadline=None)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


@pytest.fixture(scope="session")
def protocol():
    return protocol_mod.load(PROTOCOL_PATH)


@pytest.fixture
def protocol_with(tmp_path):
    """protocol_with(**keys): the shipped protocol file with keys set (section__key=value,
    `helpers.protocol_text_with`), written to a new file in tmp_path; returns its path."""
    numbers = itertools.count(1)

    def write(**keys):
        path = tmp_path / f"protocol_{next(numbers)}.toml"
        path.write_text(protocol_text_with(**keys))
        return path

    return write
