"""Metric extractors on hand-built tick arrays with known answers."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.analysis.metrics import reference_metrics, trial_metrics
from hsastudy.vocab import FilterStatus


def _ticks(n, dt, vel, contact=None, u_ref=None, u_cbf=None, pre=0):
    """As the engine logs them: `pre` ticks with the stylus in its dead-zone (x2d = 0, and
    t_s = 0, the trial not yet started), then n ticks flying at vel."""
    t = np.maximum(np.arange(n + pre) - pre, 0) * dt
    v = np.tile(vel, (n + pre, 1)).astype(float)
    v[:pre] = 0
    pos = np.cumsum(v * dt, axis=0) + [1.0, 7.5]
    return {
        "t_s": t,
        "x2d_mps": v.copy(),
        "vel_mps": v,
        "pos_m": pos,
        "contact": np.zeros(n + pre, bool) if contact is None else contact,
        "u_ref": np.zeros((n + pre, 2)) if u_ref is None else u_ref,
        "u_cbf": np.zeros((n + pre, 2)) if u_cbf is None else u_cbf,
    }


def test_straight_flight_2mps_for_10s():
    ticks = _ticks(1000, 0.01, [2.0, 0.0], pre=50)  # 0.5 s before the start: not counted
    m = trial_metrics(ticks, 0.01, [])
    assert m["v_avg_mps"] == pytest.approx(2.0)
    assert m["duration_s"] == pytest.approx(10.0)
    assert m["path_length_m"] == pytest.approx(20.0)
    assert m["t_collision_s"] == 0 and m["contacts"] == 0


def test_contact_of_0_3_s():
    contact = np.zeros(1000, bool)
    contact[400:430] = True
    m = trial_metrics(_ticks(1000, 0.01, [1.0, 0.0], contact=contact), 0.01, [])
    assert abs(m["t_collision_s"] - 0.3) <= 0.01 and m["contacts"] == 1


def test_disagreement_is_time_average_of_the_norm():
    n = 200
    u_ref = np.zeros((n, 2))
    u_cbf = np.zeros((n, 2))
    u_ref[:100] = [3.0, 4.0]  # |u_ref - u_cbf| = 5 for half the trial
    m = trial_metrics(_ticks(n, 0.01, [1.0, 0.0], u_ref=u_ref, u_cbf=u_cbf), 0.01, [])
    assert m["disagreement"] == pytest.approx(2.5)


def test_min_clearance_and_infeasible_count():
    ticks = _ticks(100, 0.01, [1.0, 0.0])
    trees = np.array([[1.5, 8.5]])  # 1 m above the path's end at x = 2.0
    m = trial_metrics(ticks, 0.01, ["solved"] * 98 + ["infeasible"] * 2, trees, 0.75)
    d = np.hypot(ticks["pos_m"][:, 0] - 1.5, ticks["pos_m"][:, 1] - 8.5).min()
    assert m["min_clearance_m"] == pytest.approx(d - 0.75) and m["infeasible_ticks"] == 2


def test_a_trial_that_starts_on_its_first_tick_measures_its_path_from_the_start():
    ticks = _ticks(100, 0.01, [1.0, 0.0])  # pos[0] is already 1 cm from the start (1, 7.5)
    assert trial_metrics(ticks, 0.01, [], start_xy=(1.0, 7.5))["path_length_m"] == pytest.approx(
        1.0
    )


def test_a_trial_that_never_starts_has_no_duration():
    ticks = _ticks(0, 0.01, [1.0, 0.0], pre=30)
    m = trial_metrics(ticks, 0.01, [])
    assert m["duration_s"] == 0.0 and m["ticks"] == 0 and np.isnan(m["v_avg_mps"])


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """Two synthetic participants' first three trials, logged by the runner (with summaries)."""
    from hsastudy.demo import synthetic_source
    from hsastudy.runner import run_trial
    from hsastudy.study import protocol as protocol_mod
    from hsastudy.study.schedule import participant_ids, participant_schedule
    from hsastudy.study.workspace import Workspace
    from tests.helpers import PROTOCOL_PATH

    p = protocol_mod.load(PROTOCOL_PATH)
    ws = Workspace(tmp_path_factory.mktemp("summary") / "participants")
    ids = participant_ids(2, "S")
    ws.save_schedules([participant_schedule(p, pid, i, 3) for i, pid in enumerate(ids)], False)
    for pid in ids:
        for trial in (1, 2, 3):
            run_trial(p, ws, pid, trial, synthetic_source(p, pid, 3))
    return sorted(ws.root.glob("*/trials/*.mcap"))


