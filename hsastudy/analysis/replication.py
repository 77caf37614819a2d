"""The replication table: each finding of the paper (`paper_findings.toml`) against a study.

How a finding is judged reproduced:

- failures, one row per condition: NA fails more often than HSC, HSC at least once (the
  paper: 26 and 8 of 48); the counts are shown with their posterior-predictive percentile, not
  required to match. SA and HSA never fail (the paper: 0, 0): that holds by the filter's
  construction, so those rows are flagged `by_construction` and their evidence is "by
  construction", not data. T_collision is flagged "partly": SA and HSA never touch a trunk, so
  its four pairs are two one-sample tests (NA > 0, HSC > 0).
- a repeated-measures ANOVA: the same verdict at p < .05 (significant or not; ours is the
  corrected omnibus, `stats.OMNIBUS_CORRECTION`), and every pair the paper calls significant
  significant here too, in the paper's direction; pairs the paper does not mention are not judged.
  F, df and p are shown beside the paper's. A measure that cannot be tested here is "not
  testable", and one without answers or logs "no data": neither is "no".
- Q6 (described, not tested): the mean answer is higher in each condition the paper says the
  feedback helped in than in each of the others (where "did not feel any" is no answer).
- rankings: the condition the paper names holds that place of the mean scores.

Questionnaire and ranking rows of a synthetic study are marked `modelled`: the synthetic pilot's
answers come from a hand-written model of its own trials (`inputs.pilot_surveys`), so agreement
there is built in, not evidence.

Beside each F: partial η² (the paper's from its F and df; ours) and our generalised η²; for
V_avg, the paper's "no difference", a TOST equivalence test at the bound the findings file
states; for the task numbers, where `hsastudy calibrate` has shipped its posterior predictive
(`paper_predictive.json`) and it was computed for this study's protocol (`predictive_for`; the
file records its protocol, pilot and engine fingerprint, `batch.predictive`), the 5-95 % range of
whole synthetic studies and the percentile of the paper's value in it; where it was not, those
columns are empty and the note says why.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from importlib import resources

import pandas as pd

from hsastudy.analysis.formatting import f_text, p_text
from hsastudy.analysis.stats import ALPHA

COLUMNS = ["finding", "paper", "ours", "reproduced", "evidence", "by_construction",
           "paper_value", "ours_value", "pp_p05", "pp_p95", "pp_percentile",
           "np2_paper", "np2_ours", "ges_ours", "tost_bound", "tost_p", "note"]  # fmt: skip


def paper_findings() -> list[dict]:
    """The paper's results, as listed in hsastudy/paper_findings.toml."""
    text = resources.files("hsastudy").joinpath("paper_findings.toml").read_text("utf-8")
    return tomllib.loads(text)["finding"]


def _paper_anova(f: dict) -> str:
    stat = f"F({f['df'][0]},{f['df'][1]}) = {f['F']:g}, p = {f['p']:g}" if "F" in f else "n.s."
    if not f["significant"] and "F" in f:
        stat += " (n.s.)"
    if f["pairs"]:
        stat += "; " + ", ".join(f"{a} < {b}" for a, b in f["pairs"])
    return stat


def _ours_anova(result: dict, conditions: list[str]) -> tuple[str, bool | None, str]:
    """(shown, significant, why not testable) of one measure's rANOVA result."""
    if "anova" not in result:
        return result.get("error", "not testable"), None, result.get("error", "")
    a = result["anova"]
    text = f"{f_text(a)}, {p_text(a['p'])}; GG {p_text(a['p_omnibus'])}"
    sig = [t for t in result["posthoc"] if t["significant"]]
    if sig:
        text += "; " + ", ".join(
            f"{t['a']} < {t['b']}" if t["diff"] < 0 else f"{t['b']} < {t['a']}" for t in sig
        )
    return text, a["p_omnibus"] < ALPHA, ""


def _pair_found(result: dict, lo: str, hi: str) -> bool:
    """Whether Tukey found lo < hi significant."""
    for t in result.get("posthoc", []):
        if {t["a"], t["b"]} == {lo, hi} and t["significant"]:
            return (t["diff"] < 0) == (t["a"] == lo)
    return False


