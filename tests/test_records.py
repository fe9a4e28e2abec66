"""Typed run records: one form per record, flowing one way to the log, the metrics and the sinks.

The mission test flies a short lockstep SITL mission (in-process SITL, GPS faults on so repeated and
rejected fixes occur) with a sink that keeps every record it is handed, then checks that the log
holds exactly those records (each record's log form is the logged JSON, byte for byte, in order),
that every logged object parses back into a record equal to the one the run made, and that the
metrics fed the sink's records, the run's own summary and the replayed summary agree.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from sitl.cli import InprocSitl
from tvpomdp_hil.controller import BrainSettings
from tvpomdp_hil.errors import LogError
from tvpomdp_hil.geodesy import GeoOrigin
from tvpomdp_hil.mcaplog import topics
from tvpomdp_hil.mcaplog.reader import LogReader, LogRecord
from tvpomdp_hil.mcaplog.writer import encode_json
from tvpomdp_hil.metrics import RunMetrics
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.records import (
    AutoStep,
    BeliefRecord,
    DecisionRecord,
    EstimateRecord,
    Event,
    EvidenceRecord,
    GpsFix,
    MissionItemReached,
    RecordError,
    RejectedFix,
    RepeatedFix,
    SetpointRecord,
    StatusText,
    TrackPoint,
    TruthDeviation,
    TruthPosition,
    TruthT,
    enu_course_to_compass,
)
from tvpomdp_hil.replay import log_records, replay_log
from tvpomdp_hil.scenarios import load_scenario
from tvpomdp_hil.session import RunOptions, run_mission

EPOCH = "1767225600"

EXAMPLES = [
    GpsFix(1_234_567_891, -35.3632621, 149.1652374, 584.09, 1.5),
    GpsFix(7, 40.0, -88.0, 200.0, None),
    TruthPosition(2_000_000_001, -35.36, 149.16),
    RejectedFix(12.5, "no 3D fix (fix_type 2)", 2, 12_500_000, -35.36, 149.16),
    RejectedFix(3.0, "invalid coordinates (nan, nan)", 3, 3_000_000, None, None),
    RepeatedFix(4.2, 4_200_000),
    TrackPoint(4.2, 10.25, -3.5),
    TruthT(0.1, 0.995),
    TruthDeviation(10.0, -7.25),
    EstimateRecord(0.0, 0.5, "mpse", EvidenceRecord(False, "first step")),
    EstimateRecord(10.0, 0.48, "mpse", EvidenceRecord(True, "", 0.0, (12.5, 0.75), 0.943, -1.2, 1.1, 96)),
    EstimateRecord(20.0, 0.48, "window", EvidenceRecord(False, "too few fixes", 10.0, (1.0, 1.0), 0.5, None, None, 3)),
    BeliefRecord(10.0, 1.0, 2.0, 0.5, 0.01, 0.6, 3.2, 41, 0.12),
    DecisionRecord(10.0, 0.48, 3, "full ahead", 0.25, 2.5, 12.75, 4, "mpse", {"solve_ms": 3.5}, 17.25),
    DecisionRecord(0.0, 0.5, 0, "stop", 1.0, 0.0, -1.0, 0, "dt-pomdp"),
    SetpointRecord(10.0, 1.3, 2.5, True),
    AutoStep(30.0, 4),
    AutoStep(0.0, None),
    MissionItemReached(31.5, 5),
    Event(5_000_000_000, "link lost", 3, "link_lost", {"silence_s": 3.1}),
    Event(5_000_000_001, "vehicle in AUTO"),
    StatusText(6_000_000_000, "Throttle armed", 2),
]


@pytest.mark.parametrize("record", EXAMPLES, ids=lambda r: type(r).__name__)
def test_every_record_type_round_trips_through_its_log_form(record: Any) -> None:
    """JSON bytes → from_log → the same record; and the record's log form is what its parser reads."""
    logged = json.loads(encode_json(record.to_log()))
    back = type(record).from_log(logged)
    assert back == record
    assert encode_json(back.to_log()) == encode_json(record.to_log())
    assert topics.RECORD_TYPE[topics.topic_of(record)] is type(record)


_num = st.floats(allow_nan=False, allow_infinity=False, width=64)
_opt = st.one_of(st.none(), _num)


@settings(max_examples=150, derandomize=True, deadline=None)
@given(t_ns=st.integers(0, 2**63), lat=st.floats(-90, 90), lon=st.floats(-180, 180), alt=_num,
       sigma=st.one_of(st.none(), st.floats(1e-150, 1e150)), t=_num, e=_num, n=_num)
def test_fix_and_track_records_round_trip_for_any_finite_values(t_ns: int, lat: float, lon: float, alt: float,
                                                                 sigma: float | None, t: float, e: float,
                                                                 n: float) -> None:
    """The fix's σ is logged as σ² and read back by a square root: exact for every finite σ that squares
    to a normal float (the log keeps σ² rounded once)."""
    for rec in (GpsFix(t_ns, lat, lon, alt, sigma), TruthPosition(t_ns, lat, lon), TrackPoint(t, e, n),
                RejectedFix(t, "r", 2, t_ns, lat, None), RepeatedFix(t, t_ns)):
        assert type(rec).from_log(json.loads(encode_json(rec.to_log()))) == rec


