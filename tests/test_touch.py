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
        f = (ctypes.c_double * 3)()
        stub.stub_applied_force(f)
        return tuple(f)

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
        time.sleep(0.01)
        (_, _, _, seq, _, _, x, _, _, buttons), _ = newest()  # the new state reaches the wire
        assert buttons == 0b10 and x == pytest.approx(-0.002)

        small = (0.3, 0.1, -0.2)
        for k in range(30):  # a host answering at 100 Hz
            host.sendto(pack_force(seq + k, small), peer)
            time.sleep(0.01)
        assert applied() == pytest.approx(small)
        big = (3.0, 0.0, 4.0)
        for k in range(30, 60):
            host.sendto(pack_force(seq + k, big), peer)
            t_last = time.monotonic()  # after the last one, the host goes silent
            time.sleep(0.01)
        f = applied()
        assert math.hypot(*f) == pytest.approx(0.88) and f[0] / f[2] == pytest.approx(0.75)
        while applied() != (0.0, 0.0, 0.0) and time.monotonic() - t_last < 1.0:
            time.sleep(0.001)
        zeroed_after = time.monotonic() - t_last
        assert applied() == (0.0, 0.0, 0.0)
        # not before 100 ms of silence; after it, as soon as the bridge's thread runs (a wide
        # bound: a loaded machine delays threads, the claim is the silence rule, not latency)
        assert 0.095 <= zeroed_after <= 0.5
        (_, _, _, _, ack, _, _, _, _, _), _ = newest()
        assert ack == seq + 59  # the newest force applied is acknowledged
        assert stub.stub_max_norm() <= 0.88 + 1e-12  # never over the device's limit
    finally:
        done.set()
        bridge.join(timeout=5)
        host.close()
    assert result["force_limit_n"] == 0.88 and result["servo_ticks"] > 100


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
        for k in range(20):
            host.sendto(pack_force(seq + k, (0.0, 5.0, 0.0)), peer)
            time.sleep(0.01)
        f = (ctypes.c_double * 3)()
        stub.stub_applied_force(f)
        assert tuple(f) == pytest.approx((0.0, 0.88, 0.0))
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
