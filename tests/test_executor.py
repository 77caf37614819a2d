"""The batch executor: the local cluster admits only this run's TLS clients, bad scheduler
addresses and worker counts are one line, damaged cache lines are reported and run again."""

import json
import os
import socket

import pytest

from hsastudy.batch import executor
from hsastudy.batch.executor import Task, run_kept
from hsastudy.errors import HsaStudyError
from tests.helpers import run_cli


@pytest.mark.parametrize(
    ("address", "message"),
    [
        ("garbage", "tcp://HOST:PORT or tls://HOST:PORT"),
        ("", "tcp://HOST:PORT or tls://HOST:PORT"),
        ("http://127.0.0.1:8786", "tcp://HOST:PORT or tls://HOST:PORT"),
        ("inproc://x", "tcp://HOST:PORT or tls://HOST:PORT"),
        ("ucx://127.0.0.1:8786", "tcp://HOST:PORT or tls://HOST:PORT"),
        ("tls://127.0.0.1:8786", "needs --security FILE"),
        ("tcp://127.0.0.1:0", "1..65535"),
    ],
)
@pytest.mark.parametrize("command", ["power", "sweep"])
def test_a_bad_scheduler_is_one_line(tmp_path, command, address, message):
    extra = ["--set", "control.cbf_k1=4"] if command == "sweep" else ["--studies", "1"]
    res = run_cli(command, *extra, "--scheduler", address, "--out", tmp_path / "out")
    assert res.exit_code == 2 and message in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_too_many_workers_are_refused_with_the_bound(tmp_path):
    res = run_cli("power", "--workers", "100000", "--out", tmp_path)
    assert res.exit_code == 2 and "--workers 100000: between 1 and" in res.stderr
    assert "per core" in res.stderr and "Traceback" not in res.stderr


def test_a_security_file_is_checked(tmp_path):
    bad = tmp_path / "sec.toml"
    bad.write_text('ca_file = "nope.pem"\ncert_file = "me.pem"\n')
    with pytest.raises(HsaStudyError, match="ca_file .* is not a file"):
        executor.check_scheduler("tls://127.0.0.1:8786", bad)
    bad.write_text("ca_file = [")
    with pytest.raises(HsaStudyError, match="not a readable TOML file"):
        executor.check_scheduler("tls://127.0.0.1:8786", bad)
    with pytest.raises(HsaStudyError, match="needs a tls:// scheduler"):
        executor.check_scheduler("tcp://127.0.0.1:8786", bad)
    fifo = tmp_path / "sec.fifo"
    os.mkfifo(fifo)
    for path in (fifo, "/dev/zero", tmp_path):  # a FIFO or /dev/zero was read forever
        with pytest.raises(HsaStudyError, match="not a security file"):
            executor.check_scheduler("tls://127.0.0.1:8786", path)


def test_the_local_cluster_admits_only_this_runs_tls_clients():
    """Loopback only, TLS with certificates made for this run: a plain TCP connection to the
    scheduler's port cannot run a task, nor can a TLS client without the run's certificate."""
    from distributed import Client
    from distributed.security import Security

    client, cluster = executor._client(None, 1)
    try:
        address = cluster.scheduler_address
        assert address.startswith("tls://127.0.0.1:")
        assert all(w.startswith("tls://127.0.0.1:") for w in client.scheduler_info()["workers"])
        assert client.submit(sum, [1, 2, 3]).result(timeout=60) == 6  # the run's own client
        port = int(address.rsplit(":", 1)[1])
        with pytest.raises((OSError, TimeoutError)):
            Client(f"tcp://127.0.0.1:{port}", timeout="3s")
        with pytest.raises((OSError, TimeoutError)):  # TLS, but not holding the run's certificate
            Client(address, timeout="3s", security=Security.temporary())
        with socket.create_connection(("127.0.0.1", port), timeout=5) as raw:
            raw.sendall(b"\x00" * 64 + b"plain bytes are not a TLS handshake\n")
            raw.settimeout(5)
            try:
                assert raw.recv(4096) in (b"",) or raw.recv(4096) == b""
            except (ConnectionResetError, TimeoutError):
                pass  # closed or ignored: either way nothing ran
        assert len(client.scheduler_info()["workers"]) == 1
    finally:
        client.close()
        cluster.close()


def test_damaged_cache_lines_are_reported_and_their_work_runs_again(tmp_path):
    cache = tmp_path / "kept.jsonl"
    good = json.dumps({"key": "a", "value": "old a"})
    cache.write_bytes(
        good.encode() + b"\n" + b'{"key": "b", "va\xff\xfeue": 1}\n' + b"[1, 2]\n"
        + b'{"key": "c", "value": "tor'
    )  # fmt: skip
    warnings = []

    def tasks(missing):
        return [Task(tuple(missing), list, ([f"new {k}" for k in missing],))]

    kept = run_kept(["a", "b", "c"], tasks, cache, lambda key, r: {"value": r}, workers=1,
                    warn=warnings.append)  # fmt: skip
    assert {k: r["value"] for k, r in kept.items()} == {"a": "old a", "b": "new b", "c": "new c"}
    assert (
        len(warnings) == 1 and "3 damaged line(s)" in warnings[0] and "line 2, 3, 4" in warnings[0]
    )
    lines = cache.read_bytes().split(b"\n")
    assert json.loads(lines[-3]) == {"key": "b", "value": "new b"}  # on lines of their own
    assert json.loads(lines[-2]) == {"key": "c", "value": "new c"} and lines[-1] == b""
    again = executor.load_kept(cache, warn=warnings.append)
    assert {k: r["value"] for k, r in again.items()} == {"a": "old a", "b": "new b", "c": "new c"}
