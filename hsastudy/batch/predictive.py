"""The packaged posterior predictive (`hsastudy/paper_predictive.json`) and what it was computed
for.

A posterior predictive describes whole synthetic studies flown by one engine, one pilot model and
one protocol; it goes stale as soon as any of them changes (the previous one did: it was computed
before later engine changes and kept being shown). So the packaged file records, under
`computed_for` (`replication.COMPUTED_FOR_KEYS`):

- `protocol`, `pilot`: the shipped protocol's hash and pilot hash (`Protocol.hash`, `pilot_hash`),
  the protocol the calibration's posterior medians make (`calibrate.protocol_setting`);
- `engine`: `engine_fingerprint` of that protocol, a digest of a short deterministic simulation
  (one synthetic participant's 16 trials): it changes when the engine, the filter, the pilot's
  code or the random streams change what a trial does, and not for a comment or a faster layout;
- `hsastudy`: the package version (information only).

`check(protocol)` compares a protocol (and today's engine) with it: `analysis.replication` then
leaves the posterior-predictive columns empty and says why. No terminal I/O.
"""

from __future__ import annotations

import hashlib
import json

from hsastudy import __version__
from hsastudy.analysis.replication import Predictive, predictive_for
from hsastudy.batch.simulate import fly_participant
from hsastudy.study.protocol import Protocol

FINGERPRINT_SEED = 2021  # the study seed of the fingerprint's one participant (fixed)
FINGERPRINT_METRICS = ("duration_s", "v_avg_mps", "t_collision_s", "disagreement",
                       "min_clearance_m")  # fmt: skip


def engine_fingerprint(protocol: Protocol) -> str:
    """16 hex digits of sha256 over synthetic participant S01's trials at this protocol (study
    seed `FINGERPRINT_SEED`): condition, outcome, ticks, contacts and the task metrics to 6
    significant digits (a trial that changes at all changes its ticks or its metrics; a few
    ulps of a compiler's reordering do not)."""
    rows = fly_participant(protocol, "S01", 0, FINGERPRINT_SEED)
    canonical = [
        [str(r["condition"]), str(r["outcome"]), int(r["ticks"]), int(r["contacts"]),
         *(f"{float(r[m]):.6g}" for m in FINGERPRINT_METRICS)]
        for r in rows
    ]  # fmt: skip
    return hashlib.sha256(json.dumps(canonical).encode()).hexdigest()[:16]


def computed_for(protocol: Protocol) -> dict[str, str]:
    """What a predictive flown for this protocol on today's engine records."""
    return {"protocol": protocol.hash, "pilot": protocol.pilot_hash,
            "engine": engine_fingerprint(protocol), "hsastudy": __version__}  # fmt: skip


def packaged(result: dict, shipped: Protocol) -> dict:
    """The posterior-predictive summary `replication.csv` reads (hsastudy/paper_predictive.json)
    from a calibration.json record, stamped with what it was computed for (`computed_for` of
    the shipped protocol)."""
    return {
        "note": "the posterior predictive of whole 12-participant studies (hsastudy calibrate)",
        "computed_for": computed_for(shipped),
        "budget": result["budget"],
        "predictive_studies": result["predictive_studies"],
        "seed": result["seed"],
        "numbers": {
            r["number"]: {k: r[k] for k in ("paper", "p05", "p50", "p95", "percentile")}
            for r in result["predictive"]
        },  # fmt: skip
    }


def check(protocol: Protocol) -> Predictive:
    """The shipped predictive as it applies to a study flown with this protocol on today's
    engine: its numbers, or none and the reason (another protocol, pilot or engine)."""
    return predictive_for([protocol.hash], protocol.pilot_hash, engine_fingerprint(protocol))
