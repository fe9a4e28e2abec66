"""Black-box: pymavlink as a GCS against the SITL in its own process, over loopback TCP/UDP.

Every wait is bounded and measured in simulated time where it matters (SYSTEM_TIME / time_boot_ms),
so the checks hold at any speed-up.
"""

from __future__ import annotations

import math
import os
import random
import socket
import time
from collections.abc import Callable

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sitl.params import EXTRA_PARAMS  # noqa: E402
from sitl.testing import Gcs, SitlProcess  # noqa: E402

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink
N_PARAMS = 1235 + len(EXTRA_PARAMS)
SPEEDUP = 10.0


@pytest.fixture(scope="module")
def rover(start_module_sitl: Callable[[list[str]], SitlProcess]) -> SitlProcess:
    """One rover for the module's tests (each gets a fresh GCS connection to it)."""
    return start_module_sitl(["--vehicle", "turtlebot", "--scenario", "rover-s1", "--speedup", str(SPEEDUP), "--seed",
                              "3", "--link", "tcpin:127.0.0.1:0", "--link", "udpin:127.0.0.1:0", "--max-wall-s", "170"])


@pytest.fixture
def gcs(rover: SitlProcess, connect_gcs: Callable[..., Gcs]) -> Gcs:
    g = connect_gcs(rover.tcp_url, speedup=SPEEDUP)
    g.fine_clock()
    return g


def test_handshake_heartbeat_and_autopilot_version(gcs: Gcs) -> None:
    hb = gcs.heartbeat(lambda m: m.custom_mode != 16)
    assert (hb.type, hb.autopilot, hb.mavlink_version) == (mavlink.MAV_TYPE_GROUND_ROVER, 3, 3)
    assert hb.get_srcComponent() == 1
    # a MAVLink 2 frame (magic 0xFD, unsigned) with the full 9-byte HEARTBEAT payload (no trailing zeros)
    assert hb.get_msgbuf()[0] == 0xFD and hb.get_header().mlen == 9 and hb.get_header().incompat_flags == 0
    gcs.m.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    seen: list[str] = []
    gcs.wait(lambda m: seen.append(m.get_type()) or m.get_type() == "AUTOPILOT_VERSION", 5)
    assert "COMMAND_ACK" in seen and seen.index("COMMAND_ACK") < len(seen) - 1  # ACK first, then the message
    av = gcs.m.messages["AUTOPILOT_VERSION"]
    assert av.flight_sw_version == 0x04070000 and bytes(av.flight_custom_version) == b"90700977"
    assert av.capabilities == 61935


def test_full_parameter_download(gcs: Gcs) -> None:
    gcs.m.mav.param_request_list_send(1, 1)
    got: dict[int, str] = {}
    banner = gcs.text("ArduRover V4.7.0-dev (90700977)", 5)
    assert banner == (6, "ArduRover V4.7.0-dev (90700977)")
    t0 = time.monotonic()
    while len(got) < N_PARAMS and time.monotonic() - t0 < 30:
        m = gcs.pump()
        if m is not None and m.get_type() == "PARAM_VALUE" and m.param_index != 65535:
            assert m.param_count == N_PARAMS
            got[m.param_index] = m.param_id
    assert sorted(got) == list(range(N_PARAMS))
    names = set(got.values())
    for n in ("WP_SPEED", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_TIMEOUT", "FS_ACTION", "MAV_GCS_SYSID", "GUID_TIMEOUT",
              "SIM_DIST_PERIOD", "SIM_GPS1_HSIGMA", "SIM_MAV_LOSS_OUT"):
        assert n in names
    assert (got[0], got[1]) == ("FORMAT_VERSION", "LOG_BITMASK")
    gcs.m.mav.param_request_read_send(1, 1, b"WP_SPEED", -1)
    pv = gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "WP_SPEED", 5)
    assert pv.param_value == pytest.approx(0.22, abs=1e-6)
    echo = gcs.set_param("FS_TIMEOUT", 1.5)
    assert echo.param_index == 65535 and echo.param_value == pytest.approx(1.5)


