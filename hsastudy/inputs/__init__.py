"""Input sources: where the stylus samples of a trial come from (one interface).

An input source gives the engine one `records.Sample` per tick and feels the force the engine
sends back; `sim.InputSource` declares every member the trial loop uses, and `SourceBase` gives
the optional ones their defaults. Implementations: `recorded` (CSV or a trial log), `pilot`
(synthetic participant), `live` (a device bridge over UDP).
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext

from ..sim import InputSource

__all__ = ["InputSource", "SourceBase"]


class SourceBase:
    """Defaults for a source that adds nothing to the ticks, has no link and needs no pacing."""

    kind = "base"

    def tick_extra(self) -> dict | None:
        return None

    def link_summary(self) -> dict | None:
        return None

    def pacing(self) -> AbstractContextManager:
        return nullcontext()
