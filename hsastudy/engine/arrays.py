"""The compiled engine's flat arrays, each declared once: which slot holds which value.

numba's functions take flat float64 arrays (the engine's state, its parameters, a tick's outputs,
the pilot's state and parameters, the metrics). Each array's fields are declared here, by name
and width, in order; the kernels' index constants are read from these declarations by name
(`ENGINE_STATE["px"]`), the arrays are filled by name (`pack`) and read back by name (`read`),
so reordering or adding a field moves every index with it, and a name that is not declared
fails at import. Names follow what they mirror: the engine state's those of
`reference.ReferenceEngine`, a tick's outputs `records.Tick`'s fields, the metrics'
`analysis.metrics` row keys.

numba caches a compiled function keyed on its own source file alone: a kernel compiled with an
older declaration would load from the cache with the old indices frozen in, and a kernel that
calls one of another file (`kernel_pilot.fly_synthetic` calls `kernel.engine_step`, which calls
`kernel_filter.exact_filter`) keeps the callee's old code after that file changes. So each
kernel module calls `check_compiled` at import, which finds either case by `FINGERPRINT` (of the
declarations and of every kernel file's source) and drops the module's cache. Plain Python: no
numba here.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from hsastudy.vocab import OUTCOME_BY_CODE, STATUS_BY_CODE


@dataclass(frozen=True, slots=True)
class Slot:
    """One field of a flat array: its name, its width (1: a scalar, k: k consecutive values),
    what it holds (units), and what `ArrayLayout.read` turns it into: float (default), "int",
    "bool" (non-zero), or a tuple of the values its integer codes stand for (`vocab`)."""

    name: str
    width: int = 1
    description: str = ""
    kind: str | tuple = "float"


class ArrayLayout:
    """The fields of one flat float64 array, in order (after those of `base`, if given)."""

    def __init__(self, title: str, *slots: Slot, base: ArrayLayout | None = None):
        self.title = title
        self.slots: tuple[Slot, ...] = (base.slots if base else ()) + slots
        self.offsets: dict[str, int] = {}
        self._slot = {slot.name: slot for slot in self.slots}
        at = 0
        for slot in self.slots:
            if slot.name in self.offsets:
                raise ValueError(f"{title}: {slot.name} declared twice")
            self.offsets[slot.name] = at
            at += slot.width
        self.size = at
        self._every = self.reader(*self.offsets)

    def __getitem__(self, name: str) -> int:
        """The index of field `name` (its first value)."""
        try:
            return self.offsets[name]
        except KeyError:
            raise KeyError(f"{self.title} has no field {name!r}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.offsets

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.slots)

    def width(self, name: str) -> int:
        self[name]  # (a clear error for a name not declared)
        return self._slot[name].width

    def pack(self, **values) -> np.ndarray:
        """A new array (size,) with every field given by name (each exactly once)."""
        missing = set(self.offsets) - set(values)
        if missing:
            raise KeyError(f"{self.title}: no value for {sorted(missing)}")
        a = np.zeros(self.size)
        self.write(a, **values)
        return a

    def write(self, a: np.ndarray, **values) -> None:
        """Put the named fields' values into a (a scalar, or width values)."""
        for name, value in values.items():
            i, w = self[name], self.width(name)
            a[i : i + w] = value

    def read(self, a: Sequence[float] | np.ndarray) -> dict:
        """Every field of a by name: a scalar as its kind, a wider field as a tuple of floats."""
        vals = a.tolist() if isinstance(a, np.ndarray) else list(a)
        return dict(zip(self.offsets, self._every(vals), strict=True))

    def reader(self, *names: str) -> Callable[[list[float]], tuple]:
        """A function of the array's values (`a.tolist()`) giving the named fields' values in
        that order, each as `read` gives it; generated code (a tick's outputs are read every
        tick: a loop over the fields made `sim.Engine.step` twice as slow, measured)."""
        return self._generated(f"return ({''.join(self._value(n) + ', ' for n in names)})")

    def builder(self, record: type, *given: str) -> Callable:
        """A function (values, *given) -> a `record` (a dataclass) whose fields are the array's
        fields of the same names, from its values (`a.tolist()`), and the arguments named in
        `given`; generated code, as `reader` (the record's fields passed in its order)."""
        args = [n if n in given else self._value(n) for n in (f.name for f in fields(record))]
        return self._generated(f"return make({', '.join(args)})", given, make=record)

    def _value(self, name: str) -> str:
        i, w, kind = self[name], self.width(name), self._slot[name].kind
        if w > 1:
            return "(" + "".join(f"v[{i + k}], " for k in range(w)) + ")"
        if isinstance(kind, tuple):
            return f"codes_{name}[int(v[{i}])]"
        return {"float": f"v[{i}]", "int": f"int(v[{i}])", "bool": f"v[{i}] != 0.0"}[kind]

    def _generated(self, body: str, args: Sequence[str] = (), **names) -> Callable:
        codes = {f"codes_{s.name}": s.kind for s in self.slots if isinstance(s.kind, tuple)}
        namespace = codes | names
        exec(f"def generated(v, {', '.join(args)}):\n    {body}\n", namespace)  # noqa: S102
        return namespace["generated"]

    def signature(self) -> str:
        return f"{self.title}:" + ",".join(f"{s.name}/{s.width}" for s in self.slots)


