"""`hsastudy export`: the study as an open data package, ready to deposit.

A Frictionless Data Package (datapackage.json; validated with `frictionless` before it is kept):

    datapackage.json       every resource with its schema (type, unit, meaning, source of each
                           column), sha256 and size; the protocol hash, hsastudy's version, and
                           which participants the data hold
    data/*.csv             the tidy tables of `analyze` (trials, means, failures, tlx, post,
                           rankings), demographics (id, age, sex, handedness: nothing else),
                           and codebook.csv (every column of every table)
    data/ticks.parquet     one row per control tick of every readable log, with participant,
                           condition, block, trial, attempt and used columns
    protocol/protocol.json the protocol (its canonical form: `protocol.from_dict(...).hash` is
                           the recorded hash)
    stats/stats.json       analyze's statistics, to check a re-analysis against
    logs/ (optional)       the raw MCAP logs, as under participants/
    SHA256SUMS             every file's sha256 (`sha256sum -c SHA256SUMS`)

Personal data never leaves: ids must be pseudonymous, demographics hold only the fields above,
and the export refuses (naming the table and column, never the value) a column whose name
looks identifying or a cell that looks like an e-mail address or a phone number. `reproduce`
recomputes the task-metric statistics from the package's own trial table.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from hsastudy import __version__
from hsastudy.analysis import codebook
from hsastudy.errors import HsaStudyError
from hsastudy.study.schedule import check_participant_id
from hsastudy.study.surveys import POST_QUESTIONS, RANK_TEXT, TLX_TEXT
from hsastudy.study.workspace import Workspace, atomic_write_text, file_sha256, json_text
from hsastudy.vocab import AttemptStatus

TABLES = ("trials", "means", "failures", "tlx", "post", "rankings")
DEMOGRAPHICS = ("participant", "age", "sex", "handedness")
NOT_PERSONAL = ("kind",)  # participant.json may also say whether the participant is synthetic
IDENTIFYING_NAME = re.compile(
    r"(^|_)(first|last|full|given|family|sur)?_?name|e_?mail|phone|mobile|address|street|"
    r"postcode|zip|birth|dob|initials|ssn|passport|ip_?addr|signature|consent_by",
    re.IGNORECASE,
)
EMAIL = re.compile(r"[^@\s]+@[^@\s]+\.[A-Za-z]{2,}")
# an international number, or digits in groups ("+44 20 7946 0958", "(555) 123-4567"); not a
# hex digest or a bare count
PHONE = re.compile(r"(?<!\w)(?:\+\d[\d ()/-]{7,}\d|\(?\d{2,5}\)?[ /-]\d[\d /-]{5,}\d)(?!\w)")
TYPES = {"i": "integer", "u": "integer", "f": "number", "b": "boolean"}


def _check_personal(name: str, table: pd.DataFrame) -> None:
    """Refuse a table with an identifying-looking column or cell (names the place only)."""
    for col in table.columns:
        if IDENTIFYING_NAME.search(str(col)):
            raise HsaStudyError(f"{name}: column {col!r} looks identifying; nothing was exported")
        if table[col].dtype == object or pd.api.types.is_string_dtype(table[col].dtype):
            text = table[col].dropna().astype(str)
            for pattern, what in ((EMAIL, "an e-mail address"), (PHONE, "a phone number")):
                hit = text[text.str.contains(pattern)]
                if len(hit):
                    raise HsaStudyError(
                        f"{name}: column {col!r} (row {hit.index[0] + 2}) holds what looks like "
                        f"{what}; nothing was exported"
                    )
    if "participant" in table.columns:
        for pid in table["participant"].dropna().astype(str).unique():
            if pid != "all":
                check_participant_id(pid)


def demographics(ws: Workspace, participants: list[str]) -> pd.DataFrame:
    """id, age, sex, handedness per participant; any other stored field is refused."""
    rows = []
    for pid in participants:
        info = ws.participant_info(pid)
        extra = sorted(set(info) - set(DEMOGRAPHICS) - set(NOT_PERSONAL))
        if extra:
            raise HsaStudyError(
                f"{pid}'s participant.json has the field(s) {', '.join(extra)}: only "
                f"{', '.join(DEMOGRAPHICS)} may leave the lab; nothing was exported"
            )
        rows.append({k: info.get(k) for k in DEMOGRAPHICS})
    return pd.DataFrame(rows, columns=list(DEMOGRAPHICS)).astype({"age": "Int64"})


def _schema(name: str, table: pd.DataFrame) -> dict:
    described = codebook.TABLES[name]
    fields = []
    for col in table.columns:
        if col not in described:
            raise HsaStudyError(
                f"{name}.{col} has no codebook entry (hsastudy/analysis/codebook.py)"
            )
        unit, meaning, source = described[col]
        kind = TYPES.get(table[col].dtype.kind, "string")
        fields.append({"name": col, "type": kind, "description": meaning, "unit": unit,
                       "source": source})  # fmt: skip
    return {"fields": fields, "missingValues": [""]}  # "NA" is a condition, not missing


def _codebook_table(schemas: dict[str, dict]) -> pd.DataFrame:
    return pd.DataFrame(
        [
            {
                "table": t,
                "column": f["name"],
                "type": f["type"],
                "unit": f["unit"],
                "meaning": f["description"],
                "source": f["source"],
            }
            for t, s in schemas.items()
            for f in s["fields"]
        ]  # fmt: skip
    )


def _ticks_of(args) -> dict[str, np.ndarray]:
    """One log's ticks as flat columns (a worker task)."""
    from hsastudy.logs.mcaplog import read_trial

    path, ids = args
    log = read_trial(path)
    n = log.n_ticks
    cols: dict[str, np.ndarray] = {k: np.full(n, v, dtype=object if isinstance(v, str) else None)
                                   for k, v in ids.items()}  # fmt: skip
    for key, values in log.ticks.items():
        values = np.asarray(values)
        if values.ndim == 2:
            for j in range(values.shape[1]):
                cols[f"{key}_{codebook.AXES[j]}"] = values[:, j]
        else:
            cols[key] = values
    cols["solver_status"] = np.asarray(log.solver_status, dtype=object)
    return cols


