"""LogReader's own record loop and its channel skipping read exactly what mcap's stream reader reads.

The reference is mcap's ``StreamReader`` over the same bytes, filtered after parsing (the reader
before it cut records out of a memory map and skipped unwanted channels). Cut copies of a log end
at every kind of place: inside a record header, a message body, a channel or metadata record, the
summary; the reader must yield the same records, stop at the same point and report the same error.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from tvpomdp_hil.mcaplog import LogReader, LogWriter, location_fix, topics

MS = 1_000_000
WANTED = (topics.FIX, topics.DECISION)


def _write(path: Path, *, chunked: bool, n: int = 60) -> None:
    with LogWriter(path, metadata={"seed": 3, "config": {"dt_s": 0.1}}, chunked=chunked, chunk_size=2048) as w:
        for i in range(n):
            t = 1_000_000_000 + i * 100 * MS
            w.write_mavlink("in", bytes([0xFD, i % 256]) + bytes(i % 30), t)
            w.write(topics.FIX, location_fix(t, -35.36 + i * 1e-6, 149.16, 584.0), t)
            w.write_mavlink("out", bytes([0xFD, 0, i % 256]), t + 1)
            if i % 7 == 0:  # channels registered part-way through, as a run registers them
                w.write(f"/extra/{i}", {"i": i}, t + 2)
            w.write(topics.DECISION, {"step": i, "value": i * 0.25}, t + 3)
        w.add_metadata("summary", {"mae": 0.125})


def _reference(path: Path, wanted: tuple[str, ...] | None) -> tuple[list[tuple[str, int, object]], dict, str, bool, bool]:
    """(topic, log time, data) of the wanted messages, metadata, error text, footer seen and truncated,
    as mcap reads them."""
    channels: dict[int, Channel] = {}
    out: list[tuple[str, int, object]] = []
    metadata: dict[str, dict[str, str]] = {}
    error, complete = "", False
    try:
        with open(path, "rb") as f:
            for rec in StreamReader(f, record_size_limit=1 << 30).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    ch = channels[rec.channel_id]
                    if wanted is None or ch.topic in wanted:
                        data = json.loads(rec.data) if ch.message_encoding == "json" else bytes(rec.data)
                        out.append((ch.topic, rec.log_time, data))
                elif isinstance(rec, Metadata):
                    metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Footer):
                    complete = True
    except Exception as exc:
        error = f"{type(exc).__name__}: {exc}"
    return out, metadata, error or ("" if complete else "no footer"), complete, bool(error) or not complete


def _cut_points(size: int) -> list[int]:
    rng = np.random.default_rng(11)
    return sorted({8, 9, 17, 30, size - 1, size - 9, size - 30, *rng.integers(8, size, 120).tolist()})


@pytest.mark.parametrize("chunked", [False, True])
@pytest.mark.parametrize("wanted", [WANTED, None, ()])
def test_every_cut_reads_as_mcaps_stream_reader(tmp_path: Path, chunked: bool, wanted: tuple[str, ...] | None) -> None:
    full = tmp_path / "full.mcap"
    _write(full, chunked=chunked)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    errors = set()
    for n in [*_cut_points(len(data)), len(data)]:
        cut.write_bytes(data[:n])
        expected, metadata, error, complete, truncated = _reference(cut, wanted)
        reader = LogReader(cut, topics=wanted)
        got = [(r.topic, r.log_time_ns, r.data) for r in reader.read_all()]
        assert got == expected, f"cut at {n} of {len(data)} bytes"
        assert (reader.error, reader.complete, reader.truncated) == (error, complete, truncated), n
        assert reader.metadata == metadata, n
        errors.add(error.split(":")[0])
    assert len(expected) == {None: 249, WANTED: 120, (): 0}[wanted]  # the whole file was read at the end
    assert {"", "EndOfFile", "error"} <= errors  # complete, cut between or in a record, cut in a field


def test_skipped_channels_are_not_counted_and_the_rest_is(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _write(path, chunked=False, n=20)
    reader = LogReader(path, topics=[topics.FIX])
    records = reader.read_all()
    assert [r.topic for r in records] == [topics.FIX] * 20
    assert reader.report.per_topic == {topics.FIX: 20} and reader.messages_read == 20
    assert set(reader.channels) >= {topics.FIX, topics.MAVLINK_IN, topics.DECISION}  # every channel still known
    assert reader.complete and not reader.truncated


@pytest.mark.parametrize("data", [
    b'{"a":1,"b":[0.5,null]}', b'{"s":"\xed\xa0\x80"}', b'{"s":"\\ud800"}', b'{"x":NaN}', b"{", b"{\x00",
    b'{"a":1} trailing', b'{"s":"\xff"}', b"\xef\xbb\xbf{}", b"[1,2]", '{"u":"é"}'.encode("utf-16-le"), b"",
])
def test_json_records_decode_as_json_loads_does(data: bytes) -> None:
    from tvpomdp_hil.mcaplog.reader import _json_value

    def outcome(decode):  # the value, or the error's type and text
        try:
            return "ok", json.dumps(decode(data))
        except ValueError as exc:
            return type(exc).__name__, str(exc)

    assert outcome(_json_value) == outcome(json.loads)
