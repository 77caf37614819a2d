"""Trial logs in MCAP: writing one trial attempt, reading it back. The only module importing mcap.

Every message is JSON with a JSON-Schema schema embedded in the file, so any MCAP reader (Python,
TypeScript, C++) decodes it. Topics (field names and units fixed; more may be added, none renamed):

- /hsa/trial   one message at the start: who, what, the layout, the protocol, the software
- /hsa/tick    every control tick: the fields of `records.Tick` (and `records.TICK_EXTRAS`)
- /hsa/event   trial_start, inspect, contact_begin/end, crash, filter_infeasible,
               device_lost/regained, trial_end (with outcome)
- /scene (foxglove.SceneUpdate), /tf (foxglove.FrameTransform world -> uav),
  /uav/pose (foxglove.PoseInFrame), /plot/u_ref, /plot/u_cbf, /plot/force (foxglove.Vector3)
  for Foxglove's 3D and plot panels, at VIZ_RATE_HZ (every tick is in /hsa/tick).

The tick message's JSON Schema, its encoder and its decoder are all made from the one table of
tick fields, `records.TICK_FIELDS`. Crash safety: `flush()` closes the chunk in progress at least
every `flush_interval_s` of wall time, so a killed process loses at most that much; a file
without its summary is still read record by record (`read_trial` marks it incomplete).
"""

from __future__ import annotations

import json
import math
import struct
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import IO

import numpy as np
import orjson
from mcap.exceptions import EndOfFile
from mcap.records import Channel, DataEnd, Footer, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer

from .errors import HsaStudyError
from .records import TICK_EXTRAS, TICK_FIELDS, Event, Tick, TickField

PROFILE = "hsastudy"
VIZ_RATE_HZ = 10.0  # Foxglove topics; /hsa/tick carries every tick
FLUSH_INTERVAL_S = 0.5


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
            "kind": {"type": "string"},
            "target": {"type": "integer"},
            "outcome": {"type": "string"},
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
    return {**out, "description": f.description}


HSA_SCHEMAS["hsa.Tick"] = {
    "type": "object",
    "title": "hsa.Tick",
    "description": "One control tick; world frame unless named device; SI units.",
    "properties": {f.name: _field_schema(f) for f in (*TICK_FIELDS, *TICK_EXTRAS)},
    "required": [f.name for f in TICK_FIELDS if f.since is None],
}
TOPICS = {
    "/hsa/trial": "hsa.Trial",
    "/hsa/tick": "hsa.Tick",
    "/hsa/event": "hsa.Event",
    "/scene": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransform",
    "/uav/pose": "foxglove.PoseInFrame",
    "/plot/u_ref": "foxglove.Vector3",
    "/plot/u_cbf": "foxglove.Vector3",
    "/plot/force": "foxglove.Vector3",
}


