"""`hsastudy device check` and `device fake`: the verdict exits 1 naming the figure that failed
and by how much; the fake acknowledges every force with its next sample and says where it
listens and what it did."""

import socket
import threading
import time

import pytest

from hsastudy.inputs.live.check import failures
from hsastudy.inputs.live.fake import run_fake_device
from hsastudy.inputs.live.wire import (
    HANDSHAKE,
    SAMPLE,
    BridgeLink,
    pack_force,
    pack_hello,
    pack_sample,
    pack_welcome,
)
from tests.helpers import free_port, run_cli


def test_failures_name_each_figure_and_by_how_much():
    good = {"rate_hz": 1000.0, "loss_pct": 0.0, "rtt_p99_ms": 1.2}
    assert failures(good, 0.01) == []
    bad = {"rate_hz": 80.0, "loss_pct": 2.5, "rtt_p99_ms": 51.0}
    assert failures(bad, 0.01) == [
        "rate 80.0 Hz, 15.0 Hz under the 95 Hz needed",
        "loss 2.50 %, over the 1 % allowed",
        "p99 round trip 51.0 ms, 41.0 ms over the 10.0 ms allowed",
    ]
    assert failures({**good, "rtt_p99_ms": None}, 0.01) == [
        "no round trip: the bridge never acknowledged a force"
    ]
    # at 1 kHz the same 1.2 ms round trip is too slow
    assert failures(good, 0.001) == ["p99 round trip 1.2 ms, 0.2 ms over the 1.0 ms allowed"]


def _slow_bridge(port: int, delay_s: float, stop: threading.Event) -> None:
    """A stand-in bridge at 500 Hz that acknowledges each force only delay_s after it came."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    link = BridgeLink(sock, "127.0.0.1", port, 77)
    heard: list[tuple[float, int]] = []
    seq = ack = 0
    try:
        while not stop.is_set():
            now = time.perf_counter()
            heard += [(now, fseq) for fseq, *_ in link.receive()]
            while heard and now - heard[0][0] >= delay_s:
                ack = max(ack, heard.pop(0)[1])
            link.hello_if_due(time.monotonic())
            seq += 1
            link.send(pack_sample(seq, ack, time.monotonic(), 0.0, 0.0, 0.0, 0, 77))
            time.sleep(0.002)
    finally:
        sock.close()


def test_device_check_against_a_bridge_50_ms_late_exits_1_naming_the_round_trip():
    port = free_port()
    stop = threading.Event()
    bridge = threading.Thread(target=_slow_bridge, args=(port, 0.05, stop), daemon=True)
    bridge.start()
    try:
        res = run_cli("device", "check", f"udp://127.0.0.1:{port}", "--seconds", "1.5")
    finally:
        stop.set()
        bridge.join(5)
    assert res.exit_code == 1, res.stdout + res.stderr
    assert "NOT ok" in res.stderr and "p99 round trip" in res.stderr
    p99 = float(res.stderr.split("p99 round trip ")[1].split(" ms")[0])
    assert p99 >= 50.0  # the bridge's own delay, at least


def test_device_check_without_a_bridge_is_one_line_exit_2():
    res = run_cli("device", "check", f"udp://127.0.0.1:{free_port()}", "--seconds", "0.3")
    assert res.exit_code == 2 and "no samples" in res.stderr


def test_the_fake_acknowledges_each_force_with_its_next_sample():
    """Read after sending, a force waited a period more for its ack (the fake's own 20 ms round
    trip at 100 Hz). At 10 Hz the next sample, 100 ms on, must carry the ack."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    where = {}
    fake = threading.Thread(
        target=run_fake_device,
        args=("127.0.0.1", sock.getsockname()[1], 10.0, 1.05),
        kwargs={"announce": lambda address, session: where.update(at=address, session=session)},
        daemon=True,
    )
    fake.start()
    samples = []
    try:
        while len(samples) < 8:
            data, addr = sock.recvfrom(512)
            if len(data) == HANDSHAKE.size:  # its hello: welcomed
                _, _, session, nonce = HANDSHAKE.unpack(data)
                sock.sendto(pack_welcome(session, nonce), addr)
                continue
            _, _, session, seq, ack, *_ = SAMPLE.unpack(data)
            samples.append((seq, ack))
            sock.sendto(pack_force(seq, (0.1, 0.0, 0.0)), addr)  # answered at once
    except TimeoutError:
        pytest.fail(f"the fake sent {len(samples)} samples")
    finally:
        fake.join(5)
        sock.close()
    assert where["at"][0] == "127.0.0.1" and where["session"] == session
    # every sample after the first acknowledges the force that answered the one before it
    assert [ack for _, ack in samples[1:]] == [seq for seq, _ in samples[:-1]]


def test_device_fake_says_where_it_sends_and_a_summary():
    port = free_port()
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", port))
    try:
        res = run_cli("device", "fake", "--port", port, "--rate", "50", "--duration", "0.3")
    finally:
        listener.close()
    assert res.exit_code == 0, res.stderr
    first, *_, last = res.stdout.strip().splitlines()
    assert f"udp://127.0.0.1:{port}" in first and "50 Hz" in first and "session" in first
    assert "ended after" in last and "samples" in last and "received 0 forces" in last


def test_a_new_trial_on_the_same_link_starts_with_fresh_link_statistics():
    from hsastudy.inputs.live import LiveInput

    port = free_port()
    live = LiveInput(f"udp://127.0.0.1:{port}", 0.01, 0.1)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sender.sendto(pack_hello(5, 1), ("127.0.0.1", port))
        time.sleep(0.05)
        live.poll()
        assert live.linked
        for seq in range(1, 6):  # a first trial's samples
            sender.sendto(pack_sample(seq, 0, 0.0, 0.0, 0.0, 0.0, 0, 5), ("127.0.0.1", port))
        time.sleep(0.05)
        assert len(live.poll()) == 5
        for seq in range(6, 400):  # the bridge streams on between trials
            sender.sendto(pack_sample(seq, 0, 0.0, 0.0, 0.0, 0.0, 0, 5), ("127.0.0.1", port))
        time.sleep(0.05)
        live.restart()
        sender.sendto(pack_sample(400, 0, 0.0, 0.0, 0.0, 0.0, 0, 5), ("127.0.0.1", port))
        time.sleep(0.05)
        assert [r.seq for r in live.poll()] == [400]
        assert live.stats.accepted == 1 and live.stats.lost == 0
    finally:
        sender.close()
        live.close()
