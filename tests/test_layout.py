"""Layouts meet every rule of SPEC §2, deterministically; infeasible protocols fail fast."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.errors import HsaStudyError
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.layout import (
    Layout,
    _all_connected,
    all_reachable,
    check_layout,
    generate_layout,
)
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
    with pytest.raises(HsaStudyError, match="tree_spacing"):  # (a hang: pytest's time-out)
        generate_layout(1, crowded)


# sha256 over trees.tobytes() + targets.tobytes() of seeds 0..99 (the shipped protocol) and 0..19
# (51 trees: most draws fail and are redrawn), written by the first sampler (one batch of darts
# drawn per point, reachability by scipy.ndimage.label) before the sampler was compiled.
FIRST_SAMPLER_DIGESTS = {
    45: (100, "1e3779947e29ad1dc0bb71e942d4df43036dbcace1601363864d91f888a9eaba"),
    51: (20, "f688aaa5e937000bd9e092ff626d7ddef293b0511e043e9e76abf1fffaef5b30"),
}


@pytest.mark.parametrize("trees", sorted(FIRST_SAMPLER_DIGESTS))
def test_layouts_are_the_bytes_the_first_sampler_drew(protocol, trees):
    import hashlib

    data = protocol.to_dict()
    data["trees"]["count"] = trees
    p = protocol_mod.from_dict(data)
    seeds, expected = FIRST_SAMPLER_DIGESTS[trees]
    digest = hashlib.sha256()
    for seed in range(seeds):
        layout = generate_layout(seed, p)
        digest.update(layout.trees.tobytes() + layout.targets.tobytes())
    assert digest.hexdigest() == expected


@given(
    st.integers(2, 30).flatmap(
        lambda nx: st.tuples(
            st.lists(st.lists(st.booleans(), min_size=12, max_size=12), min_size=nx, max_size=nx),
            st.lists(st.tuples(st.integers(0, nx - 1), st.integers(0, 11)), min_size=1,
                     max_size=5),
        )
    )
)  # fmt: skip
def test_connectivity_is_scipy_labels(grid_and_cells):
    """_all_connected answers as 4-connected labelling (scipy.ndimage.label) would."""
    from scipy import ndimage

    grid, cells = grid_and_cells
    free = np.array(grid, dtype=bool)
    labels, _ = ndimage.label(free)
    home = labels[cells[0]]
    expected = home != 0 and all(labels[c] == home for c in cells[1:])
    assert _all_connected(free, np.array(cells, dtype=np.int64)) == expected
