"""The one table of tick fields: schema, encoder and decoder agree, and a tick survives the file."""

import io
import json
import math
from dataclasses import fields

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from hsastudy.errors import HsaStudyError
from hsastudy.logs.mcaplog import HSA_SCHEMAS, TICK_ARRAYS, TrialLogWriter, encode_tick, read_trial
from hsastudy.records import TICK_EXTRAS, TICK_FIELDS, Tick


def _tick(**changes) -> Tick:
    values = dict(
        t_s=1.25,
        stylus_m=(0.001, -0.0, -0.0150000000000001),
        buttons=5,
        x2d_mps=(1.0, 0.1),
        pos_m=(3.1, 7.4999999999),
        vel_mps=(0.9, -1e-300),
        yaw_rad=-0.785,
        u_ref=(12.5, -3.0),
        u_cbf=(11.0, -2.0),
        u_applied=(11.0, -2.0),
        force_n=(0.3, 0.0, -2.9),
        h_min=0.0123,
        active=2,
        contact=True,
        solver_status="solved",
        inspected=(2, 0),
        wall_contact=False,
    )
    return Tick(**{**values, **changes})


def test_table_is_the_tick_dataclass():
    assert [f.name for f in TICK_FIELDS] == [f.name for f in fields(Tick)]
    schema = HSA_SCHEMAS["hsa.Tick"]
    assert list(schema["properties"]) == [f.name for f in (*TICK_FIELDS, *TICK_EXTRAS)]
    assert schema["required"] == [f.name for f in TICK_FIELDS if f.since is None]
    assert "wall_contact" not in schema["required"]  # (added in 0.2: older logs lack it)
    numeric = [f.name for f in TICK_FIELDS if f.kind in ("float", "int", "bool")]
    assert list(TICK_ARRAYS) == numeric


def test_a_tick_written_and_read_back_is_field_for_field_equal(tmp_path):
    ticks = [
        _tick(),
        _tick(t_s=1.26, contact=False, inspected=(), h_min=math.inf, active=0, wall_contact=True),
    ]
    path = tmp_path / "t.mcap"
    header = {
        "layout": {
            "arena_m": [25, 15],
            "trees": [],
            "tree_radius_m": 0.5,
            "targets": [],
            "uav_radius_m": 0.25,
            "start": [1, 1, 0],
        }
    }
    with TrialLogWriter(path, header, 0.01) as w:
        w.tick(ticks[0])
        w.tick(ticks[1], extra={"wall_s": 0.5, "sample_age_s": None})
    log = read_trial(path)
    assert log.complete and log.n_ticks == 2
    for k, tick in enumerate(ticks):
        for f in TICK_FIELDS:
            want = getattr(tick, f.name)
            if f.name == "solver_status":
                got = log.solver_status[k]
            elif f.name == "inspected":
                assert log.ticks["n_inspected"][k] == len(want)
                continue
            else:
                got = log.ticks[f.name][k]
                got = tuple(got.tolist()) if np.ndim(got) else got.item()
            assert got == want, (k, f.name, got, want)
    # raw messages: valid JSON (no NaN/Infinity tokens), the same field names in table order
    with open(path, "rb") as f:
        raw = [m.data for _, _, m in make_reader(f).iter_messages(topics=["/hsa/tick"])]
    decoded = [json.loads(b) for b in raw]
    assert list(decoded[0]) == [f.name for f in TICK_FIELDS]
    assert list(decoded[1]) == [f.name for f in TICK_FIELDS] + ["wall_s", "sample_age_s"]
    assert decoded[1]["h_min"] == math.inf and b"Infinity" not in raw[1]
    assert decoded[0]["inspected"] == [2, 0] and decoded[1]["sample_age_s"] is None
    assert np.isnan(log.ticks["sample_age_s"]).all() and log.ticks["wall_s"][1] == 0.5


def test_encoder_writes_shortest_round_trip_floats():
    tick = _tick(t_s=0.1 + 0.2)
    d = json.loads(encode_tick(tick))
    assert d["t_s"] == 0.1 + 0.2 and encode_tick(tick).startswith(b'{"t_s":0.30000000000000004,')
    assert d["stylus_m"][2] == -0.0150000000000001 and d["vel_mps"][1] == -1e-300


def test_a_log_without_the_fields_added_later_still_reads(tmp_path):
    """A tick of hsastudy 0.1 has no wall_contact: it reads as False."""
    old = json.loads(encode_tick(_tick()))
    del old["wall_contact"]
    from hsastudy.logs.mcaplog import _tick_arrays

    arrays, status = _tick_arrays([json.dumps(old).encode()])
    assert arrays["wall_contact"].tolist() == [False] and status == ["solved"]
    missing = dict(old)
    del missing["pos_m"]  # a field of the original table: the log is malformed
    with pytest.raises(KeyError):
        _tick_arrays([json.dumps(missing).encode()])


