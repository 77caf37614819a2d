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
import os
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from hsastudy.errors import HsaStudyError
from hsastudy.study.workspace import json_text

RETRIES = 2  # a task that raises is tried this many times more before the run fails


@dataclass(frozen=True)
class Task:
    key: str  # stable across runs: what a rerun recognises as done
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
    """Run every task, calling on_result(key, result) as each one finishes (in completion
    order); returns how many ran. KeyboardInterrupt cancels what is left and is re-raised."""
    from distributed import as_completed

    todo = list(tasks)
    if not todo:
        return 0
    client, cluster = _client(scheduler, workers)
    run = uuid.uuid4().hex[:8]  # task keys unique on a shared scheduler
    futures, keys = [], {}
    try:
        for t in todo:
            fut = client.submit(
                t.fn, *t.args, key=f"hsa-{run}-{t.key}", pure=False, retries=RETRIES
            )
            futures.append(fut)
            keys[fut.key] = t.key
        done = 0
        for fut in as_completed(futures):
            on_result(keys[fut.key], fut.result())
            done += 1
            if progress:
                progress(done, len(todo))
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


def run_kept(
    tasks: list[Task],
    cache: Path,
    record: Callable[[str, object], dict],
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    valid: Callable[[dict], bool] = lambda record: True,
) -> dict[str, dict]:
    """Run the tasks the cache (`load_kept`) does not hold yet, appending {"key": key,
    **record(key, result)} to it as each finishes (flushed: a kill loses only what was
    running); returns every kept record by key, old and new. progress(done, total) counts the
    kept ones as done."""
    kept = load_kept(cache, valid)
    todo = [t for t in tasks if t.key not in kept]
    before = len(tasks) - len(todo)
    if progress:
        progress(before, len(tasks))
    with open(cache, "a", encoding="utf-8") as f:

        def keep(key: str, result) -> None:
            kept[key] = {"key": key, **record(key, result)}
            f.write(json_text(kept[key], indent=None) + "\n")
            f.flush()

        def tell(done: int, total: int) -> None:
            if progress:
                progress(before + done, len(tasks))

        run_tasks(todo, keep, scheduler, workers, tell)
    return kept
