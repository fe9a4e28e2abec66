"""Vehicle facade against a scripted ArduPilot/PX4 peer over real loopback links."""

from __future__ import annotations

import math
import socket
import time

import pytest

from tvpomdp_hil.errors import CommandRefused, WaitTimeout
from tvpomdp_hil.mav import codec
from tvpomdp_hil.mav.codec import Autopilot
from tvpomdp_hil.mav.link import connect, offline_link
from tvpomdp_hil.mav.testing import GUIDED_TIMEOUT_TEXT, ScriptedAutopilot
from tvpomdp_hil.mav.vehicle import (
    REBOOT_CHECK_S,
    ArduPilotSetpointForm,
    EventKind,
    Setpoint,
    StreamResult,
    Vehicle,
    VehicleError,
)

PREARM = "PreArm: AHRS: not using configured AHRS type"


def pump_for(v: Vehicle, seconds: float) -> list:
    got = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        got += v.pump(0.02)
    return got


@pytest.fixture
def rover():
    """(vehicle, peer) over udpin (us) <- udpout (peer), the SITL's layout."""
    link = connect("udpin:127.0.0.1:0")
    port = link.local_address[1]
    peer = ScriptedAutopilot(f"udpout:127.0.0.1:{port}", arm_refusal=None).start()
    v = Vehicle(link, link_timeout_s=0.8)
    v.wait_heartbeat(3)
    yield v, peer
    peer.stop()
    v.close()


def kinds(events):
    return [e.kind for e in events]


def test_identity_heartbeat_fix_home_and_streams(rover):
    v, peer = rover
    assert v.state.autopilot is Autopilot.ARDUPILOT and v.state.kind is codec.VehicleKind.ROVER
    assert (v.target_system, v.target_component) == (1, 1)
    fix = v.wait_gps_fix(min_fix_type=3, timeout_s=3)
    assert fix.fix_type == 6 and fix.satellites == 10
    home = v.wait_home(timeout_s=3)
    assert home.lat_deg == pytest.approx(-35.363261)
    result = v.request_streams({24: 10, 33: 10, 30: 100})
    assert result == {24: StreamResult.ACCEPTED, 33: StreamResult.ACCEPTED, 30: StreamResult.DENIED}
    assert peer.log.gcs_sysids == {255} and peer.log.gcs_heartbeats >= 1
    assert any(c == 511 and p[:2] == [24, 100_000] for c, p in peer.log.commands)


def test_set_mode_arm_guided_setpoints_and_takeover(rover):
    v, peer = rover
    state = v.set_mode("GUIDED")
    assert state.mode == "GUIDED" and state.base_mode & codec.MODE_FLAG_GUIDED_ENABLED
    assert v.arm().armed
    sent_at = []
    v.link.add_tap(lambda f: f.direction == "out" and f.msg_id == 84 and sent_at.append(f.monotonic_ns / 1e9))
    v.start_guided(Setpoint(math.radians(90), 1.0))
    assert v.commanding and v.can_command
    pump_for(v, 1.0)
    gaps = [b - a for a, b in zip(sent_at, sent_at[1:], strict=False)]
    assert len(sent_at) >= 5 and max(gaps) < 0.3, f"re-send gaps {gaps} (need >= 5 Hz)"
    assert len(peer.log.setpoints) >= len(sent_at) - 2  # they arrive
    sp = peer.log.setpoints[-1]
    assert sp.type_mask == codec.MASK_VEL_ONLY and sp.vy == pytest.approx(1.0, abs=1e-5)
    assert GUIDED_TIMEOUT_TEXT not in [s.text for s in v.recent_statustexts()]
    v.send_setpoint(Setpoint(0.0, 0.5))
    pump_for(v, 0.3)
    assert peer.log.setpoints[-1].vx == pytest.approx(0.5, abs=1e-5)

    peer.pilot_set_mode("MANUAL")
    pump_for(v, 0.5)
    assert v.pilot_took_over and not v.commanding and not v.can_command
    before = len(peer.log.setpoints)
    assert v.send_setpoint(Setpoint(0.0, 1.0)) is False
    pump_for(v, 0.5)
    assert len(peer.log.setpoints) == before  # stopped commanding
    evs = kinds(v.drain_events())
    assert EventKind.PILOT_TOOK_OVER in evs and EventKind.COMMANDING_STARTED in evs


