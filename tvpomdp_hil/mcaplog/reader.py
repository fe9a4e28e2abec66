"""Read run logs in file order, including truncated ones (no summary, no footer), and recover them.

A file cut short by a crash has no summary or footer, and mcap's seeking reader then fails on
whatever bytes happen to sit where the footer should be. :class:`LogReader` never relies on the
summary: it streams records from the start (mcap's ``StreamReader``), yields every message of
every complete chunk, and stops cleanly at the first unreadable record, reporting
``truncated=True`` and how many messages it read. :func:`recover` rewrites that readable prefix
into a complete, indexed MCAP.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from tvpomdp_hil.errors import LogError

MCAP_MAGIC = b"\x89MCAP0\r\n"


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
                        data = json.loads(message.data)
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
        self.metadata = {}
        try:
            with open(self.path, "rb") as f:
                for record in StreamReader(f, record_size_limit=1 << 30).records:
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
