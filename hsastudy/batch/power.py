"""`hsastudy power`: how many participants find each effect, by simulating whole studies.

For each sample size, `studies` synthetic studies are flown without logs (`simulate.fly_study`:
fresh participants from the pilot population, fresh layouts, the real counterbalanced design),
each from its own seed (`simulate.study_seeds`), and each is analysed exactly as `analyze`
analyses a study: successful trials averaged per participant and condition, the listwise rule,
the rANOVA, and Tukey's pairs where the rANOVA is significant. An effect's power is the share
of studies that found it significant at alpha (a study whose measure cannot be tested counts as
not finding it), with a Wilson 95 % interval.

Studies of one size go to the workers in batches (`batch_findings`: a few tasks per worker,
their statistics computed together by `bulkstats`). Each finished study is kept as one short
line of `<out>/power_studies.jsonl` (its effects as a string of 0/1) the moment its batch
arrives, so Ctrl-C keeps what was done and the same command resumes from it; a study is re-flown
and logged by `hsastudy demo --participants N --seed SEED` with the seed on its line.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from hsastudy.analysis import bulkstats
from hsastudy.analysis.metrics import TASK_MEASURES
from hsastudy.batch.executor import Task, batches, check_scheduler, run_kept
from hsastudy.batch.simulate import study_seeds, study_values
from hsastudy.study.protocol import Protocol
from hsastudy.study.workspace import atomic_write_text

Z95 = 1.959963984540054  # the 97.5 % point of the standard normal
CACHE = "power_studies.jsonl"
MAX_BATCH = 50  # studies per task at most


def effects(conditions: list[str]) -> list[str]:
    """The effects tested per measure: the omnibus rANOVA, then every Tukey pair a−b."""
    return ["rANOVA", *(f"{a}-{b}" for a, b in itertools.combinations(conditions, 2))]


def batch_findings(
    protocol: Protocol, n_participants: int, seeds: list[int], alpha: float
) -> list[dict]:
    """What each of these synthetic studies (one size) finds, analysed as `analyze` would:
    per task measure, "found": one character per effect (`effects`, "1" significant), or None
    where the measure could not be tested ("why" says why); "n_subjects": the complete
    subjects per measure; "crashes" per condition. The statistics of all of them at once
    (`bulkstats`). A dask task."""
    measures = list(TASK_MEASURES)
    flown = [study_values(protocol, n_participants, s, measures) for s in seeds]
    values = np.stack([v for v, _ in flown])  # (studies, participants, conditions, measures)
    out: list[dict] = [{"found": {}, "n_subjects": {}, "crashes": c.tolist()} for _, c in flown]
    for i, m in enumerate(measures):
        y = values[..., i]
        anova = bulkstats.rm_anova(y)
        pairs = bulkstats.tukey_rm(y, alpha).significant
        for s, record in enumerate(out):
            record["n_subjects"][m] = int(anova.n_subjects[s])
            if anova.why[s]:
                record["found"][m] = None
                record.setdefault("why", {})[m] = anova.why[s]
                continue
            omnibus = bool(anova.p_gg[s] < alpha)  # the corrected omnibus, as stats decides
            record["found"][m] = "".join(
                "1" if hit else "0" for hit in (omnibus, *(omnibus and p for p in pairs[s]))
            )
    return out


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson's score interval for k successes in n trials (Wilson 1927)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


def power_table(records: list[dict], conditions: list[str]) -> pd.DataFrame:
    """The long table: n_participants, measure, effect, power, ci_low, ci_high, studies."""
    rows = []
    sizes = sorted({r["n_participants"] for r in records})
    names = effects(conditions)
    for n in sizes:
        mine = [r for r in records if r["n_participants"] == n]
        for measure in TASK_MEASURES:
            found = [r["found"][measure] or "0" * len(names) for r in mine]
            for e, effect in enumerate(names):
                hits = sum(f[e] == "1" for f in found)
                lo, hi = wilson(hits, len(mine))
                rows.append(
                    {
                        "n_participants": n,
                        "measure": measure,
                        "effect": effect,
                        "power": hits / len(mine),
                        "ci_low": lo,
                        "ci_high": hi,
                        "studies": len(mine),
                    }
                )
    return pd.DataFrame(rows)


def _key(n: int, k: int, seed: int, alpha: float, protocol: Protocol) -> str:
    return f"n{n}-k{k}-s{seed}-a{alpha:g}-{protocol.hash[:12]}-{protocol.pilot_hash[:12]}"


def run_power(
    protocol: Protocol,
    sizes: list[int],
    studies: int,
    out: Path,
    alpha: float = 0.05,
    seed: int = 1,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    security: Path | None = None,
    warn: Callable[[str], None] | None = None,
) -> pd.DataFrame:
    """Simulate, keep and tabulate; writes power.csv, power.md and the power-curve figure."""
    check_scheduler(scheduler, security)
    out.mkdir(parents=True, exist_ok=True)
    cache = out / CACHE
    meta = {}
    for n in sizes:
        for k, s in enumerate(study_seeds(seed, n, studies)):
            meta[_key(n, k, s, alpha, protocol)] = (n, k, s)

    def record(key: str, found) -> dict:
        n, k, s = meta[key]
        return {"n_participants": n, "study": k, "seed": s, **found}

    def tasks(missing: list[str]) -> list[Task]:
        out = []
        for n in sizes:
            mine = [key for key in missing if meta[key][0] == n]
            for keys in batches(mine, workers, MAX_BATCH):
                seeds = [meta[key][2] for key in keys]
                out.append(Task(tuple(keys), batch_findings, (protocol, n, seeds, alpha)))
        return out

    wanted = list(meta)
    # (a record of an earlier version, without "found": flown again)
    kept = run_kept(wanted, tasks, cache, record, scheduler, workers, progress,
                    security=security, warn=warn, valid=lambda r: "found" in r)  # fmt: skip
    records = [kept[key] for key in wanted]
    table = power_table(records, list(protocol.condition_names))
    atomic_write_text(out / "power.csv", table.to_csv(index=False))
    atomic_write_text(out / "power.md", power_markdown(table, alpha, seed))
    from hsastudy.analysis.figures import power_figure

    power_figure(table, out / "power", TASK_MEASURES)
    return table


def power_markdown(table: pd.DataFrame, alpha: float, seed: int) -> str:
    sizes = sorted(table["n_participants"].unique())
    lines = [
        f"# Power by simulation (alpha = {alpha:g}, base seed {seed})",
        "",
        "Share of synthetic studies that found each effect (Wilson 95 % interval). Synthetic "
        "participants: the protocol's [pilot] population; every study analysed as `analyze` "
        "does (listwise rANOVA, Tukey pairs where it is significant).",
        "",
    ]
    for measure, sub in table.groupby("measure", sort=False):
        lines += [
            f"## {TASK_MEASURES.get(measure, measure)}",
            "",
            "| effect | " + " | ".join(f"n = {n}" for n in sizes) + " |",
            "|---" * (len(sizes) + 1) + "|",
        ]
        for effect, rows in sub.groupby("effect", sort=False):
            cells = []
            for n in sizes:
                r = rows[rows["n_participants"] == n].iloc[0]
                cells.append(f"{r.power:.2f} [{r.ci_low:.2f}, {r.ci_high:.2f}]")
            lines.append(f"| {effect} | " + " | ".join(cells) + " |")
        lines.append("")
    studies = int(table["studies"].iloc[0]) if len(table) else 0
    lines.append(f"{studies} studies per size.")
    return "\n".join(lines) + "\n"
