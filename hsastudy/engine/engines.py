"""Which engine flies a trial: the compiled one, or the pure-Python reference."""

from __future__ import annotations

from hsastudy.engine.reference import ReferenceEngine
from hsastudy.engine.sim import Engine
from hsastudy.study.layout import Layout
from hsastudy.study.protocol import Condition, Protocol


def make_engine(
    protocol: Protocol,
    layout: Layout,
    condition: Condition,
    filter_kind: str | None = None,
    plant: str | None = None,
    dt_s: float | None = None,
    kind: str = "compiled",
):
    """The engine of a trial: compiled (the default), or the reference one (kind="reference",
    and always for the OSQP filter, which runs in Python)."""
    if kind == "compiled" and (filter_kind or protocol.control.filter) == "exact":
        return Engine(protocol, layout, condition, filter_kind, plant, dt_s)
    return ReferenceEngine(protocol, layout, condition, filter_kind, plant, dt_s)
