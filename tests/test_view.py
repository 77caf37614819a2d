"""The participant's view around the loop: the space bar inspects (and says so), snapshots from a
layout or a log, playback's keys, and a live trial with the window open holds its rate."""

import json
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

from hsastudy.board import StatusBoard
from hsastudy.engine import engines, sim
from hsastudy.inputs import KeyboardInspect, SourceBase
from hsastudy.logs.mcaplog import read_trial
from hsastudy.records import INSPECT, KEY_INSPECT, Sample
from hsastudy.study.layout import Layout
from hsastudy.vocab import Outcome
from tests.helpers import free_port, held_stylus_csv, run_cli, short_trial_study


class Forward(SourceBase):
    """A stylus pushed just out of the dead zone: the trial starts, the UAV creeps forward."""

    kind = "recorded"

    def describe(self):
        return {"kind": "recorded"}

    def next_sample(self, engine):
        return Sample(0.0, 0.0, -0.012, 0)

    def feel(self, force_n):
        pass


def test_the_space_bar_inspects_like_the_stylus_button_and_the_event_says_so(protocol):
    layout = Layout((20.0, 10.0), np.zeros((0, 2)), 0.3, 0.25, np.array([[2.0, 5.0]]),
                    (2.0, 5.0, 0.0))  # a target right under the start  # fmt: skip
    engine = engines.make_engine(protocol, layout, protocol.condition("NA"))
    presses = {"n": 0}
    source = KeyboardInspect(Forward(), lambda: (presses["n"], False))
    ticks, events = [], []

    class Rec:
        def tick(self, tick, extra=None):
            ticks.append(tick)
            if len(ticks) == 5:
                presses["n"] += 1  # the participant taps the space bar once

        def event(self, event):
            events.append(event)
            if event.kind == "inspect":
                engine.abort("test over")

    sim.fly(engine, source, (Rec(),))
    pressed = [t for t in ticks if t.buttons & INSPECT]
    assert len(pressed) == 1 and pressed[0].buttons & KEY_INSPECT  # one tick, as a button tap
    [inspect] = [e for e in events if e.kind == "inspect"]
    assert inspect.data == {"target": 0, "source": "keyboard"}
    assert ticks.index(pressed[0]) == 5  # the tick after the press


def test_held_space_bar_holds_the_bit_and_a_stylus_inspection_has_no_source(protocol):
    source = KeyboardInspect(Forward(), lambda: (0, True))
    assert source.next_sample(None).buttons == INSPECT | KEY_INSPECT
    layout = Layout((20.0, 10.0), np.zeros((0, 2)), 0.3, 0.25, np.array([[2.0, 5.0]]),
                    (2.0, 5.0, 0.0))  # fmt: skip
    engine = engines.make_engine(protocol, layout, protocol.condition("NA"))
    engine.step(Sample(0.0, 0.0, -0.012, 0))
    _, evs = engine.step(Sample(0.0, 0.0, -0.012, INSPECT))
    assert [e.data for e in evs if e.kind == "inspect"] == [{"target": 0}]


