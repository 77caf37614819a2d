"""`hsastudy calibrate`: the free parameters of the synthetic study, by simulation-based inference.

The paper states its task and statistics but nothing about its participants, its gains or when a
contact is a crash; those are ours (`PARAMETERS`, each with a range and why). They are calibrated
against the paper's summary vector (`analysis.paper_numbers.CALIBRATED`: NA and HSC failures,
the F of the three task measures, their error df) by a surrogate synthetic likelihood:

1. design: `budget · DESIGN_SHARE` whole 12-participant studies, each at its own point of a Latin
   hypercube over the prior box and with its own seed (`study_seed`), flown without logs
   (`simulate.study_values`) on the batch machinery of `power` (Dask; resumable: each study is
   kept as a line of `<out>/calibration_studies.jsonl`);
2. surrogate: each calibrated number, on its fitting scale (`paper_numbers.transform`), regressed on
   the unit-cube parameters (`batch.surrogate.Surrogate`: a mean linear, with squares, or fully
   quadratic as the design allows (`degree_for`), by ridge least squares; a log-linear
   standard deviation, one residual correlation matrix): a Gaussian likelihood of the whole
   study's vector at any parameter value;
3. posterior: importance sampling of `PRIOR_DRAWS` quasi-random prior points weighted by the
   surrogate likelihood of the paper's vector (median and 90 % interval per parameter, and the
   effective sample size);
4. posterior predictive: the rest of the budget, whole studies at parameter values drawn from the
   posterior, each with a fresh seed; for every paper number its percentile among them
   (`paper_numbers.percentile`), packaged with what it was computed for: the shipped protocol
   (the posterior medians, `protocol_setting`) and a fingerprint of today's engine
   (`batch.predictive`).

Why this and not SMC-ABC: a study costs ~2 s of one core, and the machine has a fraction of two
cores; a few hundred studies are what a run gets. ABC with a tolerance needs thousands of
accepted studies per generation to say anything in 10 dimensions; a synthetic likelihood
with a regression surrogate uses every study (none is rejected), and its Gaussian form suits
numbers that are sums over 192 trials (counts on a square-root scale, F on a log scale).
What it assumes: each number's spread between studies is Gaussian on that scale and its mean
smooth (at most quadratic) in the parameters; both are checked by the predictive run, which
flies real studies, not the surrogate.

Pure library code: no terminal I/O; files only under `out`.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hsastudy.analysis.metrics import TASK_MEASURES
from hsastudy.analysis.paper_numbers import (
    CALIBRATED,
    paper_vector,
    percentile,
    study_numbers,
    transform,
)
from hsastudy.batch import predictive as packaging
from hsastudy.batch.executor import Task, batches, check_scheduler, run_kept
from hsastudy.batch.simulate import study_values
from hsastudy.batch.surrogate import (
    Surrogate,
    effective_sample_size,
    posterior_weights,
    weighted_quantile,
)
from hsastudy.batch.sweep import cell_protocol
from hsastudy.errors import HsaStudyError
from hsastudy.study import streams
from hsastudy.study.protocol import Protocol
from hsastudy.study.workspace import atomic_write_text, json_text

CACHE = "calibration_studies.jsonl"
PARTICIPANTS = 12  # the paper's
DESIGN_SHARE = 0.6  # of the budget: the design; the rest flies the posterior predictive
PRIOR_DRAWS = 1 << 15  # quasi-random prior points the posterior weighs
MAX_BATCH = 10  # studies per task at most
MIN_BUDGET = 10


@dataclass(frozen=True)
class Parameter:
    """A free parameter, uniform on [low, high] (on a log scale where `log`)."""

    name: str
    low: float
    high: float
    log: bool
    unit: str
    why: str

    def value(self, u):
        """The value at the unit-cube coordinate u (0..1)."""
        if self.log:
            return self.low * (self.high / self.low) ** u
        return self.low + (self.high - self.low) * u


# The spread of the synthetic population: each skill's sd is spread × REFERENCE_CV × its mean
# (coefficients of variation of the pre-calibration protocol, hsastudy 0.2.0).
REFERENCE_CV = {"speed_mps": 0.3 / 2.2, "lookahead_m": 0.2, "reaction_s": 0.2,
                "noise_m": 0.28, "margin_m": 1 / 3, "arm_stiffness_npm": 0.24,
                "learning": 0.5}  # fmt: skip

PARAMETERS = (
    Parameter(
        "pilot.speed_mps",
        1.6,
        2.8,
        False,
        "m/s",
        "preferred cruise speed: the forest allows 3 m/s (the speed limit); below 1.6 m/s a "
        "trial takes minutes",
    ),
    Parameter(
        "pilot.learning",
        0.0,
        0.05,
        False,
        "per trial",
        "practice effect: 0 (none) to +75 % speed by the 16th trial",
    ),
    Parameter(
        "pilot.spread",
        0.4,
        2.0,
        True,
        "× reference CV",
        "between-participant spread of every skill parameter",
    ),
    Parameter(
        "pilot.noise_m",
        0.001,
        0.006,
        True,
        "m",
        "motor noise of the hand on the stylus: 1-6 mm (the dead-zone is 10 mm)",
    ),
    Parameter(
        "pilot.reaction_s",
        0.15,
        0.40,
        False,
        "s",
        "visuomotor delay of a tracking hand: 150-400 ms",
    ),
    Parameter(
        "pilot.margin_m",
        0.01,
        0.10,
        True,
        "m",
        "planned clearance beyond the UAV's radius: from grazing to a UAV radius",
    ),
    Parameter(
        "trial.crash_speed_mps",
        0.8,
        2.2,
        False,
        "m/s",
        "normal approach speed of a crash: the paper's contacts are light, its failures lose "
        "flight; below 0.8 m/s every graze would crash, above 2.2 m/s nothing does",
    ),
    Parameter(
        "control.haptic_gain_n_per_mps2",
        0.004,
        0.025,
        True,
        "N/(m/s²)",
        "Kf: a 1 m/s² difference felt as 4-25 mN (the Touch's 3.3 N saturate at 130 m/s² "
        "to 825 m/s²)",
    ),
    Parameter(
        "control.cbf_pole",
        4.0,
        12.0,
        True,
        "1/s",
        "the slower root a of s² + k2 s + k1 (k1 = a·b, k2 = a + b): brakes from 4 m to "
        "1 m ahead at 2.2 m/s",
    ),
    Parameter(
        "control.cbf_pole_ratio",
        1.0,
        2.5,
        False,
        "b/a",
        "the faster root over the slower (1: the double root of the shipped gains); real "
        "roots by construction, so no point is refused",
    ),
)
NAMES = tuple(p.name for p in PARAMETERS)
MEAN_SD = ("speed_mps", "learning", "noise_m", "reaction_s", "margin_m")  # pilot means calibrated


def values_at(u: np.ndarray) -> dict[str, float]:
    """The parameter values at one unit-cube point u (d,)."""
    return {p.name: float(p.value(x)) for p, x in zip(PARAMETERS, u, strict=True)}


def protocol_at(base: Protocol, values: dict[str, float]) -> Protocol:
    """The base protocol with the calibrated parameters set (validated like any protocol)."""
    pilot = base.to_dict()["pilot"]
    spread = values["pilot.spread"]
    setting: dict[str, object] = {}
    for name in pilot:
        mean = values.get(f"pilot.{name}", pilot[name][0]) if name in MEAN_SD else pilot[name][0]
        setting[f"pilot.{name}"] = [mean, spread * REFERENCE_CV[name] * mean]
    a, r = values["control.cbf_pole"], values["control.cbf_pole_ratio"]
    k2 = a * (1 + r)
    setting["control.cbf_k1"] = min(a * a * r, k2 * k2 / 4)  # (a double root, not round-off's)
    setting["control.cbf_k2"] = k2
    for key in ("trial.crash_speed_mps", "control.haptic_gain_n_per_mps2"):
        setting[key] = values[key]
    return cell_protocol(base, setting)


def study_seed(base_seed: int, phase: int, index: int) -> int:
    """The seed of design study (phase 0) or predictive study (phase 1) number index."""
    return streams.CALIBRATION_STUDIES.seed(base_seed, phase=phase, study=index)


def batch_numbers(
    base: Protocol, points: list[list[float]], seeds: list[int], participants: int = PARTICIPANTS
) -> list[dict]:
    """The paper's vector of one study per (unit-cube point, seed), as plain floats (a dask
    task)."""
    measures = list(TASK_MEASURES)
    conditions = list(base.condition_names)
    out = []
    for u, seed in zip(points, seeds, strict=True):
        protocol = protocol_at(base, values_at(np.asarray(u)))
        values, crashes = study_values(protocol, participants, seed, measures)
        numbers = study_numbers(values[None], crashes[None], conditions, measures)
        out.append({k: float(v[0]) for k, v in numbers.items()})
    return out


def prior_points(n: int, seed: int) -> np.ndarray:
    from scipy.stats import qmc

    return qmc.Sobol(len(PARAMETERS), scramble=True, seed=seed).random(n)


def design_points(n: int, seed: int) -> np.ndarray:
    from scipy.stats import qmc

    return qmc.LatinHypercube(len(PARAMETERS), seed=seed).random(n)


# ---- the run ---------------------------------------------------------------------------------
def _key(phase: str, k: int, u, seed: int, base: Protocol, participants: int) -> str:
    digest = hashlib.sha256(json.dumps([round(float(x), 12) for x in u]).encode()).hexdigest()
    return (f"{phase}{k}-n{participants}-s{seed}-u{digest[:12]}-{base.hash[:12]}-"
            f"{base.pilot_hash[:12]}")  # fmt: skip


def fly(
    base: Protocol,
    phase: str,
    points: np.ndarray,
    seeds: list[int],
    cache: Path,
    scheduler: str | None,
    workers: int | None,
    progress: Callable[[int, int], None] | None,
    security: Path | None,
    warn: Callable[[str], None] | None,
    participants: int = PARTICIPANTS,
) -> list[dict]:
    """Fly one study per (point, seed), kept in the cache; their numbers, in order."""
    meta = {
        _key(phase, k, u, s, base, participants): (k, u, s)
        for k, (u, s) in enumerate(zip(points, seeds, strict=True))
    }

    def record(key: str, numbers) -> dict:
        k, u, s = meta[key]
        return {"phase": phase, "index": k, "u": [float(x) for x in u], "seed": s,
                "numbers": numbers}  # fmt: skip

    def tasks(missing: list[str]) -> list[Task]:
        return [
            Task(tuple(keys), batch_numbers,
                 (base, [meta[k][1].tolist() for k in keys], [meta[k][2] for k in keys],
                  participants))
            for keys in batches(missing, workers, MAX_BATCH)
        ]  # fmt: skip

    kept = run_kept(list(meta), tasks, cache, record, scheduler, workers, progress,
                    valid=lambda r: "numbers" in r, security=security, warn=warn)  # fmt: skip
    return [kept[key]["numbers"] for key in meta]


def vectors(numbers: list[dict], names=CALIBRATED) -> np.ndarray:
    """(N, m) the calibrated numbers of N studies on their fitting scale."""
    return np.array([[transform(n, r[n]) for n in names] for r in numbers], dtype=float)


def run_calibration(
    base: Protocol,
    budget: int,
    out: Path,
    seed: int = 1,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    security: Path | None = None,
    warn: Callable[[str], None] | None = None,
    participants: int = PARTICIPANTS,
) -> dict:
    """Design, surrogate, posterior, predictive (see the module); writes calibration.json,
    posterior.csv, predictive.csv, predictive.json (the packaged form) and calibration.md
    under out; returns the calibration.json record. progress(phase, done, total).
    participants: per study (the paper's 12; fewer only to test the machinery)."""
    if budget < MIN_BUDGET:
        raise HsaStudyError(f"--budget must be at least {MIN_BUDGET} studies, got {budget}")
    check_scheduler(scheduler, security)
    out.mkdir(parents=True, exist_ok=True)
    cache = out / CACHE
    n_design = max(MIN_BUDGET // 2, round(budget * DESIGN_SHARE))
    n_pred = budget - n_design

    def tell(phase: str):
        return None if progress is None else (lambda d, t: progress(phase, d, t))

    U = design_points(n_design, seed)
    design = fly(base, "d", U, [study_seed(seed, 0, k) for k in range(n_design)], cache,
                 scheduler, workers, tell("design"), security, warn, participants)  # fmt: skip
    paper = {n.name: n.paper for n in paper_vector()}
    y_obs = np.array([transform(n, paper[n]) for n in CALIBRATED])
    surrogate = Surrogate.fit(U, vectors(design))
    prior = prior_points(PRIOR_DRAWS, seed)
    w = posterior_weights(surrogate, y_obs, prior)
    ess = effective_sample_size(w)
    posterior = []
    for i, p in enumerate(PARAMETERS):
        x = p.value(prior[:, i])
        q05, q50, q95 = weighted_quantile(x, w, [0.05, 0.5, 0.95])
        posterior.append({"parameter": p.name, "median": q50, "q05": q05, "q95": q95,
                          "prior_low": p.low, "prior_high": p.high, "unit": p.unit,
                          "why": p.why})  # fmt: skip
    rng = streams.CALIBRATION_DRAWS.generator(seed)
    picks = rng.choice(len(prior), size=n_pred, p=w) if n_pred else np.array([], int)
    predictive = fly(base, "p", prior[picks], [study_seed(seed, 1, k) for k in range(n_pred)],
                     cache, scheduler, workers, tell("predictive"), security, warn,
                     participants)  # fmt: skip
    numbers = []
    for n in paper_vector():
        sims = np.array([r[n.name] for r in predictive], dtype=float)
        q = np.quantile(sims, [0.05, 0.5, 0.95]) if len(sims) else [math.nan] * 3
        numbers.append({"number": n.name, "finding": n.finding, "paper": n.paper,
                        "p05": float(q[0]), "p50": float(q[1]), "p95": float(q[2]),
                        "percentile": percentile(n.paper, sims), "calibrated": n.name in CALIBRATED,
                        "by_construction": n.by_construction})  # fmt: skip
    median_u = np.array([weighted_quantile(prior[:, i], w, 0.5) for i in range(len(PARAMETERS))])
    result = {
        "budget": budget,
        "design_studies": n_design,
        "predictive_studies": n_pred,
        "seed": seed,
        "participants": participants,
        "base_protocol": base.hash,
        "surrogate": surrogate.degree,
        "effective_sample_size": ess,
        "posterior": posterior,
        "predictive": numbers,
        "sensitivity": sensitivity(surrogate, median_u, w, prior),
        "shipped": (setting := protocol_setting(base, values_at(median_u))),
    }
    atomic_write_text(out / "calibration.json", json_text(result))
    shipped = cell_protocol(base, setting)
    atomic_write_text(out / "predictive.json", json_text(packaging.packaged(result, shipped)))
    import pandas as pd

    atomic_write_text(out / "posterior.csv", pd.DataFrame(posterior).to_csv(index=False))
    atomic_write_text(out / "predictive.csv", pd.DataFrame(numbers).to_csv(index=False))
    atomic_write_text(out / "calibration.md", markdown(result))
    return result


def markdown(result: dict) -> str:
    """The tables of docs/calibration.md, from a calibration.json record."""
    lines = [
        f"Budget {result['budget']} studies: {result['design_studies']} design, "
        f"{result['predictive_studies']} posterior predictive; seed {result['seed']}; surrogate "
        f"mean {result['surrogate']}; effective posterior sample "
        f"{result['effective_sample_size']:.0f} of {PRIOR_DRAWS} prior draws.",
        "",
        "| parameter | prior | posterior median | 90 % interval | unit | why this range |",
        "|---|---|---|---|---|---|",
    ]
    for p in result["posterior"]:
        lines.append(f"| `{p['parameter']}` | {p['prior_low']:g} – {p['prior_high']:g} | "
                     f"{p['median']:.3g} | {p['q05']:.3g} – {p['q95']:.3g} | {p['unit']} | "
                     f"{p['why']} |")  # fmt: skip
    lines += ["", "| number | paper | posterior predictive 5 % – 50 % – 95 % | percentile of "
              "the paper's value | fitted | by construction |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    for n in result["predictive"]:
        lines.append(f"| {n['number']} | {n['paper']:g} | {n['p05']:.3g} – {n['p50']:.3g} – "
                     f"{n['p95']:.3g} | {n['percentile']:.0f} | "
                     f"{'yes' if n['calibrated'] else 'no'} | "
                     f"{'yes' if n['by_construction'] else 'no'} |")  # fmt: skip
    lines += ["", "Surrogate mean of each fitted number with one parameter at its posterior 5 % / "
              "50 % / 95 % point, the others at their medians:", "",
              "| parameter | values | " + " | ".join(CALIBRATED) + " |",
              "|---" * (len(CALIBRATED) + 2) + "|"]  # fmt: skip
    for name, s in result["sensitivity"].items():
        cells = [" / ".join(f"{v:.3g}" for v in s[n]) for n in CALIBRATED]
        values = " / ".join(f"{v:.3g}" for v in s["values"])
        lines.append(f"| `{name}` | {values} | " + " | ".join(cells) + " |")
    shipped = ", ".join(f"`{k}` = {json.dumps(v)}" for k, v in result["shipped"].items())
    lines += ["", f"Shipped (the posterior medians): {shipped}.", ""]
    return "\n".join(lines)


SHIPPED_DIGITS = 3  # significant digits of a shipped value (the posterior is far wider)


def _rounded(x: float) -> float:
    return float(f"{x:.{SHIPPED_DIGITS}g}")


def protocol_setting(base: Protocol, values: dict[str, float]) -> dict[str, object]:
    """The protocol keys and values the parameters set, each rounded to `SHIPPED_DIGITS`
    significant digits: what the shipped protocol file holds (and `predictive.json` records
    the hash of). k1 is rounded down where rounding would give complex roots (k1 > k2²/4)."""
    p = protocol_at(base, values).to_dict()
    keys = {"control": ("cbf_k1", "cbf_k2", "haptic_gain_n_per_mps2"),
            "trial": ("crash_speed_mps",), "pilot": tuple(p["pilot"])}  # fmt: skip
    out: dict[str, object] = {
        f"{s}.{k}": [_rounded(v) for v in p[s][k]] if isinstance(p[s][k], list)
        else _rounded(p[s][k])
        for s, names in keys.items() for k in names
    }  # fmt: skip
    k1, k2 = float(out["control.cbf_k1"]), float(out["control.cbf_k2"])  # type: ignore[arg-type]
    while k1 > k2 * k2 / 4:
        k1 = _rounded(k1 - 10 ** (math.floor(math.log10(k1)) - SHIPPED_DIGITS + 1))
    out["control.cbf_k1"] = k1
    return out


def sensitivity(surrogate: Surrogate, u: np.ndarray, w: np.ndarray, prior: np.ndarray) -> dict:
    """How each calibrated number's surrogate mean moves when one parameter goes from its
    posterior 5 % point to its 95 % point, the others at their posterior medians u (d,):
    {parameter: {"values": [at 5 %, 50 %, 95 %], number: [mean at each]}} (numbers on their own
    scale: counts, F, df)."""
    out = {}
    for i, p in enumerate(PARAMETERS):
        rows = np.repeat(u[None, :], 3, axis=0)
        rows[:, i] = weighted_quantile(prior[:, i], w, [0.05, 0.5, 0.95])
        mean = surrogate.mean(rows)
        out[p.name] = {
            "values": [float(p.value(x)) for x in rows[:, i]],
            **{n: [float(_untransform(n, v)) for v in mean[:, j]]
               for j, n in enumerate(CALIBRATED)},
        }  # fmt: skip
    return out


def _untransform(name: str, v: float) -> float:
    if name.startswith("failures_"):
        return max(v, 0.0) ** 2
    if name.startswith("F_"):
        return math.expm1(v)
    return v
