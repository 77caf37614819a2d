"""The bundled protocol equals SPEC §2/§3, and validation rejects every kind of bad file."""

import math
import subprocess
import sys
import tomllib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.errors import ProtocolError
from hsastudy.study import protocol as protocol_mod
from tests.helpers import PROTOCOL_PATH, protocol_text_with, replace_once, run_cli


def test_values_equal_the_paper(protocol):
    p = protocol
    assert (p.arena.width_m, p.arena.height_m) == (25.0, 15.0)
    assert (p.trees.count, p.trees.radius_m, p.uav.radius_m) == (45, 0.5, 0.25)
    assert p.contact_radius_m == 0.75
    assert p.barrier_radius_m == 0.75 + p.control.cbf_margin_m
    assert p.stylus.kv_mps_per_cm == 2.0 and p.kv_per_s == 200.0
    assert p.stylus.dead_zone_cm == 1.0 and p.dead_zone_m == 0.01
    assert p.stylus.yaw_rate_radps == pytest.approx(math.pi / 4, abs=1e-15)
    assert p.stylus.restoring_force_n == 0.3
    assert p.targets.count == 4
    assert p.condition_names == ("NA", "HSC", "SA", "HSA")
    assert p.design.trials_per_condition == 4 and p.trials_per_participant == 16
    assert p.design.participants == 12
    table1 = {c.name: (c.command, c.haptic) for c in p.conditions}
    assert table1 == {
        "NA": ("u_ref", False),
        "HSC": ("u_ref", True),
        "SA": ("u_cbf", False),
        "HSA": ("u_cbf", True),
    }


def test_hash_is_canonical(protocol):
    # Comments, key order and int-vs-float spelling do not change the protocol's identity.
    text = PROTOCOL_PATH.read_text()
    reordered = "\n".join(line.split("#")[0] for line in text.splitlines())
    reordered = protocol_text_with(reordered, arena__width_m=25)
    assert "width_m = 25\n" in reordered
    assert protocol_mod.loads(reordered).hash == protocol.hash
    changed = protocol_text_with(control__cbf_k1=36.0)
    assert protocol_mod.loads(changed).hash != protocol.hash
    assert protocol_mod.from_dict(protocol.to_dict()) == protocol


def _data():
    return tomllib.loads(PROTOCOL_PATH.read_text())


@pytest.mark.parametrize(
    ("section", "key", "value", "needle"),
    [
        ("trees", "count", 400, "trees.count = 400"),
        ("trees", "radius_m", -0.5, "trees.radius_m = -0.5"),
        ("uav", "radius_m", 0.0, "uav.radius_m = 0.0"),
        ("control", "dt_s", 0.0, "control.dt_s = 0.0"),
        ("control", "dt_s", -0.01, "control.dt_s = -0.01"),
        ("control", "cbf_k1", -1.0, "Hurwitz"),
        ("control", "cbf_k2", 0.0, "Hurwitz"),
        ("control", "filter", "cvx", "control.filter = 'cvx'"),
        ("trees", "count", 4.5, "trees.count = 4.5: must be an integer"),
        ("trees", "count", True, "must be an integer"),
        ("control", "walls_are_barriers", 1, "must be true or false"),
        ("arena", "width_m", "25", "must be a number"),
        ("uav", "start_xy_m", [1.5], "must be a list of 2 numbers"),
        ("uav", "start_xy_m", [0.1, 7.5], "must start inside the arena"),
    ],
)
def test_bad_values_name_key_and_rule(section, key, value, needle):
    data = _data()
    data[section][key] = value
    with pytest.raises(ProtocolError) as info:
        protocol_mod.from_dict(data)
    assert needle in str(info.value)


def test_unknown_and_missing_keys_are_errors():
    data = _data()
    data["trees"]["colour"] = "green"
    del data["uav"]["radius_m"]
    data["extra"] = {}
    with pytest.raises(ProtocolError) as info:
        protocol_mod.from_dict(data)
    issues = info.value.issues
    assert any("unknown key trees.colour" in i for i in issues)
    assert any("missing key uav.radius_m" in i for i in issues)
    assert any("unknown section [extra]" in i for i in issues)


_gain = st.floats(-10, 10).filter(lambda k: k == 0 or abs(k) > 1e-6)


@given(k1=_gain, k2=_gain)
def test_gain_rule_is_exactly_real_negative_roots(k1, k2):
    """Accepted gains are exactly those whose s^2 + k2 s + k1 has two real negative roots (the
    exponential CBF's guarantee needs real poles; Hurwitz alone is not enough)."""
    import numpy as np

    data = _data()
    data["control"]["cbf_k1"], data["control"]["cbf_k2"] = k1, k2
    roots = np.roots([1.0, k2, k1])
    real_negative = bool(np.all(roots.real < 0) and (k2 * k2 >= 4 * k1))
    try:
        protocol_mod.from_dict(data)
        accepted = True
    except ProtocolError:
        accepted = False
    assert accepted == real_negative


def test_cli_check_exit_codes(tmp_path):
    ok = run_cli("protocol", "check", PROTOCOL_PATH)
    assert ok.exit_code == 0, ok.stderr
    text = PROTOCOL_PATH.read_text()
    cases = {
        "unknown": (
            replace_once(text, "[trees]\n", "[trees]\nheight_m = 10.0\n"),
            "trees.height_m",
        ),
        "count": (protocol_text_with(trees__count=400), "trees.count"),
        "negative": (protocol_text_with(uav__radius_m=-0.25), "uav.radius_m"),
    }
    for name, (body, key) in cases.items():
        f = tmp_path / f"{name}.toml"
        f.write_text(body)
        res = run_cli("protocol", "check", f)
        assert res.exit_code == 2, (name, res.stdout, res.stderr)
        assert key in res.stderr
        assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_cli_help_lists_commands():
    res = subprocess.run(  # the installed entry point, end to end
        [sys.executable, "-m", "hsastudy", "--help"], capture_output=True, text=True
    )
    assert res.returncode == 0
    for command in ("schedule", "run", "analyze", "protocol"):
        assert command in res.stdout


def test_pilot_parameters_do_not_change_the_hash_that_guards_participants(protocol, tmp_path):
    """Tuning the synthetic pilot leaves real participants' schedules runnable."""
    from hsastudy.demo import synthetic_source
    from hsastudy.logs.mcaplog import read_trial
    from hsastudy.runner import run_trial
    from hsastudy.study.schedule import participant_schedule
    from hsastudy.study.workspace import Workspace

    tuned = protocol_mod.loads(protocol_text_with(pilot__speed_mps=[1.5, 0.2]))
    assert tuned.pilot.speed_mps == (1.5, 0.2)
    assert tuned.hash == protocol.hash and tuned.pilot_hash != protocol.pilot_hash
    retuned = protocol_mod.loads(protocol_text_with(control__cbf_k1=36.0))
    assert retuned.hash != protocol.hash and retuned.pilot_hash == protocol.pilot_hash
    ws = Workspace(tmp_path)
    ws.save_schedules([participant_schedule(protocol, "S01", 0, 7)], force=False)
    path = run_trial(tuned, ws, "S01", 1, synthetic_source(tuned, "S01", 7))
    header = read_trial(path, with_ticks=False).trial
    assert header["protocol_hash"] == protocol.hash and header["pilot_hash"] == tuned.pilot_hash
