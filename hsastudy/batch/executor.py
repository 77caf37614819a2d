"""Many independent tasks (whole synthetic studies) on dask.distributed, resumable.

By default the tasks run on a `LocalCluster` of worker processes on this machine (one per core,
one thread each: the work is CPU-bound); given a scheduler address (tcp://HOST:8786) they go to
an existing cluster instead, whose workers need only `pip install hsastudy`. Every task is a
pure function of its arguments (seeds included), so the results are the same whatever the
number of workers or machines. A worker that dies mid-task costs only that task: the scheduler
runs it again elsewhere, and a task that fails is retried. The caller keeps each result as it
arrives (`on_result`), so an interrupted run loses nothing that finished, and a rerun skips
the keys already kept.
"""

from __future__ import annotations

import json
import logging
import math
import os
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from hsastudy.errors import HsaStudyError
from hsastudy.study.workspace import json_text

RETRIES = 2  # a task that raises is tried this many times more before the run fails
TASKS_PER_WORKER = 4


@dataclass(frozen=True)
class Task:
    """fn(*args) computes one result per key, in the order of keys (a batch of studies is one
    task: Dask's overhead is per task, and a task's arguments travel once)."""

    keys: tuple[str, ...]  # each stable across runs: what a rerun recognises as done
    fn: Callable
    args: tuple


def _client(scheduler: str | None, workers: int | None):
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as exc:
            raise HsaStudyError(f"no dask scheduler answers at {scheduler} ({exc})") from None
    cluster = LocalCluster(
        n_workers=workers or os.cpu_count() or 1,
        threads_per_worker=1,
        processes=True,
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
) -> int:
    """Run every task, calling on_result(key, result) for each of its keys as it finishes (in
    completion order); returns how many results arrived. KeyboardInterrupt cancels what is left
    and is re-raised."""
    from distributed import as_completed

    todo = list(tasks)
    if not todo:
        return 0
    client, cluster = _client(scheduler, workers)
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


def load_kept(path: Path, valid: Callable[[dict], bool] = lambda record: True) -> dict[str, dict]:
    """The records a previous run kept in a JSON-lines file, by their "key"; a torn last line
    (from a kill) and the records `valid` refuses are skipped (they run again)."""
    kept = {}
    if path.exists():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                record = json.loads(line)
                if valid(record):
                    kept[record["key"]] = record
            except (ValueError, KeyError, TypeError):
                continue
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
) -> dict[str, dict]:
    """Compute the wanted keys the cache (`load_kept`) does not hold yet, with the tasks that
    tasks(missing keys) makes, appending {"key": key, **record(key, result)} to the cache as
    each result arrives (flushed: a kill loses only what was running); returns every kept
    record by key, old and new. progress(done, total) counts the kept ones as done."""
    kept = load_kept(cache, valid)
    missing = [key for key in wanted if key not in kept]
    todo = tasks(missing) if missing else []
    before = len(wanted) - len(missing)
    if progress:
        progress(before, len(wanted))
    with open(cache, "a", encoding="utf-8") as f:

        def keep(key: str, result) -> None:
            kept[key] = {"key": key, **record(key, result)}
            f.write(json_text(kept[key], indent=None) + "\n")
            f.flush()

        def tell(done: int, total: int) -> None:
            if progress:
                progress(before + done, len(wanted))

        run_tasks(todo, keep, scheduler, workers, tell)
    return kept