def test_every_flipped_bit_is_caught_outside_the_chunks_too(tmp_path):
    """A flip in the header metadata, the schemas or the summary (outside every chunk CRC) read
    as an intact log and was flown as a recording; the data-section and summary CRCs catch it."""
    path = tmp_path / "t.mcap"
    layout = {"arena_m": [25, 15], "trees": [], "tree_radius_m": 0.5, "targets": []}
    header = {"layout": {**layout, "uav_radius_m": 0.25, "start": [1, 1, 0]}, "participant": "S01"}
    with TrialLogWriter(path, header, 0.01) as w:
        for k in range(300):
            w.tick(_tick(t_s=k * 0.01))
    data = path.read_bytes()
    assert read_trial(path).complete
    rng = np.random.default_rng(25)
    # every 97th byte and the last 200 (the summary, the footer), each at a random bit; and
    # every bit of each record's opcode and length (a data-end record whose opcode was hit was
    # skipped as unknown, its CRC with it)
    flips = [(o, int(rng.integers(8))) for o in range(0, len(data), 97)]
    flips += [(o, int(rng.integers(8))) for o in range(len(data) - 200, len(data))]
    reader = StreamReader(io.BytesIO(data), skip_magic=False, emit_chunks=True)
    start = 8  # (after the magic)
    for _ in reader.records:
        flips += [(o, bit) for o in (start, start + 1) for bit in range(8)]
        start = reader._stream.count
    for offset, bit in flips:
        damaged = bytearray(data)
        damaged[offset] ^= 1 << bit
        path.write_bytes(damaged)
        try:
            log = read_trial(path)
        except HsaStudyError:
            continue  # refused outright (not MCAP, not ours): caught too
        assert not log.complete, (offset, len(data))  # damaged, or cut short: never whole


@pytest.mark.parametrize("pick", [(), ("pos_m",), ("t_s", "contact", "n_inspected", "wall_s")])
def test_reading_some_fields_gives_those_arrays_of_the_whole_read(tmp_path, pick):
    """read_trial(fields=...) builds only the named arrays, each equal to the full read's; the
    ticks are decoded in one call, and one by one where that fails (Infinity in a message)."""
    path = tmp_path / "t.mcap"
    ticks = [_tick(t_s=0.01 * k, h_min=math.inf if k == 3 else 0.5, contact=k % 2 == 0)
             for k in range(7)]  # fmt: skip
    layout = {"arena_m": [25, 15], "trees": [], "tree_radius_m": 0.5, "targets": [],
              "uav_radius_m": 0.25, "start": [1, 1, 0]}  # fmt: skip
    with TrialLogWriter(path, {"layout": layout}, 0.01) as w:
        for k, tick in enumerate(ticks):
            w.tick(tick, extra={"wall_s": 0.5 * k, "sample_age_s": None} if k == 5 else None)
    whole, some = read_trial(path), read_trial(path, fields=pick)
    assert set(some.ticks) == set(pick) and some.solver_status == whole.solver_status
    assert some.n_ticks == whole.n_ticks == len(ticks)
    for name in pick:
        np.testing.assert_array_equal(some.ticks[name], whole.ticks[name])


def test_a_tick_missing_a_field_is_malformed_whichever_fields_are_read():
    from hsastudy.logs.mcaplog import _tick_arrays

    good = json.loads(encode_tick(_tick()))
    bad = {k: v for k, v in good.items() if k != "stylus_m"}
    raw = [json.dumps(good).encode(), json.dumps(bad).encode()]
    for wanted in (None, ("pos_m",)):
        with pytest.raises(KeyError):
            _tick_arrays(raw, wanted)


def test_a_summary_that_fails_leaves_the_log_whole(tmp_path):
    layout = {"arena_m": [25, 15], "trees": [], "tree_radius_m": 0.5, "targets": [],
              "uav_radius_m": 0.25, "start": [1, 1, 0]}  # fmt: skip

    def failing(log):
        raise ZeroDivisionError

    def counting(log):
        return "hsa.count", {"ticks": log.n_ticks, "pos": log.ticks["pos_m"].tolist()}

    for name, summarize in (("failing", failing), ("counting", counting)):
        path = tmp_path / f"{name}.mcap"
        with TrialLogWriter(path, {"layout": layout}, 0.01, summarize=summarize) as w:
            for k in range(3):
                w.tick(_tick(t_s=0.01 * k))
        log = read_trial(path)
        assert log.complete and log.n_ticks == 3
        if summarize is counting:
            assert log.metadata["hsa.count"] == {"ticks": 3, "pos": [[3.1, 7.4999999999]] * 3}
        else:
            assert "hsa.count" not in log.metadata
    # a tick whose kept value is not a number: logged as ever, and no summary at all
    path = tmp_path / "odd.mcap"
    with TrialLogWriter(path, {"layout": layout}, 0.01, summarize=counting) as w:
        w.tick(_tick(t_s=0.0))
        w.tick(_tick(t_s=None))
        w.tick(_tick(t_s=0.02))
    log = read_trial(path, with_ticks=False)
    assert log.complete and "hsa.count" not in log.metadata
