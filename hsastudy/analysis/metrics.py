"""Per-trial metrics from time-major tick arrays (pure: reads no file). SPEC §4.

A log written by the runner carries its metrics in a summary record (`MetricsSummary`,
computed from the very ticks it logs, when it closes), so `analyze` need not decode 2,000
ticks a log; the summary is used only in a whole, undamaged log (every CRC checked) and only
when it was computed by this very code (`metrics_code`), else the metrics are computed from
the ticks again (`stored_metrics`).

Only ticks of the trial proper count: from the first tick with a non-zero desired velocity
(the trial's start, paper) to the end; the ticks before it (t_s = 0, the participant not yet
moving) do not. Each tick stands for dt seconds of flight.

`trial_metrics` runs the compiled accumulator (`engine.kernel_metrics`) over the ticks, the same
code the synthetic trial loop adds its ticks to, so a logged and an unlogged trial are measured
alike; `reference_metrics` is the same definition in numpy, its test reference.
"""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path

import numpy as np

from hsastudy.engine import arrays, kernel_metrics
from hsastudy.errors import HsaStudyError
from hsastudy.logs.mcaplog import TrialLog
from hsastudy.study.workspace import plain
from hsastudy.vocab import FilterStatus

# The task measures the paper tests (SPEC §4), with their labels.
TASK_MEASURES = {
    "v_avg_mps": "V_avg (m/s)",
    "t_collision_s": "T_collision (s)",
    "disagreement": "Disagreement (m/s²)",
}
METRIC_UNITS = {
    "duration_s": "s",
    "v_avg_mps": "m/s",
    "t_collision_s": "s",
    "disagreement": "m/s²",
    "path_length_m": "m",
    "contacts": "count",
    "min_clearance_m": "m",
    "infeasible_ticks": "count",
    "ticks": "count",
    "t_wall_contact_s": "s",
    "wall_contacts": "count",
}

# The tick arrays trial_metrics reads (with the solver statuses): `read_trial(fields=...)`
# builds only these (a quarter of reading a log went to arrays nothing used).
METRIC_TICK_FIELDS = frozenset(
    {"t_s", "x2d_mps", "vel_mps", "pos_m", "contact", "wall_contact", "u_ref", "u_cbf"}
)


def trial_metrics(
    ticks: dict[str, np.ndarray],
    dt_s: float,
    solver_status: list[str],
    trees: np.ndarray | None = None,
    contact_radius_m: float | None = None,
    start_xy: tuple[float, float] | None = None,
) -> dict:
    """One metrics row from a trial's ticks, as `reference_metrics` defines it (its arguments
    too), computed by the compiled accumulator."""
    pos = np.ascontiguousarray(ticks["pos_m"], dtype=float).reshape(-1, 2)
    n = len(pos)
    contact = np.asarray(ticks["contact"], dtype=float).reshape(n)
    wall = np.asarray(ticks["wall_contact"], dtype=float) if "wall_contact" in ticks else None
    status = np.asarray(solver_status, dtype=object) if len(solver_status) else None
    no_trees = trees is None or not len(trees) or contact_radius_m is None
    start = start_xy if start_xy is not None else (pos[0] if n else (0.0, 0.0))
    out = kernel_metrics.metrics_of_ticks(
        np.ascontiguousarray(ticks["x2d_mps"], dtype=float).reshape(n, 2),
        pos,
        np.ascontiguousarray(ticks["vel_mps"], dtype=float).reshape(n, 2),
        np.ascontiguousarray(np.subtract(ticks["u_ref"], ticks["u_cbf"]), dtype=float).reshape(
            n, 2
        ),
        contact,
        np.zeros(n) if wall is None else wall.reshape(n),
        np.zeros(n) if status is None else (status == FilterStatus.INFEASIBLE).astype(float),
        float(dt_s),
        np.zeros((0, 2)) if no_trees else np.ascontiguousarray(trees, dtype=float).reshape(-1, 2),
        0.0 if contact_radius_m is None else float(contact_radius_m),
        float(start[0]),
        float(start[1]),
    )
    return arrays.METRICS.read(out)