S = Slot

# ---- the safety filter's parameters (the first fields of the engine's too) --------------------
FILTER_PARAMS = ArrayLayout(
    "filter parameters",
    S("k1", description="CBF gain k1 (1/s²)"),
    S("k2", description="CBF gain k2 (1/s)"),
    S("dt", description="control period (s)"),
    S("r", description="barrier radius: trunk + UAV + margin (m)"),
    S("zoh", description="1: sampled-data (zero-order hold) constraints, 0: continuous"),
    S("accel", description="the brake's largest deceleration (m/s²)"),
    S("guard", description="the barrier's guard band (m)"),
    S("check", description="1: check each answer over the tick, brake if it fails"),
)

# ---- the engine: state, parameters, a tick's outputs ------------------------------------------
ENGINE_STATE = ArrayLayout(
    "engine state",
    S("px"), S("py"), S("vx"), S("vy"),  # m, m/s, world frame
    S("ax"), S("ay"),  # the lag plant's acceleration (m/s²)
    S("yaw"),  # rad
    S("tick_index", description="ticks stepped"),
    S("start_tick", description="the tick the trial started at, -1 before"),
    S("in_contact", kind="bool"),
    S("outcome", kind=OUTCOME_BY_CODE),
    S("n_inspected", kind="int", description="targets inspected (their order: insp)"),
    S("at_wall", kind="bool"),
)  # fmt: skip

ENGINE_PARAMS = ArrayLayout(
    "engine parameters",
    S("kv", description="stylus gain (1/s)"),
    S("dead_zone", description="stylus dead-zone radius (m)"),
    S("speed_limit", description="desired speed cap (m/s)"),
    S("yaw_rate", description="yaw rate of a held button (rad/s)"),
    S("restoring", description="restoring force outside the dead-zone (N)"),
    S("haptic", description="1: the condition has the haptic force"),
    S("command_cbf", description="1: the UAV gets u_cbf, 0: u_ref"),
    S("kf", description="haptic gain (N per m/s²)"),
    S("force_limit", description="the device's force limit (N)"),
    S("lag", description="1: first-order lag plant, 0: ideal"),
    S("lag_tau", description="the lag's time constant (s)"),
    S("r_contact", description="trunk + UAV radius (m)"),
    S("arena_w"), S("arena_h"),  # m
    S("r_uav", description="UAV radius (m)"),
    S("crash_speed", description="inward speed above which a trunk contact crashes (m/s)"),
    S("timeout_s", description="trial time-out (s)"),
    S("inspect_radius", description="inspection radius (m)"),
    S("tau", description="velocity tracker's time constant (s)"),
    base=FILTER_PARAMS,
)  # fmt: skip

# A tick's outputs: `records.Tick`'s fields of the same names, then what the tick's events need.
ENGINE_OUTPUT = ArrayLayout(
    "engine outputs",
    S("t_s"), S("x2d_mps", 2), S("pos_m", 2), S("vel_mps", 2), S("yaw_rad"),
    S("u_ref", 2), S("u_cbf", 2), S("u_applied", 2), S("force_n", 3), S("h_min"),
    S("active", kind="int"), S("contact", kind="bool"), S("solver_status", kind=STATUS_BY_CODE),
    S("wall_contact", kind="bool"),
    S("started_now", kind="bool"), S("contact_began", kind="bool"),
    S("contact_ended", kind="bool"),
    S("crash_speed", description="inward speed of a crash (m/s), -1: none"),
    S("inspected_now", kind="int", description="target inspected this tick, -1: none"),
    S("outcome", kind=OUTCOME_BY_CODE),
    S("wall_began", kind="bool"), S("wall_ended", kind="bool"),
)  # fmt: skip

