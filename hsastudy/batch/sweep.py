"""`hsastudy sweep`: the synthetic study over a grid of protocol values, every finding per cell.

`--set control.cbf_k1=4,16 --set pilot.margin_m=[0.1,0.03],[0.2,0.03]` makes the grid of every
combination; each cell, for each of `seeds` study seeds, is a whole synthetic study (as in
`power`: flown without logs, analysed as `analyze` does). The same study seeds serve every cell
(common random numbers: the cells differ only by their settings). Studies run on the batch
machinery of `power` (Dask; a local cluster by default) and are kept as they finish in
`<out>/sweep_cells.jsonl`, so an interrupted sweep resumes.

Output: `sweep.csv`, one row per cell × seed × measure × condition (value: the mean over the
study's participants of their per-condition means; failures: the crash count), with the
measure's F, df, p and significant Tukey pairs (contact_rate and min_clearance_m: the share of
all trials with a trunk contact and the smallest clearance, for how the guarantee holds);
`sweep_replication.csv`, per cell the share of its studies that reproduce each task-metric finding
of the paper (judged as in `replication.csv`) and all of them at once; and `sweep_<key>.png|pdf`
per swept key.
"""

from __future__ import annotations

import itertools
import json
import tomllib
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from hsastudy.analysis.analyze import TASK_MEASURES, participant_means, task_statistics
from hsastudy.analysis.replication import BY_CONSTRUCTION_VERDICTS, SAFE_FAILURES, task_verdicts
from hsastudy.batch.executor import Task, batches, check_scheduler, run_kept
from hsastudy.batch.simulate import fly_study, study_seeds
from hsastudy.errors import HsaStudyError, ProtocolError
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.protocol import Protocol
from hsastudy.study.workspace import atomic_write_text
from hsastudy.vocab import Outcome

CACHE = "sweep_cells.jsonl"
MAX_BATCH = 20  # studies per task at most
MEASURES = (*TASK_MEASURES, "t_wall_contact_s")


def split_values(text: str) -> list[str]:
    """'4,16' -> ['4', '16']; '[0.1,0.03],[0.2,0.03]' -> ['[0.1,0.03]', '[0.2,0.03]']."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        depth += (ch == "[") - (ch == "]")
        cur += ch
    out.append(cur.strip())
    return [v for v in out if v]


def parse_setting(text: str) -> tuple[str, list]:
    """'section.key=v1,v2' -> ('section.key', [v1, v2]) with each value read as TOML."""
    if "=" not in text:
        raise HsaStudyError(f"a setting is section.key=value1,value2,...; got {text!r}")
    key, _, values = text.partition("=")
    key = key.strip()
    if key.count(".") != 1:
        raise HsaStudyError(f"{key!r}: a protocol key is section.key, e.g. control.cbf_k1")
    parsed = []
    for v in split_values(values):
        try:
            parsed.append(tomllib.loads(f"v = {v}")["v"])
        except tomllib.TOMLDecodeError:
            raise HsaStudyError(
                f"{key}: {v!r} is not a value (a number, a [list], true, ...)"
            ) from None
    if not parsed:
        raise HsaStudyError(f"{key}: no values given")
    return key, parsed


def cell_protocol(base: Protocol, setting: dict[str, object]) -> Protocol:
    """The base protocol with the cell's values, validated like any protocol file."""
    data = base.to_dict()
    for key, value in setting.items():
        section, name = key.split(".")
        if section not in data or (section != "conditions" and name not in data[section]):
            raise HsaStudyError(f"{key}: no such protocol key")
        data[section][name] = value
    label = " ".join(f"{k}={json.dumps(v)}" for k, v in setting.items())
    return protocol_mod.from_dict(data, source=f"sweep cell {label}")


def grid(settings: list[tuple[str, list]]) -> list[dict[str, object]]:
    keys = [k for k, _ in settings]
    if len(set(keys)) != len(keys):
        raise HsaStudyError("a key is set twice; give all its values in one --set")
    return [
        dict(zip(keys, combo, strict=True))
        for combo in itertools.product(*(v for _, v in settings))
    ]


