"""Codec: pure translation between our dataclasses and MAVLink messages (no sockets)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tvpomdp_hil.mav import codec
from tvpomdp_hil.mav.codec import Autopilot, Fix, VehicleKind
from tvpomdp_hil.mav.dialect import mavlink, new_parser


def roundtrip(msg):
    """Pack with a sender, parse with a separate receiver: what the wire would deliver."""
    buf = msg.pack(new_parser(1, 1))
    out = new_parser().parse_buffer(buf)
    assert out is not None and len(out) == 1
    return out[0]


def test_type_mask_constants_match_rover_documentation():
    assert codec.MASK_VEL_YAW == 2535
    assert codec.MASK_VEL_ONLY == 3559
    assert codec.MASK_POSITION_ONLY == 3580
    assert codec.MASK_ATTITUDE_HEADING_SPEED == 7
    for mask in (codec.MASK_VEL_YAW, codec.MASK_VEL_ONLY):
        assert mask & codec.PT_ACC_IGNORE == codec.PT_ACC_IGNORE  # 4.7 drops targets without it


@given(lat=st.floats(-89.9, 89.9), lon=st.floats(-179.9, 179.9), alt=st.floats(-400, 9000),
       fix_type=st.integers(0, 8), sats=st.one_of(st.none(), st.integers(0, 254)),
       eph=st.one_of(st.none(), st.floats(0, 600)))
def test_fix_roundtrip(lat, lon, alt, fix_type, sats, eph):
    fix = Fix(time_usec=123_456_789, lat_deg=lat, lon_deg=lon, alt_m=alt, fix_type=fix_type, eph=eph,
              satellites=sats, h_acc_m=1.5, v_acc_m=3.0)
    back = codec.decode(roundtrip(codec.encode_fix(fix)), time_boot_ms=42)
    assert isinstance(back, Fix)
    assert back.time_usec == fix.time_usec and back.fix_type == fix_type and back.satellites == sats
    assert back.lat_deg == pytest.approx(lat, abs=1e-7) and back.lon_deg == pytest.approx(lon, abs=1e-7)
    assert back.alt_m == pytest.approx(alt, abs=1e-3)
    assert (back.eph is None) == (eph is None)
    assert back.h_acc_m == pytest.approx(1.5) and back.v_acc_m == pytest.approx(3.0)
    assert back.time_boot_ms == 42
    assert back.has_3d_fix == (fix_type >= 3)


@given(heading=st.floats(-math.pi, math.pi), speed=st.floats(0.0, 10.0))
def test_heading_speed_velocity_target(heading, speed):
    msg = roundtrip(codec.heading_speed_local_ned(heading, speed, target_system=1, with_yaw=False))
    assert msg.type_mask == 3559 and msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert math.hypot(msg.vx, msg.vy) == pytest.approx(speed, abs=1e-5)
    if speed > 0.01:
        assert codec.wrap_pi(math.atan2(msg.vy, msg.vx) - heading) == pytest.approx(0.0, abs=1e-4)
    with_yaw = roundtrip(codec.heading_speed_local_ned(heading, speed, target_system=1, with_yaw=True))
    assert with_yaw.type_mask == 2535
    assert codec.wrap_pi(with_yaw.yaw - heading) == pytest.approx(0.0, abs=1e-5)


@given(heading=st.floats(-math.pi, math.pi), speed=st.floats(-20.0, 20.0), wp=st.floats(0.5, 10.0))
def test_attitude_target_thrust_is_speed_over_wp_speed(heading, speed, wp):
    msg = roundtrip(codec.attitude_heading_speed(heading, speed, wp, target_system=1))
    assert msg.type_mask == codec.AT_BODY_YAW_RATE_IGNORE | 3
    assert not msg.type_mask & codec.AT_THROTTLE_IGNORE  # Rover needs throttle
    assert msg.thrust == pytest.approx(max(-1.0, min(1.0, speed / wp)), abs=1e-6)
    assert codec.wrap_pi(codec.quaternion_yaw(list(msg.q)) - heading) == pytest.approx(0.0, abs=1e-5)


def test_recorded_attitude_target_values():
    # The SITL run: yaw 90 deg, thrust 0.2 with WP_SPEED 5 gave 1 m/s.
    msg = codec.attitude_heading_speed(math.pi / 2, 1.0, 5.0, target_system=1)
    assert msg.thrust == pytest.approx(0.2)


def test_px4_velocity_setpoint_ignores_yaw():
    msg = roundtrip(codec.px4_velocity_setpoint(math.pi / 2, 2.0, target_system=1))
    assert msg.type_mask == 3559
    assert msg.vx == pytest.approx(0.0, abs=1e-6) and msg.vy == pytest.approx(2.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, "1"])
def test_encoders_reject_non_finite(bad):
    with pytest.raises(codec.CodecError, match="heading_rad"):
        codec.heading_speed_local_ned(bad, 1.0, target_system=1)
    with pytest.raises(codec.CodecError, match="wp_speed_mps"):
        codec.attitude_heading_speed(0.0, 1.0, 0.0, target_system=1)


def test_rover_modes_and_heartbeat_decode():
    assert codec.ROVER_MODE_NUMBERS["GUIDED"] == 15 and codec.ROVER_MODE_NUMBERS["HOLD"] == 4
    hb = roundtrip(codec.vehicle_heartbeat(type=11, base_mode=137, custom_mode=15))
    state = codec.decode(hb)
    assert state.autopilot is Autopilot.ARDUPILOT and state.kind is VehicleKind.BOAT
    assert state.mode == "GUIDED" and state.armed and state.guided_enabled


@pytest.mark.parametrize("name", ["OFFBOARD", "MANUAL", "POSCTL", "AUTO.MISSION", "AUTO.LOITER", "AUTO.RTL"])
def test_px4_mode_roundtrip(name):
    main, sub = codec.px4_custom_mode(name)
    hb = codec.vehicle_heartbeat(autopilot=codec.MAV_AUTOPILOT_PX4, custom_mode=(main << 16) | (sub << 24))
    assert codec.decode(roundtrip(hb)).mode == name
    cmd = codec.cmd_set_mode(Autopilot.PX4, name, target_system=1)
    assert (cmd.param1, cmd.param2, cmd.param3) == (1, main, sub)


def test_unknown_modes_are_named_in_errors():
    with pytest.raises(codec.CodecError, match="FLY"):
        codec.cmd_set_mode(Autopilot.ARDUPILOT, "FLY", target_system=1)
    with pytest.raises(codec.CodecError, match="AUTO.NOPE"):
        codec.px4_custom_mode("AUTO.NOPE")


def test_command_helpers():
    cmd = codec.cmd_set_mode(Autopilot.ARDUPILOT, "guided", target_system=1)
    assert (cmd.command, cmd.param1, cmd.param2) == (176, 1, 15)
    arm = codec.cmd_arm(True, force=True, target_system=1)
    assert (arm.command, arm.param1, arm.param2) == (400, 1, 2989)
    assert codec.cmd_arm(False, force=True, target_system=1).param2 == 21196
    interval = codec.cmd_set_message_interval(24, 10, target_system=1)
    assert (interval.command, interval.param1, interval.param2) == (511, 24, 100_000)
    assert codec.cmd_set_message_interval(24, -1, target_system=1).param2 == -1
    assert codec.cmd_request_message(242, target_system=1).param1 == 242
    with pytest.raises(codec.CodecError):
        codec.command_long(1, *range(8), target_system=1)


def test_misc_decoders():
    text = codec.decode(roundtrip(codec.encode_statustext(4, "target not received last 3secs, stopping")))
    assert text.severity_name == "WARNING" and text.text.endswith("stopping")
    ack = codec.decode(roundtrip(codec.encode_command_ack(213, 3)))
    assert (ack.command_name, ack.result_name, ack.accepted) == ("NAV_SET_YAW_SPEED", "UNSUPPORTED", False)
    nv = codec.decode(roundtrip(codec.encode_named_value(codec.TRUE_T_NAME, 0.75, 1000)))
    assert nv == codec.NamedValue(1000, "TRUE_T", 0.75)
    sim = codec.decode(roundtrip(mavlink.MAVLink_simstate_message(0, 0, 1.0, 0, 0, 0, 0, 0, 0, -353632610, 1491652300)))
    assert sim.lat_deg == pytest.approx(-35.363261) and sim.yaw_rad == pytest.approx(1.0)
    home = codec.decode(roundtrip(codec.encode_home(codec.HomePosition(-35.0, 149.0, 584.0))))
    assert home.alt_m == pytest.approx(584.0)
    assert codec.decode(roundtrip(mavlink.MAVLink_vfr_hud_message(0, 0, 0, 0, 0, 0))) is None
    assert codec.enum_name("MAV_RESULT", 999) == "999"
    ts = codec.decode(roundtrip(codec.timesync_request(77)))
    assert ts == codec.TimeSync(0, 77) and ts.is_request
