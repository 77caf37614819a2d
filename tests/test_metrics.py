"""Metric extractors on hand-built tick arrays with known answers."""

import numpy as np
import pytest

from hsastudy.metrics import trial_metrics


def _ticks(n, dt, vel, contact=None, u_ref=None, u_cbf=None, pre=0):
    t = (np.arange(n + pre) - pre) * dt
    v = np.tile(vel, (n + pre, 1)).astype(float)
    v[:pre] = 0
    pos = np.cumsum(v * dt, axis=0) + [1.0, 7.5]
    return {
        "t_s": t,
        "vel_mps": v,
        "pos_m": pos,
        "contact": np.zeros(n + pre, bool) if contact is None else contact,
        "u_ref": np.zeros((n + pre, 2)) if u_ref is None else u_ref,
        "u_cbf": np.zeros((n + pre, 2)) if u_cbf is None else u_cbf,
    }


def test_straight_flight_2mps_for_10s():
    ticks = _ticks(1000, 0.01, [2.0, 0.0], pre=50)  # pre-start ticks do not count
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