def _judge_anova(f: dict, result: dict, conditions: list[str]):
    ours, significant, why = _ours_anova(result, conditions)
    if significant is None:
        return ours, None, why
    missing = [f"{a} < {b}" for a, b in f["pairs"] if not _pair_found(result, a, b)]
    ok = significant == f["significant"] and not missing
    note = f.get("note", "")
    if significant != f["significant"]:
        note = ("significant here, not in the paper" if significant else
                "not significant here") + (f"; {note}" if note else "")  # fmt: skip
    elif missing:
        note = "not found here: " + ", ".join(missing) + (f"; {note}" if note else "")
    return ours, ok, note


SAFE = ("SA", "HSA")  # their zero failures hold by the filter's construction


def participant_failures_hold(failures: dict[str, int]) -> bool:
    """The part of the paper's failure pattern the participants decide: NA > HSC > 0."""
    n = failures
    return n.get("NA", 0) > n.get("HSC", 0) > 0


def failure_pattern_holds(failures: dict[str, int]) -> bool:
    """The paper's failure pattern: NA > HSC > 0 and SA = HSA = 0 (crash counts per condition)."""
    if any(c not in failures for c in ("NA", "HSC", "SA", "HSA")):
        return False
    return participant_failures_hold(failures) and failures["SA"] == failures["HSA"] == 0


SAFE_FAILURES = "failures_SA_HSA"  # the verdict SA = HSA = 0: true by the filter's construction
BY_CONSTRUCTION_VERDICTS = frozenset({SAFE_FAILURES})  # reported, never counted as reproduced


def task_verdicts(failures: dict[str, int], results: dict[str, dict], conditions) -> dict:
    """{finding id: reproduced} for the task-metric findings, from crash counts per condition and
    `analysis.task_statistics` results: "failures" is the participants' part (NA > HSC > 0),
    `SAFE_FAILURES` the filter's (SA = HSA = 0, in `BY_CONSTRUCTION_VERDICTS`: not evidence),
    then one verdict per task rANOVA."""
    out = {}
    for f in paper_findings():
        if f["kind"] == "failures":
            out[f["id"]] = participant_failures_hold(failures)
            out[SAFE_FAILURES] = all(failures.get(c, 0) == 0 for c in SAFE)
        elif f["kind"] == "anova" and f["group"] == "task":
            result = results.get(f["measure"])
            out[f["id"]] = result is not None and _judge_anova(f, result, conditions)[1] is True
    return out


PREDICTIVE = "paper_predictive.json"  # the shipped posterior predictive (`hsastudy calibrate`)


def equivalence_bounds() -> dict[str, float]:
    """{measure: the smallest effect of interest of its equivalence test} (paper_findings.toml)."""
    return {f["measure"]: f["equivalence_bound"] for f in paper_findings()
            if "equivalence_bound" in f}  # fmt: skip


COMPUTED_FOR_KEYS = ("protocol", "pilot", "engine")  # what a predictive must match to be shown


@dataclass(frozen=True)
class Predictive:
    """The shipped posterior predictive as it applies to one study: numbers {number: {"paper",
    "p05", "p50", "p95", "percentile"}}, or {} and `stale`, the one-line reason why not."""

    numbers: dict[str, dict]
    stale: str = ""


def packaged_predictive() -> dict | None:
    """hsastudy/paper_predictive.json as written by `hsastudy calibrate` (None: none shipped)."""
    path = resources.files("hsastudy").joinpath(PREDICTIVE)
    if not path.is_file():
        return None
    return json.loads(path.read_text("utf-8"))