def test_a_logs_summary_holds_the_metrics_of_its_own_ticks(flown):
    """The summary written on closing equals the metrics computed from the decoded ticks,
    value for value (NaN as null), and analysis reads it instead of the ticks."""
    import math

    from hsastudy.analysis.metrics import (
        SUMMARY_RECORD,
        log_metrics,
        metrics_code,
        stored_metrics,  # fmt: skip
    )
    from hsastudy.logs.mcaplog import read_trial
    from hsastudy.study.workspace import plain

    assert len(flown) == 6
    for path in flown:
        head, whole = read_trial(path, with_ticks=False), read_trial(path)
        assert head.metadata[SUMMARY_RECORD]["code"] == metrics_code()
        assert stored_metrics(head) == plain(log_metrics(whole)), path.name
        assert not math.isnan(stored_metrics(head)["v_avg_mps"] or 0.0)


def test_a_summary_of_other_code_or_a_log_not_whole_is_not_used(flown, tmp_path, monkeypatch):
    from hsastudy.analysis import metrics
    from hsastudy.analysis.trial_table import _facts_of_log
    from hsastudy.logs.mcaplog import read_trial

    path = flown[0]
    facts = _facts_of_log(path)
    monkeypatch.setattr(metrics, "metrics_code", lambda: "other code")
    assert metrics.stored_metrics(read_trial(path, with_ticks=False)) is None
    assert _facts_of_log(path) == facts  # (the same metrics, from the ticks)
    monkeypatch.undo()
    cut = tmp_path / path.name  # the file cut short: no summary read, no whole log
    cut.write_bytes(path.read_bytes()[: path.stat().st_size - 300])
    assert metrics.stored_metrics(read_trial(cut, with_ticks=False)) is None


@st.composite
def _trials(draw):
    """Tick arrays of a trial: a few still ticks before the start, random flight after it
    (contacts and wall contacts switching on and off, braked ticks), 0-4 trunks, maybe a
    layout start, maybe a 0.1 log (no wall flag)."""
    n = draw(st.integers(0, 40))
    pre = draw(st.integers(0, n))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    x2d = rng.normal(0, 2, (n, 2))
    x2d[:pre] = 0.0
    if pre < n and draw(st.booleans()):
        x2d[pre, 0] = 0.0  # a start moving along one axis only
    ticks = {
        "t_s": np.zeros(n),
        "x2d_mps": x2d,
        "pos_m": rng.uniform(0, 20, (n, 2)),
        "vel_mps": rng.normal(0, 2, (n, 2)),
        "u_ref": rng.normal(0, 50, (n, 2)),
        "u_cbf": rng.normal(0, 50, (n, 2)),
        "contact": rng.random(n) < draw(st.floats(0, 1)),
    }
    if draw(st.booleans()):
        ticks["wall_contact"] = rng.random(n) < 0.3
    status = [FilterStatus.INFEASIBLE if rng.random() < 0.2 else FilterStatus.SOLVED
              for _ in range(n)] if draw(st.booleans()) else []  # fmt: skip
    trees = rng.uniform(0, 20, (draw(st.integers(0, 4)), 2)) if draw(st.booleans()) else None
    radius = draw(st.sampled_from([None, 0.75]))
    start = (1.0, 7.5) if draw(st.booleans()) else None
    return ticks, status, trees, radius, start


@given(_trials(), st.sampled_from([0.01, 0.001]))
def test_the_compiled_metrics_are_the_reference_metrics(trial, dt):
    """The production metrics (compiled, `kernel_metrics`, what a synthetic trial adds its
    ticks to) and the numpy reference give the same row for any trial."""
    ticks, status, trees, radius, start = trial
    got = trial_metrics(ticks, dt, status, trees, radius, start)
    want = reference_metrics(ticks, dt, status, trees, radius, start)
    assert list(got) == list(want)
    for key, w in want.items():
        g = got[key]
        assert type(g) is type(w) or isinstance(w, float), key
        assert (np.isnan(g) and np.isnan(w)) or g == pytest.approx(w, rel=1e-12, abs=1e-12), key
