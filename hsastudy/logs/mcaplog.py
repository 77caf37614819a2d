"""Trial logs in MCAP: writing one trial attempt, reading it back. The only module importing mcap.

Every message is JSON with a JSON-Schema schema embedded in the file, so any MCAP reader (Python,
TypeScript, C++) decodes it; the topics and their messages are `topics` (the live Foxglove
stream sends the same). The tick decoder (`TICK_ARRAYS`) is made from the one table of tick
fields, `records.TICK_FIELDS`, as the schema and the encoder are. Crash safety: `flush()` closes
the chunk in progress at least every `flush_interval_s` of wall time, so a killed process loses
at most that much; a file without its summary is still read record by record (`read_trial` marks
it incomplete).
"""

from __future__ import annotations

import gc
import json
import os
import struct
import time
import zlib
from array import array
from collections.abc import Callable, Collection
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np
import orjson
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata
from mcap.stream_reader import CRCValidationError, StreamReader, get_chunk_data_stream
from mcap.writer import CompressionType, Writer

from hsastudy.errors import HsaStudyError
from hsastudy.logs.topics import HSA_SCHEMAS, TOPICS, TopicEncoder, encode_tick, topic_schemas
from hsastudy.records import TICK_EXTRAS, TICK_FIELDS, Event, Tick
from hsastudy.vocab import EventKind, Topic

__all__ = ["HSA_SCHEMAS", "TICK_ARRAYS", "TOPICS", "TrialLog", "TrialLogWriter", "encode_tick"]
__all__ += ["raw_messages", "read_trial"]

PROFILE = "hsastudy"
FLUSH_INTERVAL_S = 0.5


class TrialLogWriter:
    """Writes one trial attempt to an MCAP file or stream (`topics.TopicEncoder`'s messages).
    Use as a context manager."""

    def __init__(
        self,
        output: str | Path | IO[bytes],
        trial: dict,
        dt_s: float,
        start_ns: int | None = None,
        flush_interval_s: float = FLUSH_INTERVAL_S,
        summarize: Callable[[TrialLog], tuple[str, dict]] | None = None,
    ):
        """summarize: called on closing with the log as written (its header and the arrays of
        its ticks: those its `fields` attribute names, if it has one) -> (name, data) of a
        metadata record written last (`analysis.metrics.MetricsSummary`: the trial's metrics,
        so `analyze` need not decode the ticks); a summary that fails is left out, never the
        log."""
        self._summarize = summarize
        # what the summary reads of each tick, kept compactly as it is logged (a float per
        # value, ~100 bytes a tick: a 1 kHz trial of 120 s keeps 13 MB, not its Tick objects)
        fields = getattr(summarize, "fields", None)
        self._kept = [(name, width) for name, (_, width) in TICK_ARRAYS.items()
                      if fields is None or name in fields]  # fmt: skip
        self._values: array | None = array("d") if summarize is not None else None
        self._status: list[str] = []
        self._trial = trial
        if isinstance(output, str | os.PathLike):
            self._stream: IO[bytes] = open(output, "wb")  # noqa: SIM115
            self._own = True
        else:  # a stream: the caller's to close
            self._stream, self._own = output, False
        # enable_data_crcs: the DataEnd record's CRC covers every byte before it, the records
        # outside the chunks too (the header metadata, the schemas), which no chunk CRC covers
        self._w = Writer(self._stream, compression=CompressionType.ZSTD, chunk_size=256 * 1024,
                         enable_data_crcs=True)  # fmt: skip
        self._w.start(profile=PROFILE, library=f"hsastudy {trial.get('software_version', '')}")
        self._channels: dict[str, int] = {}  # topic -> channel id
        schema_ids: dict[str, int] = {}
        for topic, schema_name, data in topic_schemas():
            if schema_name not in schema_ids:
                schema_ids[schema_name] = self._w.register_schema(schema_name, "jsonschema", data)
            self._channels[topic] = self._w.register_channel(topic, "json", schema_ids[schema_name])
        start_ns = start_ns if start_ns is not None else time.time_ns()
        self._flush_interval = flush_interval_s
        self._last_flush = time.monotonic()
        self._seq = 0
        self._w.add_metadata(
            "hsa.trial", {k: v if isinstance(v, str) else json.dumps(v) for k, v in trial.items()}
        )
        self.encoder = TopicEncoder(self._put, trial, dt_s, start_ns)
        self.encoder.header()
        self.flush()

    @property
    def start_ns(self) -> int:
        return self.encoder.start_ns

    def _put(self, topic: str, ns: int, data: bytes) -> None:
        self._w.add_message(
            self._channels[topic], log_time=ns, data=data, publish_time=ns, sequence=self._seq
        )
        self._seq += 1

    def tick(self, tick: Tick, extra: dict | None = None, ns: int | None = None) -> None:
        """Log one tick (ns: log time; default start + tick index × dt).

        extra: more fields for this tick's message (`records.TICK_EXTRAS`: the live loop's
        wall_s, sample_age_s).
        """
        self.encoder.tick(tick, extra, ns)
        if self._values is not None:
            try:
                self._keep(self._values, tick)
            except (TypeError, ValueError):  # (a value that is not a number: no summary, ever)
                self._values, self._status = None, []
        if time.monotonic() - self._last_flush >= self._flush_interval:
            self.flush()

    def event(self, event: Event, ns: int | None = None) -> None:
        self.encoder.event(event, ns)

    def metadata(self, name: str, data: dict) -> None:
        self._w.add_metadata(name, {k: json.dumps(v) for k, v in data.items()})

    def flush(self) -> None:
        self._w.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._summarize is not None and self._values is not None and self._status:
            self._write_summary(self._summarize, self._values)
        self._w.finish()
        if self._own:
            self._stream.close()

    def _keep(self, values: array, tick: Tick) -> None:
        for name, width in self._kept:
            if width == 1:
                values.append(getattr(tick, name))
            else:
                values.extend(getattr(tick, name))
        self._status.append(str(tick.solver_status))

    def _write_summary(self, summarize, values: array) -> None:
        """The kept values as the reader's arrays (each value a float: the ticks' ints and bools
        come back exactly), handed to summarize; its record written."""
        n = len(self._status)
        table = np.frombuffer(values, dtype=np.float64).reshape(n, -1)
        arrays, column = {}, 0
        for name, width in self._kept:
            block: np.ndarray = table[:, column : column + width].astype(TICK_ARRAYS[name][0])
            arrays[name] = block[:, 0] if width == 1 else block
            column += width
        log = TrialLog(getattr(self._stream, "name", ""), self._trial, arrays, self._status, [],
                       True)  # fmt: skip
        try:
            name, data = summarize(log)
        except Exception:  # noqa: BLE001  (the log matters, not its summary: analyze reads ticks)
            return
        self.metadata(name, data)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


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
    metadata: dict[str, dict] = field(default_factory=dict)  # name -> its JSON values, decoded

    @property
    def outcome(self) -> str | None:
        ends = [e for e in self.events if e["kind"] == EventKind.TRIAL_END]
        return ends[-1].get("outcome") if ends else None

    @property
    def n_ticks(self) -> int:
        return len(self.solver_status)


