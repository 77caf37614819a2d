"""Every bad input and fault found so far: one line, exit 2, no traceback, nothing half-written."""

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np
import pandas as pd
import pytest

from hsastudy.analysis import stats
from hsastudy.analysis.logindex import INDEX_VERSION
from hsastudy.errors import HsaStudyError
from hsastudy.inputs.recorded import write_csv
from hsastudy.logs.mcaplog import read_trial
from hsastudy.records import Sample
from hsastudy.study.schedule import check_participant_id, participant_schedule
from hsastudy.study.workspace import Workspace
from tests.helpers import PROTOCOL_PATH, replace_once, run_cli


def _one_line(res, needle: str):
    assert res.exit_code == 2, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert needle in res.stderr, res.stderr


@pytest.fixture
def scheduled(protocol, tmp_path):
    root = tmp_path / "participants"
    Workspace(root).save_schedules([participant_schedule(protocol, "P01", 0, 7)], False)
    return root


@pytest.mark.parametrize(
    ("name", "content", "needle"),
    [
        ("rec.csv", b"\x89MCAP0\r\n\x00\x00binary", "a binary file"),
        ("rec.csv", "t_s,x_m,y_m,z_m,buttons\n0.0,0,0,0,0 # café\n".encode("latin-1"), "not UTF-8"),
        ("folder.csv", None, "a folder"),
    ],
)
def test_bad_recordings(scheduled, tmp_path, name, content, needle):
    f = tmp_path / name
    if content is None:
        f.mkdir()
    else:
        f.write_bytes(content)
    res = run_cli("run", "P01", "--input", "recorded", "--recording", f, "--root", scheduled)
    _one_line(res, needle)
    assert not (scheduled / "P01" / "trials").exists()


def test_a_recording_with_a_byte_order_mark_is_read_and_named_by_hash(scheduled, tmp_path):
    secret = tmp_path / "Maria_Rossi_session2.csv"
    n = 300
    write_csv(secret, np.arange(n) * 0.01, [Sample(0.0, 0.0, -0.015, 0)] * n)
    secret.write_bytes(b"\xef\xbb\xbf" + secret.read_bytes())
    res = run_cli("run", "P01", "--input", "recorded", "--recording", secret, "--root", scheduled)
    assert res.exit_code == 0, res.stderr
    (log_path,) = (scheduled / "P01" / "trials").glob("*.mcap")
    described = read_trial(log_path).trial["input"]
    assert described["sha256"] and described["bytes"] == secret.stat().st_size
    assert b"Maria" not in log_path.read_bytes()  # a file name can carry a person's name


def test_other_bad_inputs(scheduled, tmp_path):
    _one_line(run_cli("device", "check", "udp://127.0.0.1:70000"), "port 1-65535")
    _one_line(
        run_cli("layout", "show", "P01", "1", "-o", tmp_path / "x.txt", "--root", scheduled),
        "not .txt",
    )
    _one_line(run_cli("inspect", tmp_path), "not a file")
    _one_line(
        run_cli("participant", "add", "P02", "--sex", "Maria", "--root", scheduled),
        "must be one of F, M, X",
    )
    res = run_cli("participant", "add", "P02", "--sex", "Maria", "--root", scheduled)
    assert "Maria" not in res.stderr  # what was typed into another field is never repeated


@pytest.mark.parametrize(
    ("keys", "key"),
    [
        ({"design__trials_per_condition": 100000000}, "trials_per_condition"),
        ({"layout__reachability_cell_m": 1e-9}, "reachability_cell_m"),
        ({"control__dt_s": 1e-300}, "control.dt_s"),
        ({"arena__width_m": 1e6}, "arena.width_m"),
    ],
)
def test_protocols_that_would_hang_are_refused(protocol_with, keys, key):
    res = run_cli("protocol", "check", protocol_with(**keys))
    assert res.exit_code == 2 and key in res.stderr and "Traceback" not in res.stderr