def test_unknown_commands_are_unsupported(gcs: Gcs) -> None:
    assert gcs.command(mavlink.MAV_CMD_NAV_SET_YAW_SPEED, 0, 1) == mavlink.MAV_RESULT_UNSUPPORTED
    assert gcs.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED
    gcs.m.mav.command_int_send(1, 1, 0, 31998, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 31998, 5)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED and ack.target_system == 255 and ack.target_component == 190


def test_mode_changes_by_command_and_set_mode(gcs: Gcs) -> None:
    gcs.wait_ready()
    assert gcs.set_mode(15) == mavlink.MAV_RESULT_ACCEPTED
    hb = gcs.heartbeat(lambda m: m.custom_mode == 15)
    assert hb.base_mode & ~128 == 9 and hb.system_status == mavlink.MAV_STATE_ACTIVE
    gcs.m.mav.set_mode_send(1, 1, 4)
    ack = gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 11, 5)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    hb = gcs.heartbeat(lambda m: m.custom_mode == 4)
    assert hb.system_status == mavlink.MAV_STATE_STANDBY and hb.base_mode & ~128 == 1
    assert gcs.set_mode(2) == mavlink.MAV_RESULT_FAILED  # LEARNING no longer exists
    assert gcs.set_mode(0) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.heartbeat(lambda m: m.custom_mode == 0).base_mode & ~128 == 65


def test_velocity_setpoint_drives_rover_then_guided_timeout_stops_it(gcs: Gcs) -> None:
    gcs.wait_ready()
    assert gcs.set_mode(15) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    gcs.text("Throttle armed", 5)
    gcs.heartbeat(lambda m: m.base_mode & 128)
    start = gcs.wait("SIMSTATE")
    lat0, lon0 = start.lat, start.lng
    last_sent = [0.0]

    def send_east() -> None:
        now = time.monotonic()
        if now - last_sent[0] > 0.2 / SPEEDUP:
            last_sent[0] = now
            gcs.velocity(0.0, 0.2)

    # east at 0.2 m/s (below WP_SPEED 0.22) for ~20 simulated seconds
    t_start = gcs.sim_s()
    gcs.wait(lambda m: gcs.sim_s() - t_start > 20.0, 20, each=send_east)
    att = gcs.wait("ATTITUDE", 3)
    assert abs(math.degrees(att.yaw) - 90.0) < 6.0
    st = gcs.wait("SIMSTATE", 3)
    d_north = (st.lat - lat0) * 1e-7 * 111_000
    d_east = (st.lng - lon0) * 1e-7 * 111_000 * math.cos(math.radians(40.11))
    assert d_east > 2.5 and abs(d_north) < 0.3 * d_east + 1.0
    hud = gcs.wait("VFR_HUD", 3)
    assert 0.18 < hud.airspeed < 0.22  # wheel speed; groundspeed is the EKF's, noisy at 0.2 m/s
    assert hud.groundspeed < 0.5
    # stop sending: the target expires 3 s of simulated time after the last one
    gcs.wait("SYSTEM_TIME", 3)
    gcs.velocity(0.0, 0.2)
    t_last = gcs.sim_s()
    txt = gcs.text("target not received last 3secs, stopping", 10)
    assert txt == (mavlink.MAV_SEVERITY_WARNING, "target not received last 3secs, stopping")
    assert 2.8 <= gcs.sim_s() - t_last <= 3.6
    gcs.wait(lambda m: m.get_type() == "VFR_HUD" and m.airspeed < 0.03, 10)
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED
    gcs.text("Throttle disarmed", 5)


def test_acceleration_must_be_masked(gcs: Gcs) -> None:
    gcs.wait_ready()
    assert gcs.set_mode(15) == mavlink.MAV_RESULT_ACCEPTED
    gcs.velocity(0.1, 0.0, mask=0x0DE7 & ~(0b11 << 6))
    gcs.text("Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask", 5)


