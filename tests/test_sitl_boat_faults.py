"""Black-box: the USV in GUIDED (velocity, attitude, reposition, guided goto, loiter on timeout), the
fault injection (link outage, loss, corruption, GPS dropout and glitch), the udpout link and the CLI."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sitl.testing import ROOT, Gcs, SitlProcess  # noqa: E402

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink
K = 10.0
HOME = (-35.363261, 149.165230)


def local_ne(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    n = (lat_e7 * 1e-7 - HOME[0]) * 111_132.0
    e = (lon_e7 * 1e-7 - HOME[1]) * 111_320.0 * math.cos(math.radians(HOME[0]))
    return n, e


@pytest.fixture(scope="module")
def boat() -> Iterator[SitlProcess]:
    with SitlProcess(["--vehicle", "usv", "--scenario", "usv-s1", "--speedup", str(K), "--seed", "4", "--no-disturbance",
                      "--max-wall-s", "150"]) as s:
        yield s


@pytest.fixture
def gcs(boat: SitlProcess) -> Iterator[Gcs]:
    g = Gcs(boat.tcp_url, speedup=K)
    g.fine_clock()
    try:
        yield g
    finally:
        g.close()


def _guided_armed(g: Gcs) -> None:
    g.wait_ready()
    assert g.set_mode(15) == 0
    assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    g.heartbeat(lambda m: m.base_mode & 128)


@pytest.mark.slow
def test_boat_velocity_heading_and_loiter_after_timeout(gcs: Gcs) -> None:
    _guided_armed(gcs)
    last = [0.0]

    def poke() -> None:
        if time.monotonic() - last[0] > 0.2 / K:
            last[0] = time.monotonic()
            gcs.velocity(1.5, 0.0)  # north at 1.5 m/s

    t0 = gcs.sim_s()
    gcs.wait(lambda m: gcs.sim_s() - t0 > 25, 20, each=poke)
    hud = gcs.wait("VFR_HUD", 3, each=poke)
    assert hud.airspeed == pytest.approx(1.5, abs=0.05) and hud.groundspeed == pytest.approx(1.5, abs=0.35)
    att = gcs.wait("ATTITUDE", 3, each=poke)
    assert abs(math.degrees(att.yaw)) < 5.0
    servo = gcs.wait("SERVO_OUTPUT_RAW", 3, each=poke)
    assert servo.servo3_raw > 1600  # thrust to hold 1.5 m/s against hull drag
    # attitude target: heading 90 deg at thrust 0.4 x WP_SPEED (2.5) = 1 m/s
    q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]

    def poke_att() -> None:
        if time.monotonic() - last[0] > 0.2 / K:
            last[0] = time.monotonic()
            gcs.m.mav.set_attitude_target_send(0, 1, 1, 0b00000111, q, 0, 0, 0, 0.4)

    t0 = gcs.sim_s()
    gcs.wait(lambda m: gcs.sim_s() - t0 > 25, 20, each=poke_att)
    att = gcs.wait("ATTITUDE", 3, each=poke_att)
    assert abs(math.degrees(att.yaw) - 90) < 5.0
    assert gcs.wait("VFR_HUD", 3, each=poke_att).airspeed == pytest.approx(1.0, abs=0.05)
    gcs.text("target not received last 3secs, stopping", 10)
    pos = gcs.wait("LOCAL_POSITION_NED", 3)
    t0 = gcs.sim_s()
    gcs.wait(lambda m: gcs.sim_s() - t0 > 20, 10)
    later = gcs.wait("LOCAL_POSITION_NED", 3)
    assert math.hypot(later.x - pos.x, later.y - pos.y) < 4.0  # loitering, not driving off
    assert gcs.heartbeat(lambda m: True).custom_mode == 15


def test_reposition_and_guided_goto_reach_the_point(gcs: Gcs) -> None:
    _guided_armed(gcs)
    here = gcs.wait("GLOBAL_POSITION_INT", 3)
    n0, e0 = local_ne(here.lat, here.lon)
    lat = HOME[0] + (n0 + 25.0) / 111_132.0
    lon = HOME[1] + e0 / (111_320.0 * math.cos(math.radians(HOME[0])))
    gcs.m.mav.command_int_send(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 192, 0, 0, 2.0, 1, 0, 0,
                               int(lat * 1e7), int(lon * 1e7), 0)
    ack = gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 192, 5)
    assert ack.result == 0
    reached = gcs.wait("MISSION_ITEM_REACHED", 30)
    assert reached.seq == 0
    st = gcs.wait("SIMSTATE", 3)
    n, e = local_ne(st.lat, st.lng)
    assert math.hypot(n - (n0 + 25.0), e - e0) < 5.0
    # a MISSION_ITEM_INT with current=2 is a guided goto, answered with MISSION_ACK
    lat2 = HOME[0] + (n0 + 5.0) / 111_132.0
    gcs.m.mav.mission_item_int_send(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 2, 1, 0, 0, 0, 0,
                                    int(lat2 * 1e7), int(lon * 1e7), 0, 0)
    assert gcs.wait("MISSION_ACK", 5).type == mavlink.MAV_MISSION_ACCEPTED
    gcs.wait("MISSION_ITEM_REACHED", 30)
    # SET_POSITION_TARGET_GLOBAL_INT with a position: a WP target that never times out
    gcs.m.mav.set_position_target_global_int_send(0, 1, 1, mavlink.MAV_FRAME_GLOBAL_INT, 0x0DFC, int(lat * 1e7),
                                                   int(lon * 1e7), 0, 0, 0, 0, 0, 0, 0, 0, 0)
    tgt = gcs.wait("POSITION_TARGET_GLOBAL_INT", 5)
    assert abs(tgt.lat_int - int(lat * 1e7)) < 50
    gcs.wait("MISSION_ITEM_REACHED", 30)
    assert not any("target not received" in t for _, t in gcs.texts)


def test_runtime_fault_params_outage_and_gps_faults(gcs: Gcs) -> None:
    gcs.wait("SYSTEM_TIME", 3)
    now = gcs.sim_s()
    # a 5 s link outage starting 2 s from now: no frame stamped inside the window arrives
    t_out = now + 2.0
    gcs.set_param("SIM_MAV_OUTAGE_T", t_out)
    gcs.set_param("SIM_MAV_OUTAGE_D", 5.0)
    stamps: list[float] = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 15 and (not stamps or stamps[-1] < t_out + 6.0):
        m = gcs.pump(0.02)
        if m is not None and hasattr(m, "time_boot_ms"):
            stamps.append(m.time_boot_ms / 1000.0)
    inside = [t for t in stamps if t_out + 0.05 <= t < t_out + 4.95]
    assert not inside, inside[:5]
    assert any(t < t_out for t in stamps) and any(t >= t_out + 5.0 for t in stamps)
    # GPS dropout: fix_type 1 (no fix), then a glitch: the raw fix jumps 40 m north
    now = gcs.sim_s()
    gcs.set_param("SIM_GPS_DROP_T", now + 1.0)
    gcs.set_param("SIM_GPS_DROP_D", 2.0)
    nofix = gcs.wait(lambda m: m.get_type() == "GPS_RAW_INT" and m.fix_type == 1, 5)
    assert nofix.lat == 0 and nofix.satellites_visible == 0
    gcs.wait(lambda m: m.get_type() == "GPS_RAW_INT" and m.fix_type == 6, 5)
    ref = gcs.wait(lambda m: m.get_type() == "GPS_RAW_INT" and m.fix_type == 6, 5)
    now = gcs.sim_s()
    gcs.set_param("SIM_GPS_GLT_N", 40.0)
    gcs.set_param("SIM_GPS_GLT_T", now + 0.5)
    gcs.set_param("SIM_GPS_GLT_D", 2.0)
    jump = gcs.wait(lambda m: m.get_type() == "GPS_RAW_INT" and (m.lat - ref.lat) * 1e-7 * 111_132 > 30.0, 5)
    assert jump.fix_type == 6
    est = gcs.wait("GLOBAL_POSITION_INT", 3)
    assert abs(est.lat - ref.lat) * 1e-7 * 111_132 < 10.0  # the autopilot's filter gates the glitch
    # outgoing corruption: frames fail the client's CRC check
    gcs.m.mav.param_set_send(1, 1, b"SIM_MAV_CORR_PCT", 50.0, 9)  # its own echo may arrive corrupted
    bad_before = gcs.m.mav.total_receive_errors
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:
        gcs.m.recv_match(blocking=True, timeout=0.05)
    assert gcs.m.mav.total_receive_errors > bad_before
    t0 = time.monotonic()
    ok = False
    while time.monotonic() - t0 < 3 and not ok:  # the echo itself may be corrupted: retry
        gcs.m.mav.param_set_send(1, 1, b"SIM_MAV_CORR_PCT", 0.0, 9)
        m = gcs.m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        ok = m is not None and m.param_id == "SIM_MAV_CORR_PCT" and m.param_value == 0.0
    assert ok


@pytest.mark.timeout(60)
def test_udpout_link_and_outgoing_loss_flag() -> None:
    import socket

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    with SitlProcess(["--vehicle", "turtlebot", "--speedup", "10", "--link", f"udpout:127.0.0.1:{port}",
                      "--loss-out", "50", "--max-wall-s", "30"]):
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="ardupilotmega")
        try:
            hbs = []
            t0 = time.monotonic()
            while time.monotonic() - t0 < 3.0:
                msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
                if msg is not None:
                    hbs.append(msg)
            # 3 s wall = 30 s simulated: about half of 30 heartbeats arrive
            assert 6 <= len(hbs) <= 24
            assert hbs[0].type == mavlink.MAV_TYPE_GROUND_ROVER
        finally:
            m.close()


def test_home_flag_manual_rc_override_and_clean_sigterm() -> None:
    with SitlProcess(["--vehicle", "turtlebot", "--speedup", "10", "--home", "47.1,8.5,410,45", "--max-wall-s", "40"]) as s:
        g = Gcs(s.tcp_url, speedup=10)
        try:
            g.wait_ready()
            hp = g.wait("HOME_POSITION", 5) if "HOME_POSITION" not in g.m.messages else g.m.messages["HOME_POSITION"]
            assert abs(hp.latitude * 1e-7 - 47.1) < 1e-4 and abs(hp.longitude * 1e-7 - 8.5) < 1e-4
            assert abs(hp.altitude / 1000 - 410) < 1
            assert abs(math.degrees(g.wait("ATTITUDE", 3).yaw) - 45) < 1
            assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            # MANUAL with RC override from MAV_GCS_SYSID: throttle channel 3 at 1800 us
            for _ in range(20):
                g.m.mav.rc_channels_override_send(1, 1, 1500, 65535, 1800, 65535, 65535, 65535, 65535, 65535)
                g.pump(0.01)
            servo = g.wait(lambda m: m.get_type() == "SERVO_OUTPUT_RAW" and m.servo3_raw > 1700, 5)
            assert servo.servo3_raw == 1800
            g.m.mav.request_data_stream_send(1, 1, 10, 5, 1)  # EXTRA1 (ATTITUDE, SIMSTATE, AHRS2) at 5 Hz
            g.wait("ATTITUDE", 3)
            t0, n = g.sim_s(), 0
            while g.sim_s() - t0 < 4.0:
                m = g.pump()
                n += m is not None and m.get_type() == "ATTITUDE"
            assert 16 <= n <= 24
        finally:
            g.close()
        assert s.stop() == 0  # SIGTERM: a clean exit
        assert any(line.startswith("sitl: stopped at sim") for line in s.lines)


@pytest.mark.slow
def test_cli_verb_and_bad_flags() -> None:
    exe = shutil.which("tvpomdp-hil", path=str(ROOT / ".venv" / "bin")) or shutil.which("tvpomdp-hil")
    cmd = [exe] if exe else [sys.executable, "-m", "tvpomdp_hil"]
    out = subprocess.run([*cmd, "sitl", "--link", "tcpin:127.0.0.1:0", "--speedup", "0", "--duration", "20"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "sitl: link tcpin:127.0.0.1:" in out.stdout and "stopped at sim 20.000 s" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "sitl", "--link", "tcpin:127.0.0.1:x"], capture_output=True, text=True,
                         timeout=30, cwd=ROOT)
    assert bad.returncode == 2 and "port must be an integer" in bad.stderr and "Traceback" not in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "sitl", "--param", "NOPE=1", "--duration", "1"], capture_output=True,
                         text=True, timeout=30, cwd=ROOT)
    assert bad.returncode == 2 and "NOPE" in bad.stderr
    import argparse

    from sitl.cli import add_arguments, build_server

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    srv = build_server(parser.parse_args(["--link", "udpout:127.0.0.1:9", "--gps-bad", "30,2,1", "--gps-bad", "40,2,2",
                                          "--gps-bad", "50,2,3", "--outage", "5,1", "--outage", "9,1"]))
    try:
        assert srv.sim.gps_faults.bads == ((30.0, 2.0, 1), (40.0, 2.0, 2), (50.0, 2.0, 3))
        assert srv.p["SIM_GPS_BAD_T"] == 30 and srv.faults.cfg.outages == ((5.0, 1.0), (9.0, 1.0))
    finally:
        for ep in srv.endpoints:
            ep.close()
    bad = subprocess.run([*cmd, "sitl", "--scenario", "no-such"], capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert bad.returncode == 2 and "unknown scenario" in bad.stderr
