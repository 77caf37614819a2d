"""The log's topics and messages, one source for the MCAP log and the live Foxglove stream.

Every message is JSON with a JSON-Schema schema. Topics (field names and units fixed; more may be
added, none renamed):

- /hsa/trial   one message at the start: who, what, the layout, the protocol, the software
- /hsa/tick    every control tick: the fields of `records.Tick` (and `records.TICK_EXTRAS`)
- /hsa/event   trial_start, inspect, contact_begin/end, crash, filter_infeasible,
               device_lost/regained, trial_end (with outcome)
- /scene (foxglove.SceneUpdate), /tf (foxglove.FrameTransform world -> uav),
  /uav/pose (foxglove.PoseInFrame), /plot/u_ref, /plot/u_cbf, /plot/force (foxglove.Vector3)
  for Foxglove's 3D and plot panels, at VIZ_RATE_HZ (every tick is in /hsa/tick).

The tick message's JSON Schema and its encoder are made from the one table of tick fields,
`records.TICK_FIELDS`. `TopicEncoder` turns one attempt's header, ticks and events into
(topic, log time, bytes) for a writer: `mcaplog.TrialLogWriter` and `livestream` both use it, so
a live client and a log reader see the same bytes. Pure: no I/O.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from importlib import resources

import orjson

from hsastudy.records import TICK_EXTRAS, TICK_FIELDS, Event, Tick, TickField, finite_or_none
from hsastudy.study.protocol_rules import TREE_HEIGHT_M
from hsastudy.vocab import EventKind, Outcome, Topic

VIZ_RATE_HZ = 10.0  # Foxglove topics; /hsa/tick carries every tick

HSA_SCHEMAS = {
    "hsa.Trial": {
        "type": "object",
        "title": "hsa.Trial",
        "description": "One trial attempt: participant, condition, layout, protocol, software.",
        "properties": {
            "participant": {"type": "string"},
            "condition": {"type": "string"},
            "block": {"type": "integer"},
            "trial": {"type": "integer"},
            "attempt": {"type": "integer"},
            "layout_seed": {"type": "integer"},
            "layout": {"type": "object"},
            "protocol": {"type": "object"},
            "protocol_hash": {"type": "string"},
            "software_version": {"type": "string"},
            "input": {"type": "object"},
            "wall_clock_start": {"type": "string"},
            "dt_s": {"type": "number"},
            "engine": {"type": "string", "description": "compiled or reference (0.1: absent)"},
        },
    },
    "hsa.Event": {
        "type": "object",
        "title": "hsa.Event",
        "properties": {
            "t_s": {"type": "number"},
            "kind": {"type": "string", "enum": list(EventKind)},
            "target": {"type": "integer"},
            "outcome": {"type": "string", "enum": list(Outcome)},
        },
        "required": ["t_s", "kind"],
    },
}
_JSON_TYPES = {"float": "number", "int": "integer", "bool": "boolean", "str": "string"}


def _field_schema(f: TickField) -> dict:
    if f.kind == "int_list":
        out: dict = {"type": "array", "items": {"type": "integer"}}
    elif f.width > 1:
        out = {"type": "array", "items": {"type": _JSON_TYPES[f.kind]}}
        out |= {"minItems": f.width, "maxItems": f.width}
    else:
        out = {"type": [_JSON_TYPES[f.kind], "null"] if f.nullable else _JSON_TYPES[f.kind]}
    if f.choices:
        out["enum"] = list(f.choices)
    return {**out, "description": f.description}


HSA_SCHEMAS["hsa.Tick"] = {
    "type": "object",
    "title": "hsa.Tick",
    "description": "One control tick; world frame unless named device; SI units.",
    "properties": {f.name: _field_schema(f) for f in (*TICK_FIELDS, *TICK_EXTRAS)},
    "required": [f.name for f in TICK_FIELDS if f.since is None],
}
TOPICS = {  # every topic and the name of its schema, in `vocab.Topic` order
    Topic.TRIAL: "hsa.Trial",
    Topic.TICK: "hsa.Tick",
    Topic.EVENT: "hsa.Event",
    Topic.SCENE: "foxglove.SceneUpdate",
    Topic.TF: "foxglove.FrameTransform",
    Topic.UAV_POSE: "foxglove.PoseInFrame",
    Topic.PLOT_U_REF: "foxglove.Vector3",
    Topic.PLOT_U_CBF: "foxglove.Vector3",
    Topic.PLOT_FORCE: "foxglove.Vector3",
}


def _foxglove_schema(name: str) -> bytes:
    return resources.files("hsastudy").joinpath(f"schemas/foxglove/{name}.json").read_bytes()


def topic_schemas() -> Iterator[tuple[Topic, str, bytes]]:
    """(topic, schema name, JSON Schema bytes) of every topic, in `TOPICS` order."""
    for topic, name in TOPICS.items():
        if name.startswith("foxglove."):
            data = _foxglove_schema(name.split(".")[1])
        else:
            data = json.dumps(HSA_SCHEMAS[name]).encode()
        yield topic, name, data


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _quat_z(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def scene_update(
    layout: dict,
    ns: int,
    tree_height_m: float = TREE_HEIGHT_M,
    target_radius_m: float = 0.5,
) -> dict:
    """Trees (cylinders tree_height_m tall), targets (red discs of the inspection radius) and the
    arena floor as one foxglove.SceneUpdate (`scene_sizes` gives a trial's sizes)."""
    height = tree_height_m

    def cylinder(x, y, radius, h, color):
        return {
            "pose": {"position": {"x": x, "y": y, "z": h / 2}, "orientation": _quat_z(0.0)},
            "size": {"x": 2 * radius, "y": 2 * radius, "z": h},
            "bottom_scale": 1.0,
            "top_scale": 1.0,
            "color": color,
        }

    def entity(eid, cylinders=(), cubes=()):
        return {
            "timestamp": _stamp(ns),
            "frame_id": "world",
            "id": eid,
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False,
            "metadata": [],
            "arrows": [],
            "cubes": list(cubes),
            "spheres": [],
            "cylinders": list(cylinders),
            "lines": [],
            "triangles": [],
            "texts": [],
            "models": [],
        }

    r = layout["tree_radius_m"]
    w, h = layout["arena_m"]
    trees = [
        cylinder(x, y, r, height, {"r": 0.2, "g": 0.5, "b": 0.2, "a": 1.0})
        for x, y in layout["trees"]
    ]
    targets = [
        cylinder(x, y, target_radius_m, 0.02, {"r": 0.8, "g": 0.1, "b": 0.1, "a": 0.9})
        for x, y in layout["targets"]
    ]
    floor = {
        "pose": {"position": {"x": w / 2, "y": h / 2, "z": -0.01}, "orientation": _quat_z(0.0)},
        "size": {"x": w, "y": h, "z": 0.02},
        "color": {"r": 0.9, "g": 0.9, "b": 0.85, "a": 1},
    }
    return {
        "deletions": [],
        "entities": [
            entity("trees", trees),
            entity("targets", targets),
            entity("arena", cubes=[floor]),
        ],
    }


def scene_sizes(trial: dict) -> tuple[float, float, float]:
    """(tree height, target disc radius, UAV altitude) of a trial record, m: the view's and the
    protocol's values (a log written before a key has its documented value)."""
    p = trial.get("protocol") or {}
    radius = (p.get("targets") or {}).get("inspect_radius_m", 0.5)
    altitude = (p.get("view") or {}).get("camera_height_m", 1.0)
    return TREE_HEIGHT_M, float(radius), float(altitude)


_TICK_NAMES = tuple(f.name for f in TICK_FIELDS)
_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def encode_tick(tick: Tick, extra: dict | None = None) -> bytes:
    """The /hsa/tick message of a tick: JSON (orjson), fields in table order, then the extras.

    Floats are written as their shortest round-trip form; an infinite h_min (no barrier at all)
    as 1e999, which every JSON reader parses back to an infinity; NaN as null. The bytes are
    always valid JSON.
    """
    d = {name: getattr(tick, name) for name in _TICK_NAMES}
    if extra:
        d.update(extra)
    data = orjson.dumps(d, option=_NUMPY)
    if math.isinf(tick.h_min):
        data = data.replace(
            b'"h_min":null', b'"h_min":1e999' if tick.h_min > 0 else b'"h_min":-1e999'
        )
    return data


Put = Callable[[Topic, int, bytes], None]  # (topic, log time in ns since the epoch, JSON bytes)


class TopicEncoder:
    """One trial attempt's messages, in log order, handed to `put`.

    trial: the /hsa/trial record (with its "layout"); dt_s: the control period (s), which dates
    every tick: tick k is logged at start_ns + k·dt (ns since the epoch). The Foxglove topics
    (/tf, /uav/pose, /plot/*) go out every `viz_every`-th tick, at VIZ_RATE_HZ.
    """

    def __init__(self, put: Put, trial: dict, dt_s: float, start_ns: int):
        self._put = put
        self.trial = trial
        self.dt_s = dt_s
        self.start_ns = start_ns
        self.viz_every = max(1, round(1.0 / (VIZ_RATE_HZ * dt_s)))
        self.ticks = 0
        self._tree_height_m, self._target_radius_m, self._altitude_m = scene_sizes(trial)

    def now_ns(self) -> int:
        """The log time of the tick about to be written (ns)."""
        return self.start_ns + round(self.ticks * self.dt_s * 1e9)

    def header(self) -> None:
        """/hsa/trial and /scene, at the start."""
        self._put(Topic.TRIAL, self.start_ns, orjson.dumps(self.trial, option=_NUMPY))
        scene = scene_update(
            self.trial["layout"], self.start_ns, self._tree_height_m, self._target_radius_m
        )
        self._put(Topic.SCENE, self.start_ns, orjson.dumps(scene, option=_NUMPY))

    def tick(self, tick: Tick, extra: dict | None = None, ns: int | None = None) -> None:
        """/hsa/tick (and every viz_every-th tick the Foxglove topics); ns: the log time
        (default `now_ns()`). extra: more fields (`records.TICK_EXTRAS`)."""
        if ns is None:
            ns = self.now_ns()
        self._put(Topic.TICK, ns, encode_tick(tick, extra))
        if self.ticks % self.viz_every == 0:
            self._viz(tick, ns)
        self.ticks += 1

    def _viz(self, t: Tick, ns: int) -> None:
        stamp = _stamp(ns)
        q = _quat_z(t.yaw_rad)
        pos = {"x": t.pos_m[0], "y": t.pos_m[1], "z": self._altitude_m}
        tf = {
            "timestamp": stamp,
            "parent_frame_id": "world",
            "child_frame_id": "uav",
            "translation": pos,
            "rotation": q,
        }
        pose = {
            "timestamp": stamp,
            "frame_id": "world",
            "pose": {"position": pos, "orientation": q},
        }
        put = self._put
        put(Topic.TF, ns, orjson.dumps(tf, option=_NUMPY))
        put(Topic.UAV_POSE, ns, orjson.dumps(pose, option=_NUMPY))
        for topic, v in ((Topic.PLOT_U_REF, t.u_ref), (Topic.PLOT_U_CBF, t.u_cbf)):
            put(topic, ns, orjson.dumps({"x": v[0], "y": v[1], "z": 0.0}, option=_NUMPY))
        f = t.force_n
        put(Topic.PLOT_FORCE, ns, orjson.dumps({"x": f[0], "y": f[1], "z": f[2]}, option=_NUMPY))

    def event(self, event: Event, ns: int | None = None) -> None:
        if ns is None:
            ns = self.now_ns()
        data = {k: finite_or_none(v) for k, v in event.data.items()}
        msg = {"t_s": event.t_s, "kind": event.kind, **data}
        self._put(Topic.EVENT, ns, orjson.dumps(msg, option=_NUMPY))