def cell_summary(protocol: Protocol, participants: int, seed: int, alpha: float) -> dict:
    """One synthetic study's findings for the sweep table (a dask task)."""
    trials = fly_study(protocol, participants, seed)
    conditions = list(protocol.condition_names)
    means = participant_means(trials)
    results = task_statistics(means, trials, conditions, alpha)
    ok = trials[trials["outcome"] == Outcome.SUCCESS]
    out: dict = {"measures": {}}
    for m in MEASURES:
        r = results.get(m, {})
        if m in TASK_MEASURES:
            sub = means[means["measure"] == m]
            values = {c: float(sub.loc[sub["condition"] == c, "value"].mean()) for c in conditions}
        else:  # (not an rANOVA measure: the mean over successful trials)
            values = {c: float(ok.loc[ok["condition"] == c, m].mean()) for c in conditions}
        entry: dict = {"values": values}
        if "anova" in r:
            a = r["anova"]
            entry |= {"F": a["F"], "df1": a["df1"], "df2": a["df2"], "p": a["p"]}
            entry["pairs"] = [
                f"{t['a']}<{t['b']}" if t["diff"] < 0 else f"{t['b']}<{t['a']}"
                for t in r["posthoc"]
                if t["significant"]
            ]
        elif "error" in r:
            entry["error"] = r["error"]
        out["measures"][m] = entry
    by = {c: trials[trials["condition"] == c] for c in conditions}
    out["failures"] = {c: int((t["outcome"] == Outcome.CRASH).sum()) for c, t in by.items()}
    # the guarantee: the share of all trials with a trunk contact, and the smallest clearance
    out["contact_rate"] = {c: float((t["contacts"] > 0).mean()) for c, t in by.items()}
    out["min_clearance_m"] = {c: float(t["min_clearance_m"].min()) for c, t in by.items()}
    out["reproduced"] = task_verdicts(out["failures"], results, conditions)
    return out


def cell_summaries(protocol: Protocol, participants: int, seeds: list[int], alpha: float):
    """`cell_summary` of each study seed of one cell (a dask task)."""
    return [cell_summary(protocol, participants, s, alpha) for s in seeds]


def run_sweep(
    base: Protocol,
    settings: list[tuple[str, list]],
    seeds: int,
    out: Path,
    participants: int = 12,
    alpha: float = 0.05,
    seed: int = 1,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    security: Path | None = None,
    warn: Callable[[str], None] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame, list[tuple[dict, str]]]:
    """Fly and analyse every cell × seed; write sweep.csv, sweep_replication.csv and one figure
    per swept key.

    Returns (the table, the replication shares, the cells the protocol rules refuse, each with
    the reason): a grid may hold combinations no protocol file could (e.g. CBF gains with
    complex roots)."""
    check_scheduler(scheduler, security)
    cells, protocols, refused = [], [], []
    for c in grid(settings):
        try:
            protocols.append(cell_protocol(base, c))
            cells.append(c)
        except ProtocolError as exc:
            refused.append((c, "; ".join(exc.issues)))
    if not cells:
        raise HsaStudyError("the protocol rules refuse every cell: " + refused[0][1])
    study = study_seeds(seed, participants, seeds)
    out.mkdir(parents=True, exist_ok=True)
    cache = out / CACHE
    wanted = []
    for i, (cell, p) in enumerate(zip(cells, protocols, strict=True)):
        for k, s in enumerate(study):
            key = f"{p.hash[:16]}-{p.pilot_hash[:12]}-n{participants}-s{s}-a{alpha:g}"
            wanted.append((key, i, k, s, cell, p))
    meta = {w[0]: w for w in wanted}

    def record(key: str, summary) -> dict:
        _, i, k, s, cell, _ = meta[key]
        return {"cell": i, "setting": cell, "seed_index": k, "seed": s, "summary": summary}

    def tasks(missing: list[str]) -> list[Task]:
        out = []
        for i, p in enumerate(protocols):  # batches of one cell's studies
            mine = [key for key in missing if meta[key][1] == i]
            for keys in batches(mine, workers, MAX_BATCH):
                seeds = [meta[key][3] for key in keys]
                out.append(Task(tuple(keys), cell_summaries, (p, participants, seeds, alpha)))
        return out

    # (a record of an older sweep, without today's verdicts (SA = HSA = 0 its own): flown again)
    kept = run_kept([w[0] for w in wanted], tasks, cache, record, scheduler, workers, progress,
                    valid=lambda r: SAFE_FAILURES in r["summary"].get("reproduced", {}),
                    security=security, warn=warn)  # fmt: skip
    records = [kept[w[0]] for w in wanted]
    keys = [k for k, _ in settings]
    table = sweep_table(records, keys)
    shares = replication_shares(records, keys)
    atomic_write_text(out / "sweep.csv", table.to_csv(index=False))
    atomic_write_text(out / "sweep_replication.csv", shares.to_csv(index=False))
    from hsastudy.analysis.figures import sweep_figure

    for key, _ in settings:
        sweep_figure(table, key, out / f"sweep_{key.replace('.', '_')}")
    return table, shares, refused


