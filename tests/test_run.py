"""Running trials and their MCAP logs: end to end, replay, crash safety, bad files, locking."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hsastudy.demo import synthetic_source
from hsastudy.engine.sim import Sample
from hsastudy.errors import HsaStudyError
from hsastudy.inputs.recorded import RecordedInput, read_csv, write_csv
from hsastudy.logs.mcaplog import TOPICS, read_trial
from hsastudy.replay import replay_log
from hsastudy.runner import participant_lock, run_trial, scan_attempts
from hsastudy.study.manifest import read_manifest
from hsastudy.study.schedule import participant_schedule
from hsastudy.study.workspace import Workspace
from tests.helpers import (
    INTEROP,
    held_stylus_csv,
    node_interop,
    protocol_text_with,
    run_cli,
)


def _cli(*args, cwd=None, **kw):
    return subprocess.run(
        [sys.executable, "-m", "hsastudy", *args], capture_output=True, text=True, cwd=cwd, **kw
    )


def _schedule(protocol, root, pid="P01"):
    ws = Workspace(root)
    ws.save_schedules([participant_schedule(protocol, pid, 0, 7)], force=False)
    return ws


def _square_flight_csv(path, seconds=20.0, dt=0.01):
    """Forward 2 m/s for a while, then hover: a scripted stylus recording."""
    n = int(seconds / dt)
    times = np.arange(n) * dt
    samples = [Sample(0.0, 0.0, -0.02 if t < 3.0 else 0.0, 0) for t in times]
    write_csv(path, times, samples)
    return path


def test_recorded_csv_trial_end_to_end(protocol, tmp_path):
    ws = _schedule(protocol, tmp_path / "participants")
    csv_path = _square_flight_csv(tmp_path / "flight.csv")
    source = RecordedInput.from_csv(csv_path, protocol.control.dt_s)
    path = run_trial(protocol, ws, "P01", 1, lambda layout, row: source)
    assert path.name.startswith("t01_") and path.name.endswith("_a1.mcap")
    log = read_trial(path)
    # 6 m straight ahead clears every trunk of this layout; then the recording ends mid-trial.
    assert log.complete and log.outcome == "aborted"
    assert log.events[-1] == {
        "t_s": 20.0,
        "kind": "trial_end",
        "outcome": "aborted",
        "reason": "input_ended",
    }
    assert log.trial["participant"] == "P01" and log.trial["protocol_hash"] == protocol.hash
    assert log.trial["input"]["kind"] == "recorded" and len(log.trial["layout"]["trees"]) == 45
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert {c.topic for c in summary.channels.values()} == set(TOPICS)
        assert all(s.encoding == "jsonschema" and s.data for s in summary.schemas.values())
        n = sum(1 for _ in reader.iter_messages())
    assert n == summary.statistics.message_count > log.n_ticks
    _independent_reader(path, expected_ticks=log.n_ticks)


def _independent_reader(path: Path, expected_ticks: int):
    """Decode the file with the TypeScript MCAP library (@mcap/core) under node."""
    node_interop()
    res = subprocess.run(
        ["node", "read_mcap.cjs", str(path)],
        cwd=INTEROP,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["counts"]["/hsa/tick"] == expected_ticks
    assert set(report["counts"]) == set(TOPICS)
    assert {"hsa.Tick", "foxglove.SceneUpdate", "foxglove.FrameTransform"} <= set(report["schemas"])


def test_replay_reproduces_positions_bit_for_bit(protocol, tmp_path):
    ws = _schedule(protocol, tmp_path, "S01")
    make = synthetic_source(protocol, "S01", 7)
    path = run_trial(protocol, ws, "S01", 5, make)
    result = replay_log(path)
    assert result["own_condition"] and result["identical"]
    assert result["outcome"] == read_trial(path).outcome
    other = {"NA": "SA", "HSC": "SA", "SA": "NA", "HSA": "NA"}[read_trial(path).trial["condition"]]
    out = tmp_path / "cf.mcap"
    cf = replay_log(path, other, out)
    assert not cf["own_condition"] and read_trial(out).trial["condition"] == other


def test_complete_trial_is_not_rerun_unless_again(protocol, tmp_path):
    ws = _schedule(protocol, tmp_path, "S01")
    make = synthetic_source(protocol, "S01", 7)
    first = run_trial(protocol, ws, "S01", 1, make)
    with pytest.raises(HsaStudyError, match="already complete") as info:
        run_trial(protocol, ws, "S01", 1, make)
    assert info.value.remedy == "again"  # the CLI turns it into --again
    second = run_trial(protocol, ws, "S01", 1, make, again=True)
    assert first.exists() and second.name.endswith("_a2.mcap")
    assert [a.attempt for a in scan_attempts(ws, "S01")] == [1, 2]


def test_two_runs_at_once_are_refused(protocol, tmp_path):
    ws = _schedule(protocol, tmp_path, "S01")
    with participant_lock(ws, "S01"):
        with pytest.raises(HsaStudyError, match="another process"):
            run_trial(protocol, ws, "S01", 1, synthetic_source(protocol, "S01", 7))


def test_seeded_synthetic_trials_are_identical(protocol, tmp_path):
    logs = []
    for name in ("a", "b"):
        ws = _schedule(protocol, tmp_path / name, "S02")
        logs.append(
            read_trial(run_trial(protocol, ws, "S02", 3, synthetic_source(protocol, "S02", 7)))
        )
    for key in ("pos_m", "stylus_m", "u_cbf", "force_n"):
        assert np.array_equal(logs[0].ticks[key], logs[1].ticks[key])


def test_kill_9_keeps_everything_and_resumes(protocol, tmp_path):
    """A live trial (paced by the wall clock, so it lasts) killed outright mid-trial."""
    from hsastudy.study import protocol as protocol_mod
    from tests.helpers import free_port

    root = tmp_path / "participants"
    live = tmp_path / "live.toml"
    live.write_text(protocol_text_with(trial__timeout_s=6.0))
    _schedule(protocol_mod.load(live), root)
    csv_path = _square_flight_csv(tmp_path / "hover.csv", seconds=20.0)
    recorded = ["--input", "recorded", "--recording", str(csv_path)]
    common = ["run", "P01", "--root", str(root), "--protocol", str(live)]
    assert _cli(*common, *recorded).returncode == 0  # trial 1 complete
    port = free_port()
    hold = held_stylus_csv(tmp_path / "hold.csv", 300.0)  # the trial lasts its 6 s
    fake = subprocess.Popen(
        [sys.executable, "-m", "hsastudy", "device", "fake", "--port", str(port), "--rate",
         "100", "--recording", str(hold)],  # streams until killed below
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    args = [*common, "--input", "live", "--device", f"udp://127.0.0.1:{port}"]
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hsastudy", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        trials = root / "P01" / "trials"

        def flushed_ticks() -> int:  # of the attempt being flown (0 until a chunk is on disk)
            try:
                return read_trial(next(trials.glob("t02_*"))).n_ticks
            except (StopIteration, HsaStudyError):  # not there yet, or not a log yet (empty)
                return 0

        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and flushed_ticks() == 0:
            time.sleep(0.1)
        # mid-trial: ticks on disk (flushed every 0.5 s), the 6 s trial still flying
        assert proc.poll() is None, "the trial ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        killed = next(trials.glob("t02_*_a1.mcap"))
        log = read_trial(killed)
        assert not log.complete and log.n_ticks > 0 and log.outcome is None
        assert read_trial(next(trials.glob("t01_*_a1.mcap"))).complete
        res = _cli(*args)
        assert res.returncode == 0, res.stderr
        assert "incomplete" in res.stderr and killed.name in res.stderr
        assert killed.exists() and len(list(trials.glob("t02_*_a2.mcap"))) == 1
        assert read_trial(next(trials.glob("t02_*_a2.mcap"))).complete
        # the killed attempt is now in the manifest, as it was found
        manifest = read_manifest(Workspace(root).manifest_path("P01"), "P01")
        assert manifest.get(killed.name).status == "incomplete"
    finally:
        fake.kill()
        fake.wait()


@pytest.mark.parametrize("kind", ["empty", "truncated", "half", "foreign", "text"])
def test_bad_files_give_one_line_errors(protocol, tmp_path, kind):
    f = tmp_path / f"{kind}.mcap"
    if kind == "empty":
        f.write_bytes(b"")
    elif kind == "text":
        f.write_text("hello")
    elif kind == "foreign":
        from mcap.writer import Writer

        with open(f, "wb") as stream:
            w = Writer(stream)
            w.start()
            sid = w.register_schema("x", "jsonschema", b"{}")
            ch = w.register_channel("/other", "json", sid)
            w.add_message(ch, log_time=0, data=b"{}", publish_time=0)
            w.finish()
    else:
        ws = _schedule(protocol, tmp_path / "p", "S01")
        good = run_trial(protocol, ws, "S01", 1, synthetic_source(protocol, "S01", 7))
        data = good.read_bytes()
        # inside the header's chunk, or half-way: readable ticks, but no summary or footer
        f.write_bytes(data[:200] if kind == "truncated" else data[: len(data) // 2])
    for command in ("inspect", "replay"):
        res = run_cli(command, f)
        assert res.exit_code == 2, (command, res.stdout, res.stderr)
        assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_csv_bad_rows_name_the_line(tmp_path):
    f = tmp_path / "bad.csv"
    cases = {
        "t_s,x_m,y_m,z_m,buttons\n0.0,0,0,0,0\n0.01,abc,0,0,0\n": ":3: not a number",
        "t_s,x_m,y_m,z_m,buttons\n0.0,0,0,0,0\n0.01,0,0,0,0\n0.005,0,0,0,0\n": ":4: time",
        "t_s,x_m,y_m,z_m,buttons\n0.0,0,0,0,0\n0.5,0,0,0,0\n": ":3: gap",
        "t_s,x_m,y_m,z_m,buttons\n0.0,0,0,0,9\n": ":2: buttons",
        "time,x,y,z,b\n0.0,0,0,0,0\n": ":1: header",
        "t_s,x_m,y_m,z_m,buttons\n0.0,0,0,0\n": ":2: expected 5 columns",
    }
    for text, needle in cases.items():
        f.write_text(text)
        with pytest.raises(HsaStudyError, match=needle):
            read_csv(f, max_gap_s=0.1)  # the protocol's live.device_timeout_s
    res = run_cli(
        "run", "P01", "--input", "recorded", "--recording", f, "--root", tmp_path / "none"
    )
    assert res.exit_code == 2 and "Traceback" not in res.stderr


def test_every_trial_replays_the_whole_recording(protocol, tmp_path):
    """`run --all --recording`: one factory serves many trials, each from the recording's start."""
    from hsastudy.demo import recorded_source

    ws = _schedule(protocol, tmp_path / "participants")
    times = np.arange(200) * 0.01
    ramp = [Sample(0.0, 0.0, -0.011 - 0.00005 * k, 0) for k in range(200)]  # speeds up
    write_csv(tmp_path / "ramp.csv", times, ramp)
    make = recorded_source(protocol, tmp_path / "ramp.csv")
    logs = [read_trial(run_trial(protocol, ws, "P01", i, make)) for i in (1, 2)]
    for log in logs:
        n = log.n_ticks
        assert log.ticks["stylus_m"][:, 2].tolist() == [s.z_m for s in ramp[:n]]
