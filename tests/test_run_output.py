"""`hsastudy run` through a pipe tells the truth: one line per event of each log, in order, with
the clock the log has for it; and the practice flight flies, is logged as practice, is shown by
`status` and is never a trial attempt."""

import re
import subprocess
import sys

import numpy as np

from hsastudy.logs.mcaplog import read_trial
from hsastudy.study.workspace import Workspace
from hsastudy.vocab import EventKind
from tests.helpers import run_cli

LINE = re.compile(r"(S\d+) trial (\d+)/(\d+) \[ *(-?\d+\.\d+) s\] (.*)")
# the event kinds the plain console names, by the words its lines begin with
SAID = {
    "started": EventKind.TRIAL_START,
    "target inspected": EventKind.INSPECT,
    "trunk contact": None,  # begins / ends: told apart below
    "wall contact": None,
    "crash": EventKind.CRASH,
    "ended": EventKind.TRIAL_END,
}


def _kind(text: str) -> EventKind | None:
    for words, kind in SAID.items():
        if text.startswith(words):
            if kind is not None:
                return kind
            wall = words.startswith("wall")
            begins = text.endswith("begins")
            if wall:
                return EventKind.WALL_CONTACT_BEGIN if begins else EventKind.WALL_CONTACT_END
            return EventKind.CONTACT_BEGIN if begins else EventKind.CONTACT_END
    return None  # the line before the start: "... waiting for the first command"


def _study(tmp_path, protocol_with, **keys):
    proto = protocol_with(design__trials_per_condition=1, **keys)
    study = tmp_path / "s"
    assert run_cli("init", study, "--protocol", proto).exit_code == 0
    res = run_cli(
        "schedule", "--participants", "2", "--prefix", "S", "--seed", "1", "--study", study
    )
    assert res.exit_code == 0, res.stderr
    return study