def predictive_for(
    protocol_hashes, pilot_hash: str | None = None, engine: str | None = None
) -> Predictive:
    """The shipped predictive for a study whose trials were flown under protocol_hashes
    (`Protocol.hash`), and where known its pilot hash and `batch.predictive.engine_fingerprint`:
    its numbers only if every one given is the one it was computed for (`COMPUTED_FOR_KEYS`)."""
    shipped = packaged_predictive()
    if shipped is None:
        return Predictive({}, f"no posterior predictive is shipped ({PREDICTIVE})")
    recorded = shipped.get("computed_for") or {}
    if any(k not in recorded for k in COMPUTED_FOR_KEYS):
        return Predictive({}, f"{PREDICTIVE} does not record what it was computed for")
    hashes = sorted(set(protocol_hashes))
    if len(hashes) != 1:
        why = f"{len(hashes)} protocols" if hashes else "no trials"
        return Predictive({}, f"the posterior predictive is for one protocol, this study has {why}")
    given = {"protocol": hashes[0], "pilot": pilot_hash, "engine": engine}
    for key in COMPUTED_FOR_KEYS:
        if given[key] is not None and given[key] != recorded[key]:
            what = {
                "protocol": "protocol",
                "pilot": "synthetic pilot's parameters",
                "engine": "engine (a short simulation flies differently: it is stale)",
            }[key]
            return Predictive({}, (
                f"the shipped posterior predictive was computed for another {what} "
                f"({recorded[key][:12]}, here {given[key][:12]}); `hsastudy calibrate` makes "
                "one for this (docs/calibration.md)"))  # fmt: skip
    return Predictive(shipped["numbers"])


def _np2(F: float, df1: float, df2: float) -> float:
    return F * df1 / (F * df1 + df2)


def _numbers(name: str, predictive: Predictive) -> dict:
    """The posterior-predictive columns of one number; where the predictive does not apply,
    none, and the note says why."""
    pp = predictive.numbers.get(name)
    if not pp:
        return {"note_pp": f"no posterior-predictive columns: {predictive.stale}"} if (
            predictive.stale) else {}  # fmt: skip
    return {"pp_p05": pp["p05"], "pp_p95": pp["p95"], "pp_percentile": pp["percentile"]}


def _failure_rows(
    f: dict, summary: dict, conditions: list[str], predictive: Predictive
) -> list[dict]:
    """One row per condition's failure count: NA > HSC > 0 is the participants' pattern; SA and
    HSA at 0 hold by construction (the filter), reported but not evidence."""
    by = {r["condition"]: r for r in summary["failures"]}
    n = {c: by.get(c, {}).get("failures", 0) for c in conditions}
    of = {c: by.get(c, {}).get("trials", 0) for c in conditions}
    rows = []
    for c, paper in f["counts"].items():
        if c not in n:
            continue
        if c in SAFE:
            ok = n[c] == 0
            note = "the filter never lets the UAV touch a trunk: true by design, not evidence"
        elif c == "NA":
            ok = n["NA"] > n.get("HSC", 0)
            note = "judged: more failures than HSC; the count against the paper's: its percentile"
        else:
            ok = 0 < n[c] < n.get("NA", 0)
            note = "judged: at least one failure, fewer than NA; the count: its percentile"
        rows.append({
            "finding": f"failures_{c}", "paper": f"{paper}/{f['of']}", "ours": f"{n[c]}/{of[c]}",
            "reproduced": "yes" if ok else "no",
            "evidence": "by construction" if c in SAFE else "data",
            "by_construction": "yes" if c in SAFE else "no",
            "paper_value": float(paper), "ours_value": float(n[c]),
            **_numbers(f"failures_{c}", predictive), "note": note,
        })  # fmt: skip
    return rows


