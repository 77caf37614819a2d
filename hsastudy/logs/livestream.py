"""A running trial served live over the Foxglove WebSocket protocol (foxglove-sdk).

The same topics, schemas and JSON bytes as the trial's log (`topics.TopicEncoder`), so the
shipped layout (`hsastudy/foxglove_layout.json`) shows a live trial exactly as it shows a file.
The server never makes the trial loop wait: a message is handed to the SDK (a copy into its
queue), and a client that reads too slowly loses its oldest messages (the SDK's per-client
backlog, `BACKLOG` messages), never the loop's time. A client that connects or subscribes in
the middle of a trial is sent the trial's /hsa/trial and /scene again (on the next tick).
Loopback only, unless the caller allows another address.
"""

from __future__ import annotations

import bisect

import foxglove
from foxglove.websocket import ServerListener

from hsastudy.errors import HsaStudyError
from hsastudy.logs.topics import TopicEncoder, topic_schemas
from hsastudy.netaddr import listen_ip
from hsastudy.records import Event, Tick
from hsastudy.vocab import Topic

BACKLOG = 4096  # messages buffered per client (about 3 s of a 1 kHz trial) before the oldest go
LATCHED = (Topic.TRIAL, Topic.SCENE)  # sent once per trial: sent again to a late subscriber


def parse_address(address: str, allow_remote: bool = False) -> tuple[str, int]:
    """(ip, port) of "[HOST:]PORT" (HOST defaults to 127.0.0.1; port 0: any free port); a
    non-loopback host only if allow_remote."""
    host, _, port_text = address.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise HsaStudyError(
            f"--foxglove {address!r}: expected [HOST:]PORT with a port 0-65535, e.g. 8765 or "
            "127.0.0.1:8765"
        )
    return listen_ip(host, f"--foxglove {address!r}", "serving the trial", allow_remote), port


class LiveStream:
    """A Foxglove WebSocket server for the trials of one run. Use as a context manager;
    `begin(record, dt_s, start_ns)` gives each trial's sink."""

    def __init__(self, host: str, port: int, name: str = "hsastudy"):
        self._context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        for topic, schema_name, data in topic_schemas():
            schema = foxglove.Schema(name=schema_name, encoding="jsonschema", data=data)
            self._channels[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding="json", context=self._context
            )
        self._resend = False
        try:
            self.server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                context=self._context,
                server_listener=_Latch(self),
                message_backlog_size=BACKLOG,
            )
        except Exception as exc:  # the SDK raises its own error types (port in use, ...)
            raise HsaStudyError(f"cannot serve Foxglove on {host}:{port}: {exc}") from None
        self.host = host
        self.port = self.server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def has_subscribers(self, topic: str) -> bool:
        return self._channels[topic].has_sinks()

    def begin(self, record: dict, dt_s: float, start_ns: int) -> _StreamSink:
        """The sink of one trial attempt: record is its /hsa/trial message, start_ns the log's
        start (so live and logged messages carry the same times)."""
        encoder = TopicEncoder(self._put, record, dt_s, start_ns)
        encoder.header()
        return _StreamSink(self, encoder)

    def put(self, topic: str, ns: int, data: bytes) -> None:
        """One message (topic, log time in ns, the log's JSON bytes) to every subscriber."""
        self._put(topic, ns, data)

    def _put(self, topic: str, ns: int, data: bytes) -> None:
        channel = self._channels[topic]
        if channel.has_sinks():
            channel.log(data, log_time=ns)

    def close(self) -> None:
        self.server.stop()
        for channel in self._channels.values():
            channel.close()

    def __enter__(self) -> LiveStream:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LogReplay:
    """A logged trial served through a LiveStream as a playback clock moves (`view FILE.mcap
    --foxglove`): each message of the log (`mcaplog.raw_messages`, the very bytes) once, when
    the clock passes its log time; a seek backwards starts the session again (clients reset)
    and sends the log from its start up to the new time."""

    def __init__(self, stream: LiveStream, messages: list[tuple[str, int, bytes]]):
        self.stream = stream
        self.messages = sorted(messages, key=lambda m: m[1])
        self.times = [m[1] for m in self.messages]
        self.latched = [m for m in self.messages if m[0] in LATCHED]
        self.sent = 0

    def advance(self, log_ns: int) -> None:
        """Send what the log holds up to log time log_ns (ns)."""
        k = bisect.bisect_right(self.times, log_ns)
        if k < self.sent:
            self.stream.server.clear_session()
            self.sent = 0
        if self.stream._resend:
            self.stream._resend = False
            for topic, ns, data in self.latched:
                self.stream.put(topic, ns, data)
        for topic, ns, data in self.messages[self.sent : k]:
            self.stream.put(topic, ns, data)
        self.sent = max(self.sent, k)


class _Latch(ServerListener):
    """Called on the SDK's threads: a subscription to a latched topic only sets a flag, which
    the loop's next tick reads."""

    def __init__(self, stream: LiveStream):
        self.stream = stream

    def on_subscribe(self, client, channel) -> None:
        if channel.topic in LATCHED:
            self.stream._resend = True


class _StreamSink:
    """One trial's ticks and events, to the stream (a `sim.TickSink`)."""

    def __init__(self, stream: LiveStream, encoder: TopicEncoder):
        self.stream = stream
        self.encoder = encoder

    def tick(self, tick: Tick, extra: dict | None = None) -> None:
        if self.stream._resend:
            self.stream._resend = False
            self.encoder.header()
        self.encoder.tick(tick, extra)

    def event(self, event: Event) -> None:
        self.encoder.event(event)