def test_arm_refused_carries_result_and_statustext(rover):
    v, peer = rover
    peer.arm_refusal = PREARM
    with pytest.raises(CommandRefused) as err:
        v.arm()
    e = err.value
    assert (e.command, e.result, e.result_name) == ("COMPONENT_ARM_DISARM", 4, "FAILED")
    assert PREARM in e.statustext and PREARM in str(e)
    assert EventKind.COMMAND_REFUSED in kinds(v.drain_events())
    assert v.arm(force=True).armed  # 2989 skips the checks


def test_mode_refused_and_unsupported_command(rover):
    v, peer = rover
    peer.refused_modes.add("AUTO")
    with pytest.raises(CommandRefused, match="DO_SET_MODE refused: FAILED"):
        v.set_mode("AUTO")
    with pytest.raises(CommandRefused) as err:
        v.command(codec.command_long(213, 0, 1, target_system=1))
    assert err.value.result_name == "UNSUPPORTED"


def test_no_ack_is_wait_timeout_with_retries():
    link = connect("udpin:127.0.0.1:0")
    peer = ScriptedAutopilot(f"udpout:127.0.0.1:{link.local_address[1]}", answer_commands=False).start()
    try:
        v = Vehicle(link, command_retry_s=0.2)
        v.wait_heartbeat(3)
        t0 = time.monotonic()
        with pytest.raises(WaitTimeout, match="DO_SET_MODE"):
            v.set_mode("GUIDED", timeout_s=0.7)
        assert time.monotonic() - t0 < 2.0
        sent = [c for c, _ in peer.log.commands if c == 176]
        assert len(sent) >= 3  # first try + retries
    finally:
        peer.stop()
        v.close()


def test_link_loss_suspends_and_resumes(rover):
    v, peer = rover
    v.set_mode("GUIDED")
    v.arm()
    v.start_guided(Setpoint(0.0, 1.0))
    pump_for(v, 0.3)
    peer.go_silent(1.5)
    pump_for(v, 1.2)
    assert not v.link_ok and not v.can_command
    silent_count = len(peer.log.setpoints)
    pump_for(v, 1.2)
    assert v.link_ok and v.can_command and v.commanding and not v.pilot_took_over
    pump_for(v, 0.5)
    assert len(peer.log.setpoints) > silent_count  # resumed
    evs = kinds(v.drain_events())
    for kind in (EventKind.LINK_LOST, EventKind.COMMANDING_SUSPENDED, EventKind.LINK_RESTORED,
                 EventKind.COMMANDING_RESUMED):
        assert kind in evs
    assert evs.index(EventKind.LINK_LOST) < evs.index(EventKind.LINK_RESTORED)


def test_link_loss_then_mode_changed_does_not_resume(rover):
    v, peer = rover
    v.set_mode("GUIDED")
    v.arm()
    v.start_guided(Setpoint(0.0, 1.0))
    peer.go_silent(1.2)
    pump_for(v, 1.0)
    peer.pilot_set_mode("HOLD")  # failsafe-like: vehicle went to HOLD while we could not hear it
    # the returning heartbeat's mode change is judged at the next boot-clock reading (the scripted peer's
    # SYSTEM_TIME, 1 Hz) or REBOOT_CHECK_S after the return: wait for that, not a fixed 0.8 s (a CI run's
    # SYSTEM_TIME fell just after such a window)
    end = time.monotonic() + 0.2 + REBOOT_CHECK_S + 1.0
    while time.monotonic() < end and not v.pilot_took_over:
        v.pump(0.02)
    assert v.link_ok and v.pilot_took_over and not v.can_command


def test_disarm_under_us_stops_commanding(rover):
    v, peer = rover
    v.set_mode("GUIDED")
    v.arm()
    v.start_guided(Setpoint(0.0, 1.0))
    pump_for(v, 0.3)
    peer.pilot_disarm()
    pump_for(v, 0.5)
    assert not v.commanding
    assert EventKind.COMMANDING_STOPPED in kinds(v.drain_events())


