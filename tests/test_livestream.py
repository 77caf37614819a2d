"""The live Foxglove stream: an independent client (TypeScript @foxglove/ws-protocol) is served
the log's topics and the log's very tick messages; loopback only unless allowed."""

import json
import socket
import subprocess
import time

import pytest
from mcap.reader import make_reader

from hsastudy.errors import HsaStudyError
from hsastudy.logs.livestream import LiveStream, parse_address
from hsastudy.logs.mcaplog import TOPICS
from tests.helpers import held_stylus_csv, node_interop, run_cli, short_trial_study


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_foxglove_client_is_served_the_logs_topics_and_tick_messages(
    protocol_with, tmp_path, monkeypatch
):
    interop = node_interop()
    study = short_trial_study(protocol_with, monkeypatch)
    port = free_tcp_port()
    with socket.create_server(("127.0.0.1", port)) as stand_in:
        client = subprocess.Popen(
            ["node", "foxglove_client.cjs", f"ws://127.0.0.1:{port}", "60"],
            cwd=interop,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # the client is up and trying (it retries every 0.1 s until a server answers): no race
        # with its start-up, however loaded the machine
        stand_in.settimeout(60)
        stand_in.accept()[0].close()
    hold = held_stylus_csv(tmp_path / "hold.csv")  # the outcome is fixed: a time-out at 3 s
    res = run_cli("run", "S01", "--input", "recorded", "--recording", hold, "--realtime",
                  "--foxglove", f"127.0.0.1:{port}")  # fmt: skip
    out, errs = client.communicate(timeout=60)
    assert res.exit_code == 0, res.stderr
    assert client.returncode == 0, errs
    got = json.loads(out)
    assert got["subprotocol"] == "foxglove.sdk.v1"
    channels = {c["topic"]: c for c in got["channels"]}
    assert set(channels) == set(TOPICS)  # /hsa/tick and /scene among them
    for topic, schema in TOPICS.items():
        assert channels[topic]["schemaName"] == schema
        assert (channels[topic]["encoding"], channels[topic]["schemaEncoding"]) == (
            "json",
            "jsonschema",
        )
    assert got["counts"]["/scene"] >= 1
    [path] = (study / "participants" / "S01" / "trials").glob("*.mcap")
    logged = {}
    with open(path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/hsa/tick"]):
            logged[msg.log_time] = msg.data.decode()
    live = {int(row["log_time"]): row["raw"] for row in got["ticks"]}
    assert len(logged) == 300  # the held stylus's trial runs its 3 s at 100 Hz
    # From the first tick it was sent (after its subscription) to the end, the client got every
    # one (the server's backlog holds more than a trial's messages), the log's very bytes.
    times = sorted(logged)
    assert sorted(live) == times[len(times) - len(live) :]
    # (when in the trial the client subscribed is the machine's load's: not asserted)
    assert live, "the client was sent no tick while the trial flew"
    assert all(live[t] == logged[t] for t in live)  # the same bytes: every field equal
    kinds = [json.loads(e["raw"])["kind"] for e in got["events"]]
    assert kinds[-1] == "trial_end"


def test_the_server_listens_on_loopback_unless_another_address_is_allowed(
    protocol_with, tmp_path, monkeypatch
):
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("localhost:0") == ("127.0.0.1", 0)
    with pytest.raises(HsaStudyError, match="not a loopback address") as exc:
        parse_address("0.0.0.0:8765")
    assert exc.value.remedy == "allow_remote"
    assert parse_address("0.0.0.0:8765", allow_remote=True) == ("0.0.0.0", 8765)
    for bad in ("", "port", "127.0.0.1:70000", "127.0.0.1:-1"):
        with pytest.raises(HsaStudyError, match="expected \\[HOST:\\]PORT"):
            parse_address(bad)
    short_trial_study(protocol_with, monkeypatch)
    res = run_cli("run", "S01", "--foxglove", "0.0.0.0:8765")
    assert res.exit_code == 2 and "--allow-remote" in res.stderr
    assert not list((tmp_path / "s" / "participants" / "S01").glob("trials/*.mcap"))
    with LiveStream("127.0.0.1", 0) as stream:  # any free port, on loopback
        assert stream.host == "127.0.0.1" and stream.port > 0


def test_a_port_in_use_is_a_clear_error():
    with LiveStream("127.0.0.1", 0) as first:
        with pytest.raises(HsaStudyError, match="cannot serve Foxglove on 127.0.0.1"):
            LiveStream("127.0.0.1", first.port)


def test_a_logged_trial_played_back_to_a_client_is_the_log(protocol_with, tmp_path, monkeypatch):
    """`view FILE.mcap --foxglove`: the playback clock sends each of the log's messages once,
    the very bytes, in log-time order."""
    from hsastudy.logs.livestream import LogReplay
    from hsastudy.logs.mcaplog import raw_messages

    interop = node_interop()
    study = short_trial_study(protocol_with, monkeypatch)
    assert run_cli("run", "S01").exit_code == 0
    [path] = (study / "participants" / "S01" / "trials").glob("*.mcap")
    messages = raw_messages(path)
    ticks = [(ns, data.decode()) for topic, ns, data in messages if topic == "/hsa/tick"]
    with LiveStream("127.0.0.1", 0) as stream:
        client = subprocess.Popen(
            ["node", "foxglove_client.cjs", stream.url, "60"],
            cwd=interop, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        deadline = time.monotonic() + 120  # (node's start-up on a loaded machine)
        while not stream.has_subscribers("/hsa/tick"):
            assert time.monotonic() < deadline and client.poll() is None, "never subscribed"
            time.sleep(0.05)
        replay = LogReplay(stream, messages)
        for ns, _ in ticks[::10]:  # a playback clock, frame by frame
            replay.advance(ns)
            time.sleep(0.001)
        replay.advance(ticks[-1][0] + 10**9)  # to the end: trial_end ends the client
        out, errs = client.communicate(timeout=60)
    assert client.returncode == 0, errs
    got = json.loads(out)
    assert [(int(r["log_time"]), r["raw"]) for r in got["ticks"]] == ticks
    assert got["counts"]["/scene"] >= 1 and got["counts"]["/hsa/trial"] >= 1
