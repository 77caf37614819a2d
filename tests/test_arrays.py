"""The compiled engine's arrays, each declared once (`engine.arrays`): their fields by name, the
Tick and the metrics row read from them by name, and no kernel run from numba's cache with the
indices of another declaration."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from hsastudy.analysis.metrics import METRIC_UNITS, reference_metrics
from hsastudy.engine import arrays, sim
from hsastudy.records import TICK_FIELDS


@pytest.mark.parametrize("layout", arrays.LAYOUTS, ids=lambda a: a.title)
def test_every_field_has_its_own_slots_in_declared_order(layout):
    at = 0
    for slot in layout.slots:
        assert layout[slot.name] == at
        at += slot.width
    assert layout.size == at and len(set(layout.names)) == len(layout.names)
    values = {s.name: np.arange(s.width) + 10.0 * i for i, s in enumerate(layout.slots)}
    packed = layout.pack(**values)
    assert packed.shape == (layout.size,)
    for name, value in values.items():
        assert np.array_equal(packed[layout[name] : layout[name] + len(value)], value)


def test_an_array_is_packed_with_every_field_and_no_other():
    layout = arrays.FILTER_PARAMS
    values = dict.fromkeys(layout.names, 1.0)
    with pytest.raises(KeyError, match="guard"):
        layout.pack(**{k: v for k, v in values.items() if k != "guard"})
    with pytest.raises(KeyError, match="kv"):
        layout.pack(**values, kv=1.0)
    with pytest.raises(ValueError, match="twice"):
        arrays.ArrayLayout("t", arrays.Slot("a"), arrays.Slot("a"))


def test_the_engine_params_start_with_the_filters():
    """`kernel_filter` reads the engine's parameters as its own: the same fields first."""
    n = arrays.FILTER_PARAMS.size
    assert arrays.ENGINE_PARAMS.slots[:n] == arrays.FILTER_PARAMS.slots


def test_a_tick_is_the_engines_outputs_by_name():
    """Every Tick field but the sample's and the inspected order is an output of the compiled
    step, of the Tick's width (a Tick field without an output would fail `Engine.step`)."""
    by_name = {f.name: f for f in TICK_FIELDS}
    assert set(by_name) - set(sim.TICK_OUTPUTS) == {"stylus_m", "buttons", "inspected"}
    for name in sim.TICK_OUTPUTS:
        assert arrays.ENGINE_OUTPUT.width(name) == by_name[name].width, name


def test_the_metrics_are_the_rows_fields_in_its_order():
    ticks = {k: np.zeros((0, 2)) for k in ("x2d_mps", "pos_m", "vel_mps", "u_ref", "u_cbf")}
    ticks |= {"t_s": np.zeros(0), "contact": np.zeros(0)}
    row = reference_metrics(ticks, 0.01, [])
    assert arrays.METRICS.names == tuple(row) == tuple(METRIC_UNITS)


KERNEL = """
from numba import njit
from hsastudy.engine import arrays
ES_PX = arrays.ENGINE_STATE["px"]
_LAYOUT_FINGERPRINT = arrays.FINGERPRINT
@njit(cache=True)
def _compiled_fingerprint():
    return _LAYOUT_FINGERPRINT
@njit(cache=True)
def px_index():
    return ES_PX
"""
REORDER = """
from hsastudy.engine import arrays as A
A.ENGINE_STATE = A.ArrayLayout("engine state", *reversed(A.ENGINE_STATE.slots))
A.FINGERPRINT = A.fingerprint((A.ENGINE_STATE,))
"""


def _px_indices(folder, reorder: bool) -> list[int]:
    """ES_PX as the unguarded and the guarded kernel return it, in a new process."""
    code = (REORDER if reorder else "") + "import guarded, unguarded; "
    code += "print(unguarded.px_index(), guarded.px_index())"
    out = subprocess.run([sys.executable, "-c", code], cwd=folder, capture_output=True,
                         text=True, check=True)  # fmt: skip
    return [int(v) for v in out.stdout.split()]


def test_a_kernel_compiled_with_another_declaration_is_not_run_from_the_cache(tmp_path):
    """numba caches on the kernel's own file: a reordered declaration alone leaves the old index
    in the cache (shown unguarded), and `check_compiled` drops it."""
    guard = "\narrays.check_compiled(globals(), _compiled_fingerprint)\n"
    (tmp_path / "unguarded.py").write_text(textwrap.dedent(KERNEL))
    (tmp_path / "guarded.py").write_text(textwrap.dedent(KERNEL) + guard)
    assert _px_indices(tmp_path, reorder=False) == [0, 0]  # compiled, cached
    # reordered: the unguarded kernel runs its stale cache (the hazard is real), the guarded not
    assert _px_indices(tmp_path, reorder=True) == [0, arrays.ENGINE_STATE.size - 1]


