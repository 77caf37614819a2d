"""Issue #25's commands that ended in a traceback: each is one line and exit 2 (or, for verify,
a named problem), with nothing half-written."""

import json
import os

import numpy as np
import pandas as pd
import pytest

from hsastudy.analysis import lmm
from hsastudy.demo import synthetic_source
from hsastudy.runner import run_trial
from hsastudy.study.schedule import participant_schedule
from hsastudy.study.workspace import Workspace
from tests.helpers import run_cli


def _one_line(res, needle):
    assert res.exit_code == 2, (res.exit_code, res.stdout, res.stderr)
    assert needle in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "Traceback" not in res.stdout + res.stderr


@pytest.fixture
def damaged(protocol, tmp_path):
    """S01 flown (trial 1); S02's schedule with "trials": "x", S03's rows without layout_seed."""
    ws = Workspace(tmp_path / "participants")
    ws.save_schedules([participant_schedule(protocol, f"S0{i}", i, 5) for i in (1, 2, 3)], False)
    run_trial(protocol, ws, "S01", 1, synthetic_source(protocol, "S01", 5))
    for pid, edit in (("S02", lambda d: d.update(trials="x")),
                      ("S03", lambda d: [t.pop("layout_seed") for t in d["trials"]])):  # fmt: skip
        data = json.loads(ws.schedule_path(pid).read_text())
        edit(data)
        ws.schedule_path(pid).write_text(json.dumps(data))
    return ws


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "S02"], 'its "trials" is missing or not a list'),
        (["run", "S03"], 'its trial row 1 has no int "layout_seed"'),
        (["status"], "S02/schedule.json: damaged or edited"),
        (["participant", "show", "S02"], "damaged or edited"),
        (["layout", "show", "S03", "1", "--json"], "damaged or edited"),
        (["survey", "tlx", "S02", "-b", "1", "--values", "1,2,3,4,5,6"], "damaged or edited"),
    ],
)
def test_a_damaged_schedule_is_one_line(damaged, args, needle):
    _one_line(run_cli(*args, "--root", damaged.root), needle)


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d["trials"][0].update(layout_seed=2**200), '"layout_seed" outside 0 .. 2^64'),
        (lambda d: d["trials"][0].update(layout_seed=-5), '"layout_seed" outside 0 .. 2^64'),
        (lambda d: d["trials"][0].update(index=10**30), 'trial row 1 has "index" 1000'),
        (lambda d: d.update(trials=d["trials"] * 2), 'trial row 17 has "index" 1;'),
        (lambda d: d.update(trials=[]), "does not match its schedule_hash"),
        (lambda d: d.update(participant="../../etc"), "does not match its schedule_hash"),
        (lambda d: d["trials"][0].update(condition="SA"), "does not match its schedule_hash"),
    ],
)
def test_a_hand_edited_schedule_is_one_line_and_flies_nothing(damaged, edit, needle):
    """Huge or negative seeds and indices ended in a traceback after a log was half written; an
    emptied schedule said every trial was complete; another participant id flew under its own."""
    data = json.loads(damaged.schedule_path("S01").read_text())
    edit(data)
    damaged.schedule_path("S01").write_text(json.dumps(data))
    before = sorted(damaged.trials_dir("S01").iterdir())
    for args in (["run", "S01"], ["status"]):
        _one_line(run_cli(*args, "--root", damaged.root), needle)
    assert sorted(damaged.trials_dir("S01").iterdir()) == before


def test_verify_names_a_damaged_schedule_and_checks_the_others(damaged):
    res = run_cli("verify", "--root", damaged.root)
    assert res.exit_code == 1 and "Traceback" not in res.stdout
    assert "2 problem(s)" in res.stdout  # S02 and S03; S01 is fine


def _table(tmp_path, rows, name="t.csv"):
    path = tmp_path / name
    pd.DataFrame(rows, columns=["participant", "condition", "score"]).to_csv(path, index=False)
    return path


