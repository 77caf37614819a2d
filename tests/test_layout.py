"""Layouts meet every rule of SPEC §2, deterministically; infeasible protocols fail fast."""

import time

import numpy as np
import pytest

from hsastudy.errors import HsaStudyError
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.layout import Layout, all_reachable, check_layout, generate_layout
from hsastudy.study.schedule import layout_seed


def _check_rules_independently(layout: Layout, p) -> None:
    """The rules of SPEC §2 written out again, without the module's helpers."""
    trees, targets = layout.trees, layout.targets
    assert trees.shape == (45, 2) and targets.shape == (4, 2)
    d = np.linalg.norm(trees[:, None] - trees[None], axis=-1) + np.eye(45) * 99
    assert d.min() >= 2.0  # trunk-to-trunk gap >= 1 m
    assert (trees >= 1.0).all() and (trees[:, 0] <= 24.0).all() and (trees[:, 1] <= 14.0).all()
    start = np.array([1.5, 7.5])
    assert np.linalg.norm(np.vstack([trees, targets]) - start, axis=1).min() >= 2.5
    assert (np.linalg.norm(targets[:, None] - trees[None], axis=-1) - 0.5).min() >= 1.0
    assert (targets >= 1.0).all() and (targets[:, 0] <= 24).all() and (targets[:, 1] <= 14).all()
    dt = np.linalg.norm(targets[:, None] - targets[None], axis=-1) + np.eye(4) * 99
    assert dt.min() >= 3.0
    assert np.linalg.norm(targets - start, axis=1).min() >= 5.0
    assert all_reachable(layout, p.layout.reachability_cell_m)


def _seeds(n):
    return [layout_seed(7, f"P{1 + i // 16:02d}", 1 + i % 16) for i in range(n)]


def test_layouts_meet_every_rule_sample(protocol):
    for seed in _seeds(40):
        layout = generate_layout(seed, protocol)
        _check_rules_independently(layout, protocol)
        assert check_layout(layout, protocol) == []


@pytest.mark.slow
def test_layouts_meet_every_rule_1000_seeds(protocol):
    for seed in range(1000):
        _check_rules_independently(generate_layout(seed, protocol), protocol)


def test_same_seed_same_bytes(protocol):
    a, b = generate_layout(12345, protocol), generate_layout(12345, protocol)
    assert a.trees.tobytes() == b.trees.tobytes() and a.targets.tobytes() == b.targets.tobytes()
    assert generate_layout(12346, protocol) != a
    assert Layout.from_dict(a.to_dict()) == a


def test_reachability_detects_a_walled_off_target(protocol):
    layout = generate_layout(3, protocol)
    x, y = layout.targets[0]
    ring = np.array(
        [[x + 1.1 * np.cos(a), y + 1.1 * np.sin(a)] for a in np.linspace(0, 2 * np.pi, 9)[:-1]]
    )
    walled = Layout(
        layout.arena_m, np.vstack([layout.trees, ring]), 0.5, 0.25, layout.targets, layout.start
    )
    assert all_reachable(layout, 0.05)
    assert not all_reachable(walled, 0.05)


def test_crowded_protocol_fails_fast_with_the_rule(protocol):
    data = protocol.to_dict()
    data["trees"]["count"] = 400
    with pytest.raises(protocol_mod.ProtocolError, match="trees.count = 400"):
        protocol_mod.from_dict(data)
    # Passes the packing bound but not random sequential placement: reported, not a hang.
    data["trees"]["count"] = 100
    data["layout"]["max_attempts"] = 20
    crowded = protocol_mod.from_dict(data)
    t0 = time.perf_counter()
    with pytest.raises(HsaStudyError, match="tree_spacing"):
        generate_layout(1, crowded)
    assert time.perf_counter() - t0 < 10