def test_hold_and_disarm(rover):
    v, peer = rover
    v.set_mode("GUIDED")
    v.arm()
    v.start_guided(Setpoint(0.0, 1.0))
    assert v.hold().mode == "HOLD" and not v.commanding and not v.pilot_took_over
    assert not v.disarm().armed


def test_attitude_setpoint_form():
    link = connect("udpin:127.0.0.1:0")
    peer = ScriptedAutopilot(f"udpout:127.0.0.1:{link.local_address[1]}", boat=True).start()
    try:
        v = Vehicle(link, ardupilot_setpoint=ArduPilotSetpointForm.ATTITUDE, wp_speed_mps=5.0)
        assert v.wait_heartbeat(3).kind is codec.VehicleKind.BOAT
        v.start_guided(Setpoint(math.pi / 2, 1.0))
        pump_for(v, 0.3)
        sp = peer.log.setpoints[-1]
        assert sp.get_type() == "SET_ATTITUDE_TARGET" and sp.thrust == pytest.approx(0.2)
    finally:
        peer.stop()
        v.close()


def test_px4_offboard_streams_before_switching():
    port = None
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    peer = ScriptedAutopilot(f"tcpin:127.0.0.1:{port}", autopilot="px4")
    link = connect(f"tcp:127.0.0.1:{port}")
    peer.start()
    try:
        v = Vehicle(link)
        state = v.wait_heartbeat(3)
        assert state.autopilot is Autopilot.PX4 and v.guided_mode_name == "OFFBOARD"
        v.start_guided(Setpoint(0.0, 1.0), prestream_s=0.4)
        assert v.mode == "OFFBOARD" and v.commanded_mode == "OFFBOARD"
        first_mode_cmd = next(i for i, (c, _) in enumerate(peer.log.commands) if c == 176)
        assert peer.log.setpoints, "no setpoints before the mode switch"
        assert first_mode_cmd == 0  # the only command; setpoints were already flowing
        assert v.arm().armed
        pump_for(v, 0.4)
        sp = peer.log.setpoints[-1]
        assert sp.type_mask == codec.MASK_VEL_ONLY and sp.vx == pytest.approx(1.0, abs=1e-5)
        assert v.hold().mode == "AUTO.LOITER"
    finally:
        peer.stop()
        v.close()


def test_px4_offboard_without_stream_is_refused():
    link = connect("udpin:127.0.0.1:0")
    peer = ScriptedAutopilot(f"udpout:127.0.0.1:{link.local_address[1]}", autopilot="px4").start()
    try:
        v = Vehicle(link)
        v.wait_heartbeat(3)
        with pytest.raises(CommandRefused, match="TEMPORARILY_REJECTED"):
            v.set_mode("OFFBOARD")
    finally:
        peer.stop()
        v.close()


def test_onboard_controller_identity_and_gcs_sysid():
    link = connect("udpin:127.0.0.1:0", source_system=200, source_component=191)
    peer = ScriptedAutopilot(f"udpout:127.0.0.1:{link.local_address[1]}").start()
    try:
        v = Vehicle(link, gcs_type=codec.MAV_TYPE_ONBOARD_CONTROLLER)
        v.wait_heartbeat(3)
        pump_for(v, 0.3)
        assert peer.log.gcs_sysids == {200}
    finally:
        peer.stop()
        v.close()


def test_waits_time_out_on_silence():
    with connect("udpin:127.0.0.1:0") as link:
        v = Vehicle(link)
        with pytest.raises(WaitTimeout, match="HEARTBEAT"):
            v.wait_heartbeat(0.2)
        with pytest.raises(VehicleError, match="wait_heartbeat"):
            v.arm()


