"""The codebook of the open data package (`export`): every column's unit, meaning and source.

Pure data. A column the export writes must be here: an export with an undocumented column
is refused (so a new column cannot leave unexplained). Tick columns come from the log's own
field table (`records.TICK_FIELDS`), so the log and the package describe them once.
"""

from __future__ import annotations

from hsastudy.records import TICK_EXTRAS, TICK_FIELDS
from hsastudy.vocab import AttemptStatus, Outcome

_FINAL = ", ".join(o.value for o in Outcome if o.final)

ANALYZE = "hsastudy analyze"
SURVEY = "hsastudy survey (the participant's answer)"
LOG = "the trial's MCAP log"

# column -> (unit, meaning, source); "" = no unit
KIND = ("", "the participant's kind: real (a person) or synthetic (a simulated pilot)", "schedule")
_ID = {
    "participant": ("", "pseudonymous participant id (P.. real, S.. synthetic)", "schedule"),
    "kind": KIND,
    "condition": ("", "teleoperation condition (NA, HSC, SA, HSA: paper, Table I)", "schedule"),
}
TABLES: dict[str, dict[str, tuple[str, str, str]]] = {
    "trials": {
        **_ID,
        "block": ("", "block of the condition in the participant's order (1-based)", "schedule"),
        "trial": ("", "trial index in the participant's schedule (1-based)", "schedule"),
        "attempt": ("", "attempt of the trial (1 = first; more after a re-run)", "file name"),
        "outcome": ("", f"{_FINAL} (empty: the attempt did not end)", LOG),
        "status": ("", f"the attempt's status: {', '.join(AttemptStatus)}", ANALYZE),
        "used": ("", "whether the analysis uses this attempt (the latest complete one)", ANALYZE),
        "reason": ("", "why the attempt is not used (empty when it is)", ANALYZE),
        "duration_s": ("s", "trial time from the start to the end", LOG),
        "v_avg_mps": ("m/s", "V_avg: time-average of the UAV's speed", ANALYZE),
        "t_collision_s": ("s", "T_collision: total time in contact with a trunk", ANALYZE),
        "disagreement": ("m/s²", "time-average of |u_ref − u_CBF|", ANALYZE),
        "path_length_m": ("m", "length of the UAV's path", ANALYZE),
        "contacts": ("", "number of trunk contacts", ANALYZE),
        "min_clearance_m": ("m", "smallest gap between the UAV's disc and a trunk", ANALYZE),
        "infeasible_ticks": ("", "ticks on which the safety filter was infeasible", ANALYZE),
        "t_wall_contact_s": ("s", "total time in contact with an arena wall", ANALYZE),
        "wall_contacts": ("", "number of arena-wall contacts", ANALYZE),
        "protocol_hash": ("", "sha256 of the protocol the trial was flown under", LOG),
        "sha256": ("", "sha256 of the trial's log file", ANALYZE),
        "file": ("", "the log's path under participants/ (logs/ in this package)", ANALYZE),
    },
    "means": {
        **_ID,
        "measure": ("", "task metric: v_avg_mps, t_collision_s or disagreement", ANALYZE),
        "value": ("the measure's", "mean over the participant's successful trials", ANALYZE),
        "n_trials": ("", "successful trials averaged", ANALYZE),
    },
    "failures": {
        "participant": ("", "pseudonymous participant id, or 'all'", ANALYZE),
        "kind": ("", "the participant's kind (real, synthetic), or what 'all' pools", ANALYZE),
        "condition": _ID["condition"],
        "trials": ("", "trials used", ANALYZE),
        "failures": ("", "trials that ended in a crash", ANALYZE),
        "timeouts": ("", "trials that ended by time-out", ANALYZE),
    },
    "tlx": {
        **_ID,
        "scale": ("", "NASA-TLX subscale (raw, unweighted)", SURVEY),
        "value": ("0-100", "rating", SURVEY),
    },
    "post": {
        **_ID,
        "question": ("", "post-condition question Q1-Q6 (texts in datapackage.json)", SURVEY),
        "value": ("0-100", "rating; empty for Q6: did not feel any feedback", SURVEY),
    },
    "rankings": {
        "participant": _ID["participant"],
        "kind": KIND,
        "criterion": ("", "ranking criterion (favourite, awareness, ...)", SURVEY),
        "condition": _ID["condition"],
        "score": ("points", "4 = ranked best ... 1 = worst", SURVEY),
    },
    "demographics": {
        "participant": _ID["participant"],
        "kind": KIND,
        "age": ("years", "age as given at `participant add`", "participant.json"),
        "sex": ("", "sex as given at `participant add`", "participant.json"),
        "handedness": ("", "handedness as given at `participant add`", "participant.json"),
    },
    "codebook": {
        "table": ("", "the table of the column", "hsastudy export"),
        "column": ("", "the column", "hsastudy export"),
        "type": ("", "Table Schema type", "hsastudy export"),
        "unit": ("", "unit (empty: none)", "hsastudy export"),
        "meaning": ("", "what the column holds", "hsastudy export"),
        "source": ("", "where the value comes from", "hsastudy export"),
    },
}

_UNITS = (("_mps2", "m/s²"), ("_mps", "m/s"), ("_rad", "rad"), ("_m", "m"), ("_n", "N"),
          ("_s", "s"), ("u_", "m/s²"))  # fmt: skip
AXES = "xyz"


def _unit(name: str) -> str:
    for suffix, unit in _UNITS:
        if name.endswith(suffix) or (suffix == "u_" and name.startswith(suffix)):
            return unit
    return ""


def tick_columns() -> dict[str, tuple[str, str, str]]:
    """The tick table's columns: who and which trial, then every tick field (vectors one column
    per axis: pos_m_x, pos_m_y, ...)."""
    out = {
        **{k: TABLES["trials"][k] for k in ("participant", "condition", "block", "trial",
                                            "attempt", "used")},
    }  # fmt: skip
    for f in (*TICK_FIELDS, *TICK_EXTRAS):
        if f.name == "inspected":
            out["n_inspected"] = ("", "targets inspected so far", LOG)
            continue
        for axis in AXES[: f.width] if f.width > 1 else [""]:
            name = f"{f.name}_{axis}" if axis else f.name
            out[name] = (_unit(f.name), f.description, LOG)
    return out


TABLES["ticks"] = tick_columns()
