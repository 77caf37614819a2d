"""Re-simulate a logged trial from its recorded device input (own or another condition)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hsastudy.analysis.metrics import MetricsSummary
from hsastudy.engine.engines import make_engine
from hsastudy.engine.sim import fly
from hsastudy.errors import HsaStudyError
from hsastudy.inputs.recorded import RecordedInput
from hsastudy.logs.mcaplog import TrialLogWriter, read_trial
from hsastudy.records import Event, Tick
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.layout import Layout
from hsastudy.study.workspace import file_sha256


class _Positions:
    """A sink that keeps every tick's position."""

    def __init__(self):
        self.positions: list[tuple[float, float]] = []

    def tick(self, tick: Tick, extra: dict | None = None) -> None:
        self.positions.append(tick.pos_m)

    def event(self, event: Event) -> None:
        pass


def replay_log(path: Path, condition: str | None = None, output: Path | None = None) -> dict:
    """Replay `path`; returns {"ticks", "condition", "outcome", "own_condition", "identical",
    "positions"}.

    `identical` is True when every position equals the logged one bit for bit (only meaningful
    under the log's own condition).
    """
    log = read_trial(path)
    if not log.complete:
        raise HsaStudyError(
            f"{path}: the log is incomplete ({log.problem}); replaying a partial "
            "recording would give a different trial"
        )
    t = log.trial
    try:
        p = protocol_mod.from_dict(t["protocol"], source=f"{path} (embedded protocol)")
        layout = Layout.from_dict(t["layout"])
    except (KeyError, TypeError, ValueError) as exc:
        raise HsaStudyError(f"{path}: the trial header is malformed ({exc})") from None
    cond = condition or t["condition"]
    # the engine the log was flown with (logs of hsastudy 0.1: the reference engine)
    kind = t.get("engine", "reference")
    engine = make_engine(p, layout, p.condition(cond), dt_s=t["dt_s"], kind=kind)
    source = RecordedInput.from_log(log, t["dt_s"])
    kept = _Positions()
    if output is not None:
        if output.exists():
            raise HsaStudyError(f"{output} exists; nothing was overwritten")
        header = {
            **t,
            "condition": cond,
            "input": {
                "kind": "recorded",
                "replay_of_sha256": file_sha256(path),
                "original_condition": t["condition"],
            },
        }
        with TrialLogWriter(output, header, t["dt_s"], summarize=MetricsSummary()) as w:
            fly(engine, source, (w, kept))
    else:
        fly(engine, source, (kept,))
    positions = np.array(kept.positions).reshape(-1, 2)
    logged = log.ticks["pos_m"]
    identical = positions.shape == logged.shape and bool(
        (positions.view(np.uint64) == logged.view(np.uint64)).all()
    )
    return {
        "ticks": len(positions),
        "condition": cond,
        "outcome": engine.outcome,
        "own_condition": cond == t["condition"],
        "identical": identical,
        "positions": positions,
    }
