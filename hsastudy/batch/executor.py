"""Many independent tasks (whole synthetic studies) on dask.distributed, resumable.

By default the tasks run on a `LocalCluster` of worker processes on this machine (one per core,
one thread each: the work is CPU-bound) that listens on loopback only, over TLS with
certificates made for the run; given a scheduler address (tcp://HOST:8786, or tls:// with a
security file) they go to an existing cluster instead, whose workers need only
`pip install hsastudy`. Every task is a
pure function of its arguments (seeds included), so the results are the same whatever the
number of workers or machines. A worker that dies mid-task costs only that task: the scheduler
runs it again elsewhere, and a task that fails is retried. The caller keeps each result as it
arrives (`on_result`), so an interrupted run loses nothing that finished, and a rerun skips
the keys already kept. (The study's own file work, which must stay on this machine, runs on
`hsastudy.workers`' process pool instead: why, there.)
"""

from __future__ import annotations

import json
import logging
import math
import os
import uuid
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from hsastudy.errors import HsaStudyError
from hsastudy.infile import check_input_file
from hsastudy.study.workspace import json_text

RETRIES = 2  # a task that raises is tried this many times more before the run fails
TASKS_PER_WORKER = 4
WORKERS_PER_CORE = 4


@dataclass(frozen=True)
class Task:
    """fn(*args) computes one result per key, in the order of keys (a batch of studies is one
    task: Dask's overhead is per task, and a task's arguments travel once)."""

    keys: tuple[str, ...]  # each stable across runs: what a rerun recognises as done
    fn: Callable
    args: tuple


def check_scheduler(scheduler: str | None, security: Path | None = None) -> None:
    """Refuse, before any work, a scheduler address that is not tcp:// or tls://HOST:PORT, a
    tls:// address without a security file, and a security file without tls://."""
    if scheduler is None:
        if security is not None:
            raise HsaStudyError("--security is for an external tls:// --scheduler")
        return
    scheme, sep, rest = scheduler.partition("://")
    host, _, port = rest.rpartition(":")
    if not sep or scheme not in ("tcp", "tls") or not host or not port.isdigit():
        raise HsaStudyError(
            f"--scheduler {scheduler!r}: a dask scheduler address is tcp://HOST:PORT or "
            "tls://HOST:PORT (with --security FILE)"
        )
    if not 1 <= int(port) <= 65535:
        raise HsaStudyError(f"--scheduler {scheduler!r}: the port must be 1..65535")
    if scheme == "tls" and security is None:
        raise HsaStudyError(
            f"--scheduler {scheduler!r}: a tls:// scheduler needs --security FILE (the CA and "
            "this client's certificate and key; see the README)"
        )
    if scheme == "tcp" and security is not None:
        raise HsaStudyError(f"--scheduler {scheduler!r}: --security needs a tls:// scheduler")
    if security is not None:
        _security(security)


MAX_SECURITY_BYTES = 1 << 16  # a TOML file of three paths


def _security(path: Path):
    """distributed's Security from a TOML file: ca_file, cert_file and (unless the certificate
    file holds it) key_file, each relative to the file's folder."""
    import tomllib

    from distributed.security import Security

    check_input_file(Path(path), "a security file", MAX_SECURITY_BYTES)  # (a FIFO would block)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise HsaStudyError(f"--security {path}: not a readable TOML file ({exc})") from None
    unknown = set(data) - {"ca_file", "cert_file", "key_file"}
    if unknown or not {"ca_file", "cert_file"} <= set(data):
        raise HsaStudyError(
            f"--security {path}: needs ca_file and cert_file (and key_file unless the "
            f"certificate holds the key); unknown: {', '.join(sorted(unknown)) or 'none'}"
        )
    files = {}
    for name in ("ca_file", "cert_file", "key_file"):
        if name in data:
            f = Path(path).parent / str(data[name])
            if not f.is_file():
                raise HsaStudyError(f"--security {path}: {name} {f} is not a file")
            files[name] = str(f)
    return Security(
        tls_ca_file=files["ca_file"],
        tls_client_cert=files["cert_file"],
        tls_client_key=files.get("key_file"),
        require_encryption=True,
    )


def check_workers(workers: int | None) -> int:
    """The local worker processes to start (default: one per core); more than
    WORKERS_PER_CORE per core only costs memory, and is refused."""
    most = WORKERS_PER_CORE * (os.cpu_count() or 1)
    n = workers or os.cpu_count() or 1
    if not 1 <= n <= most:
        raise HsaStudyError(
            f"--workers {n}: between 1 and {most} ({WORKERS_PER_CORE} per core on this machine)"
        )
    return n


def _client(scheduler: str | None, workers: int | None, security: Path | None = None):
    """A client of the external scheduler, or of a local cluster that listens on loopback
    only, over TLS with certificates made for this run (in memory): a process that does not
    hold them, another local user's included, cannot connect, let alone submit work."""
    from distributed import Client, LocalCluster
    from distributed.security import Security

    check_scheduler(scheduler, security)
    if scheduler is not None:
        kwargs = {"security": _security(security)} if security is not None else {}
        try:
            return Client(scheduler, timeout="10s", **kwargs), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise HsaStudyError(f"no dask scheduler answers at {scheduler} ({exc})") from None
    cluster = LocalCluster(
        n_workers=check_workers(workers),
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        protocol="tls://",
        security=Security.temporary(),
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )
    return Client(cluster), cluster