def _messages(stream: IO[bytes], metadata: dict | None = None):
    """Yield (channel topic, log time in ns, message bytes) record by record, every CRC
    checked; a truncated or damaged tail stops it.

    The generator's return value (StopIteration.value) is (complete, problem, corrupt): corrupt
    is True when a CRC did not match (the bytes were changed after they were written).
    metadata: filled with each metadata record read, name -> {key: value string}.
    """
    topics: dict[int, str] = {}  # channel id -> topic
    reader = _Reader(stream, skip_magic=False, emit_chunks=True, validate_crcs=True,
                     record_size_limit=1 << 30)  # fmt: skip
    complete = False
    try:
        for r in reader.records:
            if isinstance(r, Chunk):
                for channel, log_time, value in _chunk_records(r):
                    if channel < 0:
                        topics[-1 - channel] = value
                    elif channel in topics:
                        yield topics[channel], log_time, value
            elif isinstance(r, Channel):
                topics[r.id] = r.topic
            elif isinstance(r, Message):
                if r.channel_id in topics:
                    yield topics[r.channel_id], r.log_time, r.data
            elif isinstance(r, Metadata):
                if metadata is not None:
                    metadata[r.name] = r.metadata
            elif isinstance(r, DataEnd):
                complete = True
            elif isinstance(r, Footer):
                if not complete:  # its opcode damaged, the DataEnd was skipped with its CRC
                    return False, "no data-end record before the footer (damaged)", True
                if not _summary_crc_ok(stream, r):
                    changed = "CRC mismatch in the summary: the file was changed after writing"
                    return False, changed, True
    except CRCValidationError as exc:
        where = type(exc.record).__name__
        return False, f"CRC mismatch in a {where} record: the file was changed after writing", True
    except (EndOfFile, struct.error):  # the file stops inside a record: cut short, not changed
        return False, "truncated after the last complete record", False
    except Exception as exc:  # noqa: BLE001  (damaged bytes raise many kinds: zstd, magic, ...)
        return False, f"damaged data after the last good record ({type(exc).__name__})", True
    return complete, None if complete else "no footer", False


