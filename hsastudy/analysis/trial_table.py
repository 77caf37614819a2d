"""The trial table: one row per trial attempt found under participants/*/trials/, from the logs.

Each log's facts (header, integrity, outcome, the hash of the protocol it embeds, its metrics:
`metrics.trial_metrics`) come from the index of the logs (`logindex`) when the file has not
changed, else from reading it (in worker processes when there are several); each row is then
judged where the log lies (`attempts.assess`: schedule, manifest, study id), and the latest
complete attempt of each scheduled trial marked `used` (`analyze` uses those only).
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from hsastudy.analysis.logindex import Indexed, LogIndex, read_log
from hsastudy.analysis.metrics import METRIC_TICK_FIELDS, log_metrics, stored_metrics
from hsastudy.errors import HsaStudyError
from hsastudy.logs.mcaplog import read_trial
from hsastudy.study.attempts import assess, log_facts_of, parse_trial_file_name
from hsastudy.study.manifest import read_manifest
from hsastudy.study.workspace import Workspace
from hsastudy.vocab import AttemptStatus
from hsastudy.workers import worker_pool

PARALLEL_FROM = 8  # logs to read before a pool of processes pays for itself


def _facts_of_log(path: Path) -> dict:
    """What a log's bytes say (cached by the file's sha256): its header, integrity, outcome, the
    hash of the protocol it embeds (recomputed, not trusted), and its metrics (its summary's,
    `metrics.stored_metrics`, else from its ticks)."""
    try:
        log = read_trial(path, with_ticks=False)
        m = stored_metrics(log)
        if m is None:  # (no summary to use: from the ticks)
            log = read_trial(path, fields=METRIC_TICK_FIELDS)
            m = log_metrics(log) if log.n_ticks else {}
    except HsaStudyError as exc:
        return {"readable": False, "reason": str(exc)}
    return {**log_facts_of(log), "metrics": m}


def _row(facts: dict, ws: Workspace, path: Path, digest: str, schedules, manifests) -> dict:
    """One trials.csv row: the log's facts judged where it lies (`attempts.assess`). The row's
    participant is the folder's; a header that says otherwise makes the attempt mismatched."""
    participant = path.parent.parent.name
    trial, condition, attempt = parse_trial_file_name(path.name) or (None, None, None)
    base = {"participant": participant, "trial": trial, "condition": condition}
    base |= {"attempt": attempt, "sha256": digest}
    if not facts["readable"]:
        return {
            **base,
            "status": AttemptStatus.UNREADABLE,
            "reason": facts["reason"],
            "outcome": "",
        }
    status, reason = assess(
        header=facts["header"],
        complete=facts["complete"],
        outcome=facts["outcome"],
        problem=facts["problem"],
        corrupt=facts["corrupt"],
        participant=participant,
        file_name=path.name,
        schedule=schedules.get(participant),
        recorded_sha256=_recorded(manifests.get(participant), path.name),
        sha256=digest,
        study_id=ws.study_id,
    )
    return {
        **base,
        "block": facts["header"].get("block"),
        "outcome": facts["outcome"] or "",
        "status": status,
        "reason": reason,
        "protocol_hash": facts["protocol_hash"],
        **facts["metrics"],
    }


def _regular(path: Path) -> bool:
    try:
        return stat.S_ISREG(path.lstat().st_mode)
    except FileNotFoundError:
        return False


def _recorded(manifest, name: str) -> str | None:
    entry = manifest.get(name) if manifest is not None else None
    return entry.sha256 if entry is not None else None


def _read_log(path: Path) -> Indexed:
    return read_log(path, _facts_of_log)


def collect_trials(
    root: Path, cache_path: Path | None = None, progress: Callable[[int, int], None] | None = None
) -> tuple[pd.DataFrame, dict]:
    """One row per trial attempt under root/*/trials/. Returns (table, cache statistics).

    cache_path: the index of the logs (`logindex`): a log whose size and mtime are those of its
    checked entry is neither read nor hashed; every other log is read (in worker processes when
    there are several) and the index rewritten with exactly the logs found."""
    ws = Workspace(root)
    pids = ws.participants()
    files = [
        p
        for pid in pids
        if ws.trials_dir(pid).is_dir()
        for p in sorted(ws.trials_dir(pid).glob("*.mcap"))
        if parse_trial_file_name(p.name) and _regular(p)  # (`verify` names anything else)
    ]
    index = LogIndex(cache_path)
    found: dict[str, Indexed] = {}
    todo: list[tuple[str, Path]] = []
    for p in files:
        key = p.relative_to(root).as_posix()
        entry = index.lookup(key, p.stat(), p)
        if entry is None:
            todo.append((key, p))
        else:
            found[key] = entry
    hits = len(found)
    if progress:
        progress(hits, len(files))
    workers = min(len(todo) // PARALLEL_FROM + 1, os.cpu_count() or 1)
    paths = [p for _, p in todo]
    if workers > 1:  # decoding logs is CPU-bound: one process per core
        with worker_pool(workers) as pool:
            read = pool.map(_read_log, paths, chunksize=4)
            for i, ((key, _), state) in enumerate(zip(todo, read, strict=True)):
                found[key] = state
                if progress:
                    progress(hits + i + 1, len(files))
    else:
        for i, (key, p) in enumerate(todo):
            found[key] = _read_log(p)
            if progress:
                progress(hits + i + 1, len(files))
    schedules = {p: ws.read_schedule(p) for p in pids if ws.schedule_path(p).exists()}
    manifests = {p: read_manifest(ws.manifest_path(p), p) for p in pids}
    rows = []
    for p in files:
        e = found[p.relative_to(root).as_posix()]
        rows.append({**_row(e.facts, ws, p, e.sha256, schedules, manifests),
                     "file": str(p.relative_to(root))})  # fmt: skip
    if found != index.entries:  # (a log read, gone, touched, or an entry dropped)
        index.save(found)
    table = pd.DataFrame(rows)
    info = {"files": len(files), "cached": hits, "damaged_entries": index.rejected}
    if table.empty:
        return table, info
    return _mark_used(table), info


def _mark_used(table: pd.DataFrame) -> pd.DataFrame:
    table = table.copy()
    table["used"] = False
    complete = table[table["status"] == AttemptStatus.COMPLETE]
    latest = complete.sort_values("attempt").groupby(["participant", "trial"]).tail(1).index
    table.loc[latest, "used"] = True
    superseded = (table["status"] == AttemptStatus.COMPLETE) & ~table["used"]
    table.loc[superseded, "reason"] = "superseded by a later complete attempt"
    return table