@settings(max_examples=150, derandomize=True, deadline=None)
@given(t=_num, T=st.floats(0, 1), lik=st.tuples(st.floats(0, 1e300), st.floats(0, 1e300)), z=_opt, res=_opt, n=st.integers(0, 10**6),
       usable=st.booleans(), action=st.integers(0, 100), value=_num, lat=_opt)
def test_decision_step_records_round_trip_for_any_finite_values(t: float, T: float, lik: tuple[float, float],
                                                                z: float | None, res: float | None, n: int,
                                                                usable: bool, action: int, value: float,
                                                                lat: float | None) -> None:
    ev = EvidenceRecord(usable, "why", t, lik, z, res, res, n)
    for rec in (EstimateRecord(t, T, "mpse", ev), DecisionRecord(t, T, action, "a", value, value, value, n, "p",
                                                                 {"x": [value]}, lat),
                SetpointRecord(t, value, value, usable), BeliefRecord(t, value, value, value, value, value, value, n, T)):
        assert type(rec).from_log(json.loads(encode_json(rec.to_log()))) == rec


def test_non_finite_values_are_logged_as_null_and_read_back_as_nan() -> None:
    logged = json.loads(encode_json(TruthT(1.0, math.nan).to_log()))
    assert logged == {"t_s": 1.0, "T": None}
    assert math.isnan(TruthT.from_log(logged).T)


def test_the_log_forms_keep_the_logs_field_names_and_order() -> None:
    """The shapes older logs hold (replay reads them with these parsers)."""
    d = DecisionRecord(10.0, 0.48, 3, "a", 0.25, 2.5, 12.75, 4, "mpse", {}, 17.25).to_log()
    assert list(d) == ["t_s", "action", "label", "value", "latency_ms", "planner", "T_hat", "next_waypoint",
                       "course_rad", "speed_mps", "info"]
    e = EXAMPLES[10].to_log()
    assert list(e) == ["t_s", "T_hat", "estimator", "step_start_s", "likelihood", "z", "residual_deg", "sigma_deg",
                       "n_fixes", "usable", "reason"]
    assert EXAMPLES[9].to_log() == {"t_s": 0.0, "T_hat": 0.5, "estimator": "mpse", "usable": False,
                                    "reason": "first step"}
    fix = EXAMPLES[0].to_log()
    assert fix["timestamp"] == {"sec": 1, "nsec": 234_567_891} and fix["position_covariance"][0] == 1.5**2
    assert fix["position_covariance_type"] == 2 and EXAMPLES[1].to_log()["position_covariance_type"] == 0
    assert StatusText(1, "x").to_log()["name"] == "autopilot" and "kind" not in StatusText(1, "x").to_log()
    assert DecisionRecord(0, 0, 0, "", 0.0, 0, 0, 0, "").heading_rad == pytest.approx(math.pi / 2)
    assert enu_course_to_compass(math.pi / 2) == 0.0


def test_a_malformed_object_is_an_error_naming_the_field_and_in_replay_the_message() -> None:
    with pytest.raises(RecordError, match="'east_m'"):
        TrackPoint.from_log({"t_s": 1.0, "north_m": 2.0})
    with pytest.raises(RecordError, match="'T_hat' must be a number"):
        DecisionRecord.from_log({"t_s": 1.0, "T_hat": "high"})
    with pytest.raises(RecordError, match="timestamp"):
        GpsFix.from_log({"timestamp": 5, "latitude": 1.0, "longitude": 2.0, "altitude": 0.0})
    with pytest.raises(RecordError, match="likelihood"):
        EvidenceRecord.from_log({"step_start_s": 0.0, "likelihood": [1.0], "usable": True})
    logged = [LogRecord(topics.TRACK, 1, {"t_s": 1.0, "east_m": 0.0, "north_m": 0.0}),
              LogRecord(topics.MAVLINK_IN, 2, b"\xfd"),  # not a record topic: skipped
              LogRecord(topics.TRACK, 3, {"t_s": 2.0, "east_m": 1.0})]
    it = log_records(logged, "run.mcap")
    assert next(it) == TrackPoint(1.0, 0.0, 0.0)
    with pytest.raises(LogError, match=r"run\.mcap: /track message 2 is not a TrackPoint: .*'north_m'"):
        next(it)


