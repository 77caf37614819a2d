"""The live loop against the fake device on loopback: rates, forces, faults, binding."""

import csv
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from hsastudy.errors import HsaStudyError
from hsastudy.inputs.live import LiveInput
from hsastudy.inputs.live.wire import FORCE, WELCOME_MAGIC, pack_hello, pack_sample
from hsastudy.logs.mcaplog import read_trial
from hsastudy.records import Pause
from hsastudy.runner import run_trial
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.schedule import participant_schedule
from hsastudy.study.workspace import Workspace
from tests.helpers import free_port, protocol_text_with, run_cli


def _protocol(tmp_path, dt, timeout_s):
    f = tmp_path / "live.toml"
    f.write_text(protocol_text_with(control__dt_s=dt, trial__timeout_s=timeout_s))
    return protocol_mod.load(f)


def _fake(port, rate, duration, forces_out):
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hsastudy",
            "device",
            "fake",
            "--port",
            str(port),
            "--rate",
            str(rate),
            "--duration",
            str(duration),
            "--forces-out",
            str(forces_out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _stop(fake) -> None:
    """End a fake device started to stream for longer than any test needs (Ctrl-C: it writes
    its forces CSV and exits)."""
    fake.send_signal(signal.SIGINT)
    fake.wait(timeout=30)


def _until(condition, timeout_s: float = 30.0) -> bool:
    """Wait (polling) until condition() holds; a generous time-out, never a timing claim."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def _shake(dev, src, session: int = 1) -> None:
    """A bridge's handshake from dev's socket (`wire`): its hello, until the source holds it."""
    dev.sendto(pack_hello(session, 42), src.address)
    assert _until(lambda: src.poll() == [] and src.linked and src.session == session, 10.0)


def _read(src, n: int) -> list:
    """src.poll() until n more datagrams have been handled (accepted or rejected): loopback
    delivery is not instant on a loaded machine, so a test waits for its datagrams, never a
    fixed time."""

    def handled() -> int:
        return src.stats.accepted + src.stats.rejected()

    wanted, got = handled() + n, []
    deadline = time.monotonic() + 30.0
    while True:
        got += src.poll()
        if handled() >= wanted:
            return got
        assert time.monotonic() < deadline, "the datagrams never arrived"
        time.sleep(0.002)


def _sa_trial(p, ws):
    s = participant_schedule(p, "P01", 0, 7)
    ws.save_schedules([s], force=False)
    return next(t["index"] for t in s["trials"] if t["condition"] == "SA")


def _read_forces(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return np.array([[float(r["fx_n"]), float(r["fy_n"]), float(r["fz_n"])] for r in rows])


@pytest.mark.parametrize("rate", [100, 1000])
def test_live_trial_completes_and_forces_match_the_log(tmp_path, rate):
    p = _protocol(tmp_path, 1.0 / rate, 2.0)
    ws = Workspace(tmp_path / "participants")
    index = _sa_trial(p, ws)
    port = free_port()
    forces_csv = tmp_path / "forces.csv"
    fake = _fake(port, rate, 120.0, forces_csv)  # streams until stopped
    # (a device time-out of 5 s: no pause, whatever the machine's load, so every tick's force
    # is a logged tick's)
    src = LiveInput(f"udp://127.0.0.1:{port}", p.control.dt_s, 5.0)
    try:
        assert _until(lambda: src.poll() != [])  # the device streams: the trial opens unpaused
        path = run_trial(p, ws, "P01", index, lambda layout, row: src)
        last = src.last.seq  # the sample the trial's last force answered
        assert _until(lambda: bool(src.poll()) and src.last.ack >= last)  # the device has read it
    finally:
        src.close()
        _stop(fake)
    log = read_trial(path)
    assert log.complete and log.outcome == "timeout"
    assert log.n_ticks == round(2.0 * rate) == src.stats.ticks and src.stats.paused_ticks == 0
    # Loopback loses nothing: the device saw the logged forces, every one, in order.
    np.testing.assert_array_equal(_read_forces(forces_csv), log.ticks["force_n"])


def test_device_loss_pauses_with_zero_force_and_resumes(tmp_path):
    p = _protocol(tmp_path, 0.01, 60.0)
    port = free_port()
    src = LiveInput(f"udp://127.0.0.1:{port}", 0.01, p.live.device_timeout_s)
    dev = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dev.bind(("127.0.0.1", 0))
    dev.setblocking(False)

    class E:  # next_sample only needs an engine-shaped object
        pass

    seq = 0
    _shake(dev, src)

    def tick(sending: bool):
        nonlocal seq
        if sending:
            seq += 1
            dev.sendto(pack_sample(seq, 0, time.monotonic(), 0.0, 0.0, -0.02, 0, 1), src.address)
            assert select.select([src.sock], [], [], 5.0)[0]  # it has arrived: this tick reads it
        s = src.next_sample(E())
        src.feel((0.1, 0.0, 0.2))  # what the engine would send
        return s

    try:
        assert not any(isinstance(tick(True), Pause) for _ in range(30))
        # The pause comes at the first tick whose newest sample is older than the time-out:
        # judged on the source's own clock, so a loaded machine's late ticks cannot fail it.
        age_before = src.sample_age_s
        while not isinstance(tick(False), Pause):
            age_before = src.sample_age_s
        assert age_before <= p.live.device_timeout_s < src.sample_age_s
        for _ in range(10):
            assert isinstance(tick(False), Pause)
        forces = []
        while True:
            try:
                forces.append(dev.recv(512))
            except BlockingIOError:
                break
        forces = [f for f in forces if f[:4] != WELCOME_MAGIC]
        zero = [FORCE.unpack(f)[4:] for f in forces[-10:]]
        assert all(f == (0.0, 0.0, 0.0) for f in zero)  # paused: zero force
        assert not isinstance(tick(True), Pause)  # the device is back: resumed
        assert src.stats.pauses == 1
    finally:
        dev.close()
        src.close()


def test_killing_the_fake_device_mid_trial_pauses_then_resumes(tmp_path):
    p = _protocol(tmp_path, 0.01, 3.0)
    ws = Workspace(tmp_path / "participants")
    index = _sa_trial(p, ws)
    port = free_port()
    fake = _fake(port, 100, 1.0, tmp_path / "f1.csv")  # streams 1 s, then it is gone
    src = LiveInput(f"udp://127.0.0.1:{port}", 0.01, p.live.device_timeout_s)
    again = []

    def restart():  # once the trial has paused for the lost device, a new bridge starts
        if _until(lambda: src.paused and src.last is not None, 60.0):
            again.append(_fake(port, 100, 120.0, tmp_path / "f2.csv"))

    try:
        assert _until(lambda: src.poll() != [])  # the first bridge streams
        t = threading.Thread(target=restart)
        t.start()
        path = run_trial(p, ws, "P01", index, lambda layout, row: src)
        t.join()
    finally:
        fake.wait(timeout=30)
        for f in again:
            _stop(f)
        src.close()
    log = read_trial(path)
    kinds = [e["kind"] for e in log.events]
    assert "device_lost" in kinds and "device_regained" in kinds
    assert log.outcome == "timeout" and log.complete
    with open(path, "rb") as f:  # the wall clock of the last tick before the loss
        ticks = [
            json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/hsa/tick"])
        ]
    # (the trial may open paused, before the device's first sample: take the loss mid-trial)
    lost = next(
        e for e in log.events if e["kind"] == "device_lost" and e["wall_s"] > ticks[0]["wall_s"]
    )
    last = [t for t in ticks if t["wall_s"] < lost["wall_s"]][-1]
    last_rx = last["wall_s"] - last["sample_age_s"]
    # paused at the first tick after the time-out (on the loop's own clock: load-proof)
    assert last["sample_age_s"] <= p.live.device_timeout_s < lost["wall_s"] - last_rx


def test_garbage_datagrams_are_counted_not_raised(tmp_path):
    port = free_port()
    # (a stopped clock: the good sample is fresh when the tick reads it, however late that is)
    src = LiveInput(f"udp://127.0.0.1:{port}", 0.01, 0.1, now=lambda: 100.0)
    dev = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = src.address
    try:
        _shake(dev, src)
        good = pack_sample(5, 0, 0.0, 0.0, 0.0, -0.02, 0, 1)
        dev.sendto(good, addr)
        dev.sendto(os.urandom(52), addr)  # random bytes of the right size
        dev.sendto(good[:20], addr)  # truncated
        dev.sendto(b"XXXX" + good[4:], addr)  # wrong magic
        dev.sendto(good[:4] + (9).to_bytes(2, "little") + good[6:], addr)  # wrong version
        dev.sendto(pack_sample(3, 0, 0.0, 0.0, 0.0, -0.02, 0, 1), addr)  # out of order
        dev.sendto(pack_sample(6, 0, 0.0, float("nan"), 0.0, 0.0, 0, 1), addr)  # not a position
        _read(src, 7)
        s = src.next_sample(None)
        st = src.stats
        assert not isinstance(s, Pause) and s.z_m == -0.02
        assert st.accepted == 1 and st.malformed >= 3 and st.wrong_version == 1
        assert st.out_of_order == 1
    finally:
        dev.close()
        src.close()


def test_only_loopback_by_default():
    with pytest.raises(HsaStudyError, match="not a loopback address") as info:
        LiveInput("udp://0.0.0.0:9999", 0.01, 0.1)
    assert info.value.remedy == "allow_remote"  # the CLI turns it into --allow-remote
    port = free_port()
    src = LiveInput(f"udp://localhost:{port}", 0.01, 0.1)
    assert src.address[0] == "127.0.0.1"
    src.close()


def test_a_second_sender_cannot_take_over_the_link(tmp_path):
    """One datagram with seq 2^32-1 from another local port (and a stream of them) while the
    bridge is alive: counted, ignored; the logged stylus never shows the intruder's position."""
    p = _protocol(tmp_path, 0.01, 2.0)
    ws = Workspace(tmp_path / "participants")
    index = _sa_trial(p, ws)
    port = free_port()
    fake = _fake(port, 100, 120.0, tmp_path / "forces.csv")  # streams until stopped
    # (a device time-out of 5 s: the link is never lost, however late a loaded machine's ticks,
    # so no take-over is ever allowed)
    src = LiveInput(f"udp://127.0.0.1:{port}", 0.01, 5.0)
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stop = threading.Event()
    sent = []

    def intrude():
        _until(lambda: src.stats.ticks > 0 or stop.is_set())  # from the trial's first tick on
        while not stop.is_set():
            sample = pack_sample(2**32 - 1, 0, 0.0, 0.0123, 0.0, 0.0456, 0, session=7)
            intruder.sendto(sample, src.address)
            sent.append(1)
            time.sleep(0.003)

    try:
        assert _until(lambda: src.poll() != [])  # the bridge holds the link
        t = threading.Thread(target=intrude)
        t.start()
        path = run_trial(p, ws, "P01", index, lambda layout, row: src)
        stop.set()
        t.join()
        stats = src.stats.summary()
    finally:
        stop.set()
        intruder.close()
        _stop(fake)
        src.close()
    log = read_trial(path)
    assert log.outcome == "timeout" and log.n_ticks == 200
    xs = log.ticks["stylus_m"][:, 0]
    assert not np.any(np.isclose(xs, 0.0123))
    assert len(sent) >= 10 and 0 < stats["foreign"] <= len(sent)  # every one read was refused
    assert stats["restarts"] == 0


def test_a_restarted_bridge_takes_the_link_back_only_after_it_was_lost():
    """Only a hello takes the link; while it is held, another bridge's hello is foreign; once
    it is lost, a bridge saying hello anew (it started again) takes it over."""
    port = free_port()
    clock = [100.0]  # the source's clock (s): the link's age is the test's to set
    src = LiveInput(f"udp://127.0.0.1:{port}", 0.01, 0.05, now=lambda: clock[0])
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        _shake(a, src, session=3)
        for seq in range(1, 6):
            a.sendto(pack_sample(seq, 0, 0.0, 0.001, 0.0, -0.02, 0, 3), src.address)
        b.sendto(pack_hello(9, 1), src.address)  # another bridge, while the link is held
        b.sendto(pack_sample(1, 0, 0.0, 0.002, 0.0, -0.02, 0, session=9), src.address)
        got = _read(src, 7)
        assert [r.seq for r in got] == [1, 2, 3, 4, 5] and src.stats.foreign == 2
        clock[0] += 0.05  # just not lost: a hello anew is still foreign
        b.sendto(pack_hello(9, 1), src.address)
        assert _read(src, 1) == [] and src.stats.foreign == 3 and src.stats.restarts == 0
        clock[0] += 0.001  # no sample for longer than the time-out: the link is lost
        b.sendto(pack_sample(1, 0, 0.0, 0.002, 0.0, -0.02, 0, session=9), src.address)
        assert _read(src, 1) == [] and src.stats.foreign == 4  # no hello: never adopted
        b.sendto(pack_hello(9, 1), src.address)
        assert _until(lambda: src.poll() == [] and src.stats.restarts == 1)  # taken over
        b.sendto(pack_sample(1, 0, 0.0, 0.002, 0.0, -0.02, 0, session=9), src.address)
        (r,) = _read(src, 1)
        assert r.sample.x_m == 0.002  # said hello anew: its samples are the link's
        a.sendto(pack_sample(6, 0, 0.0, 0.001, 0.0, -0.02, 0, 3), src.address)
        b.sendto(pack_sample(2, 0, 0.0, 0.5, 0.0, 0.0, 0, session=9), src.address)
        assert _read(src, 2) == [] and src.stats.foreign == 5 and src.stats.out_of_workspace == 1
    finally:
        a.close()
        b.close()
        src.close()


def test_a_sender_before_the_bridge_or_during_a_dropout_never_holds_the_link():
    """A stray sender streaming samples (no hello) from before the bridge starts, and on
    through a dropout of the bridge: every one of its samples refused; the bridge's hello
    takes the link, and after the dropout the bridge has it again."""
    port = free_port()
    src = LiveInput(f"udp://127.0.0.1:{port}", 0.01, 0.05)
    stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    bridge = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0

    def stray_sends(n):
        nonlocal sent
        for _ in range(n):
            sent += 1
            stray.sendto(pack_sample(sent, 0, 0.0, 0.05, 0.0, 0.05, 0, 7), src.address)

    try:
        stray_sends(20)
        time.sleep(0.02)
        assert src.poll() == [] and not src.linked and src.stats.foreign == 20
        _shake(bridge, src, session=5)
        bridge.sendto(pack_sample(1, 0, 0.0, 0.001, 0.0, -0.02, 0, 5), src.address)
        stray_sends(20)
        time.sleep(0.02)
        assert [r.sample.x_m for r in src.poll()] == [0.001]
        time.sleep(0.1)  # the bridge drops out: the link is lost
        stray_sends(20)
        time.sleep(0.02)
        assert src.poll() == [] and src.peer[1] == bridge.getsockname()[1]
        bridge.sendto(pack_sample(2, 0, 0.0, 0.002, 0.0, -0.02, 0, 5), src.address)
        time.sleep(0.02)
        assert [r.sample.x_m for r in src.poll()] == [0.002]  # the bridge, back
        assert src.stats.foreign == 60 and src.stats.restarts == 0
    finally:
        stray.close()
        bridge.close()
        src.close()


def test_run_without_a_bridge_waits_then_exits_2_with_nothing_flown(tmp_path, protocol_with):
    proto = protocol_with(trial__timeout_s=2.0)
    study = tmp_path / "s"
    assert run_cli("init", study, "--protocol", proto).exit_code == 0
    assert run_cli("schedule", "--participants", "1", "--study", study).exit_code == 0
    port = free_port()
    stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stop = threading.Event()

    def strays():  # a sender with samples and no hello: it is not a bridge
        while not stop.is_set():
            stray.sendto(pack_sample(1, 0, 0.0, 0.0, 0.0, -0.02, 0, 3), ("127.0.0.1", port))
            time.sleep(0.01)

    t = threading.Thread(target=strays, daemon=True)
    t.start()
    try:
        res = run_cli("run", "P01", "--input", "live", "--device", f"udp://127.0.0.1:{port}",
                      "--wait-device", "0.5", "--study", study)  # fmt: skip
    finally:
        stop.set()
        t.join(5)
        stray.close()
    assert res.exit_code == 2
    assert "waiting for the device bridge" in res.stderr and "no device bridge" in res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    assert not list((study / "participants" / "P01").glob("trials/*.mcap"))  # nothing flown


def test_run_waits_for_a_bridge_that_starts_later_and_flies(tmp_path, protocol_with):
    proto = protocol_with(trial__timeout_s=1.0)
    study = tmp_path / "s"
    assert run_cli("init", study, "--protocol", proto).exit_code == 0
    assert run_cli("schedule", "--participants", "1", "--study", study).exit_code == 0
    port = free_port()
    run = subprocess.Popen(
        [sys.executable, "-m", "hsastudy", "run", "P01", "--input", "live", "--device",
         f"udp://127.0.0.1:{port}", "--wait-device", "120"],
        cwd=study, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    fake = None
    try:
        waiting = run.stderr.readline()
        assert "waiting for the device bridge" in waiting, waiting
        fake = _fake(port, 100, 120.0, tmp_path / "forces.csv")
        out, errs = run.communicate(timeout=300)
    finally:
        if fake is not None:
            _stop(fake)
    assert run.returncode == 0, errs
    assert "device bridge linked" in errs and "P01 trial 1: " in out
    [path] = (study / "participants" / "P01" / "trials").glob("*.mcap")
    assert read_trial(path).complete
