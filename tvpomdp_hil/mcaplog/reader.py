"""Read run logs in file order, including truncated ones (no summary, no footer), and recover them.

A file cut short by a crash has no summary or footer, and mcap's seeking reader then fails on
whatever bytes happen to sit where the footer should be. :class:`LogReader` never relies on the
summary: it streams records from the start (mcap's ``StreamReader``), yields every message of
every complete chunk, and stops cleanly at the first unreadable record, reporting
``truncated=True`` and how many messages it read. :func:`recover` rewrites that readable prefix
into a complete, indexed MCAP.

Reading is the stream reader's, record for record, at less cost per record (:func:`_stream_records`): the
file is memory-mapped and complete Message records are cut out of it directly; a reader given ``topics``
does not build the messages of the other channels, and most of a run log is raw ``/mavlink/*`` frames
that the replay never reads.
"""

from __future__ import annotations

import json
import mmap
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk, read_magic
from mcap.writer import CompressionType, Writer

from tvpomdp_hil.errors import LogError

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, length of what follows
_MESSAGE_FIELDS = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
RECORD_SIZE_LIMIT = 1 << 30


class LogRecord(NamedTuple):
    """One logged message: JSON channels give the decoded object, raw channels give bytes."""

    topic: str
    log_time_ns: int
    data: Any


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str


@dataclass(slots=True)
class ReadReport:
    messages: int = 0
    truncated: bool = False
    error: str = ""
    undecodable: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)


