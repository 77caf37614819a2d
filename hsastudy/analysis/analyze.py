"""Trial logs and questionnaires -> tidy tables -> statistics (the trial table of the logs:
`trial_table`).

Which attempt counts: for each scheduled trial, its latest *complete* attempt (`attempts`:
success, crash or time-out in a file with its summary). Aborted, incomplete and unreadable
attempts, and complete attempts superseded by a later one (`run --again`), are listed in
trials.csv with `used = False` and the reason, and excluded. Task metrics (V_avg, T_collision,
disagreement) use successful trials only, averaged per participant x condition (SPEC §4); a
participant without a successful trial in some condition drops out of that measure's ANOVA
(listwise).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd

from hsastudy.analysis import formatting, kinds, stats
from hsastudy.analysis.logindex import AnalysisMemo, write_if_changed
from hsastudy.analysis.metrics import TASK_MEASURES
from hsastudy.analysis.replication import (
    Predictive,
    equivalence_bounds,
    predictive_for,
    replication_table,
)
from hsastudy.analysis.trial_table import collect_trials
from hsastudy.errors import HsaStudyError
from hsastudy.study.workspace import Workspace, json_text
from hsastudy.vocab import Outcome, ParticipantKind
from hsastudy.workers import one_blas_thread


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
                "failures": int((sub["outcome"] == Outcome.CRASH).sum()),
                "timeouts": int((sub["outcome"] == Outcome.TIMEOUT).sum()),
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
                    "failures": int((sub["outcome"] == Outcome.CRASH).sum()),
                    "timeouts": int((sub["outcome"] == Outcome.TIMEOUT).sum()),
                }
            )
    return pd.DataFrame(rows)


def participant_means(trials: pd.DataFrame) -> pd.DataFrame:
    """Long table: participant, condition, measure, value (successful trials only), n_trials."""
    ok = trials[trials["used"] & (trials["outcome"] == Outcome.SUCCESS)]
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
    means: pd.DataFrame, trials: pd.DataFrame, conditions: list[str], alpha: float = stats.ALPHA
) -> dict[str, dict]:
    """rANOVA (+ Tukey) per task measure; participants who flew but lack a condition are dropped."""
    everyone = sorted(trials.loc[trials["used"], "participant"].unique())
    bounds = equivalence_bounds()
    out = {}
    for m in TASK_MEASURES:
        sub = means[means["measure"] == m]
        # Every participant who flew appears, so a missing condition shows up as dropped.
        grid = pd.MultiIndex.from_product(
            [everyone, conditions], names=["participant", "condition"]
        )
        full = sub.set_index(["participant", "condition"])["value"].reindex(grid).reset_index()
        try:
            out[m] = stats.analyse_measure(
                full, "value", "condition", "participant", conditions, alpha,
                equivalence_bound=bounds.get(m),
            )  # fmt: skip
        except HsaStudyError as exc:
            out[m] = {"error": str(exc)}
        if "anova" in out[m]:
            for d in out[m]["anova"]["dropped"]:
                d["reason"] = d["reason"].replace("no value for", "no successful trial in")
    return out


def task_mixed_models(trials: pd.DataFrame, conditions: list[str]) -> dict[str, dict]:
    """The trial-level mixed model per task measure (`lmm.fit`): every successful trial of
    every participant who has one, whatever the other conditions hold."""
    from hsastudy.analysis import lmm

    ok = trials[trials["used"] & (trials["outcome"] == Outcome.SUCCESS)]
    out = {}
    for m in TASK_MEASURES:
        try:
            out[m] = lmm.fit(ok, m, "condition", "participant", conditions)
        except HsaStudyError as exc:
            out[m] = {"error": str(exc)}
    return out


def survey_tables(root: Path, conditions: list[str]):
    """(tlx, post, rankings) long tables from every participant's stored questionnaires."""
    from hsastudy.study.surveys import (
        POST_QUESTIONS,
        RANK_CRITERIA,
        TLX_SCALES,
        SurveyStore,
        rank_scores,
    )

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
    """rANOVA (+ Tukey) per TLX subscale and per Q1-Q5; Q6 described (mean of the answers, and
    how many did not feel any feedback); mean rank score, Friedman, Kendall W."""
    out: dict = {"tlx": {}, "post": {}, "rankings": {}}
    for scale, sub in tlx.groupby("scale", sort=False):
        out["tlx"][scale] = _safe(sub, "value", conditions)
    for q, sub in post.groupby("question", sort=False):
        if q != "q6":  # Q6 is described, not tested (paper)
            out["post"][q] = _safe(sub, "value", conditions)
    q6 = post[post["question"] == "q6"]
    out["q6"] = {  # asked after every block; no answer = "did not feel any"
        c: {
            "mean": float(v.mean()) if v.notna().any() else None,
            "answered": int(v.notna().sum()),
            "did_not_feel": int(v.isna().sum()),
        }
        for c in conditions
        for v in [pd.to_numeric(q6.loc[q6["condition"] == c, "value"])]
    }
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


TRIAL_COLUMNS = [
    "participant",
    "kind",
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
    "t_wall_contact_s",
    "wall_contacts",
    "protocol_hash",
    "sha256",
    "file",
]


def this_studys_participants(ws: Workspace) -> list[str]:
    """The participants scheduled in this study (a folder copied from another study is not)."""
    ours = []
    for pid in ws.scheduled():
        try:
            ws.check_same_study(pid, ws.read_schedule(pid))
        except HsaStudyError:
            continue
        ours.append(pid)
    return ours