def test_heartbeat_and_resend_on_injected_clock():
    """Deterministic timers: a fake clock, an offline link, no sockets."""
    now = {"t": 0.0}
    link = offline_link()
    sent = []
    link.add_tap(lambda f: f.direction == "out" and sent.append((now["t"], f.msg_id)))
    v = Vehicle(link, clock=lambda: now["t"], setpoint_period_s=0.2, link_timeout_s=3.0)
    vehicle_side = codec.vehicle_heartbeat(custom_mode=15, base_mode=137)
    from tvpomdp_hil.mav.dialect import new_parser

    packer = new_parser(1, 1)
    link.feed(bytes(vehicle_side.pack(packer)), queue=True)
    v.poll()
    v._commanding = True  # as after start_guided on a real vehicle
    v.commanded_mode = "GUIDED"
    assert v.send_setpoint(Setpoint(0.0, 1.0))
    for _ in range(25):  # 2.5 s of 10 Hz polling without vehicle heartbeats
        now["t"] += 0.1
        v.poll()
    heartbeats = [t for t, mid in sent if mid == 0]
    setpoints = [t for t, mid in sent if mid == 84]
    # at once when the vehicle appears, then 1 Hz
    assert heartbeats == pytest.approx([0.0, 1.0, 2.0])
    assert len(setpoints) == 13  # initial + every 0.2 s
    now["t"] = 3.2
    v.poll()
    assert not v.link_ok and not v.can_command
    n = len([1 for _, mid in sent if mid == 84])
    now["t"] = 3.6
    v.poll()
    assert len([1 for _, mid in sent if mid == 84]) == n  # no setpoints while link is lost
    link.feed(bytes(vehicle_side.pack(packer)), queue=True)
    v.poll()
    assert v.link_ok and v.can_command


def test_standing_still_clock_cannot_hang_a_wait():
    with connect("udpin:127.0.0.1:0") as link:
        v = Vehicle(link, clock=lambda: 0.0)
        t0 = time.monotonic()
        with pytest.raises(WaitTimeout, match="not advancing"):
            v.wait_heartbeat(0.1)
        assert time.monotonic() - t0 < 3.0


def test_bad_vehicle_parameters_are_named():
    link = offline_link()
    with pytest.raises(VehicleError, match="gcs_type"):
        Vehicle(link, gcs_type=1)
    with pytest.raises(VehicleError, match="setpoint_period_s"):
        Vehicle(link, setpoint_period_s=0)
    with pytest.raises(codec.CodecError, match="speed_mps"):
        Setpoint(0.0, math.nan)


def test_backlog_after_a_stall_is_not_a_link_loss():
    now = {"t": 0.0}
    link = offline_link()
    v = Vehicle(link, clock=lambda: now["t"], link_timeout_s=3.0)
    from tvpomdp_hil.mav.dialect import new_parser

    packer = new_parser(1, 1)
    hb = codec.vehicle_heartbeat(custom_mode=15, base_mode=137)
    link.feed(bytes(hb.pack(packer)), queue=True)
    v.poll()
    now["t"] = 4.0  # the loop stalled for 4 s; heartbeats queued meanwhile
    link.feed(bytes(hb.pack(packer)), queue=True)
    v.poll()
    assert v.link_ok and EventKind.LINK_LOST not in kinds(v.drain_events())


def test_session_logged_to_mcap_and_replayable(rover, tmp_path):
    """The two edges together: every frame and event of a short session lands in the log."""
    from tvpomdp_hil.mav.dialect import new_parser
    from tvpomdp_hil.mcaplog import LogReader, LogWriter, location_fix_from, log_entry, topics

    v, peer = rover
    path = tmp_path / "session.mcap"
    with LogWriter(path, metadata={"url": v.link.url}) as log:
        tap = log.mavlink_tap()
        v.link.add_tap(tap)
        v.set_mode("GUIDED")
        v.arm()
        v.start_guided(Setpoint(0.0, 1.0))
        end = time.monotonic() + 1.1  # long enough for one of our 1 Hz heartbeats
        fixes = 0
        while time.monotonic() < end:
            for r in v.pump(0.02):
                if isinstance(r.item, codec.Fix):
                    t = int(r.t_s * 1e9)
                    log.write(topics.FIX, location_fix_from(r.item, t), t)
                    fixes += 1
        for e in v.drain_events():
            t = int(e.t_s * 1e9)
            log.write(topics.EVENT, log_entry(t, e.message, kind=str(e.kind), data=e.data), t)
        v.link.remove_tap(tap)
        frames_in, frames_out = v.link.stats.frames_in, v.link.stats.frames_out
    reader = LogReader(path)
    records = reader.read_all()
    by_topic = reader.report.per_topic
    assert by_topic[topics.FIX] == fixes > 0
    assert 0 < by_topic[topics.MAVLINK_IN] <= frames_in and 0 < by_topic[topics.MAVLINK_OUT] <= frames_out
    parser = new_parser()
    out_types = {parser.parse_buffer(r.data)[0].get_type() for r in records if r.topic == topics.MAVLINK_OUT}
    assert {"HEARTBEAT", "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"} <= out_types
    kinds_logged = [r.data["kind"] for r in records if r.topic == topics.EVENT]
    assert "commanding_started" in kinds_logged and "armed" in kinds_logged


