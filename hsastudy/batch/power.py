"""`hsastudy power`: how many participants find each effect, by simulating whole studies.

For each sample size, `studies` synthetic studies are flown without logs (`simulate.fly_study`:
fresh participants from the pilot population, fresh layouts, the real counterbalanced design),
each from its own seed (`simulate.study_seeds`), and each is analysed exactly as `analyze`
analyses a study: successful trials averaged per participant and condition, the listwise rule,
the rANOVA, and Tukey's pairs where the rANOVA is significant. An effect's power is the share
of studies that found it significant at alpha (a study whose measure cannot be tested counts as
not finding it), with a Wilson 95 % interval.

Each finished study is kept as one line of `<out>/power_studies.jsonl` the moment it arrives, so
Ctrl-C keeps what was done and the same command resumes from it; a study is re-flown and logged
by `hsastudy demo --participants N --seed SEED` with the seed on its line.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from hsastudy.analysis.analyze import TASK_MEASURES, participant_means, task_statistics
from hsastudy.batch.executor import Task, run_kept
from hsastudy.batch.simulate import fly_study, study_seeds
from hsastudy.study.protocol import Protocol
from hsastudy.study.workspace import atomic_write_text
from hsastudy.vocab import Outcome

Z95 = 1.959963984540054  # the 97.5 % point of the standard normal
CACHE = "power_studies.jsonl"


def effects(conditions: list[str]) -> list[str]:
    """The effects tested per measure: the omnibus rANOVA, then every Tukey pair a−b."""
    return ["rANOVA", *(f"{a}-{b}" for a, b in itertools.combinations(conditions, 2))]


def study_findings(protocol: Protocol, n_participants: int, seed: int, alpha: float) -> dict:
    """What one synthetic study finds: per task measure, each effect significant or not (None
    where the measure could not be tested, with the reason). A dask task."""
    trials = fly_study(protocol, n_participants, seed)
    conditions = list(protocol.condition_names)
    results = task_statistics(participant_means(trials), trials, conditions, alpha)
    out: dict = {}
    for measure, r in results.items():
        if "anova" not in r:
            out[measure] = {"effects": dict.fromkeys(effects(conditions)), "why": r["error"]}
            continue
        found = {"rANOVA": r["anova"]["p_omnibus"] < alpha}  # the corrected omnibus
        pairs = {f"{t['a']}-{t['b']}": t["significant"] for t in r["posthoc"]}
        for name in effects(conditions)[1:]:
            found[name] = bool(found["rANOVA"] and pairs.get(name, False))
        out[measure] = {"effects": found, "n_subjects": r["anova"]["n_subjects"]}
    crashes = trials.groupby("condition")["outcome"].apply(
        lambda o: int((o == Outcome.CRASH).sum())
    )
    return {"measures": out, "crashes": crashes.to_dict()}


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
    for n in sizes:
        mine = [r for r in records if r["n_participants"] == n]
        for measure in TASK_MEASURES:
            for effect in effects(conditions):
                hits = sum(
                    bool(r["findings"]["measures"][measure]["effects"][effect]) for r in mine
                )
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
) -> pd.DataFrame:
    """Simulate, keep and tabulate; writes power.csv, power.md and the power-curve figure."""
    out.mkdir(parents=True, exist_ok=True)
    cache = out / CACHE
    wanted = []
    for n in sizes:
        for k, s in enumerate(study_seeds(seed, n, studies)):
            wanted.append((_key(n, k, s, alpha, protocol), n, k, s))
    meta = {key: (n, k, s) for key, n, k, s in wanted}

    def record(key: str, findings) -> dict:
        n, k, s = meta[key]
        row = {"n_participants": n, "study": k, "seed": s, "alpha": alpha}
        return row | {"protocol_hash": protocol.hash, "pilot_hash": protocol.pilot_hash,
                      "findings": findings}  # fmt: skip

    tasks = [Task(key, study_findings, (protocol, n, s, alpha)) for key, n, k, s in wanted]
    kept = run_kept(tasks, cache, record, scheduler, workers, progress)
    records = [kept[key] for key, *_ in wanted]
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