def test_message_interval_and_request_message(gcs: Gcs) -> None:
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 100_000) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 33) == mavlink.MAV_RESULT_ACCEPTED
    mi = gcs.wait(lambda m: m.get_type() == "MESSAGE_INTERVAL" and m.message_id == 33, 5)
    assert mi.interval_us == 100_000
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 5_000) == mavlink.MAV_RESULT_DENIED
    t0 = gcs.sim_s()
    n = 0
    while gcs.sim_s() - t0 < 5.0:
        m = gcs.pump()
        if m is not None and m.get_type() == "GLOBAL_POSITION_INT":
            n += 1
    assert 40 <= n <= 60
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 0) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == mavlink.MAV_RESULT_ACCEPTED
    hp = gcs.wait("HOME_POSITION", 5)
    assert abs(hp.latitude * 1e-7 - 40.11) < 1e-4


def test_gps_raw_int_is_noisy_at_10hz_and_global_position_is_smoother(gcs: Gcs) -> None:
    raw, est = [], []
    t0 = gcs.sim_s()
    while gcs.sim_s() - t0 < 20.0:
        m = gcs.pump()
        if m is None:
            continue
        if m.get_type() == "GPS_RAW_INT" and m.fix_type == 6:
            raw.append((m.lat, m.lon))
        elif m.get_type() == "GLOBAL_POSITION_INT":
            est.append((m.lat, m.lon))
    assert 180 <= len(raw) <= 220
    def spread(pts: list[tuple[int, int]]) -> float:
        n = [p[0] * 1e-7 * 111_000 for p in pts]
        mean = sum(n) / len(n)
        return math.sqrt(sum((x - mean) ** 2 for x in n) / len(n))
    assert 1.1 < spread(raw) < 1.9  # sigma 1.5 m per axis (scenario)
    assert spread(est) < 0.6 * spread(raw)


def test_timesync_and_ftp_nak(gcs: Gcs) -> None:
    gcs.m.mav.timesync_send(0, 123456789)
    ts = gcs.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 123456789, 5)
    assert ts.tc1 > 0
    payload = [0] * 251
    payload[0], payload[3] = 7, 4  # seq 7, OpenFileRO
    gcs.m.mav.file_transfer_protocol_send(0, 1, 1, payload)
    ftp = gcs.wait("FILE_TRANSFER_PROTOCOL", 5)
    assert ftp.payload[3] == 129 and ftp.payload[5] == 4 and ftp.payload[0] == 8


