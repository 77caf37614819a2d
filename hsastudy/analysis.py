"""Trial logs and questionnaires -> tidy tables -> statistics, with a cache keyed by file hash.

Which attempt counts: for each scheduled trial, its latest *complete* attempt (`attempts`:
success, crash or time-out in a file with its summary). Aborted, incomplete and unreadable
attempts, and complete attempts superseded by a later one (`run --again`), are listed in
trials.csv with `used = False` and the reason, and excluded. Task metrics (V_avg, T_collision,
disagreement) use successful trials only, averaged per participant x condition (SPEC §4); a
participant without a successful trial in some condition drops out of that measure's ANOVA
(listwise).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from . import stats
from .attempts import COMPLETE, UNREADABLE, attempt_status, parse_trial_file_name
from .errors import HsaStudyError
from .mcaplog import TrialLog, read_trial
from .metrics import trial_metrics
from .workspace import Workspace, atomic_write_text

TASK_MEASURES = {
    "v_avg_mps": "V_avg (m/s)",
    "t_collision_s": "T_collision (s)",
    "disagreement": "Disagreement (m/s²)",
}
CACHE_VERSION = 2  # 2: one attempt status for runner and analysis (attempts.py)


def _file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def log_metrics(log: TrialLog) -> dict:
    """The metrics row of a trial log (`metrics.trial_metrics` on its ticks and layout)."""
    t = log.trial
    try:
        lay = t["layout"]
        trees = np.asarray(lay["trees"], dtype=float).reshape(-1, 2)
        radius = lay["tree_radius_m"] + lay["uav_radius_m"]
        dt = t["dt_s"]
    except (KeyError, TypeError, ValueError):
        raise HsaStudyError(f"{log.path}: the /hsa/trial header is malformed") from None
    return trial_metrics(log.ticks, dt, log.solver_status, trees, radius)


def _row_from_log(path: Path) -> dict:
    try:
        log = read_trial(path)
        m = log_metrics(log) if log.n_ticks else {}
    except HsaStudyError as exc:
        return {"status": UNREADABLE, "reason": str(exc)}
    t = log.trial
    status, reason = attempt_status(log.complete, log.outcome, log.problem)
    return {
        "participant": t["participant"],
        "condition": t["condition"],
        "block": t["block"],
        "trial": t["trial"],
        "attempt": t["attempt"],
        "outcome": log.outcome or "",
        "status": status,
        "reason": reason,
        **m,
    }


def collect_trials(
    root: Path, cache_path: Path | None = None, progress: Callable[[int, int], None] | None = None
) -> tuple[pd.DataFrame, dict]:
    """One row per trial attempt under root/*/trials/. Returns (table, cache statistics)."""
    ws = Workspace(root)
    files = [
        p
        for pid in ws.participants()
        if ws.trials_dir(pid).is_dir()
        for p in sorted(ws.trials_dir(pid).glob("*.mcap"))
        if parse_trial_file_name(p.name)
    ]
    cache = {}
    if cache_path and cache_path.exists():
        try:
            cache = json.loads(cache_path.read_text())
            if cache.get("version") != CACHE_VERSION:
                cache = {}
        except ValueError:
            cache = {}
    entries = cache.get("entries", {})
    digests = [_file_hash(p) for p in files]
    todo = [(p, d) for p, d in zip(files, digests, strict=True) if d not in entries]
    hits = len(files) - len(todo)
    if progress:
        progress(hits, len(files))
    workers = min(len(todo), os.cpu_count() or 1)
    if workers > 1:  # decoding logs is CPU-bound: one process per core
        with ProcessPoolExecutor(workers) as pool:
            for i, ((_, d), row) in enumerate(
                zip(todo, pool.map(_row_from_log, [p for p, _ in todo], chunksize=4), strict=True)
            ):
                entries[d] = row
                if progress:
                    progress(hits + i + 1, len(files))
    else:
        for i, (p, d) in enumerate(todo):
            entries[d] = _row_from_log(p)
            if progress:
                progress(hits + i + 1, len(files))
    seen = {d: entries[d] for d in digests}
    rows = [
        {**entries[d], "file": str(p.relative_to(root))}
        for p, d in zip(files, digests, strict=True)
    ]
    if cache_path:
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(
            cache_path,
            json.dumps({"version": CACHE_VERSION, "entries": seen}, default=_json_default),
        )
    table = pd.DataFrame(rows)
    if table.empty:
        return table, {"files": 0, "cached": 0}
    for col in ("participant", "condition"):
        if col not in table:
            table[col] = ""
    table = _mark_used(table)
    return table, {"files": len(files), "cached": hits}


def _mark_used(table: pd.DataFrame) -> pd.DataFrame:
    table = table.copy()
    table["used"] = False
    complete = table[table["status"] == COMPLETE]
    latest = complete.sort_values("attempt").groupby(["participant", "trial"]).tail(1).index
    table.loc[latest, "used"] = True
    superseded = (table["status"] == COMPLETE) & ~table["used"]
    table.loc[superseded, "reason"] = "superseded by a later complete attempt"
    return table


def failures(trials: pd.DataFrame, conditions: list[str]) -> pd.DataFrame:
    used = trials[trials["used"]]
    rows = []
    for c in conditions:
        sub = used[used["condition"] == c]
        rows.append(
            {
                "participant": "all",
                "condition": c,
                "trials": len(sub),
                "failures": int((sub["outcome"] == "crash").sum()),
                "timeouts": int((sub["outcome"] == "timeout").sum()),
            }
        )
    for pid, sub_p in used.groupby("participant"):
        for c in conditions:
            sub = sub_p[sub_p["condition"] == c]
            rows.append(
                {
                    "participant": pid,
                    "condition": c,
                    "trials": len(sub),
                    "failures": int((sub["outcome"] == "crash").sum()),
                    "timeouts": int((sub["outcome"] == "timeout").sum()),
                }
            )
    return pd.DataFrame(rows)


def participant_means(trials: pd.DataFrame) -> pd.DataFrame:
    """Long table: participant, condition, measure, value (successful trials only), n_trials."""
    ok = trials[trials["used"] & (trials["outcome"] == "success")]
    rows = []
    for (pid, cond), sub in ok.groupby(["participant", "condition"]):
        for m in TASK_MEASURES:
            rows.append(
                {
                    "participant": pid,
                    "condition": cond,
                    "measure": m,
                    "value": float(sub[m].mean()),
                    "n_trials": len(sub),
                }
            )
    return pd.DataFrame(rows, columns=["participant", "condition", "measure", "value", "n_trials"])


def task_statistics(
    means: pd.DataFrame, trials: pd.DataFrame, conditions: list[str]
) -> dict[str, dict]:
    """rANOVA (+ Tukey) per task measure; participants who flew but lack a condition are dropped."""
    everyone = sorted(trials.loc[trials["used"], "participant"].unique())
    out = {}
    for m in TASK_MEASURES:
        sub = means[means["measure"] == m]
        # Every participant who flew appears, so a missing condition shows up as dropped.
        grid = pd.MultiIndex.from_product(
            [everyone, conditions], names=["participant", "condition"]
        )
        full = sub.set_index(["participant", "condition"])["value"].reindex(grid).reset_index()
        try:
            out[m] = stats.analyse_measure(full, "value", "condition", "participant", conditions)
        except HsaStudyError as exc:
            out[m] = {"error": str(exc)}
        if "anova" in out[m]:
            for d in out[m]["anova"]["dropped"]:
                d["reason"] = d["reason"].replace("no value for", "no successful trial in")
    return out


def survey_tables(root: Path, conditions: list[str]):
    """(tlx, post, rankings) long tables from every participant's stored questionnaires."""
    from .surveys import POST_QUESTIONS, RANK_CRITERIA, TLX_SCALES, SurveyStore, rank_scores

    ws = Workspace(root)
    store = SurveyStore(ws)
    tlx, post, ranks = [], [], []
    for pid in ws.participants():
        for c in conditions:
            t = store.load(pid, "tlx", c)
            if t:
                tlx += [
                    {"participant": pid, "condition": c, "scale": k, "value": t["answers"][k]}
                    for k in TLX_SCALES
                ]
            q = store.load(pid, "post", c)
            if q:
                post += [
                    {
                        "participant": pid,
                        "condition": c,
                        "question": k,
                        "value": q["answers"].get(k),
                    }
                    for k in POST_QUESTIONS
                ]
        r = store.load(pid, "rank")
        if r:
            for crit in RANK_CRITERIA:
                if crit in r["answers"]:
                    for c, score in rank_scores(r["answers"][crit]).items():
                        ranks.append(
                            {"participant": pid, "criterion": crit, "condition": c, "score": score}
                        )
    return (
        pd.DataFrame(tlx, columns=["participant", "condition", "scale", "value"]),
        pd.DataFrame(post, columns=["participant", "condition", "question", "value"]),
        pd.DataFrame(ranks, columns=["participant", "criterion", "condition", "score"]),
    )


def survey_statistics(tlx, post, ranks, conditions: list[str]) -> dict:
    """rANOVA (+ Tukey) per TLX subscale and per Q1-Q5; mean rank score, Friedman, Kendall W."""
    out = {"tlx": {}, "post": {}, "rankings": {}}
    for scale, sub in tlx.groupby("scale", sort=False):
        out["tlx"][scale] = _safe(sub, "value", conditions)
    for q, sub in post.groupby("question", sort=False):
        if q != "q6":  # Q6 exists only for haptic conditions: described, not tested (paper)
            out["post"][q] = _safe(sub, "value", conditions)
    for crit, sub in ranks.groupby("criterion", sort=False):
        wide = sub.pivot(index="participant", columns="condition", values="score")
        wide = wide.reindex(columns=conditions).dropna()
        entry = {
            "mean_score": {c: float(wide[c].mean()) for c in conditions},
            "n_subjects": len(wide),
        }
        if len(wide) >= 2:
            entry["friedman"] = stats.friedman_kendall(wide)
        out["rankings"][crit] = entry
    return out


def _safe(sub, dv, conditions):
    try:
        return stats.analyse_measure(sub, dv, "condition", "participant", conditions)
    except HsaStudyError as exc:
        return {"error": str(exc)}


def analyse(
    root: Path, out: Path, conditions: list[str], progress: Callable[[int, int], None] | None = None
) -> dict:
    """Write trials.csv, failures.csv, means.csv, stats.json/.md/.tex; return the summary."""
    trials, cache_info = collect_trials(root, out / ".cache" / "metrics.json", progress)
    if trials.empty:
        raise HsaStudyError(f"no trial logs under {root}/*/trials/")
    out.mkdir(parents=True, exist_ok=True)
    columns = [
        "participant",
        "condition",
        "block",
        "trial",
        "attempt",
        "outcome",
        "status",
        "used",
        "reason",
        "duration_s",
        "v_avg_mps",
        "t_collision_s",
        "disagreement",
        "path_length_m",
        "contacts",
        "min_clearance_m",
        "infeasible_ticks",
        "file",
    ]
    trials = trials.reindex(columns=columns).sort_values(["participant", "trial", "attempt"])
    trials.to_csv(out / "trials.csv", index=False)
    fails = failures(trials, conditions)
    fails.to_csv(out / "failures.csv", index=False)
    means = participant_means(trials)
    means.to_csv(out / "means.csv", index=False)
    results = task_statistics(means, trials, conditions)
    tlx, post, ranks = survey_tables(root, conditions)
    tlx.to_csv(out / "tlx.csv", index=False)
    post.to_csv(out / "post.csv", index=False)
    ranks.to_csv(out / "rankings.csv", index=False)
    surveys = survey_statistics(tlx, post, ranks, conditions)
    summary = {
        "measures": results,
        **surveys,
        "failures": fails[fails["participant"] == "all"].to_dict("records"),
        "excluded": trials[~trials["used"]][["file", "status", "reason"]].to_dict("records"),
        "cache": cache_info,
        "conditions": conditions,
    }
    (out / "stats.json").write_text(json.dumps(summary, indent=2, default=_json_default))
    every = {
        **results,
        **{f"TLX {k}": v for k, v in surveys["tlx"].items()},
        **{k.upper(): v for k, v in surveys["post"].items()},
    }
    ok = {k: v for k, v in every.items() if "anova" in v}
    (out / "stats.md").write_text(stats.markdown(ok))
    (out / "stats.tex").write_text(stats.latex(ok))
    return summary


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(type(o))
