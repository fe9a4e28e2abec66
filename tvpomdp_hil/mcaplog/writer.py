"""Crash-safe MCAP run log: JSON channels with JSON schemas, raw MAVLink frames, run metadata.

One :class:`LogWriter` per run. Channels are registered lazily on the first write to a topic; the
schema comes from ``schema_name`` (see :mod:`tvpomdp_hil.mcaplog.schemas`) or the topic's default.

Crash safety: the mcap writer keeps the open chunk in memory and Python buffers the file, so a
killed process would otherwise lose everything since the last full chunk (a fresh log would even be
0 bytes). :meth:`LogWriter.write` therefore calls :meth:`LogWriter.flush` whenever
``flush_interval_s`` has passed since the last one (mcap's ``Writer.flush()`` closes the chunk and
the file object is flushed; ``fsync=True`` also survives power loss). A SIGKILL thus loses at most
``flush_interval_s`` of records plus whatever the loop wrote after its last write call; a loop that
may go quiet should call :meth:`LogWriter.maybe_flush` on its tick. :meth:`LogWriter.close` writes
the summary and footer; :class:`~tvpomdp_hil.mcaplog.reader.LogReader` reads files without them.
"""

from __future__ import annotations

import base64
import dataclasses
import enum
import json
import math
import os
import platform
import struct
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from tvpomdp_hil.errors import LogError
from tvpomdp_hil.interrupts import critical
from tvpomdp_hil.mcaplog import schemas
from tvpomdp_hil.mcaplog.topics import MAVLINK_ENCODING, MAVLINK_IN, MAVLINK_OUT

PROFILE = "tvpomdp-hil"
_MESSAGE_OPCODE = 0x05
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log and publish time
_MESSAGE_FIXED = _MESSAGE_HEADER.size - 9  # the record length counts everything after opcode and length
RUN_METADATA = "run"
VERSIONS_METADATA = "versions"


def _json_default(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, bytes | bytearray | memoryview):
        return base64.b64encode(bytes(obj)).decode("ascii")
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, set | frozenset | tuple):
        return list(obj)
    tolist = getattr(obj, "tolist", None)  # numpy arrays and scalars
    if callable(tolist):
        return tolist()
    raise TypeError(f"cannot log a {type(obj).__name__} as JSON")