def test_mission_upload_download_and_clear(gcs: Gcs) -> None:
    wps = [(40.1101, -88.2269), (40.1102, -88.2268), (40.1103, -88.2267)]
    gcs.m.mav.mission_count_send(1, 1, len(wps) + 1, 0)
    for _ in range(len(wps) + 1):
        req = gcs.wait(lambda m: m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT"), 5)
        lat, lon = (40.11, -88.227) if req.seq == 0 else wps[req.seq - 1]
        gcs.m.mav.mission_item_int_send(1, 1, req.seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 1, 0, 0, 0, 0,
                                        int(lat * 1e7), int(lon * 1e7), 0, 0)
    ack = gcs.wait("MISSION_ACK", 5)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    gcs.m.mav.mission_request_list_send(1, 1, 0)
    cnt = gcs.wait("MISSION_COUNT", 5)
    assert cnt.count == 4
    gcs.m.mav.mission_request_int_send(1, 1, 0, 0)
    home = gcs.wait(lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == 0, 5)
    assert abs(home.x * 1e-7 - 40.11) < 1e-4
    gcs.m.mav.mission_request_int_send(1, 1, 2, 0)
    it = gcs.wait(lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == 2, 5)
    assert it.x == int(40.1102 * 1e7)
    gcs.m.mav.mission_ack_send(1, 1, 0, 0)
    gcs.m.mav.mission_clear_all_send(1, 1, 0)
    assert gcs.wait("MISSION_ACK", 5).type == mavlink.MAV_MISSION_ACCEPTED
    gcs.m.mav.mission_request_list_send(1, 1, 0)
    assert gcs.wait("MISSION_COUNT", 5).count == 1


def test_malformed_bytes_and_disconnects_do_not_kill_it(rover: SitlProcess, gcs: Gcs) -> None:
    for _ in range(3):
        s = socket.create_connection(("127.0.0.1", rover.port), timeout=2)
        s.sendall(bytes(range(256)) * 20 + b"\xfd\xff\xff\xff" * 50)
        s.close()
    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp_port = int(rover.url("udpin").rsplit(":", 1)[1])
    u.sendto(b"\xfe\x09garbage" * 10, ("127.0.0.1", udp_port))
    u.close()
    hb1 = gcs.heartbeat(lambda m: True)  # still talking on the link that saw the garbage
    assert (hb1.get_srcSystem(), hb1.autopilot) == (1, 3)
    other = Gcs(rover.url("udpin"), speedup=SPEEDUP)  # a second client on another link sees the vehicle too
    try:
        assert other.heartbeat(lambda m: True).autopilot == 3
    finally:
        other.close()
    assert rover.proc is not None and rover.proc.poll() is None


# ---------------------------------------------------------------------- separate vehicles


@pytest.mark.timeout(60)
def test_prearm_failure_without_gps_then_force_arm(start_sitl: Callable[[list[str]], SitlProcess],
                                                   connect_gcs: Callable[..., Gcs]) -> None:
    s = start_sitl(["--vehicle", "turtlebot", "--speedup", "10", "--param", "SIM_GPS1_ENABLE=0", "--max-wall-s", "40"])
    g = connect_gcs(s.tcp_url, speedup=10.0)
    g.heartbeat(lambda m: m.custom_mode == 0)
    g.wait(lambda m: g.sim_s() > 6.0, 10)
    assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_FAILED
    pre = [t for t in g.texts if t[1].startswith("PreArm")]
    text = pre[-1][1] if pre else g.text("PreArm", 5)[1]
    assert text == "PreArm: Need 3D Fix"
    sys_status = g.wait("SYS_STATUS", 5)
    assert not sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989) == mavlink.MAV_RESULT_ACCEPTED
    assert g.heartbeat(lambda m: m.base_mode & 128).base_mode == 65 + 128
    assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.timeout(90)
def test_gcs_failsafe_fires_and_clears_as_recorded(start_sitl: Callable[[list[str]], SitlProcess],
                                                   connect_gcs: Callable[..., Gcs]) -> None:
    k = 5.0
    s = start_sitl(["--vehicle", "usv", "--speedup", str(k), "--max-wall-s", "60"])
    g = connect_gcs(s.tcp_url, speedup=k)
    g.fine_clock()
    g.wait_ready()
    g.set_param("FS_GCS_ENABLE", 1, mavlink.MAV_PARAM_TYPE_INT8)
    assert g.set_mode(15) == mavlink.MAV_RESULT_ACCEPTED
    g.heartbeat(lambda m: m.custom_mode == 15)
    g.heartbeats = False
    t_last = g.last_hb_sim_s
    txt = g.text("Radio Failsafe", 10)
    dt = g.sim_s() - t_last
    assert 6.2 <= dt <= 7.0, dt  # FS_GCS_TIMEOUT 5 s + FS_TIMEOUT 1.5 s (recorded: 6.53-6.58 s)
    assert txt == (mavlink.MAV_SEVERITY_WARNING, "Radio Failsafe")
    hb = g.heartbeat(lambda m: m.custom_mode == 4)
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL and hb.type == mavlink.MAV_TYPE_SURFACE_BOAT
    g.heartbeats = True
    g.text("GCS Failsafe Cleared", 10)
    hb = g.heartbeat(lambda m: m.system_status == mavlink.MAV_STATE_STANDBY)
    assert hb.custom_mode == 4  # the mode is not restored


@pytest.mark.timeout(60)
def test_sysid_flag_changes_the_vehicle_id_and_what_it_answers(start_sitl: Callable[[list[str]], SitlProcess],
                                                               connect_gcs: Callable[..., Gcs]) -> None:
    s = start_sitl(["--vehicle", "turtlebot", "--speedup", "10", "--sysid", "7", "--max-wall-s", "30"])
    g = connect_gcs(s.tcp_url, speedup=10.0)
    hb = g.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 7, 5)
    assert hb.autopilot == 3
    g.m.mav.command_long_send(7, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = g.wait("COMMAND_ACK", 5)
    assert ack.get_srcSystem() == 7 and ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    g.m.mav.command_long_send(1, 1, 31998, 0, 0, 0, 0, 0, 0, 0, 0)  # addressed to another vehicle
    with pytest.raises(AssertionError):
        g.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 31998, 1.0)