_FOOTER_TAIL = 4 + 8  # the footer's summary CRC, then the closing magic


def _summary_crc_ok(stream: IO[bytes], footer: Footer) -> bool:
    """Whether the summary section and the footer's head match the footer's summary CRC (mcap's
    reader does not check it; 0 means none was written). The stream's position is kept."""
    if footer.summary_crc == 0 or footer.summary_start == 0:
        return True
    here = stream.tell()
    try:
        end = stream.seek(0, os.SEEK_END)
        if footer.summary_start > end - _FOOTER_TAIL:
            return False
        stream.seek(footer.summary_start)
        covered = stream.read(end - _FOOTER_TAIL - footer.summary_start)
    finally:
        stream.seek(here)
    return zlib.crc32(covered) == footer.summary_crc


class _Reader(StreamReader):
    """mcap's StreamReader without decoding message-index records (their bytes are still read
    and go into the data section's CRC): we never use them, and decoding them entry by entry
    took a quarter of reading a log. (`_read_record` is mcap's per-record hook.) The data-end
    record's own length, which no CRC covers, must be its one CRC field."""

    def _read_record(self, opcode: int, length: int):
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)
            return None
        if opcode == Opcode.DATA_END and length != _DATA_END_LENGTH:
            raise ValueError(f"a data-end record of {length} bytes")
        return super()._read_record(opcode, length)


_DATA_END_LENGTH = 4  # its data_section_crc


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHANNEL_HEAD = struct.Struct("<HHI")  # id, schema id, topic length
_MESSAGE, _CHANNEL = int(Opcode.MESSAGE), int(Opcode.CHANNEL)  # (plain ints compare faster)


def _chunk_records(chunk: Chunk):
    """The channels and messages of a chunk, its CRC checked (mcap's own decompression and
    check): (-1 - channel id, 0, topic) for a channel, (channel id, log time, bytes) for a
    message. Parsed from the decompressed bytes with struct; mcap's field-by-field reader took
    two thirds of reading a log (cProfile of analyze's cold read), and building an mcap Message
    per message another tenth. A record that runs past the chunk's end raises EndOfFile, as
    mcap's reader does."""
    data_stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    data = data_stream.read(size) if size else b""
    record_head, message_head = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from  # (locals:
    head, body = _RECORD_HEAD.size, _MESSAGE_HEAD.size  # this loop runs once per message)
    pos = 0
    while pos < size:
        if pos + head > size:
            raise EndOfFile()
        opcode, length = record_head(data, pos)
        pos += head
        end = pos + length
        if end > size:
            raise EndOfFile()
        if opcode == _MESSAGE:
            channel, _, log_time, _ = message_head(data, pos)
            yield channel, log_time, data[pos + body : end]
        elif opcode == _CHANNEL:
            channel, _, n = _CHANNEL_HEAD.unpack_from(data, pos)
            start = pos + _CHANNEL_HEAD.size
            if start + n > end:
                raise EndOfFile()
            yield -1 - channel, 0, str(data[start : start + n], "utf-8")
        pos = end


def raw_messages(path: str | Path) -> list[tuple[str, int, bytes]]:
    """Every message of a log as written: (topic, log time in ns, JSON bytes), in file order
    (as far as the file is readable; `read_trial` says whether it is whole)."""
    read_trial(path, with_ticks=False)  # the same checks and errors as reading it
    with open(path, "rb") as f:
        return list(_messages(f))


