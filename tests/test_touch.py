"""The Touch bridge against a stand-in for OpenHaptics' libHD (tests/touch_stub/hd_stub.c, built
here): positions and buttons arrive as samples, forces are applied clamped to the device's
limit, and 100 ms of host silence zeroes the force."""

import ctypes
import math
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from hsastudy.inputs.live.touch import LIBRARY_ENV, clamp, run_touch_bridge
from hsastudy.inputs.live.wire import HANDSHAKE, HELLO_MAGIC, SAMPLE, pack_force
from tests.helpers import ROOT, run_cli

STUB = ROOT / "tests" / "touch_stub" / "hd_stub.c"


def build_stub(folder: Path, *flags: str) -> Path:
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed: the stand-in libHD cannot be built")
    out = folder / "libHD.so"
    res = subprocess.run(["gcc", "-shared", "-fPIC", "-O2", *flags, "-o", str(out), str(STUB),
                          "-lpthread", "-lm"], capture_output=True, text=True)  # fmt: skip
    assert res.returncode == 0, res.stderr
    return out


def applied_force(stub) -> tuple[float, float, float]:
    """The force the stand-in device applies now (N)."""
    f = (ctypes.c_double * 3)()
    stub.stub_applied_force(f)
    return tuple(f)


def answer_until(host, peer, seq: int, force, done) -> int:
    """A host answering at 100 Hz with force (seq, seq + 1, ...) until done() holds; returns
    the seq of the last force sent. A generous time-out, never a timing claim: on a loaded
    machine the bridge's thread runs late, and a host that answered a fixed number of times
    could find its force already zeroed for silence."""
    deadline = time.monotonic() + 30.0
    while True:
        host.sendto(pack_force(seq, force), peer)
        time.sleep(0.01)
        if done():
            return seq
        assert time.monotonic() < deadline, "the bridge never applied the force"
        seq += 1


@pytest.fixture(scope="module")
def libhd(tmp_path_factory) -> Path:
    return build_stub(tmp_path_factory.mktemp("hd"))


def test_clamp_keeps_the_direction_and_never_exceeds_the_limit():
    assert clamp((0.3, 0.0, -0.4), 1.0) == (0.3, 0.0, -0.4)
    fx, fy, fz = clamp((3.0, 0.0, -4.0), 0.88)
    assert math.hypot(fx, fy, fz) == pytest.approx(0.88) and fx / fz == pytest.approx(-0.75)
    assert math.hypot(*clamp((1e9, -1e9, 1e9), 0.88)) <= 0.88