def test_stats_refuses_an_empty_subject_and_one_column_for_two_roles(tmp_path):
    rng = np.random.default_rng(3)
    rows = [[f"s{s}", c, rng.normal()] for s in range(6) for c in "ABC"]
    good = _table(tmp_path, rows)
    rows[4][0] = ""
    empty = _table(tmp_path, rows, "empty.csv")
    common = ["--dv", "score", "--within", "condition", "--subject", "participant"]
    _one_line(run_cli("stats", empty, *common), "column 'participant' has an empty cell (row 6)")
    same = ["--dv", "score", "--within", "participant", "--subject", "participant"]
    for model in ("ranova", "lmm"):
        _one_line(run_cli("stats", good, *same, "--model", model), "must be different columns")


def test_an_lmm_too_large_for_memory_is_refused_before_fitting(tmp_path, monkeypatch):
    monkeypatch.setattr(lmm, "MAX_ROWS", 50)
    monkeypatch.setattr(lmm, "_profiled_deviance", None)  # the fit never starts
    rows = [[f"s{i % 10}", f"c{i % 4}", i % 7] for i in range(51)]
    with pytest.raises(lmm.HsaStudyError, match="a mixed model of 51 rows needs about"):
        lmm.fit(pd.read_csv(_table(tmp_path, rows), dtype=str), "score", "condition", "participant")


def test_an_lmm_with_zero_residual_variance_is_not_testable(tmp_path):
    """y = subject + condition exactly: the fit would divide by sigma^2 = 0 ("F(3,nan)")."""
    rows = [[f"s{s}", c, s + i] for s in range(6) for i, c in enumerate("ABCD") for _ in (0, 1)]
    res = run_cli("stats", _table(tmp_path, rows), "--dv", "score", "--within", "condition",
                  "--subject", "participant", "--model", "lmm")  # fmt: skip
    _one_line(res, "not testable: zero residual variance")


@pytest.fixture
def recordings(protocol, tmp_path):
    """P01 scheduled, and a complete S01 log to use as a recording."""
    ws = Workspace(tmp_path / "participants")
    ws.save_schedules([participant_schedule(protocol, p, 0, 5) for p in ("P01", "S01")], False)
    run_trial(protocol, ws, "S01", 1, synthetic_source(protocol, "S01", 5))
    (log,) = ws.trials_dir("S01").glob("*.mcap")
    return ws, log


def _flown(ws):
    return list(ws.trials_dir("P01").glob("*.mcap")) if ws.trials_dir("P01").is_dir() else []


def test_a_bit_flipped_log_is_refused_as_a_recording(recordings, tmp_path):
    """#25 failure 4: it flew 380 of its 1,557 samples and was logged as a complete trial."""
    ws, log = recordings
    ok = run_cli("run", "P01", "--root", ws.root, "--input", "recorded", "--recording", log)
    assert ok.exit_code == 0, ok.stderr  # the intact log is a recording
    data = bytearray(log.read_bytes())
    for k, offset in enumerate((len(data) // 3, len(data) // 2, 2 * len(data) // 3)):
        flipped = tmp_path / f"flipped{k}.mcap"
        damaged = bytearray(data)
        damaged[offset] ^= 0x10
        flipped.write_bytes(damaged)
        before = _flown(ws)
        res = run_cli("run", "P01", "--root", ws.root, "--input", "recorded", "--recording",
                      flipped)  # fmt: skip
        _one_line(res, "it is not flown as a recording")
        assert _flown(ws) == before  # nothing flown, nothing written


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "huge-field"])
def test_a_recording_that_cannot_be_read_in_bounds_is_refused(recordings, tmp_path, kind):
    ws, _ = recordings
    path = tmp_path / "rec.csv"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev-zero":
        path.symlink_to("/dev/zero")
    else:
        path.write_text("t_s,x_m,y_m,z_m,buttons\n0,0,0,0," + "1" * 20_000_000 + "\n")
    res = run_cli("run", "P01", "--root", ws.root, "--input", "recorded", "--recording", path)
    needle = ":2: a line of 20,000,008 characters" if kind == "huge-field" else "not a regular file"
    _one_line(res, needle)
    assert len(res.stderr) < 500 and _flown(ws) == []


def test_a_recording_with_a_huge_time_gap_is_one_short_line(recordings, tmp_path):
    """A time of 1e300 s printed its gap with 300 digits."""
    ws, _ = recordings
    path = tmp_path / "rec.csv"
    path.write_text("t_s,x_m,y_m,z_m,buttons\n0,0,0,0,0\n1e300,0,0,0,0\n")
    res = run_cli("run", "P01", "--root", ws.root, "--input", "recorded", "--recording", path)
    _one_line(res, ":3: gap of 1e+300 s")
    assert len(res.stderr) < 300 and _flown(ws) == []


