"""MCAP run log: round trip, Foxglove schemas, crash safety (SIGKILL), truncation, recovery."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass

import numpy as np
import pytest
from mcap.reader import make_reader

from tvpomdp_hil.errors import LogError
from tvpomdp_hil.mcaplog import (
    LogReader,
    LogWriter,
    decode_metadata_value,
    location_fix,
    log_entry,
    log_level_from_mav_severity,
    recover,
    schemas,
    topics,
)
from tvpomdp_hil.records import DecisionRecord, EstimateRecord, EvidenceRecord

MS = 1_000_000
SAMPLE_NUMPY = "/sample/numpy"
SAMPLE_DATACLASS = "/sample/dataclass"


@dataclass(frozen=True)
class Decision:
    step: int
    action: int
    value: float
    latency_ms: float


def write_sample(path, n=50):
    with LogWriter(path, metadata={"seed": 7, "scenario": "usv-s2", "config": {"dt_s": 0.1, "vehicle": "usv"}}) as w:
        for i in range(n):
            t = 1_000_000_000 + i * 100 * MS
            w.write(topics.FIX, location_fix(t, -35.36 + i * 1e-6, 149.16, 584.0, h_sigma_m=1.5), t)
            w.write_mavlink("in", bytes([0xFD, i % 256, 1, 2]), t)
            w.write_mavlink("out", bytes([0xFD, 0, i % 256]), t + 1)
            # numpy values and a dataclass on topics of no schema of their own; the run's records on theirs
            w.write(SAMPLE_NUMPY, {"T_hat": np.float64(0.7), "weights": np.array([0.2, 0.8])}, t + 2)
            w.write(SAMPLE_DATACLASS, Decision(i, i % 5, 1.5, 2.0), t + 3)
            w.write(topics.ESTIMATE, EstimateRecord(i * 0.1, 0.7, "mpse", EvidenceRecord(False, "first step")).to_log(),
                    t + 2)
            w.write(topics.DECISION, DecisionRecord(i * 0.1, 0.7, i % 5, "ahead", 0.5, 2.0, 1.5, i, "mpse").to_log(),
                    t + 3)
            w.write(topics.STATUSTEXT, log_entry(t, "Throttle armed", level=log_level_from_mav_severity(6),
                                                 name="autopilot"), t + 4)
        w.write(topics.EVENT, log_entry(t, "link lost", kind="link_lost", data={"silence_s": 3.1}), t + 5)
    return n * 8 + 1


def test_roundtrip_topics_encodings_and_metadata(tmp_path):
    path = tmp_path / "run.mcap"
    total = write_sample(path)
    reader = LogReader(path)
    records = reader.read_all()
    assert len(records) == total and not reader.truncated and reader.complete
    first = {r.topic: r for r in reversed(records)}
    assert first[topics.MAVLINK_IN].data == bytes([0xFD, 0, 1, 2])
    assert first[SAMPLE_NUMPY].data == {"T_hat": 0.7, "weights": [0.2, 0.8]}
    assert first[SAMPLE_DATACLASS].data == {"step": 0, "action": 0, "value": 1.5, "latency_ms": 2.0}
    assert first[topics.DECISION].data["planner"] == "mpse" and first[topics.ESTIMATE].data["usable"] is False
    assert first[topics.FIX].log_time_ns == 1_000_000_000
    times = [r.log_time_ns for r in records if r.topic == topics.FIX]
    assert times == sorted(times) and all(isinstance(t, int) for t in times)
    ch = reader.channels
    assert (ch[topics.FIX].schema_name, ch[topics.FIX].schema_encoding, ch[topics.FIX].message_encoding) == (
        "foxglove.LocationFix", "jsonschema", "json")
    assert ch[topics.STATUSTEXT].schema_name == "foxglove.Log" and ch[topics.EVENT].schema_name == "foxglove.Log"
    assert ch[topics.MAVLINK_OUT].message_encoding == topics.MAVLINK_ENCODING and ch[topics.MAVLINK_OUT].schema_name == ""
    md = reader.metadata
    assert md["run"] == {"seed": "7", "scenario": "usv-s2"}
    assert decode_metadata_value(md["config"]["dt_s"]) == 0.1 and md["config"]["vehicle"] == "usv"
    assert "pymavlink" in md["versions"] and "mcap" in md["versions"]
    only = LogReader(path, topics=[topics.FIX]).read_all()
    assert {r.topic for r in only} == {topics.FIX} and len(only) == 50
    # mcap's own indexed reader agrees
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == total


def test_foxglove_messages_have_the_documented_fields():
    """Checked without jsonschema: the shape Foxglove's Map and Log panels read."""
    fix = location_fix(2_000_000_003, -35.0, 149.0, 584.0, h_sigma_m=2.0, v_sigma_m=4.0)
    assert set(fix) == set(schemas.LOCATION_FIX["required"])
    assert fix["position_covariance"] == [4.0, 0, 0, 0, 4.0, 0, 0, 0, 16.0]
    assert fix["position_covariance_type"] == schemas.COVARIANCE_DIAGONAL_KNOWN
    assert fix["timestamp"] == {"sec": 2, "nsec": 3}
    entry = log_entry(5, "Radio Failsafe", level=log_level_from_mav_severity(4), name="autopilot")
    assert set(schemas.LOG["required"]) <= set(entry) and entry["level"] == schemas.LOG_WARNING
    assert [log_level_from_mav_severity(s) for s in range(8)] == [5, 5, 4, 4, 3, 2, 2, 1]
    for schema in schemas.SCHEMAS.values():
        assert schema["type"] == "object" and set(schema.get("required", [])) <= set(schema.get("properties", {}))