# ---- the synthetic pilot ----------------------------------------------------------------------
PILOT_STATE = ArrayLayout(
    "pilot state",
    S("leg", description="the route's leg flown"),
    S("k", description="samples given"),
    S("noise", 2, "motor noise x, z (m)"),
    S("arm", 4, "the arm's deflection x, z (m) and their rates (m/s)"),
    S("force", 2, "the force felt, device x and z (N)"),
)
PILOT_PARAMS = ArrayLayout(
    "pilot parameters",
    S("speed", description="cruise speed (m/s)"),
    S("lookahead", description="pure pursuit's lookahead (m)"),
    S("noise_m", description="motor noise (m)"),
    S("k_arm", description="arm stiffness (N/m)"),
    S("dt", description="control period (s)"),
    S("kv"), S("dead_zone"), S("restoring"),  # the protocol's stylus mapping (1/s, m, N)
    S("delay", description="reaction delay (ticks)"),
    S("arm_mass", description="hand and stylus (kg)"),
    S("hover_radius", description="inspecting within this of a target (m)"),
    S("brake", description="planned deceleration (m/s²)"),
    S("yaw_deadband", description="heading error left alone (rad)"),
)  # fmt: skip

# ---- the metrics accumulated over a trial (`analysis.metrics`) --------------------------------
METRICS_ACC = ArrayLayout(
    "metrics accumulator",
    S("n"), S("v_sum"), S("dis_sum"), S("contact_ticks"), S("path"), S("onsets"),
    S("infeasible_ticks"), S("wall_ticks"), S("wall_onsets"), S("prev_contact"), S("prev_wall"),
    S("min_d2"), S("last", 2),
)  # fmt: skip
METRICS = ArrayLayout(
    "metrics",
    S("duration_s"), S("v_avg_mps"), S("t_collision_s"), S("disagreement"),
    S("path_length_m"), S("contacts", kind="int"), S("min_clearance_m"),
    S("infeasible_ticks", kind="int"), S("ticks", kind="int"), S("t_wall_contact_s"),
    S("wall_contacts", kind="int"),
)  # fmt: skip

LAYOUTS = (FILTER_PARAMS, ENGINE_STATE, ENGINE_PARAMS, ENGINE_OUTPUT, PILOT_STATE, PILOT_PARAMS,
           METRICS_ACC, METRICS)  # fmt: skip


# The compiled modules (engine/), each compiled with the others' code and these declarations.
KERNEL_SOURCES = tuple(
    Path(__file__).with_name(name)
    for name in ("kernel_filter.py", "kernel.py", "kernel_pilot.py", "kernel_metrics.py")
)


def fingerprint(layouts: Sequence[ArrayLayout], sources: Sequence[Path] = KERNEL_SOURCES) -> int:
    """A number that changes whenever a field is added, removed, renamed, resized or moved, or
    a kernel's source changes (a source that cannot be read counts as empty)."""
    crc = zlib.crc32("|".join(a.signature() for a in layouts).encode())
    for path in sources:
        try:
            crc = zlib.crc32(path.read_bytes(), crc)
        except OSError:
            pass
    return crc


FINGERPRINT = fingerprint(LAYOUTS)


def check_compiled(namespace: dict, probe) -> None:
    """Drop the numba cache of a kernel module compiled with another declaration.

    namespace: the module's globals(); probe: its compiled function returning the FINGERPRINT
    it was compiled with. Called at the end of the module's import, before any kernel runs."""
    if probe() == FINGERPRINT:
        return
    from numba.core.dispatcher import Dispatcher

    module = namespace["__name__"]  # (its own kernels: numba caches each next to its source)
    for obj in list(namespace.values()):
        if isinstance(obj, Dispatcher) and obj.py_func.__module__ == module:
            obj._cache.flush()  # type: ignore[attr-defined]  # (numba: the cache of a dispatcher)
    probe.recompile()