def test_a_folder_named_like_a_log_is_named_by_verify_and_skipped_by_analyze(protocol, tmp_path):
    ws = Workspace(tmp_path / "participants")
    ws.save_schedules([participant_schedule(protocol, "S01", 0, 5)], False)
    run_trial(protocol, ws, "S01", 1, synthetic_source(protocol, "S01", 5))
    (ws.trials_dir("S01") / "t02_HSC_a1.mcap").mkdir()
    res = run_cli("verify", "--root", ws.root)
    assert res.exit_code == 1 and "named like a trial log, but not a regular file" in res.stdout
    res = run_cli("analyze", "--root", ws.root, "--out", tmp_path / "results")
    assert res.exit_code == 0, res.stderr
    assert len(pd.read_csv(tmp_path / "results" / "trials.csv")) == 1


@pytest.mark.parametrize("pose", ["nan,9,0", "2,inf,0", "2,9,-inf"])
def test_a_pose_that_is_not_finite_draws_nothing(protocol, tmp_path, pose):
    layout = tmp_path / "l.json"
    Workspace(tmp_path / "p").save_schedules([participant_schedule(protocol, "S01", 0, 5)], False)
    res = run_cli("layout", "show", "S01", "1", "--json", "--root", tmp_path / "p")
    layout.write_text(res.stdout)
    out = tmp_path / "f.png"
    res = run_cli("view", "snapshot", "--layout", layout, "--pose", pose, "-o", out)
    assert res.exit_code == 2 and "expected finite numbers" in res.stderr and not out.exists()


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "huge-field"])
def test_survey_import_and_stats_read_in_bounds(protocol, tmp_path, kind):
    path = tmp_path / "table.csv"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev-zero":
        path.symlink_to("/dev/zero")
    else:
        head = "participant,condition,mental,physical,temporal,performance,effort,frustration\n"
        path.write_text(head + "P01,NA," + "1" * 20_000_000 + ",1,2,3,4,5\n")
    needle = ":2: a line of 20,000,017 characters" if kind == "huge-field" else "not a regular file"
    _one_line(run_cli("survey", "import", path, "--root", tmp_path), needle)
    if kind != "huge-field":  # (pandas reads a long field: it is a value, refused as a number)
        res = run_cli("stats", path, "--dv", "score", "--within", "c", "--subject", "s")
        _one_line(res, "not a regular file")


@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
def test_a_study_file_that_is_a_fifo_or_a_device_is_named_not_read(damaged, kind):
    """A manifest, schedule or session journal that is a FIFO hung every command; a link to
    /dev/zero was read until the memory ran out (the kernel killed the command)."""

    def plant(path):
        path.unlink(missing_ok=True)
        os.mkfifo(path) if kind == "fifo" else path.symlink_to("/dev/zero")

    manifest = damaged.manifest_path("S01")
    plant(manifest)
    res = run_cli("verify", "--root", damaged.root)
    assert res.exit_code == 1 and "manifest unreadable" in res.stdout.replace("\n", " ")
    journal = damaged.participant_dir("S01") / "session.jsonl"
    plant(journal)
    _one_line(run_cli("session", "S01", "--root", damaged.root), "not a session journal")
    plant(damaged.schedule_path("S01"))
    _one_line(run_cli("run", "S01", "--root", damaged.root), "not a regular file")


@pytest.mark.parametrize(
    "args",
    [
        ["power", "--participants", "4,,5"],  # read as 4,5 before
        ["power", "--participants", "4,4"],
        ["power", "--participants", "1_0"],
        ["falsify", "--dt", "nan"],  # passed the range check (nan compares false)
        ["falsify", "--dt", "0.01,inf"],
    ],
)
def test_a_comma_list_option_with_an_empty_repeated_or_odd_item_is_refused(args, tmp_path):
    res = run_cli(*args, "--out", tmp_path / "out")
    assert res.exit_code == 2 and "comma-separated list" in res.stderr, res.stderr
    assert "Traceback" not in res.stdout + res.stderr and not (tmp_path / "out").exists()