def tick_table(root: Path, trials: pd.DataFrame, workers: int | None = None):
    """A pyarrow Table: every tick of every readable log listed in trials (columns of
    `codebook.TABLES["ticks"]`, in that order; a field a log lacks is null)."""
    import pyarrow as pa

    from hsastudy.workers import worker_pool

    readable = trials[trials["status"] != AttemptStatus.UNREADABLE]
    jobs = [(root / r.file, {"participant": str(r.participant), "condition": str(r.condition),
                             "block": int(r.block), "trial": int(r.trial),
                             "attempt": int(r.attempt), "used": bool(r.used)})
            for r in readable.itertuples()]  # fmt: skip
    if workers == 1 or len(jobs) < 2:
        parts = [_ticks_of(j) for j in jobs]
    else:
        with worker_pool(workers) as pool:
            parts = list(pool.map(_ticks_of, jobs, chunksize=4))
    names = list(codebook.TABLES["ticks"])
    unknown = {k for p in parts for k in p} - set(names)
    if unknown:
        raise HsaStudyError(f"tick field(s) {', '.join(sorted(unknown))} have no codebook entry")
    batches = []
    for p in parts:
        n = len(p["t_s"])
        batches.append(pa.table({k: pa.array(p[k]) if k in p else pa.nulls(n) for k in names}))
    if not batches:
        raise HsaStudyError("no readable trial logs to export")
    return pa.concat_tables(batches, promote_options="permissive")


def _sha256_bytes(path: Path) -> tuple[str, int]:
    return file_sha256(path), path.stat().st_size