def test_metrics_score_only_the_record_types_they_know() -> None:
    sc = load_scenario("usv-s2")
    m = RunMetrics(sc.mission, load_profile("usv").reward)
    for rec in (Event(1, "x"), SetpointRecord(0.0, 0.0, 0.0, True), BeliefRecord(0, 0, 0, 0, 0, 0, 0, 0, 0)):
        m.on(rec)
    m.on(RepeatedFix(0.5, 1))
    m.on(RejectedFix(0.6, "bad"))
    m.on(GpsFix(1_000_000_000, 0.0, 0.0, 0.0, 1.5))
    m.on(GpsFix(1_500_000_000, 0.0, 0.0, 0.0, 1.5))
    m.on(TruthT(0.0, 0.8))
    m.on(DecisionRecord(1.0, 0.5, 0, "", 0.0, 0.0, 0.0, 0, "mpse", latency_ms=4.0))
    s = m.summary()
    assert (s["fixes"], s["fixes_rejected"], s["fixes_repeated"], s["decisions"]) == (2, 1, 1, 1)
    assert s["fix_rate_hz"] == pytest.approx(2.0) and s["mae"] == pytest.approx(0.3)
    assert s["decision_latency_ms_p50"] == 4.0


class Keep:
    """A record sink that keeps every record it is handed, with its log time."""

    def __init__(self) -> None:
        self.got: list[tuple[Any, int]] = []

    def __call__(self, record: Any, t_ns: int) -> None:
        self.got.append((record, t_ns))


@pytest.mark.slow
def test_the_log_the_metrics_and_a_sink_see_the_same_records(tmp_path: Path) -> None:
    sc = load_scenario("usv-s2")
    profile = load_profile(sc.vehicle)
    log = tmp_path / "run.mcap"
    sink = Keep()
    args = ["--vehicle", "usv", "--scenario", "usv-s2", "--seed", "4", "--lockstep", "--epoch", EPOCH,
            "--max-wall-s", "300", "--gps-hz", "5", "--gps-repeat", "--gps-bad", "12,2,2", "--gps-bad", "16,1,1"]
    with InprocSitl(args, name="test-records") as sitl:
        options = RunOptions(connect_url=sitl.url, duration_s=25.0, brain=BrainSettings(seed=4), lockstep=True,
                             log_path=log, scenario=sc.name, sinks=(sink,))
        result = run_mission(profile, sc.mission, options)
    kinds = {type(r) for r, _ in sink.got}
    assert {GpsFix, TrackPoint, RepeatedFix, RejectedFix, TruthT, TruthPosition, EstimateRecord, BeliefRecord,
            DecisionRecord, SetpointRecord, Event, StatusText} <= kinds
    assert all(r.latency_ms is not None for r, _ in sink.got if isinstance(r, DecisionRecord))

    # the log holds exactly the sink's records: same topic, log time and JSON bytes, in order
    with log.open("rb") as f:
        logged = [(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in make_reader(f).iter_messages(
            topics=list(topics.RECORD_TYPE), log_time_order=False)]
    assert logged == [(topics.topic_of(rec), t, encode_json(rec.to_log())) for rec, t in sink.got]

    # every logged object validates against the schema its channel names in the log
    import jsonschema
    with log.open("rb") as f:
        for schema, _ch, m in make_reader(f).iter_messages(topics=list(topics.RECORD_TYPE), log_time_order=False):
            assert schema is not None and schema.name != "tvpomdp.Record", _ch.topic
            jsonschema.validate(json.loads(m.data), json.loads(schema.data))

    # each logged object parses back into a record equal to the one the run made
    parsed = list(log_records(LogReader(log).read_all(), str(log)))
    assert parsed == [rec for rec, _ in sink.got]

    # one metrics code: the sink's records, the run's summary and the replay agree
    o = {k: float(v) for k, v in LogReader(log).read_metadata()["origin"].items()}
    m = RunMetrics(sc.mission, profile.reward, GeoOrigin(o["lat_deg"], o["lon_deg"], o["alt_m"]))
    for rec, _ in sink.got:
        m.on(rec)
    replayed, _ = replay_log(log)
    assert m.summary() == result.summary
    assert {k: replayed[k] for k in result.summary} == result.summary and replayed["matches_logged_summary"]
    assert result.summary["fixes_repeated"] > 0 and result.summary["fixes_rejected"] > 0


def test_each_topic_schema_lists_exactly_the_fields_its_records_write() -> None:
    """A Foxglove user reads the log's schemas: every logged object validates against its topic's
    schema, and an own ``tvpomdp.*`` schema names no field its record type never writes."""
    import jsonschema

    from tvpomdp_hil.mcaplog import schemas

    written: dict[str, set[str]] = {}
    for rec in EXAMPLES:
        topic = topics.topic_of(rec)
        name = schemas.TOPIC_SCHEMA.get(topic)
        assert name is not None, f"{topic} has no schema of its own"
        obj = json.loads(encode_json(rec.to_log()))
        jsonschema.validate(obj, schemas.SCHEMAS[name])
        written.setdefault(name, set()).update(obj)
    for name, keys in written.items():
        if name.startswith("tvpomdp."):
            assert set(schemas.SCHEMAS[name]["properties"]) == keys, name
    with pytest.raises(jsonschema.ValidationError):
        decision = next(r for r in EXAMPLES if isinstance(r, DecisionRecord))
        jsonschema.validate({**decision.to_log(), "step": 3}, schemas.DECISION)