def replication_table(
    summary: dict, modelled_surveys: bool, predictive: Predictive | None = None
) -> pd.DataFrame:
    """One row per finding of the paper, judged on an analysis summary (`analysis.analyse`); the
    failures one row per condition. Numeric columns: the paper's value and ours (a count, or
    F), the posterior-predictive 5-95 % range and the percentile of the paper's value
    (`predictive`; by default the shipped one where it was computed for the summary's protocol,
    `predictive_for`; where it does not apply, those columns are empty and the note says why),
    partial η² (paper and ours) and generalised η² (ours: the paper's F and df do not
    determine it), and for a "no difference" the equivalence test (TOST)."""
    conditions = summary["conditions"]
    if predictive is None:
        predictive = predictive_for(summary.get("protocols", []))
    rows = []
    groups = {"task": summary["measures"], "tlx": summary.get("tlx", {}),
              "post": summary.get("post", {})}  # fmt: skip
    for f in paper_findings():
        evidence, extra = "data", dict[str, object](by_construction="no")
        if f["kind"] == "failures":
            rows += _failure_rows(f, summary, conditions, predictive)
            continue
        if f["kind"] == "anova":
            evidence = "modelled" if modelled_surveys and f["group"] != "task" else "data"
            result = groups[f["group"]].get(f["measure"])
            paper = _paper_anova(f)
            if result is None:
                ours, ok, note = "no data", None, "no answers or logs for this measure"
            else:
                ours, ok, note = _judge_anova(f, result, conditions)
            if "F" in f:
                extra |= {"paper_value": f["F"], "np2_paper": _np2(f["F"], *f["df"])}
            if f["group"] == "task":
                extra |= _numbers(f"F_{f['id']}", predictive)
            a = (result or {}).get("anova")
            if a:
                extra |= {"ours_value": a["F"], "np2_ours": a.get("np2"), "ges_ours": a.get("ges")}
            eq = (result or {}).get("equivalence")
            if eq:
                extra |= {"tost_bound": eq["bound"], "tost_p": eq["p"]}
                verdict = "equivalent" if eq["equivalent"] else "not shown equivalent"
                note = (f"{note}; " if note else "") + (
                    f"TOST, every pair within ±{eq['bound']:g}: {verdict} ({p_text(eq['p'])})"
                )
            if f["id"] == "t_collision":
                extra["by_construction"] = "partly"
                note = (f"{note}; " if note else "") + (
                    "SA and HSA never touch a trunk (the filter), so their T_collision is 0 by "
                    "design and the four pairs test only NA > 0 and HSC > 0"
                )
        elif f["kind"] == "q6":
            evidence = "modelled" if modelled_surveys else "data"
            q6 = summary.get("q6", {})
            mean = {c: (q6.get(c) or {}).get("mean") for c in conditions}
            paper = "helped in " + " and ".join(f["helped"])
            ours = ", ".join(
                f"{c} {'–' if mean[c] is None else f'{mean[c]:.0f}'} "
                f"({(q6.get(c) or {}).get('did_not_feel', 0)} did not feel any)"
                for c in conditions
            )
            others = [c for c in conditions if c not in f["helped"]]
            helped = [m for h in f["helped"] if (m := mean[h]) is not None]
            rest = [m for o in others if (m := mean[o]) is not None]
            ok = len(helped) == len(f["helped"]) and all(r < h for h in helped for r in rest)
            note = "mean answer per condition; no answer = did not feel any"
        else:  # ranking
            evidence = "modelled" if modelled_surveys else "data"
            place = f["place"]
            got, misses = {}, []
            for crit, want in f["expected"].items():
                scores = (summary.get("rankings", {}).get(crit) or {}).get("mean_score", {})
                order = sorted(scores, key=scores.__getitem__, reverse=True)  # (stable)
                got[crit] = order[place - 1] if len(order) >= place else "–"
                if got[crit] != want:
                    misses.append(crit)
            paper = ", ".join(f"{k} {v}" for k, v in f["expected"].items())
            ours = ", ".join(f"{k} {v}" for k, v in got.items())
            ok = not misses
            note = f"place {place} of the mean scores" + (
                f"; differs: {', '.join(misses)}" if misses else ""
            )
        verdict = ("yes" if ok else "no") if ok is not None else (
            "no data" if ours == "no data" else "not testable")  # fmt: skip
        rows.append({"finding": f["id"], "paper": paper, "ours": ours, "reproduced": verdict,
                     "evidence": evidence, **extra, "note": note})  # fmt: skip
    for row in rows:  # (where the predictive does not apply: why, at the end of the note)
        if why := row.pop("note_pp", ""):
            row["note"] = f"{row['note']}; {why}" if row.get("note") else why
    return pd.DataFrame(rows, columns=COLUMNS)