def test_the_windows_space_bar_counts_presses_and_holds(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    import pygame

    from hsastudy.view.window import space_bar

    board = StatusBoard()
    try:
        down = pygame.event.Event(pygame.KEYDOWN, key=pygame.K_SPACE)
        up = pygame.event.Event(pygame.KEYUP, key=pygame.K_SPACE)
        other = pygame.event.Event(pygame.KEYDOWN, key=pygame.K_a)
        space_bar([down], board)
        assert board.read().key_presses == 1 and board.read().key_down
        space_bar([other, up, down, up], board)
        assert board.read().key_presses == 2 and not board.read().key_down
    finally:
        board.close()


def test_playback_keys_pause_seek_and_change_speed(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    import pygame

    from hsastudy.view.window import _playback_key

    t_s = np.arange(0, 20.0, 0.01)
    assert _playback_key(pygame.K_SPACE, 3.0, 1.0, True, t_s) == (3.0, 1.0, False)
    assert _playback_key(pygame.K_RIGHT, 3.0, 1.0, True, t_s) == (8.0, 1.0, True)
    assert _playback_key(pygame.K_RIGHT, 18.0, 1.0, True, t_s)[0] == pytest.approx(19.99)
    assert _playback_key(pygame.K_LEFT, 3.0, 1.0, True, t_s) == (0.0, 1.0, True)
    assert _playback_key(pygame.K_UP, 3.0, 1.0, True, t_s) == (3.0, 2.0, True)
    assert _playback_key(pygame.K_DOWN, 3.0, 0.25, True, t_s) == (3.0, 0.25, True)
    assert _playback_key(pygame.K_HOME, 13.0, 4.0, False, t_s) == (0.0, 4.0, False)


def test_snapshots_from_a_layout_and_from_a_log_agree(protocol_with, tmp_path, monkeypatch):
    import matplotlib.image

    short_trial_study(protocol_with, monkeypatch)
    assert run_cli("run", "S01").exit_code == 0
    [log_path] = (tmp_path / "s" / "participants" / "S01" / "trials").glob("*.mcap")
    log = read_trial(log_path)
    k = len(log.ticks["t_s"]) // 2
    t = float(log.ticks["t_s"][k])
    x, y = (float(v) for v in log.ticks["pos_m"][k])
    yaw = float(log.ticks["yaw_rad"][k])
    seen = [e["target"] for e in log.events if e["kind"] == "inspect" and e["t_s"] <= t]
    (tmp_path / "layout.json").write_text(json.dumps(log.trial["layout"]))
    res = run_cli("view", "snapshot", log_path, "--at", t, "-o", tmp_path / "a.png")
    assert res.exit_code == 0, res.stderr
    args = ["--layout", tmp_path / "layout.json", "--pose", f"{x!r},{y!r},{yaw!r}"]
    if seen:
        args += ["--inspected", ",".join(map(str, seen))]
    res = run_cli("view", "snapshot", *args, "-o", tmp_path / "b.png")
    assert res.exit_code == 0, res.stderr
    res = run_cli("view", "snapshot", *args, "--size", "640x360", "-o", tmp_path / "c.png")
    assert res.exit_code == 0, res.stderr
    a, b, c = (matplotlib.image.imread(tmp_path / f"{n}.png") for n in "abc")
    assert a.shape[:2] == (720, 1280) and c.shape[:2] == (360, 640)
    assert np.array_equal(a, b)  # the log's frame is the layout's at the logged pose
    for bad, why in (
        (["--pose", "1,2"], "give a trial log"),
        ([log_path], "needs --at"),
        ([log_path, "--at", "9999"], "the trial runs from"),
        (["--layout", tmp_path / "layout.json", "--pose", "1,2"], "expected 3 numbers"),
        (["--layout", tmp_path / "layout.json", "--pose", "1,2,0", "--inspected", "7"],
         "the layout has targets"),
        (["--layout", tmp_path / "layout.json", "--pose", "1,2,0", "--size", "big"],
         "WIDTHxHEIGHT"),
        (["--layout", log_path, "--pose", "1,2,0"], "not a layout"),
    ):  # fmt: skip
        res = run_cli("view", "snapshot", *bad, "-o", tmp_path / "c.png")
        assert res.exit_code == 2 and why in res.stderr, (bad, res.stderr)
        assert len(res.stderr.strip().splitlines()) == 1


def test_playback_of_a_log_draws_frames_until_quit(protocol_with, tmp_path, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    import pygame

    short_trial_study(protocol_with, monkeypatch)
    assert run_cli("run", "S01").exit_code == 0
    [log_path] = (tmp_path / "s" / "participants" / "S01" / "trials").glob("*.mcap")
    calls = {"n": 0}
    real_get = pygame.event.get

    def events():
        real_get()
        calls["n"] += 1
        return [pygame.event.Event(pygame.QUIT)] if calls["n"] > 10 else []

    monkeypatch.setattr(pygame.event, "get", events)
    res = run_cli("view", log_path, "--size", "320x180")
    assert res.exit_code == 0, res.stderr
    assert re.search(r": 10 frames shown; how it ended: ", res.stdout)
    words = {"timeout": "timed out", "crash": "crashed into a trunk", "success": "success"}
    assert f"how it ended: {words[read_trial(log_path).outcome]}" in res.stdout
    calls["n"] = 0
    res = run_cli("view", log_path, "--size", "320x180", "--foxglove", "127.0.0.1:0")
    assert res.exit_code == 0, res.stderr
    assert "serving the playback to Foxglove at ws://127.0.0.1:" in res.stdout
    res = run_cli("view", log_path, "--foxglove", "0.0.0.0:8765")
    assert res.exit_code == 2 and "--allow-remote" in res.stderr


def test_a_live_trial_with_the_view_open_completes_while_the_view_draws(
    protocol_with, tmp_path, monkeypatch
):
    short_trial_study(protocol_with, monkeypatch, timeout_s=4.0)
    port = free_port()
    res = run_cli("schedule", "--participants", "1")
    assert res.exit_code == 0, res.stderr
    hold = held_stylus_csv(tmp_path / "hold.csv")  # the outcome is fixed: a time-out
    fake = subprocess.Popen(
        [sys.executable, "-m", "hsastudy", "device", "fake", "--port", str(port),
         "--recording", str(hold)],  # streams until stopped
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        run = subprocess.run(
            [sys.executable, "-m", "hsastudy", "run", "P01", "--input", "live",
             "--device", f"udp://127.0.0.1:{port}", "--view"],
            capture_output=True, text=True, timeout=240,  # (a guard: start-up under load)
            env={**__import__("os").environ, "SDL_VIDEODRIVER": "dummy"},
        )  # fmt: skip
    finally:
        fake.send_signal(signal.SIGINT)
        fake.wait(timeout=30)
    assert run.returncode == 0, run.stderr
    [log_path] = (tmp_path / "s" / "participants" / "P01" / "trials").glob("*.mcap")
    log = read_trial(log_path)
    # Complete, ended by the 4 s running out: 400 ticks of 10 ms (paused ticks, if a loaded
    # machine starves the device for 100 ms, are not ticks of the trial).
    assert log.complete and log.outcome == Outcome.TIMEOUT and log.n_ticks == 400
    ticks = int(re.search(r"live link: (\d+) ticks", run.stdout)[1])
    assert ticks == log.n_ticks  # the link counts the ticks the log has (paused ones apart)
    fps = float(re.search(r"participant view: (\d+) frames/s", run.stdout)[1])
    assert fps >= 1  # the window drew while the trial flew (its rate, and the loop's: make bench)


def test_without_a_display_the_view_says_so_and_nothing_runs(protocol_with, tmp_path, monkeypatch):
    study = short_trial_study(protocol_with, monkeypatch)
    env = {k: v for k, v in __import__("os").environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")}  # fmt: skip
    run = subprocess.run([sys.executable, "-m", "hsastudy", "run", "S01", "--view"],
                         capture_output=True, text=True, timeout=60, env=env)  # fmt: skip
    assert run.returncode == 2 and "Traceback" not in run.stderr
    [line] = [x for x in run.stderr.splitlines() if "the participant's view did not open" in x]
    assert "no display to open the view's window on" in line  # the run's error says why
    assert not list((study / "participants" / "S01").glob("trials/*.mcap"))
