"""Input sources: where the stylus samples of a trial come from (one interface).

An input source gives the engine one `sim.Sample` per tick and feels the force the engine sends
back. Implementations: `recorded` (CSV or a trial log), `pilot` (synthetic participant).
"""

from __future__ import annotations

from typing import Protocol as _Protocol

from ..sim import Engine, Sample


class InputSource(_Protocol):
    kind: str  # "recorded" | "synthetic" | "live"

    def describe(self) -> dict:
        """What the log records about this input (no personal data)."""

    def next_sample(self, engine: Engine) -> Sample | None:
        """The sample for the tick about to run, or None when the input has ended."""

    def feel(self, force_n: tuple[float, float, float]) -> None:
        """The force (device frame, N) the engine sends to the stylus after this tick."""