def sweep_table(records: list[dict], keys: list[str]) -> pd.DataFrame:
    rows = []
    for r in records:
        setting = {k: json.dumps(r["setting"][k]) for k in keys}
        label = " ".join(f"{k}={v}" for k, v in setting.items())
        base = {"cell": r["cell"], "setting": label, **setting, "seed": r["seed"]}
        summary = r["summary"]
        for m, e in summary["measures"].items():
            stat = {k: e.get(k) for k in ("F", "df1", "df2", "p")}
            stat |= {"significant_pairs": " ".join(e.get("pairs", [])), "note": e.get("error", "")}
            for c, v in e["values"].items():
                rows.append({**base, "measure": m, "condition": c, "value": v, **stat})
        for m in ("failures", "contact_rate", "min_clearance_m"):
            for c, v in summary[m].items():
                rows.append({**base, "measure": m, "condition": c, "value": v})
    return pd.DataFrame(rows)


ALL_TASK_FINDINGS = "all task findings"  # every verdict but those true by construction


def replication_shares(records: list[dict], keys: list[str]) -> pd.DataFrame:
    """Per cell and task-metric finding, the share of its studies that reproduce it
    (columns: the swept keys, finding, reproduced, studies, by_construction), and the share
    reproducing all of them; a verdict true by the filter's construction (SA = HSA = 0
    failures, `BY_CONSTRUCTION_VERDICTS`) is shown but not part of "all"."""
    per_cell: dict[str, list[dict]] = {}
    settings: dict[str, dict] = {}
    for r in records:
        label = json.dumps(r["setting"], sort_keys=True)
        settings[label] = r["setting"]
        per_cell.setdefault(label, []).append(r["summary"].get("reproduced", {}))
    rows = []
    for label, verdicts in per_cell.items():
        base = {k: json.dumps(settings[label][k]) for k in keys}
        findings = list(verdicts[0])
        evidence = [f for f in findings if f not in BY_CONSTRUCTION_VERDICTS]
        for f in [*findings, ALL_TASK_FINDINGS]:
            hits = [all(v[e] for e in evidence) if f == ALL_TASK_FINDINGS else v[f]
                    for v in verdicts]  # fmt: skip
            rows.append({**base, "finding": f, "reproduced": sum(hits) / len(hits),
                         "studies": len(hits),
                         "by_construction": f in BY_CONSTRUCTION_VERDICTS})  # fmt: skip
    return pd.DataFrame(rows, columns=[*keys, "finding", "reproduced", "studies",
                                       "by_construction"])  # fmt: skip
