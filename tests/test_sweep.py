"""`hsastudy sweep`: settings parsed as TOML values, the grid, refused cells, the table and the
replication shares, the same numbers as one study flown in this process."""

import json

import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.analysis.replication import SAFE_FAILURES
from hsastudy.batch.sweep import (
    ALL_TASK_FINDINGS,
    cell_protocol,
    cell_summary,
    grid,
    parse_setting,
    replication_shares,
    split_values,
)
from hsastudy.errors import HsaStudyError
from hsastudy.study import protocol as protocol_mod
from tests.helpers import run_cli


def test_settings_are_toml_values():
    assert parse_setting("control.cbf_k1=4,16") == ("control.cbf_k1", [4, 16])
    assert parse_setting('plant.model="lag"') == ("plant.model", ["lag"])
    assert parse_setting("pilot.margin_m=[0.1,0.03],[0.2, 0.03]") == (
        "pilot.margin_m",
        [[0.1, 0.03], [0.2, 0.03]],
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("control.cbf_k1", "section.key=value1,value2"),
        ("cbf_k1=4", "a protocol key is section.key"),
        ("control.cbf_k1=four", "is not a value"),
        ("control.cbf_k1=", "no values given"),
    ],
)
def test_bad_settings_say_what_is_wrong(text, message):
    with pytest.raises(HsaStudyError, match=message):
        parse_setting(text)


@given(st.lists(st.lists(st.integers(-99, 99), min_size=1, max_size=3), min_size=1, max_size=5))
def test_split_values_keeps_lists_whole(values):
    text = ",".join(json.dumps(v) for v in values)
    assert [json.loads(v) for v in split_values(text)] == values


def test_grid_and_cells(protocol):
    cells = grid([("control.cbf_k1", [4, 16]), ("control.haptic_gain_n_per_mps2", [0.01, 0.02])])
    assert len(cells) == 4 and cells[0] == {
        "control.cbf_k1": 4,
        "control.haptic_gain_n_per_mps2": 0.01,
    }
    with pytest.raises(HsaStudyError, match="set twice"):
        grid([("control.cbf_k1", [4]), ("control.cbf_k1", [16])])
    with pytest.raises(HsaStudyError, match="no such protocol key"):
        cell_protocol(protocol, {"control.cbf_k3": 1.0})
    assert cell_protocol(protocol, {"control.cbf_k1": 16.0}).control.cbf_k1 == 16.0


def test_replication_shares_count_studies():
    def record(cell, verdicts):
        return {"setting": {"control.cbf_k1": cell}, "summary": {"reproduced": verdicts}}

    records = [
        record(4, {"failures": True, "v_avg": False}),
        record(4, {"failures": True, "v_avg": True}),
        record(16, {"failures": False, "v_avg": True}),
    ]
    shares = replication_shares(records, ["control.cbf_k1"]).set_index(
        ["control.cbf_k1", "finding"]
    )["reproduced"]
    assert shares[("4", "failures")] == 1.0 and shares[("4", "v_avg")] == 0.5
    assert shares[("4", ALL_TASK_FINDINGS)] == 0.5 and shares[("16", ALL_TASK_FINDINGS)] == 0.0


def test_all_findings_leave_out_what_holds_by_construction():
    """SA = HSA = 0 failures is shown, but a study that reproduces only it reproduces nothing,
    and one that misses it (a filter bug) still counts its evidence findings."""

    def record(verdicts):
        return {"setting": {"control.cbf_k1": 4}, "summary": {"reproduced": verdicts}}

    records = [record({"failures": False, SAFE_FAILURES: True, "v_avg": False}),
               record({"failures": True, SAFE_FAILURES: False, "v_avg": True})]  # fmt: skip
    shares = replication_shares(records, ["control.cbf_k1"]).set_index("finding")
    assert shares.loc[SAFE_FAILURES, "reproduced"] == 0.5
    assert shares.loc[SAFE_FAILURES, "by_construction"]
    assert shares.loc[ALL_TASK_FINDINGS, "reproduced"] == 0.5
    assert not shares.loc["failures", "by_construction"]


def test_sweep_command(protocol_with, tmp_path):
    """The issue's command, small: two cells flown, a third (complex CBF roots) skipped (one
    trial per condition: a quarter of the flying, the same code)."""
    small = protocol_with(design__trials_per_condition=1)
    protocol = protocol_mod.load(small)
    out = tmp_path / "sweep"
    # (k1 = 144 > k2²/4 = 133 for the shipped k2 = 23.1: complex roots, refused)
    r = run_cli("sweep", "--set", "control.cbf_k1=4,16,144", "--seeds", "1", "--participants",
                "4", "--workers", "1", "--out", out, "--protocol", small)  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "skipped" in r.output and "cbf_k1" in r.output and "144" in r.output
    table = pd.read_csv(out / "sweep.csv", keep_default_na=False, na_values=[""])
    assert set(table["control.cbf_k1"]) == {4, 16}
    measures = {"v_avg_mps", "t_collision_s", "disagreement", "failures", "contact_rate",
                "min_clearance_m", "t_wall_contact_s"}  # fmt: skip
    assert set(table["measure"]) == measures
    assert (table.groupby(["control.cbf_k1", "measure"]).size() == 4).all()  # every condition
    # the guarantee holds in every cell: no crash, no trunk contact, clearance >= 0 under SA/HSA
    safe = table[table["condition"].isin(["SA", "HSA"])].set_index("measure")["value"]
    assert (safe[["failures", "contact_rate"]] == 0).all() and (safe["min_clearance_m"] >= 0).all()
    # the cell is the study flown here, no Dask
    seed = int(table["seed"].iloc[0])
    here = cell_summary(cell_protocol(protocol, {"control.cbf_k1": 16}), 4, seed, 0.05)
    cell = table[table["control.cbf_k1"] == 16].set_index(["measure", "condition"])["value"]
    for c, v in here["failures"].items():
        assert cell[("failures", c)] == v
    for c, v in here["measures"]["v_avg_mps"]["values"].items():
        assert cell[("v_avg_mps", c)] == pytest.approx(v, rel=1e-12)
    shares = pd.read_csv(out / "sweep_replication.csv")
    assert set(shares["finding"]) == {"failures", SAFE_FAILURES, "t_collision", "disagreement",
                                      "v_avg", ALL_TASK_FINDINGS}  # fmt: skip
    assert (out / "sweep_control_cbf_k1.png").stat().st_size > 0
    # a second run resumes: nothing is flown again
    again = run_cli("sweep", "--set", "control.cbf_k1=4,16", "--seeds", "1", "--participants",
                    "4", "--workers", "1", "--out", out, "--protocol", small)  # fmt: skip
    assert again.exit_code == 0, again.output
    assert len((out / "sweep_cells.jsonl").read_text().splitlines()) == 2
