"""Live view: the run log's topics served over the Foxglove WebSocket protocol while a mission runs.

:class:`LiveView` is a record sink of :class:`~tvpomdp_hil.controller.MissionController`: every
typed record the controller logs (:mod:`tvpomdp_hil.records`: ``/fix``, ``/estimate``, ``/decision``,
``/setpoint``, ``/event``, ``/truth/...`` from a SITL, ...) is handed to it after logging, and it sends
the record's log form (``to_log``) as the same JSON bytes as the log
(:func:`~tvpomdp_hil.mcaplog.writer.encode_json`), on the record type's topic
(:data:`~tvpomdp_hil.mcaplog.topics.RECORD_TOPIC`) with the log's schema name and JSON schema
(:mod:`~tvpomdp_hil.mcaplog.schemas`), so Foxglove's Map and Log panels show
``foxglove.LocationFix`` and ``foxglove.Log`` live as they do in the file.

The server is the ``foxglove-sdk`` package's (subprotocol ``foxglove.sdk.v1``), bound to 127.0.0.1
only. A record is serialised and encoded only when a client is subscribed to its topic, so an idle
view costs the loop two dictionary look-ups per record.

Why the SDK's typed messages (``foxglove.messages.LocationFix``, ``Log``) are not used, here or in
the log: their schemas are protobuf (``get_schema().encoding == "protobuf"``), while the log's
records are JSON that ``replay`` parses back into the record types, and ``/event`` carries ``kind`` and
``data`` beyond ``foxglove.Log``'s fields, which a typed ``Log`` would drop. Foxglove's panels key on
the schema *name*, which the JSON channels carry.
"""

from __future__ import annotations

import json
from types import TracebackType

import foxglove

from .errors import ConfigError
from .mcaplog import schemas, topics
from .mcaplog.writer import encode_json
from .records import Record

HOST = "127.0.0.1"
DEFAULT_PORT = 8765  # Foxglove's default WebSocket port

#: advertised from the start, so a client sees them before the first record arrives
LIVE_TOPICS = tuple(t for t in (*topics.ALL_TOPICS, topics.TRACK) if t not in topics.RAW_TOPICS)


class LiveView:
    """A Foxglove WebSocket server on 127.0.0.1:``port`` (0: a free port) mirroring the log's records."""

    def __init__(self, port: int = DEFAULT_PORT, *, name: str = "tvpomdp-hil") -> None:
        if not 0 <= port <= 65535:
            raise ConfigError(f"--live {port}: a TCP port is 0..65535 (0: any free port)")
        # its own context: channels of one view never reach another view or the SDK's global sinks
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=HOST, port=port, context=self._context)
        except Exception as e:  # the SDK raises RuntimeError for a port in use or not ours to bind
            raise ConfigError(f"--live {port}: cannot serve on {HOST}:{port} ({e})") from None
        self._channels: dict[str, foxglove.Channel] = {}
        self.sent: dict[str, int] = {}
        for topic in LIVE_TOPICS:
            self._channel(topic)

    @property
    def port(self) -> int:
        return self._server.port

    @property
    def url(self) -> str:
        """Where to point Foxglove (Open connection → Foxglove WebSocket) or any ``foxglove.sdk.v1`` client."""
        return f"ws://{HOST}:{self.port}"

    def _channel(self, topic: str) -> foxglove.Channel:
        ch = self._channels.get(topic)
        if ch is None:
            name = schemas.TOPIC_SCHEMA.get(topic, "tvpomdp.Record")
            body = schemas.SCHEMAS.get(name) or {**schemas.GENERIC, "title": name}
            schema = foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(body).encode())
            ch = foxglove.Channel(topic, schema=schema, message_encoding="json", context=self._context)
            self._channels[topic] = ch
        return ch

    def __call__(self, record: Record, t_ns: int) -> None:
        """The controller's sink: send one logged record to the clients subscribed to its topic."""
        topic = topics.topic_of(record)
        ch = self._channel(topic)
        if not ch.base.has_sinks():
            return
        ch.log(encode_json(record.to_log()), log_time=int(t_ns))
        self.sent[topic] = self.sent.get(topic, 0) + 1

    def close(self) -> None:
        """Stop serving; clients see the connection close."""
        for ch in self._channels.values():
            ch.close()
        self._server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
