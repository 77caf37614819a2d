"""The packaged posterior predictive is the shipped protocol's, on today's engine, or it is not
shown: replication.csv's pp columns are then empty and say why."""

import json

import numpy as np
import pytest

from hsastudy.analysis import replication
from hsastudy.analysis.replication import COMPUTED_FOR_KEYS, Predictive, predictive_for
from hsastudy.batch import calibrate as cal
from hsastudy.batch import predictive
from hsastudy.batch.sweep import cell_protocol


def test_the_packaged_predictive_is_the_shipped_protocols_on_todays_engine(protocol):
    """If this fails, the engine, the pilot or a shipped default changed after the calibration:
    its numbers describe studies this code no longer flies. Rerun `make calibration`, ship
    results/calibration/sbi/predictive.json as hsastudy/paper_predictive.json and its medians as
    the protocol's defaults (docs/calibration.md)."""
    shipped = replication.packaged_predictive()
    assert shipped is not None
    recorded = shipped["computed_for"]
    assert recorded["protocol"] == protocol.hash, "a shipped default changed"
    assert recorded["pilot"] == protocol.pilot_hash, "a synthetic pilot default changed"
    assert recorded["engine"] == predictive.engine_fingerprint(protocol), "the engine changed"
    applies = predictive.check(protocol)
    assert applies.stale == "" and set(applies.numbers) == set(shipped["numbers"])


def test_the_fingerprint_sees_a_change_in_what_a_trial_does(protocol):
    """The same protocol flies the same fingerprint; a small change of the filter gain or the
    pilot's noise (both change trials, not hashes of code) gives another one."""
    a = predictive.engine_fingerprint(protocol)
    assert predictive.engine_fingerprint(protocol) == a
    k1 = protocol.control.cbf_k1
    assert predictive.engine_fingerprint(cell_protocol(protocol, {"control.cbf_k1": k1 * 0.9})) != a
    noise = list(protocol.pilot.noise_m)
    louder = cell_protocol(protocol, {"pilot.noise_m": [noise[0] * 1.5, noise[1]]})
    assert predictive.engine_fingerprint(louder) != a


@pytest.fixture
def shipped_as(monkeypatch):
    """shipped_as(record): replication reads record as the packaged predictive."""

    def use(record):
        monkeypatch.setattr(replication, "packaged_predictive", lambda: record)

    return use


RECORD = {"computed_for": {"protocol": "p" * 64, "pilot": "q" * 64, "engine": "e" * 16},
          "numbers": {"F_disagreement": {"paper": 22.136, "p05": 9.0, "p50": 20.0, "p95": 60.0,
                                         "percentile": 55.0}}}  # fmt: skip


def test_the_predictive_applies_only_to_what_it_was_computed_for(shipped_as):
    shipped_as(RECORD)
    assert predictive_for(["p" * 64]).numbers == RECORD["numbers"]
    assert predictive_for(["p" * 64], "q" * 64, "e" * 16).stale == ""
    for given in (
        (["x" * 64], "q" * 64, "e" * 16),
        (["p" * 64], "x" * 64, None),
        (["p" * 64], None, "x" * 16),
        ([], None, None),
        (["p" * 64, "x" * 64], None, None),
    ):
        got = predictive_for(*given)
        assert got.numbers == {} and got.stale, given
    assert "stale" in predictive_for(["p" * 64], None, "x" * 16).stale
    shipped_as({"numbers": RECORD["numbers"]})  # (the format before it said what it was for)
    assert "does not record" in predictive_for(["p" * 64]).stale
    shipped_as(None)
    assert predictive_for(["p" * 64]).stale.startswith("no posterior predictive")
    assert set(COMPUTED_FOR_KEYS) <= set(RECORD["computed_for"])


def _summary():
    """A minimal analysis summary: failures and one task measure."""
    return {
        "conditions": ["NA", "HSC", "SA", "HSA"],
        "measures": {},
        "failures": [{"condition": c, "failures": n, "trials": 48}
                     for c, n in zip(["NA", "HSC", "SA", "HSA"], [26, 8, 0, 0], strict=True)],
        "protocols": ["p" * 64],
    }  # fmt: skip


def test_a_predictive_that_does_not_apply_leaves_the_columns_empty_and_says_why(shipped_as):
    shipped_as(RECORD)
    table = replication.replication_table(_summary(), True).set_index("finding")
    assert table.loc["disagreement", "pp_percentile"] == 55.0
    stale = Predictive({}, "the shipped posterior predictive was computed for another engine")
    table = replication.replication_table(_summary(), True, stale).set_index("finding")
    for row in ("failures_NA", "failures_HSC", "t_collision", "disagreement", "v_avg"):
        assert np.isnan(table.loc[row, ["pp_p05", "pp_p95", "pp_percentile"]].astype(float)).all()
        assert "another engine" in table.loc[row, "note"]
    assert "another engine" not in str(table.loc["tlx_mental", "note"])


def test_the_packaged_form_records_the_shipped_protocol(protocol):
    result = {"budget": 10, "predictive_studies": 4, "seed": 3,
              "predictive": [{"number": "F_v_avg", "paper": 0.94655, "p05": 0.1, "p50": 0.7,
                              "p95": 3.0, "percentile": 60.0}]}  # fmt: skip
    record = predictive.packaged(result, protocol)
    assert record["computed_for"] == predictive.computed_for(protocol)
    assert json.loads(json.dumps(record))["numbers"]["F_v_avg"]["percentile"] == 60.0


def test_the_shipped_setting_is_rounded_and_keeps_real_roots(protocol):
    """Rounded to three significant digits, and a double root (ratio 1) rounded never makes
    k1 > k2²/4 (complex roots, refused)."""
    for ratio_u in (0.0, 0.3, 1.0):
        for pole_u in np.linspace(0, 1, 7):
            u = np.full(len(cal.PARAMETERS), 0.5)
            u[cal.NAMES.index("control.cbf_pole")] = pole_u
            u[cal.NAMES.index("control.cbf_pole_ratio")] = ratio_u
            setting = cal.protocol_setting(protocol, cal.values_at(u))
            k1, k2 = setting["control.cbf_k1"], setting["control.cbf_k2"]
            assert k1 <= k2 * k2 / 4 and float(f"{k2:.3g}") == k2
            cell_protocol(protocol, setting)  # (valid)


def test_the_report_shows_the_percentile_and_its_range_or_nothing():
    from hsastudy.analysis.report import _number, _predictive_cell

    row = {"pp_percentile": 54.06, "pp_p05": 12.0, "pp_p95": 36.04}
    assert _predictive_cell(row) == "54 (12 – 36)"
    assert _predictive_cell({"pp_percentile": float("nan")}) == ""
    assert _predictive_cell({}) == ""
    assert _number(None, "g") == "" and _number("x", "g") == "" and _number(0.5, ".2f") == "0.50"