def _check_file(path: Path) -> None:
    if not path.exists():
        raise LogError(f"log {path}: no such file")
    if not path.is_file():
        raise LogError(f"log {path}: not a regular file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise LogError(f"log {path}: cannot read: {exc.strerror or exc}") from exc
    if not head:
        raise LogError(f"log {path}: empty file, not an MCAP log")
    if not MCAP_MAGIC.startswith(head) or (len(head) == len(MCAP_MAGIC) and head != MCAP_MAGIC):
        raise LogError(f"log {path}: not an MCAP file (bad magic {head!r})")


_JSON_DECODE = json.JSONDecoder().decode


def _json_value(data: bytes) -> Any:
    """``json.loads(data)``, without its encoding detection for the records a run log holds.

    ``json.loads`` of bytes guesses UTF-8/16/32 from the first bytes and decodes with
    ``surrogatepass``; data that starts with ``{`` and no NUL after it is UTF-8 to that guess, so it is
    decoded so here directly and parsed by a default decoder (~10 % of a replay's reading otherwise).
    """
    if data[:1] == b"{" and data[1:2] != b"\x00":
        return _JSON_DECODE(data.decode("utf-8", "surrogatepass"))
    return json.loads(data)


class _SkippingStreamReader(StreamReader):
    """mcap's ``StreamReader`` that reads the Message records of ``skip`` channels as bytes and drops them.

    mcap 1.6 offers no channel filter for unchunked files (they have no message index), and its
    per-message ``Message.read`` is most of a log's read time. A skipped record is still read whole, so
    the records that follow, the truncation point and its error are those of the plain stream reader:
    a record cut short is parsed by ``Message.read`` from the bytes that are there, which raises what
    reading it from the file would have raised.
    """

    def __init__(self, stream: Any, skip: set[int], **kwargs: Any) -> None:
        super().__init__(stream, **kwargs)
        self.skip = skip

    def _read_record(self, opcode: int, length: int) -> Any:
        if opcode != Opcode.MESSAGE or length < _MESSAGE_FIELDS.size:
            return super()._read_record(opcode, length)
        body = self._stream.read(length)
        if len(body) < length:
            return Message.read(ReadDataStream(BytesIO(body)), length)
        channel_id, sequence, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(body)
        if channel_id in self.skip:
            return None
        return Message(channel_id=channel_id, log_time=log_time, data=body[_MESSAGE_FIELDS.size:],
                       publish_time=publish_time, sequence=sequence)


def _stream_records(f: Any, skip: set[int]) -> Iterator[Any]:
    """The records ``StreamReader(f).records`` yields (bar the messages of ``skip`` channels), faster.

    Hand-written because mcap's reader spends ~10 µs of Python per record on its generic loop (three
    reads and a dispatch) and a USV run log has ~94 k records. Complete Message records are cut out
    of the memory-mapped file here; every other record is read by mcap's own record readers at its
    offset; from the first record whose header or body runs past the end of the file (or past
    :data:`RECORD_SIZE_LIMIT`) on, mcap's stream reader reads the rest, so a truncated log ends at the
    same record with the same error as it would under mcap alone.
    """
    try:
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    except (ValueError, OSError, AttributeError):  # not mappable: mcap's stream reader throughout
        yield from _SkippingStreamReader(f, skip, record_size_limit=RECORD_SIZE_LIMIT).records
        return
    with buf:
        reader = _SkippingStreamReader(buf, skip, skip_magic=True, record_size_limit=RECORD_SIZE_LIMIT)
        stream = reader._stream
        read_magic(stream)
        end, pos = len(buf), buf.tell()
        header, fields = _RECORD_HEADER, _MESSAGE_FIELDS
        while pos + header.size <= end:
            opcode, length = header.unpack_from(buf, pos)
            body = pos + header.size
            if length > RECORD_SIZE_LIMIT or body + length > end:
                break
            if opcode == Opcode.MESSAGE and length >= fields.size:
                pos = body + length
                channel_id, sequence, log_time, publish_time = fields.unpack_from(buf, body)
                if channel_id not in skip:
                    yield Message(channel_id=channel_id, log_time=log_time, data=buf[body + fields.size:pos],
                                  publish_time=publish_time, sequence=sequence)
                continue
            buf.seek(body)
            record = reader._read_record(opcode, length)
            padding = length - (buf.tell() - body)
            if padding > 0:
                stream.read(padding)
            if isinstance(record, Chunk):
                yield from breakup_chunk(record)
            elif record:
                yield record
            if isinstance(record, Footer):
                read_magic(stream)
                return
            pos = buf.tell()
        buf.seek(pos)
        yield from reader.records


class LogReader:
    """Iterate a run log as :class:`LogRecord` in file order; tolerant of truncation.

    After (or during) iteration: ``truncated``, ``messages_read``, ``error``, ``channels`` and
    ``metadata`` describe what was read. Each iteration re-reads the file from the start.
    """

    def __init__(self, path: str | os.PathLike[str], *, topics: Iterable[str] | None = None) -> None:
        self.path = Path(path)
        _check_file(self.path)
        self.topics = None if topics is None else frozenset(topics)
        self.report = ReadReport()
        self.channels: dict[str, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.complete = False

    @property
    def truncated(self) -> bool:
        return self.report.truncated

    @property
    def messages_read(self) -> int:
        return self.report.messages

    @property
    def error(self) -> str:
        return self.report.error

    def __iter__(self) -> Iterator[LogRecord]:
        return self.records()

    def records(self) -> Iterator[LogRecord]:
        self.report = ReadReport()
        self.complete = False
        for rec in self._raw_records():
            if isinstance(rec, tuple):
                channel, message = rec
                info = self.channels.get(channel.topic)
                if info is None or (self.topics is not None and channel.topic not in self.topics):
                    continue
                data: Any = message.data
                if channel.message_encoding == "json":
                    try:
                        data = _json_value(message.data)
                    except ValueError:
                        self.report.undecodable += 1
                        continue
                else:
                    data = bytes(data)
                self.report.messages += 1
                self.report.per_topic[channel.topic] = self.report.per_topic.get(channel.topic, 0) + 1
                yield LogRecord(channel.topic, message.log_time, data)

    def read_all(self) -> list[LogRecord]:
        return list(self.records())

    def read_metadata(self) -> dict[str, dict[str, str]]:
        """Read the whole file and return its metadata records (name → key → value)."""
        for _ in self.records():
            pass
        return self.metadata

    def _raw_records(self) -> Iterator[tuple[Channel, Message]]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        skip: set[int] = set()  # ids of channels whose messages nobody asked for
        self.metadata = {}
        try:
            with open(self.path, "rb") as f:
                for record in _stream_records(f, skip):
                    if isinstance(record, Message):
                        channel = channels.get(record.channel_id)
                        if channel is None:
                            self.report.undecodable += 1
                            continue
                        yield channel, record
                    elif isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                        if self.topics is not None and record.topic not in self.topics:
                            skip.add(record.id)
                        else:
                            skip.discard(record.id)
                        schema = schemas.get(record.schema_id)
                        self.channels.setdefault(record.topic, ChannelInfo(
                            record.topic, record.message_encoding,
                            schema.name if schema else "", schema.encoding if schema else "",
                        ))
                    elif isinstance(record, Metadata):
                        self.metadata[record.name] = dict(record.metadata)
                    elif isinstance(record, Footer):
                        self.complete = True
        except Exception as exc:  # EndOfFile, RecordLengthLimitExceeded, bad chunk, ... = cut here
            self.report.truncated = True
            self.report.error = f"{type(exc).__name__}: {exc}"
        if not self.complete and not self.report.truncated:
            self.report.truncated = True
            self.report.error = "no footer"


def read_log(path: str | os.PathLike[str], *, topics: Iterable[str] | None = None) -> tuple[list[LogRecord], LogReader]:
    """All records of a log plus the reader (for ``truncated``, ``metadata``, ``channels``)."""
    reader = LogReader(path, topics=topics)
    return reader.read_all(), reader


def decode_metadata_value(value: str) -> Any:
    """Undo :class:`LogWriter`'s JSON encoding of non-string metadata values."""
    try:
        return json.loads(value)
    except ValueError:
        return value


@dataclass(frozen=True, slots=True)
class RecoverReport:
    messages: int
    truncated: bool
    error: str


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> RecoverReport:
    """Rewrite the readable prefix of ``src`` into a complete, indexed MCAP at ``dst``."""
    src_p, dst_p = Path(src), Path(dst)
    _check_file(src_p)
    if dst_p.exists() and dst_p.resolve() == src_p.resolve():
        raise LogError(f"recover: destination {dst_p} is the source file")
    messages = 0
    truncated = False
    error = ""
    complete = False
    try:
        out = open(dst_p, "wb")  # noqa: SIM115
    except OSError as exc:
        raise LogError(f"recover: cannot create {dst_p}: {exc.strerror or exc}") from exc
    with out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        schema_map: dict[int, int] = {0: 0}
        channel_map: dict[int, int] = {}
        started = False
        try:
            with open(src_p, "rb") as f:
                for record in StreamReader(f, record_size_limit=1 << 30).records:
                    name = type(record).__name__
                    if name == "Header":
                        writer.start(profile=record.profile, library=record.library or "tvpomdp-hil recover")
                        started = True
                    elif isinstance(record, Schema) and record.id not in schema_map:
                        schema_map[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                    elif isinstance(record, Channel) and record.id not in channel_map:
                        if record.schema_id in schema_map:
                            channel_map[record.id] = writer.register_channel(
                                record.topic, record.message_encoding, schema_map[record.schema_id],
                                dict(record.metadata),
                            )
                    elif isinstance(record, Message) and record.channel_id in channel_map:
                        writer.add_message(channel_map[record.channel_id], record.log_time, record.data,
                                           record.publish_time, record.sequence)
                        messages += 1
                    elif isinstance(record, Metadata):
                        writer.add_metadata(record.name, dict(record.metadata))
                    elif isinstance(record, Footer):
                        complete = True
        except Exception as exc:
            truncated = True
            error = f"{type(exc).__name__}: {exc}"
        if not started:
            writer.start(profile="", library="tvpomdp-hil recover")
        writer.finish()
    return RecoverReport(messages, truncated or not complete, error or ("" if complete else "no footer"))