def test_a_condition_name_that_would_hide_logs_is_refused(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text(replace_once(PROTOCOL_PATH.read_text(), "HSA = { command", '"ΗSA" = { command'))
    key = "ASCII identifier"  # a Greek Eta: a log name that looks like another condition's
    res = run_cli("protocol", "check", f)
    assert res.exit_code == 2 and key in res.stderr and "Traceback" not in res.stderr


def test_ids_are_checked_in_full_in_ascii_and_in_one_width(protocol, tmp_path):
    for bad in ("P05\n", "P٠٧", "P05 "):
        with pytest.raises(HsaStudyError):
            check_participant_id(bad)
    ws = Workspace(tmp_path)
    ws.save_schedules([participant_schedule(protocol, "P01", 0, 7)], False)
    with pytest.raises(HsaStudyError, match="2 digits"):
        ws.save_schedules([participant_schedule(protocol, "P001", 0, 7)], False)
    with pytest.raises(HsaStudyError, match="2 digits"):
        ws.add_participant("P002", None, None, None)
    assert not (tmp_path / "P001").exists() and not (tmp_path / "P002").exists()


def test_a_damaged_analysis_cache_is_rebuilt(protocol, scheduled, tmp_path):
    from hsastudy.demo import synthetic_source
    from hsastudy.runner import run_trial

    ws = Workspace(scheduled)
    ws.save_schedules([participant_schedule(protocol, "S01", 0, 7)], False)
    run_trial(protocol, ws, "S01", 1, synthetic_source(protocol, "S01", 7))
    out = tmp_path / "out"
    for damage in ("{not json", '{"version": 4, "entries": [1, 2]}', '{"version": 4}'):
        (out / ".cache").mkdir(parents=True, exist_ok=True)
        (out / ".cache" / "metrics.json").write_text(damage)
        res = run_cli("analyze", "--root", scheduled, "--out", out, "--synthetic")
        assert res.exit_code == 0, res.stderr
        cache = json.loads((out / ".cache" / "metrics.json").read_text())
        assert cache["version"] == INDEX_VERSION and len(cache["entries"]) == 1


def test_measures_that_cannot_be_tested_get_a_reason(tmp_path):
    rng = np.random.default_rng(0)
    rows = []
    for i in range(6):
        for j, c in enumerate(("NA", "HSC", "SA", "HSA")):
            rows.append(
                {
                    "p": f"P{i:02d}",
                    "c": c,
                    "flat": 5.0,
                    "additive": float(i + j),
                    "huge": 1e308 if c == "NA" else 1.0,
                    "fine": rng.normal(),
                }
            )
    data = pd.DataFrame(rows)
    for dv, why in (("flat", "zero variance"), ("additive", "zero residual"), ("huge", r"1e\+308")):
        with pytest.raises(stats.NotTestable, match=why):
            stats.analyse_measure(data, dv, "c", "p")
    f = tmp_path / "t.csv"
    data.to_csv(f, index=False)
    res = run_cli("stats", f, "--dv", "flat", "--within", "c", "--subject", "p")
    _one_line(res, "not testable: zero variance")
    res = run_cli("stats", f, "--dv", "fine", "--within", "c", "--subject", "p")
    assert res.exit_code == 0 and "NaN" not in res.stdout and "Infinity" not in res.stdout


@contextmanager
def _tmpfs(path, size: str):
    path.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
    )
    if mounted.returncode != 0:
        pytest.skip("needs root and tmpfs to make a small or read-only filesystem")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def test_a_read_only_study_folder_gives_one_line(tmp_path):
    with _tmpfs(tmp_path / "ro", "2m") as ro:
        assert run_cli("init", ro / "study").exit_code == 0
        subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        res = run_cli("schedule", "--participants", "2", "--study", ro / "study")
        _one_line(res, "Read-only file system")


