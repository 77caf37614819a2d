"""The paper's numbers as one summary vector, and the same numbers of synthetic studies.

What the paper reports about its task (section V), one named number each:

- `failures_NA`, `failures_HSC`, `failures_SA`, `failures_HSA`: crashed trials of 48 per condition
  (26, 8, 0, 0);
- `F_t_collision`, `F_disagreement`, `F_v_avg`: the rANOVA's F of each task measure (6.7912,
  22.136, 0.94655), and `df2_task`, their shared error df (27: 10 of 12 participants usable);
- `pairs_t_collision`, `pairs_disagreement`: how many of the Tukey pairs the paper calls
  significant are found significant in its direction (4 of 4, 5 of 5); `significant_v_avg`,
  1 where V_avg's corrected omnibus is significant (the paper: 0).

The questionnaire and ranking statistics are not in the vector: a synthetic participant's answers
come from a hand-written model of its own trials (`inputs.pilot_surveys`), with no free parameter
a calibration could learn from them, so matching them would be built in.

`by_construction` marks the numbers that hold by the design of the filter, not by anything the
participants do: SA and HSA never fail (the filter never lets the UAV touch a trunk). They are
reported, never counted as evidence. `CALIBRATED` are the numbers the calibration fits.

`study_numbers` computes the vector of many synthetic studies at once from their arrays
(`batch.simulate.study_values`), with the statistics `analyze` uses (`bulkstats`: the corrected
omnibus decides, Tukey pairs only after it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hsastudy.analysis import bulkstats
from hsastudy.analysis.replication import paper_findings
from hsastudy.analysis.stats import ALPHA

TASK_MEASURE_OF = {"t_collision": "t_collision_s", "disagreement": "disagreement",
                   "v_avg": "v_avg_mps"}  # fmt: skip
FAILING = ("NA", "HSC")  # the conditions whose failures the participants decide
SAFE = ("SA", "HSA")  # the conditions whose zero failures the filter guarantees


@dataclass(frozen=True)
class Number:
    """One number the paper reports: its name, value, the finding it belongs to, and whether
    it holds by the construction of the filter."""

    name: str
    paper: float
    finding: str
    by_construction: bool = False


def paper_vector() -> list[Number]:
    """The paper's task numbers (see the module), from `paper_findings.toml`."""
    out = []
    for f in paper_findings():
        if f["kind"] == "failures":
            for c, n in f["counts"].items():
                out.append(Number(f"failures_{c}", float(n), f"failures_{c}", c in SAFE))
        elif f["kind"] == "anova" and f["group"] == "task":
            out.append(Number(f"F_{f['id']}", float(f["F"]), f["id"]))
            if f["pairs"]:
                out.append(Number(f"pairs_{f['id']}", float(len(f["pairs"])), f["id"]))
            else:
                out.append(Number(f"significant_{f['id']}", float(f["significant"]), f["id"]))
    df2 = {tuple(f["df"]) for f in paper_findings() if f.get("group") == "task"}
    (only,) = df2  # one error df for the three task measures (the same participants)
    out.append(Number("df2_task", float(only[1]), "df2_task"))
    return out


# What the calibration fits: the numbers the participants decide, each on a scale where its
# study-to-study spread is roughly Gaussian (counts: square root; F: log(1 + F)).
CALIBRATED = ("failures_NA", "failures_HSC", "F_t_collision", "F_disagreement", "F_v_avg",
              "df2_task")  # fmt: skip


def transform(name: str, value):
    """The scale a number is fitted on (see CALIBRATED)."""
    if name.startswith("failures_"):
        return np.sqrt(value)
    if name.startswith("F_"):
        return np.log1p(value)
    return value


def _pairs_found(tukey: bulkstats.Tukey, conditions: list[str], pairs) -> np.ndarray:
    """(S,) how many of the pairs [lower, higher] are significant in that direction."""
    count = np.zeros(tukey.significant.shape[0])
    for lo, hi in pairs:
        i, j = conditions.index(lo), conditions.index(hi)
        col = tukey.pairs.index((min(i, j), max(i, j)))
        d = tukey.diff[:, col]  # mean(y_a - y_b), a the smaller index
        lower = d < 0 if i < j else d > 0
        count += tukey.significant[:, col] & lower
    return count


def study_numbers(
    values: np.ndarray, crashes: np.ndarray, conditions: list[str], measures: list[str]
) -> dict[str, np.ndarray]:
    """The paper's vector for S synthetic studies: values (S, participants, conditions,
    measures) of participant means over successful trials (NaN where none), crashes
    (S, conditions). Returns {name: (S,) array}; an F that cannot be tested (e.g. zero
    variance: no contact in any condition) is 0 (no effect found), its pairs 0."""
    out: dict[str, np.ndarray] = {}
    for c in conditions:
        out[f"failures_{c}"] = crashes[:, conditions.index(c)].astype(float)
    for f in paper_findings():
        if f["kind"] != "anova" or f["group"] != "task":
            continue
        y = values[..., measures.index(f["measure"])]
        anova = bulkstats.rm_anova(y)
        testable = np.array([not w for w in anova.why])
        out[f"F_{f['id']}"] = np.where(testable, np.nan_to_num(anova.F), 0.0)
        significant = testable & (np.nan_to_num(anova.p_gg, nan=1.0) < ALPHA)
        if f["pairs"]:
            tukey = bulkstats.tukey_rm(y, ALPHA)
            found = _pairs_found(tukey, conditions, f["pairs"])
            out[f"pairs_{f['id']}"] = np.where(significant, found, 0.0)
        else:
            out[f"significant_{f['id']}"] = significant.astype(float)
        out["df2_task"] = (len(conditions) - 1) * np.maximum(anova.n_subjects - 1.0, 0.0)
    return out


def percentile(value: float, samples) -> float:
    """The percentile (0-100) of value among samples, ties counted half (mid-rank), so a value
    every sample equals sits at 50 and one below all of them at 0."""
    s = np.asarray(samples, dtype=float)
    s = s[np.isfinite(s)]
    if not len(s):
        return math.nan
    return float(100 * ((s < value).sum() + 0.5 * (s == value).sum()) / len(s))