def _finite(obj: Any) -> Any:
    """Replace NaN/inf by None (JSON has no such numbers; Foxglove would reject the message)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


# what json.dumps(obj, separators=(",", ":"), default=_json_default, allow_nan=False) builds per call
_COMPACT = json.JSONEncoder(separators=(",", ":"), default=_json_default, allow_nan=False)


def encode_json(obj: Any) -> bytes:
    """Compact JSON bytes; non-finite floats become null."""
    try:
        return _COMPACT.encode(obj).encode()
    except ValueError:
        plain = json.loads(json.dumps(obj, default=_json_default, allow_nan=True))
        return json.dumps(_finite(plain), separators=(",", ":"), allow_nan=False).encode()


def _metadata_value(value: Any) -> str:
    return value if isinstance(value, str) else encode_json(value).decode()


def library_versions() -> dict[str, str]:
    """Versions worth recording with every run."""
    import importlib.metadata as md

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("tvpomdp-hil", "numpy", "scipy", "pymavlink", "mcap", "osqp", "filterpy"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            pass
    return out


def _check_log_time(log_time_ns: Any, topic: str) -> int:
    if type(log_time_ns) is int and 0 <= log_time_ns < 2**64:  # the loop's own times: no further checks
        return log_time_ns
    if isinstance(log_time_ns, bool) or not hasattr(log_time_ns, "__index__"):
        raise LogError(f"{topic}: log_time_ns must be an integer number of nanoseconds, got {log_time_ns!r}")
    value = int(log_time_ns)
    if not 0 <= value < 2**64:
        raise LogError(f"{topic}: log_time_ns out of range 0..2^64-1: {value}")
    return value


class LogWriter:
    """Write one run to MCAP. Use as a context manager or call :meth:`close`."""

    def __init__(
        self,
        path_or_stream: str | os.PathLike[str] | IO[bytes],
        *,
        metadata: Mapping[str, Any] | None = None,
        flush_interval_s: float = 0.5,
        fsync: bool = False,
        chunk_size: int = 512 * 1024,
        compression: str = "zstd",
        chunked: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not flush_interval_s > 0:
            raise LogError(f"flush_interval_s: must be > 0, got {flush_interval_s!r}")
        try:
            compression_type = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                                "none": CompressionType.NONE}[compression]
        except KeyError:
            raise LogError(f"compression: must be zstd, lz4 or none, got {compression!r}") from None
        self.flush_interval_s = flush_interval_s
        self.fsync = fsync
        self._clock = clock
        if isinstance(path_or_stream, str | os.PathLike):
            self.path: Path | None = Path(path_or_stream)
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._stream: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
            except OSError as exc:
                raise LogError(f"cannot create log {self.path}: {exc.strerror or exc}") from exc
            self._owns_stream = True
        else:
            self.path = None
            self._stream = path_or_stream
            self._owns_stream = False
        # Unchunked by default: mcap keeps one ChunkIndex per finished chunk until finish(), and a
        # crash-safe writer finishes a chunk at every flush (2 per second), so a chunked log's memory
        # grows by ~11 MiB per hour of a real-time mission. Unchunked records are written as they
        # come (no chunk to lose on a crash) at the price of no compression: ``compression`` applies
        # only with ``chunked=True``, which restores compressed chunks for short runs.
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=compression_type,
                              use_chunking=chunked)
        from tvpomdp_hil import __version__

        self._writer.start(profile=PROFILE, library=f"tvpomdp-hil/{__version__}")
        # Messages (a run has ~90 k) skip mcap's add_message, which builds a dataclass and a BytesIO
        # record with seeks per message: unchunked, a message is only its record appended to the file,
        # so write_raw and write append the same bytes themselves and keep the writer's statistics (the
        # summary's counts and times) as add_message would; a schema or channel record mcap still holds
        # in its record builder goes out first, as add_message's own flush would. Chunked logs and an
        # mcap without these internals take add_message.
        parts = [getattr(self._writer, f"_Writer__{n}", None) for n in ("statistics", "record_builder", "flush")]
        self._stats = None if chunked or None in parts else parts[0]
        self._pending_records, self._flush_records = parts[1], parts[2]
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._channel_encodings: dict[str, str] = {}
        self._sequence: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._closed = False
        self.add_metadata(VERSIONS_METADATA, library_versions())
        if metadata:
            self._add_run_metadata(metadata)
        self.flush()

    # ------------------------------------------------------------------ metadata
    def _add_run_metadata(self, metadata: Mapping[str, Any]) -> None:
        scalars = {k: v for k, v in metadata.items() if not isinstance(v, Mapping)}
        if scalars:
            self.add_metadata(RUN_METADATA, scalars)
        for name, value in metadata.items():
            if isinstance(value, Mapping):
                self.add_metadata(str(name), value)

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """An MCAP metadata record; non-string values are stored as JSON text."""
        self._require_open()
        record = {str(k): _metadata_value(v) for k, v in values.items()}
        with critical:
            self._writer.add_metadata(name, record)

    # ------------------------------------------------------------------ channels
    def _schema_id(self, name: str, schema: Mapping[str, Any] | None) -> int:
        sid = self._schema_ids.get(name)
        if sid is None:
            body = dict(schema) if schema is not None else schemas.SCHEMAS.get(name)
            if body is None:
                body = {**schemas.GENERIC, "title": name}
            sid = self._writer.register_schema(name=name, encoding=SchemaEncoding.JSONSchema,
                                               data=json.dumps(body).encode())
            self._schema_ids[name] = sid
        return sid

    def _check_encoding(self, topic: str, encoding: str) -> None:
        registered = self._channel_encodings.get(topic)
        if registered is not None and registered != encoding:
            raise LogError(f"{topic}: already a {registered!r} channel, cannot also write {encoding!r} to it")

    def _json_channel(self, topic: str, schema_name: str | None, schema: Mapping[str, Any] | None) -> int:
        cid = self._channel_ids.get(topic)
        if cid is None or self._channel_encodings[topic] != MessageEncoding.JSON:
            self._check_encoding(topic, MessageEncoding.JSON)
            if not isinstance(topic, str) or not topic:
                raise LogError(f"topic must be a non-empty string, got {topic!r}")
            name = schema_name or schemas.TOPIC_SCHEMA.get(topic) or "tvpomdp.Record"
            cid = self._writer.register_channel(topic=topic, message_encoding=MessageEncoding.JSON,
                                                schema_id=self._schema_id(name, schema))
            self._channel_ids[topic] = cid
            self._channel_encodings[topic] = MessageEncoding.JSON
        return cid

    def _raw_channel(self, topic: str, encoding: str) -> int:
        cid = self._channel_ids.get(topic)
        if cid is None or self._channel_encodings[topic] != encoding:
            self._check_encoding(topic, encoding)
            if not isinstance(topic, str) or not topic:
                raise LogError(f"topic must be a non-empty string, got {topic!r}")
            cid = self._writer.register_channel(topic=topic, message_encoding=encoding, schema_id=0)
            self._channel_ids[topic] = cid
            self._channel_encodings[topic] = encoding
        return cid

    # ------------------------------------------------------------------ writing
    def write(
        self,
        topic: str,
        obj: Any,
        log_time_ns: int,
        *,
        schema_name: str | None = None,
        schema: Mapping[str, Any] | None = None,
        publish_time_ns: int | None = None,
    ) -> None:
        """Write one JSON message (dict, dataclass, numpy values welcome)."""
        self._require_open()
        t = _check_log_time(log_time_ns, topic)
        try:
            data = encode_json(obj)
        except TypeError as exc:
            raise LogError(f"{topic}: {exc}") from exc
        with critical:  # a schema, a channel and a message: whole records or none (see interrupts)
            cid = self._json_channel(topic, schema_name, schema)
            if self._stats is None:
                self._add(topic, cid, t, data, publish_time_ns)
            else:
                self._append_message(topic, cid, t, data, t if publish_time_ns is None else int(publish_time_ns))

    def write_raw(self, topic: str, data: bytes, log_time_ns: int, *, encoding: str = MAVLINK_ENCODING,
                  publish_time_ns: int | None = None) -> None:
        """Write bytes on a schemaless channel (raw MAVLink frames by default)."""
        self._require_open()
        t = _check_log_time(log_time_ns, topic)
        with critical:
            cid = self._raw_channel(topic, encoding)
            if self._stats is None:
                self._add(topic, cid, t, bytes(data), publish_time_ns)
            else:
                self._append_message(topic, cid, t, bytes(data), t if publish_time_ns is None else int(publish_time_ns))

    def _append_message(self, topic: str, cid: int, t: int, data: bytes, publish: int) -> None:
        """The Message record add_message would write, byte for byte (see __init__)."""
        if self._pending_records.count:
            self._flush_records()
        stats = self._stats
        if stats.message_count == 0 or t < stats.message_start_time:
            stats.message_start_time = t
        if t > stats.message_end_time:
            stats.message_end_time = t
        stats.channel_message_counts[cid] += 1
        stats.message_count += 1
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        self._stream.write(_MESSAGE_HEADER.pack(_MESSAGE_OPCODE, _MESSAGE_FIXED + len(data), cid, seq & 0xFFFFFFFF,
                                                t, publish) + data)
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.maybe_flush()

    def write_mavlink(self, direction: str, frame: bytes, log_time_ns: int) -> None:
        """A raw MAVLink frame on ``/mavlink/in`` or ``/mavlink/out``."""
        if direction not in ("in", "out"):
            raise LogError(f"direction must be 'in' or 'out', got {direction!r}")
        self.write_raw(MAVLINK_IN if direction == "in" else MAVLINK_OUT, frame, log_time_ns)

    def mavlink_tap(self, to_log_ns: Callable[[int], int] | None = None) -> Callable[[Any], None]:
        """A callback for :meth:`Link.add_tap` that logs every frame.

        ``to_log_ns`` maps the frame's monotonic arrival time to the log's time base (identity if
        the loop also logs on the link's monotonic clock).
        """

        def tap(frame: Any) -> None:
            t = frame.monotonic_ns if to_log_ns is None else to_log_ns(frame.monotonic_ns)
            self.write_mavlink(frame.direction, frame.data, t)

        return tap

    def _add(self, topic: str, cid: int, t: int, data: bytes, publish_time_ns: int | None) -> None:
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        self._writer.add_message(channel_id=cid, log_time=t, data=data,
                                 publish_time=t if publish_time_ns is None else int(publish_time_ns),
                                 sequence=seq & 0xFFFFFFFF)
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.maybe_flush()

    # ------------------------------------------------------------------ durability
    def maybe_flush(self) -> bool:
        """Flush if ``flush_interval_s`` has passed since the last flush; True if it did."""
        if self._clock() - self._last_flush_s >= self.flush_interval_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk and push everything to the OS (and disk with ``fsync``)."""
        self._require_open()
        try:
            with critical:
                self._writer.flush()
                self._stream.flush()
                if self.fsync and hasattr(self._stream, "fileno"):
                    os.fsync(self._stream.fileno())
        except OSError as exc:
            raise LogError(f"cannot write log {self.path or self._stream}: {exc}") from exc
        self._last_flush_s = self._clock()

    def close(self) -> None:
        """Write the summary and footer, and close the file if we opened it."""
        if self._closed:
            return
        with critical:  # a Ctrl-C during close still gets the whole footer
            try:
                self._writer.finish()
                self._stream.flush()
                if self.fsync and hasattr(self._stream, "fileno"):
                    os.fsync(self._stream.fileno())
            finally:
                self._closed = True
                if self._owns_stream:
                    self._stream.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def _require_open(self) -> None:
        if getattr(self, "_closed", False):
            raise LogError(f"log {self.path or '<stream>'} is already closed")

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    _last_flush_s: float = -math.inf