HANDLED = ["HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_REQUEST_READ", "PARAM_SET",
           "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET", "MANUAL_CONTROL",
           "RC_CHANNELS_OVERRIDE", "REQUEST_DATA_STREAM", "TIMESYNC", "FILE_TRANSFER_PROTOCOL", "MISSION_COUNT",
           "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_REQUEST_LIST",
           "MISSION_CLEAR_ALL", "MISSION_ACK", "MISSION_SET_CURRENT"]


SPECIAL_FLOATS = [float("nan"), float("inf"), -float("inf"), 0.0, -1.0, 1e30, 3.0, 15.0]


def _random_value(rng: random.Random, ftype: str, alen: int) -> object:
    """A hostile value for one MAVLink field: NaN/inf/huge floats, boundary integers, odd strings."""
    if ftype in ("float", "double"):
        return rng.choice(SPECIAL_FLOATS) if rng.random() < 0.5 else rng.uniform(-1e4, 1e4)
    if ftype == "char":
        return b"WP_SPEED" if rng.random() < 0.5 else bytes(rng.randrange(32, 127) for _ in range(alen or 1))
    bits = int("".join(c for c in ftype if c.isdigit()) or 8)
    if ftype.startswith("u"):
        return rng.choice([0, 1, 2, (1 << bits) - 1, rng.randrange(1 << bits)])
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return rng.choice([0, 1, -1, hi, lo, rng.randrange(lo, hi + 1)])


def _random_message(rng: random.Random, name: str) -> mavlink.MAVLink_message:
    cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
    args: list[object] = []
    for fname, ftype, alen in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths, strict=True):
        if fname in ("target_system", "target_component"):
            args.append(1)
        elif fname == "command" and name.startswith("COMMAND"):
            args.append(rng.choice([176, 400, 511, 510, 512, 520, 410, 192, 178, 20, 300, 224, 179, 213, 519, 31000]))
        elif alen and ftype != "char":
            args.append([_random_value(rng, ftype, alen) for _ in range(alen)])
        else:
            args.append(_random_value(rng, ftype, alen))
    return cls(*args)


@pytest.mark.timeout(90)
def test_random_and_hostile_messages_never_stop_the_vehicle(start_sitl: Callable[[list[str]], SitlProcess],
                                                            connect_gcs: Callable[..., Gcs]) -> None:
    rng = random.Random(1234)
    s = start_sitl(["--vehicle", "usv", "--speedup", "10", "--max-wall-s", "60"])
    g = connect_gcs(s.tcp_url, speedup=10.0)
    g.wait_ready()
    g.set_mode(15)
    g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    sent = 0
    for _ in range(1500):
        name = rng.choice(HANDLED)
        try:
            msg = _random_message(rng, name)
            g.m.mav.send(msg)
            sent += 1
        except Exception:  # pymavlink itself refuses some values; those never reach the wire
            continue
        if sent % 50 == 0:
            g.pump(0.001)
    assert sent > 1000
    g.m.mav.request_data_stream_send(1, 1, 0, 4, 1)  # the fuzz may have switched streams off
    t_drain = time.monotonic()
    while time.monotonic() - t_drain < 1.0:  # let the fuzz's own replies go by
        g.pump(0.01)
    g.fine_clock()
    t0 = g.sim_s()
    g.wait(lambda m: m.get_type() == "HEARTBEAT" and g.sim_s() > t0 + 2.0, 10)
    assert s.proc is not None and s.proc.poll() is None
    assert g.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED  # still answering
    s.stop()  # all of its output, shutdown included
    assert not any("Traceback" in line for line in s.lines), "\n".join(s.lines[-20:])

