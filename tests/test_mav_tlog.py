"""The codec and Vehicle against real ArduPilot Rover 4.7-dev SITL recordings (tlogs, both directions)."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import pytest

from tvpomdp_hil.mav import codec
from tvpomdp_hil.mav.link import offline_link
from tvpomdp_hil.mav.tlog import TlogStats, iter_tlog
from tvpomdp_hil.mav.vehicle import EventKind, Vehicle

DATA = Path(__file__).resolve().parent / "data"  # copies of the real ArduRover SITL recordings
ROVER = DATA / "ardurover-sitl-rover.tlog"
BOAT = DATA / "ardurover-sitl-motorboat.tlog"


def frames(path):
    stats = TlogStats()
    out = list(iter_tlog(path, stats))
    assert stats.bad == 0
    return out


@pytest.fixture(scope="module")
def rover():
    return frames(ROVER)


@pytest.fixture(scope="module")
def boat():
    return frames(BOAT)


def decoded(fr, kind, sysid=1):
    return [codec.decode(f.msg) for f in fr if f.msg.get_type() == kind and f.msg.get_srcSystem() == sysid]


def test_frame_counts(rover, boat):
    assert len(rover) == 7396 and len(boat) == 4158


@pytest.mark.parametrize("which,mav_type,kind", [("rover", 10, codec.VehicleKind.ROVER),
                                                 ("boat", 11, codec.VehicleKind.BOAT)])
def test_heartbeat_identity(request, which, mav_type, kind):
    hbs = decoded(request.getfixturevalue(which), "HEARTBEAT")
    assert {(h.sysid, h.compid, h.mav_type, h.kind, h.autopilot) for h in hbs} == {
        (1, 1, mav_type, kind, codec.Autopilot.ARDUPILOT)}


def test_mode_base_mode_status_table(rover):
    seen = {(h.mode, h.base_mode, h.system_status_name) for h in decoded(rover, "HEARTBEAT")}
    assert seen == {
        ("INITIALISING", 65, "CALIBRATING"),
        ("MANUAL", 65, "ACTIVE"),
        ("GUIDED", 9, "ACTIVE"),
        ("GUIDED", 137, "ACTIVE"),
        ("HOLD", 1, "CRITICAL"),
        ("HOLD", 129, "CRITICAL"),
        ("HOLD", 1, "STANDBY"),
        ("HOLD", 129, "STANDBY"),
    }
    armed = {h.armed for h in decoded(rover, "HEARTBEAT") if h.base_mode in (129, 137)}
    assert armed == {True}


def test_gcs_heartbeat_matches_ours(rover):
    gcs = decoded(rover, "HEARTBEAT", sysid=255)
    ours = codec.decode(codec.gcs_heartbeat())
    assert gcs and {(h.mav_type, h.autopilot, h.base_mode, h.custom_mode) for h in gcs} == {
        (ours.mav_type, ours.autopilot, ours.base_mode, ours.custom_mode)}
    assert {f.msg.get_srcComponent() for f in rover if f.msg.get_srcSystem() == 255} == {190}


def test_command_acks(rover, boat):
    acks = decoded(rover, "COMMAND_ACK")
    results = Counter((a.command_name, a.result_name) for a in acks)
    assert results == Counter({("REQUEST_MESSAGE", "ACCEPTED"): 4, ("SET_MESSAGE_INTERVAL", "ACCEPTED"): 2,
                               ("GET_MESSAGE_INTERVAL", "ACCEPTED"): 2, ("DO_SET_MODE", "ACCEPTED"): 3,
                               ("COMPONENT_ARM_DISARM", "ACCEPTED"): 4, ("NAV_SET_YAW_SPEED", "UNSUPPORTED"): 1})
    assert all(a.target_system == 255 and a.target_component == 190 for a in acks)
    assert [a.result for a in acks if a.command == 213] == [3]
    assert Counter(a.command_name for a in decoded(boat, "COMMAND_ACK")) == Counter(
        {"REQUEST_MESSAGE": 4, "DO_SET_MODE": 2, "COMPONENT_ARM_DISARM": 2})


def test_statustexts(rover, boat):
    texts = [t.text for t in decoded(rover, "STATUSTEXT")]
    assert texts.count("target not received last 3secs, stopping") == 2
    assert "ArduRover V4.7.0-dev (90700977)" in texts
    assert texts.count("Radio Failsafe") == 2 and texts.count("GCS Failsafe Cleared") == 2
    timeout = [t for t in decoded(rover, "STATUSTEXT") if t.text.startswith("target not received")]
    assert {t.severity_name for t in timeout} == {"WARNING"}
    prearm = [t for t in decoded(boat, "STATUSTEXT") if t.text.startswith("PreArm")]
    assert prearm[0].severity_name == "CRITICAL"


def test_guided_timeout_three_seconds_after_last_target(rover):
    last_target_us = None
    gaps = []
    for f in rover:
        kind = f.msg.get_type()
        if kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET") and f.msg.type_mask != 3580:
            last_target_us = f.t_unix_us
        elif kind == "STATUSTEXT" and codec.decode(f.msg).text.startswith("target not received"):
            gaps.append((f.t_unix_us - last_target_us) / 1e6)
    assert len(gaps) == 2 and all(2.9 < g < 3.2 for g in gaps)


def test_gps_fix(rover):
    fixes = decoded(rover, "GPS_RAW_INT")
    good = [f for f in fixes if f.fix_type > 0]
    assert {(f.fix_type, f.satellites) for f in good} == {(6, 10)}
    assert all(f.has_3d_fix for f in good)
    assert all(abs(f.lat_deg + 35.3633) < 0.01 and abs(f.lon_deg - 149.1652) < 0.01 for f in good)
    assert all(not f.has_3d_fix for f in fixes if f.fix_type == 0)


def test_home_position_quirk(rover):
    homes = decoded(rover, "HOME_POSITION")
    assert homes[0].lat_deg == pytest.approx(-35.363261) and homes[0].alt_m == pytest.approx(0.19)
    assert any(h.alt_m == pytest.approx(583.99) for h in homes)


def test_setpoints_sent_in_recording_match_our_encoders(rover):
    sent = [f.msg for f in rover if f.msg.get_srcSystem() == 255]
    vel = [m for m in sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.type_mask == 3559]
    ours = codec.heading_speed_local_ned(0.0, 1.0, target_system=1, with_yaw=False)
    for m in vel:
        assert (m.coordinate_frame, m.type_mask) == (ours.coordinate_frame, ours.type_mask)
        assert (m.vx, m.vy) == pytest.approx((ours.vx, ours.vy))
    att = [m for m in sent if m.get_type() == "SET_ATTITUDE_TARGET"]
    ours_att = codec.attitude_heading_speed(math.pi / 2, 1.0, 5.0, target_system=1)
    assert att and all(m.type_mask == ours_att.type_mask for m in att)
    assert all(m.thrust == pytest.approx(ours_att.thrust) for m in att)
    assert all(list(m.q) == pytest.approx(ours_att.q, abs=1e-6) for m in att)


def test_simstate_truth_and_system_time(rover):
    sims = decoded(rover, "SIMSTATE")
    assert sims and all(abs(s.lat_deg + 35.3633) < 0.01 for s in sims)
    times = decoded(rover, "SYSTEM_TIME")
    boots = [t.time_boot_ms for t in times]
    assert boots == sorted(boots)


def replay_vehicle(fr):
    """Drive a Vehicle from the recording's vehicle->GCS frames on a clock that follows the tlog."""
    now = {"t": fr[0].t_unix_us / 1e6}
    link = offline_link()
    v = Vehicle(link, clock=lambda: now["t"])
    for f in fr:
        if f.msg.get_srcSystem() != 1:
            continue
        now["t"] = f.t_unix_us / 1e6
        link.feed(bytes(f.msg.get_msgbuf()), queue=True)
        v.poll()
    return v