def export_package(
    dest: Path,
    root: Path,
    tables: Path,
    protocol,
    kind: str,
    with_logs: bool = False,
    workers: int | None = None,
) -> dict:
    """Write the package into dest (which must not exist or be empty); validate it with
    frictionless; return the descriptor. `tables` holds a current analysis of `root`."""
    try:
        import pyarrow.parquet as pq
        from frictionless import validate
    except ImportError:
        raise HsaStudyError("export needs its extra: pip install 'hsastudy[export]'") from None
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
        raise HsaStudyError(f"{dest} exists and is not empty: give a new folder")
    from hsastudy.analysis.paper import read_summary, read_table

    frames = {name: read_table(tables, f"{name}.csv") for name in TABLES}
    frames["trials"] = frames["trials"].astype({"used": bool})
    participants = sorted(frames["trials"]["participant"].astype(str).unique())
    frames["demographics"] = demographics(Workspace(root), participants)
    for name, frame in frames.items():
        _check_personal(name, frame)
    ticks = tick_table(root, frames["trials"], workers)
    schemas = {name: _schema(name, frame) for name, frame in frames.items()}
    frames["codebook"] = _codebook_table(
        {**schemas, "ticks": {"fields": [
            {"name": n, "type": str(ticks.schema.field(n).type), "unit": u, "description": m,
             "source": s} for n, (u, m, s) in codebook.TABLES["ticks"].items()]}}
    )  # fmt: skip
    schemas["codebook"] = _schema("codebook", frames["codebook"])
    summary = read_summary(tables)

    work = dest.with_name(dest.name + ".partial")
    shutil.rmtree(work, ignore_errors=True)
    (work / "data").mkdir(parents=True)
    resources: list[dict] = []
    for name, frame in frames.items():
        path = work / "data" / f"{name}.csv"
        atomic_write_text(path, frame.to_csv(index=False))
        resources.append({"name": name, "path": f"data/{name}.csv", "type": "table",
                          "format": "csv", "mediatype": "text/csv", "encoding": "utf-8",
                          "schema": schemas[name]})  # fmt: skip
    pq.write_table(ticks, work / "data" / "ticks.parquet", compression="zstd")
    resources.append(
        {
            "name": "ticks",
            "path": "data/ticks.parquet",
            "type": "file",
            "format": "parquet",
            "mediatype": "application/vnd.apache.parquet",
            "description": f"{ticks.num_rows} control ticks; columns in codebook.csv",
        }
    )
    (work / "protocol").mkdir()
    atomic_write_text(work / "protocol" / "protocol.json", json_text(protocol.to_dict()))
    (work / "stats").mkdir()
    atomic_write_text(work / "stats" / "stats.json", json_text(summary))
    for name, rel, what in (
        ("protocol", "protocol/protocol.json", "the study's protocol"),
        ("stats", "stats/stats.json", "analyze's statistics"),
    ):
        resources.append(
            {
                "name": name,
                "path": rel,
                "type": "file",
                "format": "json",
                "mediatype": "application/json",
                "description": what,
            }
        )
    if with_logs:
        for r in frames["trials"].itertuples():
            target = work / "logs" / str(r.file)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(root / str(r.file), target)
            resources.append({"name": f"log-{str(r.file).replace('/', '-').lower()[:-5]}",
                              "path": f"logs/{r.file}", "type": "file", "format": "mcap",
                              "mediatype": "application/octet-stream"})  # fmt: skip
    for res in resources:
        digest, size = _sha256_bytes(work / res["path"])
        res["hash"], res["bytes"] = f"sha256:{digest}", size
    descriptor = {
        "name": "hsastudy-study",
        "title": "A haptic shared-autonomy teleoperation study (hsastudy)",
        "description": "Trials, task metrics, questionnaires, rankings and control ticks. "
                       "See data/codebook.csv for every column.",
        "licenses": [{"name": "CC-BY-4.0", "path": "https://creativecommons.org/licenses/by/4.0/",
                      "title": "Creative Commons Attribution 4.0 (change before depositing "
                               "if your ethics approval says otherwise)"}],
        "hsastudy": {"version": __version__, "protocol_hash": protocol.hash,
                     "pilot_hash": protocol.pilot_hash, "participant_kind": kind,
                     "participants": len(participants), "ticks": ticks.num_rows,
                     "questions": {"tlx": {k: v[1] for k, v in TLX_TEXT.items()},
                                   "post": POST_QUESTIONS, "rankings": RANK_TEXT}},
        "resources": resources,
    }  # fmt: skip
    atomic_write_text(work / "datapackage.json", json_text(descriptor))
    report = validate(work / "datapackage.json")
    if not report.valid:
        problems = report.flatten(["type", "note"])[:3]
        raise HsaStudyError(f"the package does not validate: {problems}; nothing was kept")
    sums = [f"{file_sha256(p)}  {p.relative_to(work).as_posix()}"
            for p in sorted(work.rglob("*")) if p.is_file()]  # fmt: skip
    atomic_write_text(work / "SHA256SUMS", "\n".join(sums) + "\n")
    for p in work.rglob("*"):
        p.chmod(0o755 if p.is_dir() else 0o644)  # a package is for sharing
    if dest.exists():
        dest.rmdir()
    work.rename(dest)
    return descriptor


def reproduce(package: Path) -> dict[str, dict]:
    """The task-metric statistics recomputed from the package's own trial table (successful,
    used trials averaged per participant and condition; the listwise rANOVA + Tukey), as
    `analyze` computes them: compare with stats/stats.json."""
    from hsastudy.analysis.analyze import participant_means, task_statistics

    descriptor = json.loads((package / "datapackage.json").read_text(encoding="utf-8"))
    for res in descriptor["resources"]:
        digest = hashlib.sha256((package / res["path"]).read_bytes()).hexdigest()
        if res["hash"] != f"sha256:{digest}":
            raise HsaStudyError(f"{res['path']} does not match its sha256 in datapackage.json")
    trials = pd.read_csv(package / "data" / "trials.csv", keep_default_na=False, na_values=[""])
    trials["used"] = trials["used"].astype(str) == "True"
    conditions = list(json.loads((package / "stats" / "stats.json").read_text())["conditions"])
    return task_statistics(participant_means(trials), trials, conditions)