def reference_metrics(
    ticks: dict[str, np.ndarray],
    dt_s: float,
    solver_status: list[str],
    trees: np.ndarray | None = None,
    contact_radius_m: float | None = None,
    start_xy: tuple[float, float] | None = None,
) -> dict:
    """One metrics row from a trial's ticks (arrays (n,) or (n, k) of `mcaplog.TICK_ARRAYS`).

    - duration_s: number of trial ticks × dt
    - v_avg_mps: time-average of |x2| over the trial
    - t_collision_s: time in contact with a trunk (the paper's obstacles; SPEC §4)
    - disagreement: ∫|u_ref − u_CBF| dt / duration (m/s²)
    - path_length_m: from where the UAV was when the trial started (start_xy, the layout's
      start, if it started on the first tick), contacts (contact onsets), min_clearance_m
      (trunk surface to UAV disc, needs `trees` and `contact_radius_m`, else NaN),
      infeasible_ticks; t_wall_contact_s and wall_contacts, the same for the arena's walls
      (logs of hsastudy 0.1 have no wall flag: their `contact` held walls too)
    """
    moving = np.flatnonzero((ticks["x2d_mps"] != 0).any(axis=1))
    first = int(moving[0]) if len(moving) else len(ticks["t_s"])
    on = np.arange(len(ticks["t_s"])) >= first
    n = int(on.sum())
    if n == 0:
        return {
            "duration_s": 0.0,
            "v_avg_mps": np.nan,
            "t_collision_s": 0.0,
            "disagreement": np.nan,
            "path_length_m": 0.0,
            "contacts": 0,
            "min_clearance_m": np.nan,
            "infeasible_ticks": 0,
            "ticks": 0,
            "t_wall_contact_s": 0.0,
            "wall_contacts": 0,
        }
    vel = ticks["vel_mps"][on]
    pos = ticks["pos_m"]
    before = pos[first - 1 : first] if first > 0 else np.reshape(start_xy or pos[0], (1, 2))
    track = np.vstack([before, pos[on]])
    contact = ticks["contact"][on].astype(bool)
    onsets = _onsets(contact)
    wall = ticks["wall_contact"][on].astype(bool) if "wall_contact" in ticks else contact & False
    dis = np.linalg.norm(ticks["u_ref"][on] - ticks["u_cbf"][on], axis=1)
    status = np.asarray(solver_status, dtype=object)[on] if len(solver_status) else np.array([])
    if trees is not None and len(trees) and contact_radius_m is not None:
        p = pos[on]
        d2 = ((p[:, None, :] - trees[None, :, :]) ** 2).sum(-1).min(axis=1)
        clearance = float(np.sqrt(d2.min()) - contact_radius_m)
    else:
        clearance = np.nan
    return {
        "duration_s": n * dt_s,
        "v_avg_mps": float(np.linalg.norm(vel, axis=1).mean()),
        "t_collision_s": float(contact.sum() * dt_s),
        "disagreement": float(dis.mean()),
        "path_length_m": float(np.linalg.norm(np.diff(track, axis=0), axis=1).sum()),
        "contacts": onsets,
        "min_clearance_m": clearance,
        "infeasible_ticks": int((status == FilterStatus.INFEASIBLE).sum()),
        "ticks": n,
        "t_wall_contact_s": float(wall.sum() * dt_s),
        "wall_contacts": _onsets(wall),
    }


def _onsets(flag: np.ndarray) -> int:
    """How many times a boolean (n,) turns on (counting an initial True)."""
    return int(np.count_nonzero(flag[1:] & ~flag[:-1]) + flag[0]) if len(flag) else 0


def log_metrics(log: TrialLog) -> dict:
    """The metrics row of a trial log (`trial_metrics` on its ticks and layout)."""
    t = log.trial
    try:
        lay = t["layout"]
        trees = np.asarray(lay["trees"], dtype=float).reshape(-1, 2)
        radius = lay["tree_radius_m"] + lay["uav_radius_m"]
        start = (float(lay["start"][0]), float(lay["start"][1]))
        dt = t["dt_s"]
    except (KeyError, TypeError, ValueError, IndexError):
        raise HsaStudyError(f"{log.path}: the /hsa/trial header is malformed") from None
    return trial_metrics(log.ticks, dt, log.solver_status, trees, radius, start)


SUMMARY_RECORD = "hsa.metrics"  # the name of the log's metadata record of its metrics


@functools.cache
def metrics_code() -> str:
    """The sha256 of the metrics code's source (this module, the compiled accumulator and the
    arrays' declaration): a summary is used only by the code that wrote it ("" where a source
    cannot be read: summaries are then never used)."""
    digest = hashlib.sha256()
    try:
        for module in (__file__, kernel_metrics.__file__, arrays.__file__):
            digest.update(Path(module).read_bytes())
    except OSError:
        return ""
    return digest.hexdigest()


class MetricsSummary:
    """`TrialLogWriter(summarize=...)`: the log's metrics row (`log_metrics`, JSON: NaN as
    null) and the code that computed it, as the log's last metadata record."""

    fields = METRIC_TICK_FIELDS

    def __call__(self, log: TrialLog) -> tuple[str, dict]:
        return SUMMARY_RECORD, {"code": metrics_code(), "metrics": plain(log_metrics(log))}


def stored_metrics(log: TrialLog) -> dict | None:
    """The metrics row a log's summary holds (as `plain(log_metrics(log))` from its ticks), or
    None where it must be computed from the ticks: a log that is not whole or was changed
    after writing, without a summary, or with one of other metrics code."""
    record = log.metadata.get(SUMMARY_RECORD)
    if not log.complete or log.corrupt or not isinstance(record, dict):
        return None
    code, metrics = record.get("code"), record.get("metrics")
    if not code or code != metrics_code() or not isinstance(metrics, dict):
        return None
    return json.loads(json.dumps(metrics))  # (a copy of plain JSON data)