def test_vehicle_tracks_recorded_rover_run(rover):
    v = replay_vehicle(rover)
    events = v.drain_events()
    modes = [e.data["new"] for e in events if e.kind is EventKind.MODE_CHANGED]
    assert modes == ["MANUAL", "GUIDED", "HOLD", "GUIDED", "HOLD"]
    arms = [e.kind for e in events if e.kind in (EventKind.ARMED, EventKind.DISARMED)]
    assert arms == [EventKind.ARMED, EventKind.DISARMED, EventKind.ARMED, EventKind.DISARMED]
    assert not [e for e in events if e.kind is EventKind.LINK_LOST]  # vehicle heartbeats never stopped
    assert v.state.mode == "HOLD" and not v.armed and v.link_ok
    assert v.last_fix.fix_type == 6 and v.home is not None
    assert v.link.stats.bad_frames == 0


def test_tlog_writer_tap_roundtrip(tmp_path):
    from tvpomdp_hil.mav.dialect import new_parser
    from tvpomdp_hil.mav.tlog import TlogWriter

    path = tmp_path / "session.tlog"
    link = offline_link(clock_ns=lambda: 5_000_000_000)
    with TlogWriter(path, unix_offset_ns=1_700_000_000_000_000_000) as tlog:
        link.add_tap(tlog.tap)
        link.feed(bytes(codec.vehicle_heartbeat(custom_mode=4).pack(new_parser(1, 1))))
        link.send(codec.gcs_heartbeat())
        link.feed(b"\x00\x01garbage")  # not tapped
    back = frames(path)
    assert [f.msg.get_srcSystem() for f in back] == [1, 255]
    assert {f.t_unix_us for f in back} == {1_700_000_005_000_000}
    assert codec.decode(back[0].msg).mode == "HOLD"


def test_corrupt_tlog_tail_is_skipped(tmp_path):
    data = ROVER.read_bytes()[:20_000]
    broken = tmp_path / "broken.tlog"
    broken.write_bytes(data[:10_000] + b"\xff" * 100 + data[10_000:15_003])
    stats = TlogStats()
    got = list(iter_tlog(broken, stats))
    assert stats.frames == len(got) > 100 and stats.bad > 0