def read_trial(
    path: str | Path, with_ticks: bool = True, fields: Collection[str] | None = None
) -> TrialLog:
    """Read a trial log. Raises HsaStudyError for a file that is empty, not MCAP, or not ours.

    with_ticks=False skips decoding the ticks (for status scans): `ticks` is then empty.
    fields: only these arrays of `ticks` (names of TICK_ARRAYS, TICK_EXTRAS, "n_inspected"),
    default all (`analysis.metrics.METRIC_TICK_FIELDS`: what the metrics need, 7 of 16).
    Every tick is still decoded and held to the tick table; `solver_status` is always read.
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
        ends: list[tuple[bool, str | None, bool]] = []  # _messages' return value
        records: dict[str, dict[str, str]] = {}  # the metadata records

        def messages():
            ends.append((yield from _messages(f, records)))

        tick, event, header = str(Topic.TICK), str(Topic.EVENT), str(Topic.TRIAL)  # (locals)
        garbled = False  # a message that is not JSON: damaged bytes read before a CRC failed
        for topic, _, data in messages():
            if topic == tick:
                if with_ticks:
                    ticks.append(data)
                continue
            try:
                if topic == event:
                    events.append(json.loads(data))
                elif topic == header:
                    trial = json.loads(data)
            except ValueError:
                garbled = True  # (read on: the CRCs at the end say whether it was damage)
        complete, problem, corrupt = ends[0]
    if corrupt and (trial is None or garbled):
        raise HsaStudyError(f"{path}: damaged: {problem}")
    if garbled:
        raise HsaStudyError(f"{path}: a message is not JSON; not a log this version can read")
    if trial is None:
        raise HsaStudyError(f"{path}: not an hsastudy trial log (no /hsa/trial message)")
    try:
        with _collector_paused():
            arrays, status = _tick_arrays(ticks, fields)
    except (ValueError, KeyError, TypeError) as exc:
        if corrupt:
            raise HsaStudyError(f"{path}: damaged: {problem}") from None
        raise HsaStudyError(
            f"{path}: a /hsa/tick message is malformed ({type(exc).__name__}); "
            "not a log this version can read"
        ) from None
    metadata = {}
    for name, values in records.items():
        try:
            metadata[name] = {k: json.loads(v) for k, v in values.items()}
        except ValueError:
            continue  # (not ours: only what decodes is kept)
    return TrialLog(str(path), trial, arrays, status, events, complete, problem, corrupt, metadata)


def _tick_json(data: bytes):
    """A tick's JSON: orjson (json.loads was a quarter of reading a log), or json where orjson
    refuses what the writer may write (Infinity, NaN: h_min with no barrier)."""
    try:
        return orjson.loads(data)
    except orjson.JSONDecodeError:
        return json.loads(data)


@contextmanager
def _collector_paused():
    """Python's cyclic garbage collector off inside the block (on again after, if it was on).
    Decoding a log's ticks makes some 15,000 dicts and lists, none in a cycle, and the
    collections they set off walked every object of the process (numpy, pandas, ...): a third
    of reading a log (33 -> 22 ms of CPU a log, 96 logs of a synthetic study)."""
    was_on = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_on:
            gc.enable()


_ORIGINAL_FIELDS = frozenset(f.name for f in TICK_FIELDS if not f.since)


def _decode_ticks(raw: list[bytes]) -> list:
    """The ticks' JSON values: one orjson call over all of them (a JSON array of the messages'
    bytes: 6.0 ms for a 1,277-tick log against 6.6 ms one by one), or one by one where that
    fails or does not give one value per message (Infinity, NaN; a malformed message)."""
    if raw:
        try:
            decoded = orjson.loads(b"[" + b",".join(raw) + b"]")
            if len(decoded) == len(raw):
                return decoded
        except orjson.JSONDecodeError:
            pass
    return [_tick_json(b) for b in raw]


def _tick_arrays(raw: list[bytes], fields: Collection[str] | None = None):
    """The decoded ticks: arrays of TICK_ARRAYS (a field added after a log was written reads as
    its kind's zero), of each TICK_EXTRAS field the ticks carry (null becomes NaN), n_inspected,
    and the list of solver statuses; only those named in `fields` if given. A missing field of
    the original table is malformed."""
    decoded = _decode_ticks(raw)
    wanted = (lambda name: True) if fields is None else fields.__contains__
    later = {f.name: False if f.kind == "bool" else 0 for f in TICK_FIELDS if f.since}
    if fields is not None and not all(d.keys() >= _ORIGINAL_FIELDS for d in decoded):
        raise KeyError("a field of the original tick table")
    extras = [f.name for f in TICK_EXTRAS if wanted(f.name) and any(f.name in d for d in decoded)]
    arrays: dict[str, np.ndarray] = {}
    for name, (dtype, width) in TICK_ARRAYS.items():
        if not wanted(name):
            continue
        if name in later:
            values = [d.get(name, later[name]) for d in decoded]
        else:
            values = [d[name] for d in decoded]
        shape = (len(values),) if width == 1 else (len(values), width)
        arrays[name] = np.array(values, dtype=dtype).reshape(shape)
    for name in extras:
        arrays[name] = np.array([d.get(name) for d in decoded], dtype=float)
    if wanted("n_inspected"):
        arrays["n_inspected"] = np.array([len(d["inspected"]) for d in decoded], dtype=int)
    return arrays, [d["solver_status"] for d in decoded]