def test_the_bridge_streams_the_stylus_and_applies_clamped_forces_until_silence(libhd, monkeypatch):
    monkeypatch.setenv(LIBRARY_ENV, str(libhd))
    stub = ctypes.CDLL(str(libhd))  # the same library the bridge loads: its test hooks
    stub.stub_set_state.argtypes = [ctypes.c_double] * 3 + [ctypes.c_int]
    stub.stub_max_norm.restype = ctypes.c_double
    stub.stub_set_state(12.0, -3.0, -25.0, 0b11)  # mm, both stylus buttons held

    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    host.bind(("127.0.0.1", 0))
    host.settimeout(2.0)
    done = threading.Event()
    result = {}
    bridge = threading.Thread(
        target=lambda: result.update(run_touch_bridge(
            "127.0.0.1", host.getsockname()[1], 500.0, 0.1, (0.002, 0.0, 0.0),
            stop=done.is_set)),
    )  # fmt: skip
    bridge.start()

    def applied():
        return applied_force(stub)

    hellos = []

    def sample():
        """The next sample (the bridge's hellos, `wire.BridgeLink`, noted and passed over)."""
        while True:
            data, peer = host.recvfrom(512)
            if len(data) == HANDSHAKE.size:
                hellos.append(HANDSHAKE.unpack(data))
                continue
            return SAMPLE.unpack(data), peer

    def drain():
        """Every sample waiting, dropped: the socket's buffer holds a few hundred, then drops
        the newest."""
        host.setblocking(False)
        try:
            while True:
                host.recv(512)
        except BlockingIOError:
            pass
        host.settimeout(2.0)

    def newest():
        """A sample sent from now on."""
        drain()
        return sample()

    try:
        (_, _, session, seq, _, _, x, y, z, buttons), peer = sample()
        assert session != 0 and hellos and hellos[0][:3] == (HELLO_MAGIC, 1, session)
        assert (x, y, z) == pytest.approx((0.010, -0.003, -0.025))  # mm -> m, minus the origin
        assert buttons == 0b11  # button 1 -> yaw left (1), button 2 -> yaw right (2)
        stub.stub_set_state(0.0, 0.0, 0.0, 0b10)
        deadline = time.monotonic() + 30.0
        while True:  # the new state reaches the wire (once the servo thread has read it)
            (_, _, _, seq, _, _, x, _, _, buttons), _ = newest()
            if buttons == 0b10:
                break
            assert buttons == 0b11 and time.monotonic() < deadline
        assert x == pytest.approx(-0.002)

        small = (0.3, 0.1, -0.2)
        last = answer_until(host, peer, seq, small, lambda: applied() == pytest.approx(small))
        big = (3.0, 0.0, 4.0)

        def clamped():
            f = applied()
            return math.hypot(*f) == pytest.approx(0.88) and f[0] / f[2] == pytest.approx(0.75)

        last = answer_until(host, peer, last + 1, big, clamped)  # applied at the limit
        t_last = time.monotonic()  # (the bridge read the last force after it was sent)
        host.sendto(pack_force(last + 1, big), peer)  # then the host goes silent
        last += 1
        deadline = t_last + 30.0
        while applied() != (0.0, 0.0, 0.0):
            assert time.monotonic() < deadline, "the force was never zeroed"
            time.sleep(0.001)
        # never before 100 ms of silence (on any machine); when after it is the OS's business
        assert time.monotonic() - t_last >= 0.1
        while True:  # the newest force read is acknowledged
            (_, _, _, _, ack, _, _, _, _, _), _ = newest()
            if ack == last:
                break
            assert ack < last and time.monotonic() < deadline
        assert stub.stub_max_norm() <= 0.88 + 1e-12  # never over the device's limit
    finally:
        done.set()
        bridge.join(timeout=5)
        host.close()
    # (three forces were applied in turn, small, clamped and zero: a servo tick each at least)
    assert result["force_limit_n"] == 0.88 and result["servo_ticks"] >= 3


def test_a_reduced_library_without_a_force_limit_gets_the_touchs(tmp_path, monkeypatch):
    """No hdGetError/hdUnschedule/hdDisableDevice, no HD_NOMINAL_MAX_CONTINUOUS_FORCE: the
    bridge still runs, at the Touch's 0.88 N."""
    lib = build_stub(tmp_path, "-DREDUCED")
    monkeypatch.setenv(LIBRARY_ENV, str(lib))
    stub = ctypes.CDLL(str(lib))
    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    host.bind(("127.0.0.1", 0))
    host.settimeout(2.0)
    done = threading.Event()
    result = {}
    bridge = threading.Thread(target=lambda: result.update(run_touch_bridge(
        "127.0.0.1", host.getsockname()[1], 500.0, stop=done.is_set)))  # fmt: skip
    bridge.start()
    try:
        data, peer = host.recvfrom(512)
        while len(data) != SAMPLE.size:  # its hellos
            data, peer = host.recvfrom(512)
        seq = SAMPLE.unpack(data)[3]
        limit = (0.0, 0.88, 0.0)
        answer_until(
            host, peer, seq, (0.0, 5.0, 0.0), lambda: applied_force(stub) == pytest.approx(limit)
        )
    finally:
        done.set()
        bridge.join(timeout=5)
        host.close()
    assert result["force_limit_n"] == 0.88


def test_without_openhaptics_device_touch_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setenv(LIBRARY_ENV, str(tmp_path / "missing" / "libHD.so"))
    res = run_cli("device", "touch", "--duration", "0.1")
    assert res.exit_code == 2
    assert len(res.stderr.strip().splitlines()) == 1
    assert "install the OpenHaptics SDK" in res.stderr and res.stdout == ""


def test_a_library_that_is_not_libhd_is_named_as_such(libhd, tmp_path, monkeypatch):
    src = tmp_path / "other.c"
    src.write_text("int other(void) { return 1; }\n")
    other = tmp_path / "libother.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(other), str(src)], check=True)
    monkeypatch.setenv(LIBRARY_ENV, str(other))
    res = run_cli("device", "touch", "--duration", "0.1")
    assert res.exit_code == 2 and "has no hdInitDevice: not OpenHaptics' libHD" in res.stderr