FLIGHTS = """
import hashlib, json, sys
from hsastudy.engine import sim
from hsastudy.batch.simulate import fly_trial
from hsastudy.inputs.pilot import SyntheticPilot, draw_skill
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.layout import generate_layout
from tests.helpers import PROTOCOL_PATH

class Ticks:
    def __init__(self):
        self.digest = hashlib.sha256()
    def tick(self, tick, extra=None):
        self.digest.update(repr(tick).encode())
    def event(self, event):
        self.digest.update(repr(event).encode())

p = protocol_mod.load(PROTOCOL_PATH)
out = []
for seed in (100, 101):
    layout, skill = generate_layout(seed, p), draw_skill(p, seed)
    for cond in ("NA", "HSA"):
        row = fly_trial(p, layout, p.condition(cond), skill, seed)
        ticks = Ticks()
        engine = sim.Engine(p, layout, p.condition(cond))
        sim.fly(engine, SyntheticPilot(p, layout, skill, seed), (ticks,))
        out.append([repr(sorted(row.items())), ticks.digest.hexdigest()])
print(json.dumps(out))
"""
REVERSED = """
from hsastudy.engine import arrays as A
def flipped(layout, base=None):
    own = layout.slots[len(base.slots) if base else 0:]
    return A.ArrayLayout(layout.title, *reversed(own), base=base)
A.FILTER_PARAMS = flipped(A.FILTER_PARAMS)
A.ENGINE_PARAMS = flipped(A.ENGINE_PARAMS, A.FILTER_PARAMS)
for name in ("ENGINE_STATE", "ENGINE_OUTPUT", "PILOT_STATE", "PILOT_PARAMS", "METRICS_ACC",
             "METRICS"):
    setattr(A, name, flipped(getattr(A, name)))
A.FINGERPRINT = A.fingerprint([getattr(A, n) for n in ("FILTER_PARAMS", "ENGINE_PARAMS",
    "ENGINE_STATE", "ENGINE_OUTPUT", "PILOT_STATE", "PILOT_PARAMS", "METRICS_ACC", "METRICS")])
"""


@pytest.mark.slow
def test_every_array_declared_in_reverse_flies_the_same_trials_bit_for_bit(tmp_path):
    """Each kernel compiled afresh (a cache of its own) with every declaration reversed: the
    same ticks, events and metrics rows as the shipped order, bit for bit (a row's keys come
    in the declared order: `test_the_metrics_are_the_rows_fields_in_its_order` pins it)."""
    import json
    import os
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    results = []
    for prefix, cache in (("", tmp_path / "shipped"), (REVERSED, tmp_path / "reversed")):
        env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
        out = subprocess.run([sys.executable, "-c", prefix + FLIGHTS], cwd=root, env=env,
                             capture_output=True, text=True, check=True)  # fmt: skip
        results.append(json.loads(out.stdout))
    assert results[0] == results[1] and len(results[0]) == 4


def test_the_fingerprint_changes_with_any_field_or_any_kernels_source(tmp_path):
    """A kernel is compiled with the code of the kernels it calls (numba caches it on its own
    file only): an edit of any kernel file, or of any declaration, is a new fingerprint."""
    sources = [tmp_path / name for name in ("a.py", "b.py")]
    for path in sources:
        path.write_text("def f():\n    return 1\n")
    first = arrays.fingerprint(arrays.LAYOUTS, sources)
    assert arrays.fingerprint(arrays.LAYOUTS, sources) == first
    sources[1].write_text("def f():\n    return 2\n")
    assert arrays.fingerprint(arrays.LAYOUTS, sources) != first
    state = arrays.PILOT_STATE
    wider = arrays.ArrayLayout(state.title, *state.slots[:-1], arrays.Slot("force", 3))
    layouts = [wider if a is state else a for a in arrays.LAYOUTS]
    assert arrays.fingerprint(layouts, sources) != arrays.fingerprint(arrays.LAYOUTS, sources)
    engine = arrays.KERNEL_SOURCES[0].parent  # every compiled module of the engine is a source
    assert {p.name for p in arrays.KERNEL_SOURCES} == {p.name for p in engine.glob("kernel*.py")}