def test_timesync_step_returns_vehicle_time(rover):
    v, _ = rover
    t1 = v.step()
    t2 = v.step()
    assert 0 < t1 <= t2 and v.sim_time_ns == t2


def _offline_vehicle():
    """A commanding Vehicle on an offline link and fake clock, and a function that feeds it frames."""
    from tvpomdp_hil.mav.dialect import mavlink, new_parser

    now = {"t": 0.0}
    link = offline_link()
    v = Vehicle(link, clock=lambda: now["t"], link_timeout_s=3.0)
    packer = new_parser(1, 1)

    def feed(*msgs, dt: float = 0.0):
        now["t"] += dt
        for m in msgs:
            link.feed(bytes(m.pack(packer)), queue=True)
        v.poll()

    guided = codec.vehicle_heartbeat(custom_mode=15, base_mode=137)  # GUIDED, armed
    manual = codec.vehicle_heartbeat(custom_mode=0, base_mode=1)  # MANUAL, disarmed
    feed(guided, mavlink.MAVLink_system_time_message(0, 100_000))
    v._commanding = True  # as after start_guided on a real vehicle
    v._armed_while_commanding = True
    v.commanded_mode = "GUIDED"
    assert v.send_setpoint(Setpoint(0.0, 1.0))
    v.drain_events()
    return v, feed, guided, manual, mavlink, now


def test_reboot_after_a_heartbeat_gap_is_a_reboot_not_a_takeover():
    v, feed, _, manual, mavlink, _ = _offline_vehicle()
    feed(dt=3.5)  # no heartbeat: link lost
    assert not v.link_ok and not v.can_command
    feed(manual, dt=0.5)  # back, disarmed in MANUAL: not judged before the boot clock is seen
    assert v.link_ok and not v.can_command and not v.pilot_took_over
    assert not [e for e in v.drain_events() if e.kind in (EventKind.PILOT_TOOK_OVER, EventKind.DISARMED)]
    feed(mavlink.MAVLink_system_time_message(0, 1_200), dt=0.1)  # boot clock back to 1.2 s
    kinds = [e.kind for e in v.drain_events()]
    assert kinds[0] is EventKind.VEHICLE_REBOOTED and EventKind.PILOT_TOOK_OVER not in kinds
    assert EventKind.COMMANDING_STOPPED in kinds and EventKind.DISARMED in kinds
    assert not v.commanding and v.reboots == 1


def test_takeover_during_a_link_loss_is_judged_at_the_check_deadline():
    v, feed, _, manual, mavlink, now = _offline_vehicle()
    feed(dt=3.5)
    feed(manual, dt=0.5)
    assert not v.pilot_took_over
    feed(dt=2.1)  # REBOOT_CHECK_S without a boot-clock reading: judged on the heartbeat alone
    kinds = [e.kind for e in v.drain_events()]
    assert EventKind.PILOT_TOOK_OVER in kinds and EventKind.VEHICLE_REBOOTED not in kinds
    assert v.pilot_took_over and not v.commanding


def test_link_back_in_the_same_mode_resumes_at_once_and_a_small_clock_step_is_no_reboot():
    v, feed, guided, _, mavlink, _ = _offline_vehicle()
    feed(dt=3.5)
    feed(guided, mavlink.MAVLink_system_time_message(0, 99_500), dt=0.5)  # 0.5 s back: reordering, not a reboot
    assert v.can_command and v.reboots == 0
    assert EventKind.COMMANDING_RESUMED in [e.kind for e in v.drain_events()]