def _foxglove_schema(name: str) -> bytes:
    return resources.files("hsastudy").joinpath(f"schemas/foxglove/{name}.json").read_bytes()


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _quat_z(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def scene_update(layout: dict, ns: int) -> dict:
    """Trees (cylinders), targets (red discs) and the arena floor as one foxglove.SceneUpdate."""
    height = 3.0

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
        cylinder(x, y, 0.5, 0.02, {"r": 0.8, "g": 0.1, "b": 0.1, "a": 0.9})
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


class TrialLogWriter:
    """Writes one trial attempt to an MCAP file or stream. Use as a context manager."""

    def __init__(
        self,
        output: str | Path | IO[bytes],
        trial: dict,
        dt_s: float,
        start_ns: int | None = None,
        flush_interval_s: float = FLUSH_INTERVAL_S,
    ):
        self._own = not hasattr(output, "write")
        self._stream = open(output, "wb") if self._own else output  # noqa: SIM115
        self._w = Writer(self._stream, compression=CompressionType.ZSTD, chunk_size=256 * 1024)
        self._w.start(profile=PROFILE, library=f"hsastudy {trial.get('software_version', '')}")
        self._channels = {}
        schema_ids: dict[str, int] = {}
        for topic, schema_name in TOPICS.items():
            if schema_name not in schema_ids:
                data = (
                    _foxglove_schema(schema_name.split(".")[1])
                    if schema_name.startswith("foxglove.")
                    else json.dumps(HSA_SCHEMAS[schema_name]).encode()
                )
                schema_ids[schema_name] = self._w.register_schema(schema_name, "jsonschema", data)
            self._channels[topic] = self._w.register_channel(topic, "json", schema_ids[schema_name])
        self.start_ns = start_ns if start_ns is not None else time.time_ns()
        self.dt_s = dt_s
        self._viz_every = max(1, round(1.0 / (VIZ_RATE_HZ * dt_s)))
        self._flush_interval = flush_interval_s
        self._last_flush = time.monotonic()
        self._seq = 0
        self._ticks = 0
        self._w.add_metadata(
            "hsa.trial", {k: v if isinstance(v, str) else json.dumps(v) for k, v in trial.items()}
        )
        self._put("/hsa/trial", self.start_ns, trial)
        self._put("/scene", self.start_ns, scene_update(trial["layout"], self.start_ns))
        self.flush()

    def _put(self, topic: str, ns: int, msg) -> None:
        data = msg if isinstance(msg, bytes) else orjson.dumps(msg, option=_NUMPY)
        self._w.add_message(
            self._channels[topic], log_time=ns, data=data, publish_time=ns, sequence=self._seq
        )
        self._seq += 1

    def tick(self, tick: Tick, extra: dict | None = None, ns: int | None = None) -> None:
        """Log one tick (ns: log time; default start + tick index × dt).

        extra: more fields for this tick's message (`records.TICK_EXTRAS`: the live loop's
        wall_s, sample_age_s).
        """
        if ns is None:
            ns = self.start_ns + round(self._ticks * self.dt_s * 1e9)
        self._put("/hsa/tick", ns, encode_tick(tick, extra))
        if self._ticks % self._viz_every == 0:
            self._viz(tick, ns)
        self._ticks += 1
        if time.monotonic() - self._last_flush >= self._flush_interval:
            self.flush()

    def _viz(self, t, ns: int) -> None:
        stamp = _stamp(ns)
        q = _quat_z(t.yaw_rad)
        pos = {"x": t.pos_m[0], "y": t.pos_m[1], "z": 1.0}
        self._put(
            "/tf",
            ns,
            {
                "timestamp": stamp,
                "parent_frame_id": "world",
                "child_frame_id": "uav",
                "translation": pos,
                "rotation": q,
            },
        )
        self._put(
            "/uav/pose",
            ns,
            {"timestamp": stamp, "frame_id": "world", "pose": {"position": pos, "orientation": q}},
        )
        for topic, v in (("/plot/u_ref", t.u_ref), ("/plot/u_cbf", t.u_cbf)):
            self._put(topic, ns, {"x": v[0], "y": v[1], "z": 0.0})
        f = t.force_n
        self._put("/plot/force", ns, {"x": f[0], "y": f[1], "z": f[2]})

    def event(self, event: Event, ns: int | None = None) -> None:
        if ns is None:
            ns = self.start_ns + round(self._ticks * self.dt_s * 1e9)
        data = {k: _finite_or_none(v) for k, v in event.data.items()}
        self._put("/hsa/event", ns, {"t_s": event.t_s, "kind": event.kind, **data})

    def metadata(self, name: str, data: dict) -> None:
        self._w.add_metadata(name, {k: json.dumps(v) for k, v in data.items()})

    def flush(self) -> None:
        self._w.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        self._w.finish()
        if self._own:
            self._stream.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_TICK_NAMES = tuple(f.name for f in TICK_FIELDS)
_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def _finite_or_none(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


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


# ---- reading ------------------------------------------------------------------------------
_DTYPES = {"float": float, "int": int, "bool": bool}
TICK_ARRAYS = {  # field -> (dtype, width): the numeric fields of the tick table, as arrays
    f.name: (_DTYPES[f.kind], f.width) for f in TICK_FIELDS if f.kind in _DTYPES
}


@dataclass
class TrialLog:
    """A trial log read back: meta, time-major tick arrays, events, integrity."""

    path: str
    trial: dict
    ticks: dict[str, np.ndarray]  # field -> (n_ticks,) or (n_ticks, width)
    solver_status: list[str]
    events: list[dict]
    complete: bool  # the file ended with its summary and footer
    problem: str | None = None  # why it is incomplete
    corrupt: bool = False  # a CRC did not match: changed after it was written

    @property
    def outcome(self) -> str | None:
        ends = [e for e in self.events if e["kind"] == "trial_end"]
        return ends[-1].get("outcome") if ends else None

    @property
    def n_ticks(self) -> int:
        return len(self.ticks["t_s"])


def _messages(stream: IO[bytes]):
    """Yield (channel topic, Message) record by record, every CRC checked; a truncated or
    damaged tail stops it.

    The generator's return value (StopIteration.value) is (complete, problem, corrupt): corrupt
    is True when a CRC did not match (the bytes were changed after they were written).
    """
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    reader = StreamReader(stream, skip_magic=False, validate_crcs=True, record_size_limit=1 << 30)
    complete = False
    try:
        for r in reader.records:
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channels[r.id] = r
            elif isinstance(r, Message):
                ch = channels.get(r.channel_id)
                if ch is not None:
                    yield ch.topic, r
            elif isinstance(r, (DataEnd, Footer)):
                complete = True
    except CRCValidationError as exc:
        where = type(exc.record).__name__
        return False, f"CRC mismatch in a {where} record: the file was changed after writing", True
    except (EndOfFile, struct.error):  # the file stops inside a record: cut short, not changed
        return False, "truncated after the last complete record", False
    except Exception as exc:  # noqa: BLE001  (damaged bytes raise many kinds: zstd, magic, ...)
        return False, f"damaged data after the last good record ({type(exc).__name__})", True
    return complete, None if complete else "no footer", False


def read_trial(path: str | Path, with_ticks: bool = True) -> TrialLog:
    """Read a trial log. Raises HsaStudyError for a file that is empty, not MCAP, or not ours.

    with_ticks=False skips decoding the ticks (for status scans): `ticks` is then empty.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError:
        raise HsaStudyError(f"{path}: no such file") from None
    if not path.is_file():
        raise HsaStudyError(f"{path}: not a file (a trial log is one .mcap file)")
    if size == 0:
        raise HsaStudyError(f"{path}: empty file (not an hsastudy log)")
    with open(path, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise HsaStudyError(f"{path}: not an MCAP file")
        f.seek(0)
        trial, ticks, events = None, [], []
        gen = _messages(f)
        complete, problem, corrupt = False, None, False
        while True:
            try:
                topic, msg = next(gen)
            except StopIteration as stop:
                complete, problem, corrupt = stop.value
                break
            if topic == "/hsa/tick":
                if with_ticks:
                    ticks.append(msg.data)
            elif topic == "/hsa/event":
                events.append(json.loads(msg.data))
            elif topic == "/hsa/trial":
                trial = json.loads(msg.data)
    if trial is None:
        raise HsaStudyError(f"{path}: not an hsastudy trial log (no /hsa/trial message)")
    try:
        arrays, status = _tick_arrays(ticks)
    except (ValueError, KeyError, TypeError) as exc:
        raise HsaStudyError(
            f"{path}: a /hsa/tick message is malformed ({type(exc).__name__}); "
            "not a log this version can read"
        ) from None
    return TrialLog(str(path), trial, arrays, status, events, complete, problem, corrupt)


def _tick_arrays(raw: list[bytes]):
    """The decoded ticks: arrays of TICK_ARRAYS (a field added after a log was written reads as
    its kind's zero), of each TICK_EXTRAS field the ticks carry (null becomes NaN), n_inspected,
    and the list of solver statuses. A missing field of the original table is malformed."""
    decoded = [json.loads(b) for b in raw]
    later = {f.name: False if f.kind == "bool" else 0 for f in TICK_FIELDS if f.since}
    extras = [f.name for f in TICK_EXTRAS if any(f.name in d for d in decoded)]
    arrays = {}
    for name, (dtype, width) in TICK_ARRAYS.items():
        if name in later:
            values = [d.get(name, later[name]) for d in decoded]
        else:
            values = [d[name] for d in decoded]
        shape = (len(values),) if width == 1 else (len(values), width)
        arrays[name] = np.array(values, dtype=dtype).reshape(shape)
    for name in extras:
        arrays[name] = np.array([d.get(name) for d in decoded], dtype=float)
    arrays["n_inspected"] = np.array([len(d["inspected"]) for d in decoded], dtype=int)
    return arrays, [d["solver_status"] for d in decoded]
