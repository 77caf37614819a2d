"""The falsifier (`hsastudy falsify`): it keeps the margin on the shipped filter, it finds a
contact on the old one, and its worst input is a recording that `hsastudy run` flies again to the
same clearance, computed from the layout stored in the log."""

import json
import math

import numpy as np
import pytest

from hsastudy.batch import falsify
from hsastudy.logs.mcaplog import read_trial
from hsastudy.study.layout import Layout
from tests.helpers import run_cli

TOL_M = 1e-6  # the acceptance of #24: clearance >= margin - 1e-6 m


def log_clearance(path) -> tuple[float, int]:
    """(smallest clearance of any tick beyond the margin, m; contact ticks) of a trial log, from
    the layout and the protocol stored in the log itself."""
    log = read_trial(path)
    layout = Layout.from_dict(log.trial["layout"])
    margin = log.trial["protocol"]["control"]["cbf_margin_m"]
    pos = np.asarray(log.ticks["pos_m"])
    d = np.hypot(
        pos[:, None, 0] - layout.trees[None, :, 0], pos[:, None, 1] - layout.trees[None, :, 1]
    )
    trunk = d.min(axis=1) - (layout.tree_radius_m + layout.uav_radius_m)
    w, h = layout.arena_m
    r = layout.uav_radius_m
    wall = np.minimum.reduce([pos[:, 0] - r, pos[:, 1] - r, w - r - pos[:, 0], h - r - pos[:, 1]])
    contacts = int(np.sum(log.ticks["contact"]) + np.sum(log.ticks["wall_contact"]))
    return float(np.minimum(trunk, wall).min() - margin), contacts


def _falsify(tmp_path, *args):
    out = tmp_path / "f"
    res = run_cli("falsify", "--workers", "1", "--out", out, *args)
    assert res.exit_code == 0, res.stdout + res.stderr
    return json.loads((out / "falsify.json").read_text()), out, res.stdout


def test_a_short_search_keeps_the_margin_and_its_worst_input_replays(tmp_path, monkeypatch):
    summary, out, stdout = _falsify(tmp_path, "--budget", "16", "--dt", "0.01")
    worst = summary["worst"]
    assert summary["sampling"] == "zoh" and worst["contacts"] == 0
    assert worst["clearance_m"] >= -TOL_M and "margin kept" in stdout
    # the recording, flown by `run` on the same trial of the same schedule
    monkeypatch.chdir(tmp_path)
    assert run_cli("init", "s").exit_code == 0
    monkeypatch.chdir(tmp_path / "s")
    assert run_cli("schedule", "--participants", "2", "--prefix", "S", "--seed", "1").exit_code == 0
    res = run_cli("run", worst["participant"], "--trial", str(worst["trial"]), "--input",
                  "recorded", "--recording", out / worst["recording"])  # fmt: skip
    assert res.exit_code == 0, res.stdout + res.stderr
    (log,) = (tmp_path / "s" / "participants" / worst["participant"] / "trials").glob("*.mcap")
    clearance, contacts = log_clearance(log)
    assert contacts == 0
    assert clearance == pytest.approx(worst["clearance_m"], abs=1e-9)


def test_pointed_at_the_old_filter_it_finds_a_contact(tmp_path):
    """The condition at the ticks only ("continuous", the shipped gains k1 = 64, k2 = 16): the
    same search touches a trunk or a wall; so it can find one."""
    summary, _, stdout = _falsify(tmp_path, "--budget", "24", "--dt", "0.02", "--filter",
                                  "continuous")  # fmt: skip
    assert summary["sampling"] == "continuous"
    assert summary["worst"]["contacts"] > 0 and "CONTACT" in stdout


def test_the_search_is_deterministic_and_the_parameters_map_to_stylus_input(protocol):
    """The same seed and budget give the same flights; every parameter vector (any reals) is a
    stylus input inside full deflection with valid buttons."""
    a = falsify.search(protocol, 8, (0.02,), seed=3)
    b = falsify.search(protocol, 8, (0.02,), seed=3)
    assert [f[2] for f in a.flights] == [f[2] for f in b.flights]
    case = a.flights[0][0]
    rng = np.random.default_rng(0)
    for theta in (rng.normal(0, 10, falsify.DIM), np.full(falsify.DIM, -1e6)):
        times, samples = falsify.recording(protocol, case, theta)
        assert np.allclose(np.diff(times), case.dt_s)
        for s in samples:
            assert math.hypot(s.x_m, s.z_m) <= falsify.FULL_M + 1e-12
            assert s.buttons in falsify.BUTTONS


def test_bad_options_are_one_line_errors(tmp_path):
    for args in (("--dt", "fast"), ("--dt", "0.5"), ("--filter", "magic"), ("--plant", "x")):
        res = run_cli("falsify", "--workers", "1", "--out", tmp_path, *args)
        assert res.exit_code == 2 and "Traceback" not in res.stdout + res.stderr, args


@pytest.mark.slow
def test_a_long_search_keeps_the_margin():
    """`make test-slow`: 2,000 flights over Δt = 0.001, 0.01 and 0.02 s on 4 participants'
    SA/HSA trials, on the batch machinery."""
    from hsastudy.batch.executor import parallel_map
    from hsastudy.study import protocol as protocol_mod
    from tests.helpers import PROTOCOL_PATH

    p = protocol_mod.load(PROTOCOL_PATH)
    with parallel_map(None, 2) as run_map:
        found = falsify.search(p, 2000, seed=5, participants=4, run_map=run_map, workers=2)
    case, _, flight = found.worst
    assert flight.contacts == 0 and flight.clearance_m >= -TOL_M, (case, flight)