def check_one_protocol(trials: pd.DataFrame) -> None:
    """Refuse to pool trials flown under different protocols (unless the caller chose to)."""
    used = trials[trials["used"]]
    counts = used.groupby(used["protocol_hash"].fillna("unknown"))["participant"].agg(list)
    if len(counts) <= 1:
        return
    parts = [
        f"{h[:12]}: {len(ps)} trials ({', '.join(sorted(set(ps))[:4])}"
        f"{', ...' if len(set(ps)) > 4 else ''})"
        for h, ps in sorted(counts.items(), key=lambda kv: -len(kv[1]))
    ]
    raise HsaStudyError(
        f"the trial logs were flown under {len(counts)} different protocols — "
        + "; ".join(parts)
        + ". Statistics pool them only on request",
        remedy="mixed_protocols",
    )


def analyse(
    root: Path,
    out: Path,
    conditions: list[str],
    progress: Callable[[int, int], None] | None = None,
    mixed_protocols: bool = False,
    kind: str | None = None,
    predictive: Predictive | None = None,
) -> dict:
    """Write trials.csv, failures.csv, means.csv, stats.json/.md/.tex and replication.csv (the
    paper's findings against this study); return the summary.

    Logs made under different protocols are refused unless mixed_protocols; a log that fails its
    checks (`attempts.assess`) is excluded and named in trials.csv and the summary.
    kind: which participants (`kinds.choose`: None the real ones, "synthetic", or "all").
    predictive: the shipped posterior predictive as it applies to this study
    (`batch.predictive.check`, which also compares the pilot and the engine); None: as the
    trials' protocol hash says (`replication.predictive_for`).
    """
    with one_blas_thread():
        return _analyse(root, out, conditions, progress, mixed_protocols, kind, predictive)


def _analyse(root, out, conditions, progress, mixed_protocols, kind, predictive) -> dict:
    trials, cache_info = collect_trials(root, out / ".cache" / "metrics.json", progress)
    if trials.empty:
        raise HsaStudyError(f"no trial logs under {root}/*/trials/")
    present = this_studys_participants(Workspace(root)) or sorted(set(trials["participant"]))
    selection = kinds.choose(present, kind)
    trials = kinds.select(trials, selection)
    if trials.empty:
        others = "; --synthetic analyses the synthetic ones" if kind is None else ""
        raise HsaStudyError(
            f"no trial logs of {selection.label} participants under {root}/{others}"
        )
    trials = trials.reindex(columns=TRIAL_COLUMNS).sort_values(["participant", "trial", "attempt"])
    if not mixed_protocols:
        check_one_protocol(trials)
    tlx, post, ranks = (
        kinds.select(t[t["participant"].isin(present)], selection)
        for t in survey_tables(root, conditions)
    )
    if predictive is None:
        predictive = predictive_for(trials.loc[trials["used"], "protocol_hash"].dropna())
    inputs = {"trials": trials, "tlx": tlx, "post": post, "rankings": ranks}
    texts = {f"{name}.csv": table.to_csv(index=False) for name, table in inputs.items()}
    keyed = {**texts, "participants": json_text(selection.record(present)),
             "predictive": json_text([predictive.numbers, predictive.stale])}  # fmt: skip
    memo = AnalysisMemo(out / ".cache" / "analysis.json", keyed, conditions)
    found = memo.load()
    if found is None:
        found = _statistics(trials, tlx, post, ranks, conditions, selection, predictive)
        memo.save(*found)
    outputs, summary = found
    summary = {**summary, "cache": {**cache_info, "statistics_reused": memo.hit}}
    # Everything is computed before anything is written: no half-updated results folder.
    out.mkdir(parents=True, exist_ok=True)
    for name, text in {**texts, **outputs, "stats.json": json_text(summary)}.items():
        write_if_changed(out / name, text)
    return summary


def _statistics(
    trials, tlx, post, ranks, conditions, selection, predictive: Predictive
) -> tuple[dict[str, str], dict]:
    """({file name: text} of the derived tables and reports, the summary without "cache")."""
    fails = kinds.select(failures(trials, conditions), selection)
    means = kinds.select(participant_means(trials), selection)
    results = task_statistics(means, trials, conditions)
    mixed = task_mixed_models(trials, conditions)
    surveys = survey_statistics(tlx, post, ranks, conditions)
    summary = {
        "measures": results,
        "lmm": mixed,
        **surveys,
        "failures": fails[fails["participant"] == "all"].to_dict("records"),
        "excluded": trials[~trials["used"]][["file", "status", "reason"]].to_dict("records"),
        "protocols": sorted(trials.loc[trials["used"], "protocol_hash"].dropna().unique()),
        "conditions": conditions,
        "participants": selection.record(trials.loc[trials["used"], "participant"]),
        "predictive_stale": predictive.stale,
    }
    synthetic = selection.label != ParticipantKind.REAL
    replication = replication_table(summary, synthetic, predictive)
    summary["replication"] = replication.to_dict("records")
    every = {
        **results,
        **{f"TLX {k}": v for k, v in surveys["tlx"].items()},
        **{k.upper(): v for k, v in surveys["post"].items()},
    }
    held = f"Participants: {selection.label} ({len(summary['participants']['ids'])})"
    md = f"{held}\n\n" + formatting.markdown(every, TASK_MEASURES)
    md += "\nThe listwise rANOVA beside the trial-level mixed model (successful trials):\n\n"
    md += formatting.side_by_side(results, mixed, TASK_MEASURES)
    md += "\n" + formatting.lmm_markdown(mixed, TASK_MEASURES)
    tex = formatting.latex(every, TASK_MEASURES) + "\n" + formatting.lmm_latex(mixed, TASK_MEASURES)
    tex = f"% {held}\n{tex}"
    outputs = {
        "failures.csv": fails.to_csv(index=False),
        "means.csv": means.to_csv(index=False),
        "replication.csv": replication.to_csv(index=False),
        "stats.md": md,
        "stats.tex": tex,
    }
    return outputs, summary