def run_tasks(
    tasks: Iterable[Task],
    on_result: Callable[[str, object], None],
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    security: Path | None = None,
) -> int:
    """Run every task, calling on_result(key, result) for each of its keys as it finishes (in
    completion order); returns how many results arrived. KeyboardInterrupt cancels what is left
    and is re-raised."""
    from distributed import as_completed

    todo = list(tasks)
    if not todo:
        return 0
    client, cluster = _client(scheduler, workers, security)
    run = uuid.uuid4().hex[:8]  # task keys unique on a shared scheduler
    futures, keys = [], {}
    total = sum(len(t.keys) for t in todo)
    try:
        for i, t in enumerate(todo):
            fut = client.submit(t.fn, *t.args, key=f"hsa-{run}-{i}-{t.keys[0]}", pure=False,
                                retries=RETRIES)  # fmt: skip
            futures.append(fut)
            keys[fut.key] = t.keys
        done = 0
        for fut in as_completed(futures):
            results = fut.result()
            if len(results) != len(keys[fut.key]):
                raise HsaStudyError(f"a task gave {len(results)} results for "
                                    f"{len(keys[fut.key])} keys")  # fmt: skip
            for key, result in zip(keys[fut.key], results, strict=True):
                on_result(key, result)
            done += len(results)
            if progress:
                progress(done, total)
        return done
    except KeyboardInterrupt:
        client.cancel(futures)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@contextmanager
def parallel_map(
    scheduler: str | None = None, workers: int | None = None, security: Path | None = None
) -> Iterator[Callable[[Callable, list[tuple]], list]]:
    """For the length of the with-block, run(fn, argument tuples) -> fn(*args) of each, in order,
    on one cluster (`_client`), for a caller that decides its next tasks from the last results
    (an optimiser). With one local worker it runs in this process, without a cluster."""
    if scheduler is None and workers == 1:
        yield lambda fn, args: [fn(*a) for a in args]
        return
    client, cluster = _client(scheduler, workers, security)

    def run(fn: Callable, args: list[tuple]) -> list:
        futures = [client.submit(fn, *a, pure=False, retries=RETRIES) for a in args]
        try:
            return client.gather(futures)
        except KeyboardInterrupt:
            client.cancel(futures)
            raise

    try:
        yield run
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def load_kept(
    path: Path,
    valid: Callable[[dict], bool] = lambda record: True,
    warn: Callable[[str], None] | None = None,
) -> dict[str, dict]:
    """The records a previous run kept in a JSON-lines file, by their "key". A damaged line
    (torn by a kill, bytes that are not UTF-8 or not a JSON object with a key) is skipped and
    reported through warn (its study runs again: nothing is lost but its time); so are the
    records `valid` refuses, silently (an earlier version's)."""
    kept: dict[str, dict] = {}
    try:
        lines = path.read_bytes().split(b"\n") if path.exists() else []
    except OSError as exc:
        raise HsaStudyError(f"cannot read {path}: {exc.strerror or exc}") from None
    damaged = []
    for number, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw.decode("utf-8"))
            if not (isinstance(record, dict) and isinstance(record.get("key"), str)):
                raise ValueError("not a record")
            if valid(record):
                kept[record["key"]] = record
        except (ValueError, KeyError, TypeError, AttributeError):
            damaged.append(number)
    if damaged and warn:
        shown = ", ".join(map(str, damaged[:5])) + (" ..." if len(damaged) > 5 else "")
        warn(f"{path}: {len(damaged)} damaged line(s) skipped (line {shown}); their work "
             "runs again")  # fmt: skip
    return kept


def batches(keys: list[str], workers: int | None, most: int) -> list[list[str]]:
    """keys cut into consecutive batches: about TASKS_PER_WORKER tasks per worker (so a slow
    task does not leave the others idle at the end), each of at most `most` keys."""
    if not keys:
        return []
    n = max(1, workers or os.cpu_count() or 1) * TASKS_PER_WORKER
    size = max(1, min(most, math.ceil(len(keys) / n)))
    return [keys[i : i + size] for i in range(0, len(keys), size)]


def run_kept(
    wanted: list[str],
    tasks: Callable[[list[str]], list[Task]],
    cache: Path,
    record: Callable[[str, object], dict],
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    valid: Callable[[dict], bool] = lambda record: True,
    security: Path | None = None,
    warn: Callable[[str], None] | None = None,
) -> dict[str, dict]:
    """Compute the wanted keys the cache (`load_kept`) does not hold yet, with the tasks that
    tasks(missing keys) makes, appending {"key": key, **record(key, result)} to the cache as
    each result arrives (flushed: a kill loses only what was running); returns every kept
    record by key, old and new. progress(done, total) counts the kept ones as done."""
    check_scheduler(scheduler, security)
    kept = load_kept(cache, valid, warn)
    missing = [key for key in wanted if key not in kept]
    todo = tasks(missing) if missing else []
    before = len(wanted) - len(missing)
    if progress:
        progress(before, len(wanted))
    try:
        torn = cache.exists() and cache.stat().st_size > 0 and _last_byte(cache) != b"\n"
        f = open(cache, "a", encoding="utf-8")
    except OSError as exc:
        raise HsaStudyError(f"cannot write {cache}: {exc.strerror or exc}") from None
    with f:
        if torn:  # a kill tore the last line: new records start on a line of their own
            f.write("\n")

        def keep(key: str, result) -> None:
            kept[key] = {"key": key, **record(key, result)}
            f.write(json_text(kept[key], indent=None) + "\n")
            f.flush()

        def tell(done: int, total: int) -> None:
            if progress:
                progress(before + done, len(wanted))

        run_tasks(todo, keep, scheduler, workers, tell, security)
    return kept


def _last_byte(path: Path) -> bytes:
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1)
