"""The log writer's own path for messages (raw frames and JSON records) writes what mcap writes."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tvpomdp_hil.mcaplog.reader import LogReader
from tvpomdp_hil.mcaplog.writer import LogWriter


def _write(buf: io.BytesIO, *, through_mcap: bool) -> None:
    w = LogWriter(buf, metadata={"vehicle": "usv"}, clock=lambda: 0.0)
    if through_mcap:
        w._stats = None  # every message through mcap's own Writer.add_message
    for i in range(300):
        w.write_mavlink("in" if i % 3 else "out", bytes([0xFD, i % 256]) * (1 + i % 7), 5_000 + 7 * i)
        if i % 10 == 0:
            w.write("/fix", {"i": i, "lat": -35.0 + i * 1e-6}, 5_000 + 7 * i, publish_time_ns=9 * i)
    w.write_raw("/mavlink/in", b"early", 1_000, publish_time_ns=3)  # out of order: the start time follows it
    w.close()


def test_raw_frames_are_written_byte_identical_to_mcaps_writer() -> None:
    ours, theirs = io.BytesIO(), io.BytesIO()
    _write(ours, through_mcap=False)
    _write(theirs, through_mcap=True)
    assert len(ours.getvalue()) > 10_000 and ours.getvalue() == theirs.getvalue()


def test_raw_frames_read_back_with_their_summary(tmp_path: Path) -> None:
    buf = io.BytesIO()
    _write(buf, through_mcap=False)
    path = tmp_path / "log.mcap"
    path.write_bytes(buf.getvalue())
    records = LogReader(path).read_all()
    assert len(records) == 300 + 30 + 1
    assert records[0].topic == "/mavlink/out" and records[0].data == bytes([0xFD, 0])
    assert [r.data for r in records if r.topic == "/fix"][3] == {"i": 30, "lat": -35.0 + 30e-6}
    with path.open("rb") as fh:
        stats = make_reader(fh).get_summary().statistics
    assert stats.message_count == 331 and stats.message_start_time == 1_000
    assert stats.message_end_time == 5_000 + 7 * 299
    assert sum(stats.channel_message_counts.values()) == 331


@pytest.mark.parametrize("chunked", [False, True])
def test_every_frame_is_counted_per_topic(chunked: bool) -> None:
    w = LogWriter(io.BytesIO(), chunked=chunked)
    for i in range(50):
        w.write_mavlink("in", b"\xfd" * 12, 1_000 + i)
    assert w.counts == {"/mavlink/in": 50} and w.message_count == 50
    w.close()