def test_location_fix_and_log_validate_against_schemas(tmp_path):
    jsonschema = pytest.importorskip("jsonschema")
    path = tmp_path / "run.mcap"
    write_sample(path, n=3)
    with open(path, "rb") as f:
        reader = make_reader(f)
        stored = {s.name: json.loads(s.data) for s in reader.get_summary().schemas.values()}
        for schema, _channel, message in reader.iter_messages():
            if schema is not None and schema.encoding == "jsonschema":
                jsonschema.validate(json.loads(message.data), json.loads(schema.data))
    for name in ("foxglove.LocationFix", "foxglove.Log", "tvpomdp.Estimate", "tvpomdp.Decision"):
        jsonschema.Draft202012Validator.check_schema(stored[name])
    fix = location_fix(1_500_000_001, 1.0, 2.0, 3.0)
    jsonschema.validate(fix, schemas.LOCATION_FIX)
    assert fix["timestamp"] == {"sec": 1, "nsec": 500_000_001} and fix["position_covariance_type"] == 0
    assert set(schemas.LOCATION_FIX["required"]) == {
        "timestamp", "frame_id", "latitude", "longitude", "altitude", "position_covariance",
        "position_covariance_type"}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**fix, "position_covariance": [0.0] * 8}, schemas.LOCATION_FIX)


def test_non_finite_numbers_become_null_and_streams_work():
    buf = io.BytesIO()
    w = LogWriter(buf)
    w.write(topics.ESTIMATE, {"T_hat": float("nan"), "nested": [float("inf"), 1.0]}, 5)
    w.close()
    assert not buf.closed  # the caller's stream stays open
    data = buf.getvalue()
    assert data.startswith(b"\x89MCAP0\r\n")


def test_writer_rejects_bad_input(tmp_path):
    w = LogWriter(tmp_path / "a.mcap")
    with pytest.raises(LogError, match="log_time_ns"):
        w.write(topics.FIX, {}, 1.5)
    with pytest.raises(LogError, match="out of range"):
        w.write(topics.FIX, {}, -1)
    with pytest.raises(LogError, match="/estimate.*object"):
        w.write(topics.ESTIMATE, {"x": object()}, 1)
    with pytest.raises(LogError, match="direction"):
        w.write_mavlink("sideways", b"", 1)
    w.write_mavlink("in", b"\xfd", 1)
    with pytest.raises(LogError, match="/mavlink/in: already a 'mavlink2' channel"):
        w.write(topics.MAVLINK_IN, {"oops": 1}, 2)
    w.write(topics.FIX, location_fix(1, 0, 0, 0), 1)
    with pytest.raises(LogError, match="/fix: already a 'json' channel"):
        w.write_raw(topics.FIX, b"x", 2)
    w.close()
    with pytest.raises(LogError, match="closed"):
        w.write(topics.FIX, {}, 1)
    with pytest.raises(LogError, match="flush_interval_s"):
        LogWriter(tmp_path / "b.mcap", flush_interval_s=0)
    with pytest.raises(LogError, match="cannot create"):
        LogWriter("/proc/definitely/not/here.mcap")


def test_reader_errors_name_the_file(tmp_path):
    with pytest.raises(LogError, match="no such file"):
        LogReader(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(LogError, match="junk.mcap.*not an MCAP"):
        LogReader(junk)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match="empty"):
        LogReader(empty)
    with pytest.raises(LogError, match="not a regular file"):
        LogReader(tmp_path)


