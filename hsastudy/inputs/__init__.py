"""Input sources: where the stylus samples of a trial come from (one interface).

An input source gives the engine one `records.Sample` per tick and feels the force the engine
sends back; `sim.InputSource` declares every member the trial loop uses, and `SourceBase` gives
the optional ones their defaults. Implementations: `recorded` (CSV or a trial log), `pilot`
(synthetic participant), `live` (a device bridge over UDP).
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext

from hsastudy.engine.sim import InputSource
from hsastudy.inputs.deadline import Deadline
from hsastudy.records import INSPECT, KEY_INSPECT, Sample

__all__ = ["InputSource", "KeyboardInspect", "Paced", "SourceBase", "Wrapped"]


class SourceBase:
    """Defaults for a source that adds nothing to the ticks, has no link and needs no pacing."""

    kind = "base"

    def tick_extra(self) -> dict | None:
        return None

    def link_summary(self) -> dict | None:
        return None

    def pacing(self) -> AbstractContextManager:
        return nullcontext()


class Wrapped:
    """A source around another: every member is the wrapped source's unless overridden."""

    def __init__(self, source: InputSource):
        self.source = source
        self.kind = source.kind

    def describe(self) -> dict:
        return self.source.describe()

    def next_sample(self, engine):
        return self.source.next_sample(engine)

    def feel(self, force_n) -> None:
        self.source.feel(force_n)

    def tick_extra(self) -> dict | None:
        return self.source.tick_extra()

    def link_summary(self) -> dict | None:
        return self.source.link_summary()

    def pacing(self) -> AbstractContextManager:
        return self.source.pacing()


class Paced(Wrapped):
    """A recorded or synthetic source flown at wall-clock pace (`run --realtime`: rehearsals,
    demonstrations, a live Foxglove view): tick k is not run before k·dt_s after the first.
    Its log says it was paced."""

    def __init__(self, source: InputSource, dt_s: float):
        super().__init__(source)
        self.dt_s = dt_s
        self.clock = Deadline(dt_s)

    def describe(self) -> dict:
        return {**self.source.describe(), "paced": "wall clock"}

    def next_sample(self, engine):
        self.clock.wait()
        return self.source.next_sample(engine)


class KeyboardInspect(Wrapped):
    """A live source whose inspect button is also the participant's space bar (the paper's
    key): while the key is held, or once for a press shorter than a tick, the sample carries
    the inspect bit and `records.KEY_INSPECT`, so the tick logs it as the stylus button would
    and the inspect event says it came from the keyboard.

    keys: () -> (presses so far, held now), read once a tick (the view's `status` slots).
    """

    def __init__(self, source: InputSource, keys):
        super().__init__(source)
        self.keys = keys
        self._seen = keys()[0]

    def next_sample(self, engine):
        sample = self.source.next_sample(engine)
        presses, held = self.keys()
        if presses != self._seen or held:
            self._seen = presses
            if isinstance(sample, Sample):
                sample = Sample(sample.x_m, sample.y_m, sample.z_m,
                                sample.buttons | INSPECT | KEY_INSPECT)  # fmt: skip
        return sample