def test_a_full_disk_keeps_earlier_trials_and_adds_no_empty_attempts(protocol, tmp_path):
    from hsastudy.demo import synthetic_source
    from hsastudy.records import Event, Tick
    from hsastudy.runner import run_trial, scan_attempts

    with _tmpfs(tmp_path / "small", "24m") as disk:
        ws = Workspace(disk / "participants")
        ws.save_schedules([participant_schedule(protocol, "S01", 0, 7)], False)
        make = synthetic_source(protocol, "S01", 7)
        first = run_trial(protocol, ws, "S01", 1, make)
        before = first.read_bytes()

        class FillTheDisk:  # at tick 100, another program takes every free byte
            def __init__(self):
                self.k = 0

            def tick(self, tick: Tick, extra=None):
                self.k += 1
                if self.k == 100:
                    with open(disk / "filler", "wb") as f:
                        try:
                            while True:
                                f.write(b"\0" * (1 << 20))
                                f.flush()
                        except OSError:
                            pass

            def event(self, event: Event):
                pass

            def begin(self, record, dt_s, start_ns):
                return self

        with pytest.raises(HsaStudyError, match="could not be written"):
            run_trial(protocol, ws, "S01", 2, make, observers=(FillTheDisk(),))
        for _ in range(3):  # retries while the disk is still full: refused, nothing added
            with pytest.raises(HsaStudyError, match="free some space first"):
                run_trial(protocol, ws, "S01", 2, make)
        files = sorted(p.name for p in ws.trials_dir("S01").iterdir())
        assert len(files) == 2 and all((ws.trials_dir("S01") / f).stat().st_size for f in files)
        assert first.read_bytes() == before  # the earlier trial is intact
        (disk / "filler").unlink()
        statuses = {a.path.name: a.status for a in scan_attempts(ws, "S01")}
        assert sorted(statuses.values()) == ["complete", "incomplete"]
        run_trial(protocol, ws, "S01", 2, make)  # space again: the trial runs as attempt 2
        assert {a.attempt for a in scan_attempts(ws, "S01") if a.trial == 2} == {1, 2}


def test_workers_end_when_their_parent_is_killed(tmp_path):
    """kill -9 on `hsastudy demo` leaves no worker flying trials."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hsastudy",
            "demo",
            "--out",
            str(tmp_path / "d"),
            "--participants",
            "4",
            "--workers",
            "2",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )

    def children():
        out = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True)
        return [int(p) for p in out.stdout.split()]

    deadline = time.monotonic() + 60
    while len(children()) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    kids = children()
    assert len(kids) >= 2, "the demo's workers did not start"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 60  # (a guard: a loaded machine runs the ends late)
    alive = kids
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = [k for k in alive if _alive(k)]
    assert not alive, f"workers {alive} outlived their parent"


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_a_demo_folder_resumes_only_the_study_it_started(protocol, tmp_path):
    """Its finished participants are never re-flown, so another protocol, pilot, size or seed
    would analyse old logs as new ones: refused, naming what changed."""
    import dataclasses

    from hsastudy.demo import _claim_demo_folder

    out = tmp_path / "demo"
    _claim_demo_folder(out, protocol, 12, 2021)
    _claim_demo_folder(out, protocol, 12, 2021)  # the same study: resumes
    with pytest.raises(HsaStudyError, match="another seed"):
        _claim_demo_folder(out, protocol, 12, 7)
    with pytest.raises(HsaStudyError, match="another participants"):
        _claim_demo_folder(out, protocol, 4, 2021)
    gains = dataclasses.replace(protocol.control, cbf_k1=36.0)
    with pytest.raises(HsaStudyError, match="another protocol;"):
        _claim_demo_folder(out, dataclasses.replace(protocol, control=gains), 12, 2021)
    pilot = dataclasses.replace(protocol.pilot, speed_mps=(1.5, 0.2))
    with pytest.raises(HsaStudyError, match="another pilot;"):
        _claim_demo_folder(out, dataclasses.replace(protocol, pilot=pilot), 12, 2021)
    older = tmp_path / "older"
    (older / "participants" / "S01").mkdir(parents=True)
    with pytest.raises(HsaStudyError, match="did not start"):
        _claim_demo_folder(older, protocol, 12, 2021)