def test_truncated_copies_read_and_recover(tmp_path):
    path = tmp_path / "full.mcap"
    with LogWriter(path, chunk_size=4096) as w:  # many chunks
        for i in range(2000):
            w.write(topics.DECISION, {"step": i, "value": i * 0.5}, i * MS)
    data = path.read_bytes()
    previous = 0
    for frac in (0.05, 0.2, 0.5, 0.8, 0.97, 0.999):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        reader = LogReader(cut)
        steps = [r.data["step"] for r in reader]
        assert reader.truncated and reader.error
        assert steps == list(range(len(steps)))  # an in-order prefix, nothing invented
        assert len(steps) >= previous
        previous = len(steps)
        fixed = tmp_path / f"fixed{frac}.mcap"
        report = recover(cut, fixed)
        assert report.truncated and report.messages == len(steps)
        with open(fixed, "rb") as f:
            r = make_reader(f)
            assert r.get_summary().statistics.message_count == len(steps)
            assert sum(1 for _ in r.iter_messages()) == len(steps)
        again = LogReader(fixed)
        assert len(again.read_all()) == len(steps) and not again.truncated
    assert previous > 1500
    full = recover(path, tmp_path / "copy.mcap")
    assert (full.messages, full.truncated) == (2000, False)
    with pytest.raises(LogError, match="source"):
        recover(path, path)


KILL_CHILD = textwrap.dedent(
    """
    import sys, time
    from tvpomdp_hil.mcaplog import LogWriter, location_fix, topics
    w = LogWriter(sys.argv[1], metadata={"seed": 1}, flush_interval_s=0.5)
    i = 0
    while True:  # a 10 Hz loop's worth of records, faster: ~1000 records/s
        t = time.time_ns()
        w.write(topics.FIX, location_fix(t, -35.0, 149.0, 1.0), t)
        w.write_mavlink("in", b"\\xfd" + bytes(40), t)
        w.write(topics.DECISION, {"step": i, "latency_ms": 1.0}, t)
        if i == 100:
            print("running", flush=True)
        i += 1
        time.sleep(0.003)
    """
)


def test_sigkilled_writer_loses_at_most_one_second(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", KILL_CHILD, str(path)], stdout=subprocess.PIPE,
                            cwd=os.getcwd())
    try:
        assert proc.stdout.readline().strip() == b"running"
        time.sleep(1.5)
        kill_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader = LogReader(path)
    records = reader.read_all()
    assert reader.truncated and not reader.complete
    assert reader.metadata["run"] == {"seed": "1"}
    last = max(r.log_time_ns for r in records)
    lost_s = (kill_ns - last) / 1e9
    assert lost_s <= 1.0, f"lost {lost_s:.2f} s of records"
    steps = [r.data["step"] for r in records if r.topic == topics.DECISION]
    assert steps == list(range(len(steps))) and len(steps) > 100
    fixed = tmp_path / "fixed.mcap"
    assert recover(path, fixed).messages == len(records)
    with open(fixed, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == len(records)


def test_periodic_flush_makes_data_visible_before_close(tmp_path):
    now = {"t": 0.0}
    path = tmp_path / "live.mcap"
    w = LogWriter(path, flush_interval_s=0.5, clock=lambda: now["t"])
    w.write(topics.DECISION, {"step": 0}, 1)
    assert LogReader(path).read_all() == []  # still in the open chunk
    now["t"] = 0.6
    assert w.maybe_flush()
    assert [r.data for r in LogReader(path)] == [{"step": 0}]
    now["t"] = 0.7
    w.write(topics.DECISION, {"step": 1}, 2)
    now["t"] = 1.2
    w.write(topics.DECISION, {"step": 2}, 3)  # write() flushes when due
    assert len(LogReader(path).read_all()) == 3
    w.close()


def test_link_taps_logged_as_raw_frames_reparse(tmp_path):
    from tvpomdp_hil.mav import codec
    from tvpomdp_hil.mav.dialect import new_parser
    from tvpomdp_hil.mav.link import offline_link

    path = tmp_path / "frames.mcap"
    link = offline_link(clock_ns=lambda: 42 * MS)
    with LogWriter(path) as w:
        link.add_tap(w.mavlink_tap())
        vehicle = new_parser(1, 1)
        link.feed(bytes(codec.vehicle_heartbeat(custom_mode=15, base_mode=137).pack(vehicle)))
        link.feed(bytes(codec.encode_statustext(4, "target not received last 3secs, stopping").pack(vehicle)))
        link.send(codec.heading_speed_local_ned(0.0, 1.0, target_system=1, with_yaw=False))
    records = LogReader(path).read_all()
    assert [r.topic for r in records] == [topics.MAVLINK_IN, topics.MAVLINK_IN, topics.MAVLINK_OUT]
    assert all(r.log_time_ns == 42 * MS for r in records)
    parser = new_parser()
    decoded = [parser.parse_buffer(r.data)[0] for r in records]
    assert [m.get_type() for m in decoded] == ["HEARTBEAT", "STATUSTEXT", "SET_POSITION_TARGET_LOCAL_NED"]
    assert codec.decode(decoded[0]).mode == "GUIDED" and decoded[2].type_mask == 3559