def test_run_through_a_pipe_prints_every_event_of_each_log_in_order_with_its_clock(
    tmp_path, protocol_with
):
    study = _study(tmp_path, protocol_with)
    command = f"set -o pipefail; {sys.executable} -m hsastudy run S02 --input synthetic --all | cat"
    res = subprocess.run(
        ["bash", "-c", command], cwd=study, capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr
    said: dict[int, list[tuple[EventKind, float]]] = {}
    for line in res.stdout.splitlines():
        m = LINE.fullmatch(line)
        if m is None:
            continue
        kind = _kind(m[5])
        said.setdefault(int(m[2]), [])
        if kind is not None:
            said[int(m[2])].append((kind, float(m[4])))
    logs = sorted((Workspace(study / "participants").trials_dir("S02")).glob("*.mcap"))
    assert len(logs) == 4 and sorted(said) == [1, 2, 3, 4]
    told_contacts = 0
    for path in logs:
        log = read_trial(path, with_ticks=False)
        logged = [
            (EventKind(e["kind"]), e["t_s"])
            for e in log.events
            if e["kind"] != EventKind.FILTER_INFEASIBLE
        ]
        lines = said[log.trial["trial"]]
        assert [k for k, _ in lines] == [k for k, _ in logged], path.name
        for (_, t_said), (_, t_log) in zip(lines, logged, strict=True):
            assert abs(t_said - t_log) <= 0.005 + 1e-9  # printed to the hundredth
        assert sum(k == EventKind.INSPECT for k, _ in logged) >= 1
        told_contacts += sum(k == EventKind.CONTACT_BEGIN for k, _ in lines)
    # the events' order is the log's, never merged: the clocks of one trial never go back
    for lines in said.values():
        clocks = [t for _, t in lines]
        assert clocks == sorted(clocks)


def test_practice_flies_as_often_as_wanted_and_is_never_a_trial(tmp_path, protocol_with):
    study = _study(tmp_path, protocol_with, trial__practice_s=20.0)
    for n in (1, 2):
        res = run_cli("run", "S01", "--practice", "--study", study)
        assert res.exit_code == 0, res.stderr
        assert f"t00_practice_a{n}.mcap" in res.stdout
    ws = Workspace(study / "participants")
    flights = sorted((ws.participant_dir("S01") / "practice").glob("*.mcap"))
    assert [f.name for f in flights] == ["t00_practice_a1.mcap", "t00_practice_a2.mcap"]
    log = read_trial(flights[0])
    assert log.complete and log.trial["practice"] is True
    assert log.trial["layout"]["trees"] == [] and log.trial["layout"]["targets"]
    assert log.trial["condition"] == "practice"
    # no assistance: the command reaches the UAV, and the stylus feels only the restoring force
    # that every condition has (paper: constant 0.3 N toward the dead-zone centre)
    restoring = log.trial["protocol"]["stylus"]["restoring_force_n"]
    assert (np.linalg.norm(log.ticks["force_n"], axis=1) <= restoring + 1e-12).all()
    assert (log.ticks["u_applied"] == log.ticks["u_ref"]).all()
    assert log.ticks["t_s"][-1] < 20.0  # its own time limit, not the trial's
    assert not list(ws.trials_dir("S01").glob("*.mcap"))  # no trial was flown
    status = run_cli("status", "--study", study)
    assert status.exit_code == 0 and "2 flown" in status.stdout
    verify = run_cli("verify", "--study", study)
    assert verify.exit_code == 0, verify.stdout + verify.stderr
    res = run_cli("run", "S01", "--practice", "--all", "--study", study)
    assert res.exit_code == 2


def test_the_trial_starts_at_the_first_velocity_command(tmp_path, protocol_with):
    """A recording that rests 2 s in the dead-zone, then pushes: the clock, the time-out and
    the metrics count from the first non-zero command, and the log marks it."""
    from hsastudy.analysis.metrics import log_metrics

    study = _study(tmp_path, protocol_with, trial__timeout_s=3.0)
    rows = ["t_s,x_m,y_m,z_m,buttons"]
    rows += [f"{k * 0.01:.2f},0.0,0.0,0.0,0" for k in range(200)]  # at rest: no command
    rows += [f"{k * 0.01:.2f},0.0,0.0,-0.012,0" for k in range(200, 1200)]  # slowly forward
    rec = tmp_path / "rest_then_go.csv"
    rec.write_text("\n".join(rows) + "\n")
    res = run_cli("run", "S01", "--input", "recorded", "--recording", rec, "--study", study)
    assert res.exit_code == 0, res.stderr
    [path] = Workspace(study / "participants").trials_dir("S01").glob("*.mcap")
    log = read_trial(path)
    t = log.ticks["t_s"]
    moving = np.flatnonzero((log.ticks["x2d_mps"] != 0).any(axis=1))
    first = int(moving[0])
    assert 195 <= first <= 205  # the recording's 2 s at rest, at Δt = 0.01 s
    assert (t[:first] == 0).all() and t[first] == 0.0 and t[first + 1] > 0
    assert (log.ticks["pos_m"][:first] == log.ticks["pos_m"][0]).all()  # waiting at the start
    starts = [e for e in log.events if e["kind"] == EventKind.TRIAL_START]
    assert len(starts) == 1 and starts[0]["t_s"] == 0.0
    assert log.outcome == "timeout"
    assert len(t) - first == 300  # the time-out: 3 s from the first command, not from the log's
    m = log_metrics(log)
    assert m["duration_s"] == 3.0
    speeds = np.linalg.norm(log.ticks["vel_mps"][first:], axis=1)
    assert abs(m["v_avg_mps"] - speeds.mean()) < 1e-12  # V_avg over the trial, not the wait


def test_a_superseded_attempt_is_noted_once_where_it_matters(tmp_path, protocol_with):
    study = _study(tmp_path, protocol_with)
    rec = tmp_path / "short.csv"  # ends after 0.5 s: the attempt is aborted (input ended)
    rec.write_text("t_s,x_m,y_m,z_m,buttons\n" + "".join(
        f"{k * 0.01:.2f},0.0,0.0,-0.02,0\n" for k in range(50)))  # fmt: skip
    res = run_cli("run", "S01", "--input", "recorded", "--recording", rec, "--study", study)
    assert res.exit_code == 0 and "trial 1: aborted" in res.stdout
    again = run_cli("run", "S01", "--study", study)  # trial 1 again, as a new attempt
    assert again.exit_code == 0 and "t01_" in again.stdout and "_a2.mcap" in again.stdout
    assert again.stderr.count("t01_") == 1 and "aborted" in again.stderr  # said, once
    later = run_cli("run", "S01", "--study", study)  # trial 2: trial 1's old attempt is history
    assert later.exit_code == 0 and "trial 2:" in later.stdout
    assert "t01_" not in later.stderr
