"""Unit tests of the SITL's pure pieces: physics, the autopilot state machine, GPS, geodesy,
parameters, streams and faults — no sockets."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pymap3d
import pytest

from sitl import autopilot as ap_mod
from sitl.autopilot import Autopilot, Mode, NavEstimate, Submode, VehicleLimits
from sitl.disturbance import DeviationSpec
from sitl.faults import LinkFaultConfig, LinkFaults
from sitl.geo import LocalFrame
from sitl.gps import GpsFaults, sample_fix
from sitl.params import EXTRA_PARAMS, INT8, make_param_store, to_stored
from sitl.physics import Actuation, BoatParams, Environment, RoverParams, VehicleState, boat_step, rover_step
from sitl.streams import StreamTable, msg_id
from sitl.vehicle import SimConfig, VehicleSim
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.scenarios import load_scenario

USV = load_profile("usv")
ROVER = load_profile("turtlebot")
BOAT_P = BoatParams(USV.dynamics.mass_kg, USV.dynamics.drag_n_s2_per_m2, USV.dynamics.max_thrust_n, USV.dynamics.yaw_rate_max_rad_s)
ROVER_P = RoverParams(ROVER.dynamics.max_speed_mps, ROVER.dynamics.yaw_rate_max_rad_s, ROVER.dynamics.accel_time_constant_s)


def run_boat(act: Actuation, env: Environment, seconds: float, s: VehicleState | None = None) -> VehicleState:
    s = s or VehicleState()
    for _ in range(int(seconds / 0.02)):
        s = boat_step(s, act, env, BOAT_P, 0.02)
    return s


# ---------------------------------------------------------------------- physics
def test_boat_full_thrust_settles_at_drag_balance() -> None:
    s = run_boat(Actuation(1.0, 0.0), Environment(), 30.0)
    assert s.thrust_n == pytest.approx(35.0)
    assert s.speed_mps == pytest.approx(math.sqrt(35.0 / 5.6), rel=1e-3)  # 2.5 m/s
    assert s.north_m > 60 and abs(s.east_m) < 1e-9


def test_engine_angle_reduces_surge_and_turns_within_the_rate_limit() -> None:
    s = run_boat(Actuation(1.0, 0.5), Environment(), 20.0)
    assert s.speed_mps == pytest.approx(math.sqrt(35.0 * math.cos(math.pi / 4) / 5.6), rel=1e-2)
    assert abs(s.yaw_rate_rad_s) <= USV.dynamics.yaw_rate_max_rad_s + 1e-12
    s = run_boat(Actuation(1.0, 1.0), Environment(), 5.0)
    assert s.yaw_rate_rad_s == pytest.approx(USV.dynamics.yaw_rate_max_rad_s, rel=1e-3)


@pytest.mark.parametrize("theta_deg", [-10.0, 4.0, 10.0])
def test_deviation_rotates_the_ground_track_not_the_heading(theta_deg: float) -> None:
    th = math.radians(theta_deg)
    calm = run_boat(Actuation(0.6, 0.0), Environment(), 20.0)
    dev = run_boat(Actuation(0.6, 0.0), Environment(th), 20.0)
    assert dev.yaw_rad == calm.yaw_rad and dev.speed_mps == pytest.approx(calm.speed_mps)
    assert dev.ground_speed_mps == pytest.approx(calm.ground_speed_mps)
    assert math.atan2(dev.east_m, dev.north_m) == pytest.approx(th, abs=1e-9)
    r = VehicleState()
    for _ in range(500):
        r = rover_step(r, Actuation(1.0, 0.0), Environment(th), ROVER_P, 0.02)
    assert r.yaw_rad == 0.0 and r.course_rad == pytest.approx(th)


def test_rover_speed_lag_and_limits() -> None:
    r = VehicleState()
    tc = ROVER_P.accel_time_constant_s
    for _ in range(int(tc / 0.02)):
        r = rover_step(r, Actuation(1.0, 0.0), Environment(), ROVER_P, 0.02)
    assert r.speed_mps == pytest.approx(0.22 * (1 - math.exp(-1)), rel=2e-2)
    for _ in range(500):
        r = rover_step(r, Actuation(5.0, -3.0), Environment(), ROVER_P, 0.02)
    assert r.speed_mps == pytest.approx(0.22) and r.yaw_rate_rad_s == pytest.approx(-ROVER_P.yaw_rate_max_rad_s)


def test_physics_is_pure() -> None:
    s0 = VehicleState(1.0, 2.0, 0.3, 0.01, 1.0, 0.9, 0.3, 10.0)
    a, e = Actuation(0.4, 0.2), Environment(0.05, 0.01, -0.02)
    assert boat_step(s0, a, e, BOAT_P, 0.02) == boat_step(s0, a, e, BOAT_P, 0.02)
    assert s0 == VehicleState(1.0, 2.0, 0.3, 0.01, 1.0, 0.9, 0.3, 10.0)


# ---------------------------------------------------------------------- the whole vehicle, deterministic
def _scripted_run(seed: int, seconds: float = 60.0) -> list[tuple[float, ...]]:
    sim = VehicleSim(SimConfig(USV, load_scenario("usv-s1"), seed=seed))
    ap = sim.autopilot
    out = []
    while sim.now_s < seconds:
        sim.tick()
        if sim.now_s >= 6.0 and not ap.armed:
            assert ap.set_mode(Mode.GUIDED) and ap.arm() == ap_mod.ACCEPTED
        if ap.armed and int(sim.now_us) % 200_000 == 0:
            ap.position_target("X", 0x0DE7, None, None, 1.5, 1.0, 0.0, 0.0)
        s = sim.state
        out.append((s.north_m, s.east_m, s.yaw_rad, sim.nav.north_m, sim.true_deviation_rad()))
    return out


def test_same_seed_same_trajectory_bit_for_bit() -> None:
    a, b = _scripted_run(5), _scripted_run(5)
    assert a == b
    c = _scripted_run(6)
    assert [x[3] for x in a] != [x[3] for x in c]  # GPS noise differs with the seed


# ---------------------------------------------------------------------- autopilot
def _ap(is_boat: bool = False, **params: float) -> Autopilot:
    p = make_param_store("boat" if is_boat else "rover", {"WP_SPEED": 2.0, **params})
    a = Autopilot(p, VehicleLimits(is_boat, 2.5, 1.0, 30.0, 5.6, 35.0))
    a.gps_fix_ok = a.origin_set = a.ekf_using_gps = True
    a.home_ne = (0.0, 0.0)
    a.mode = Mode.MANUAL
    return a


EST = NavEstimate(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_base_mode_and_system_status_table() -> None:
    a = _ap()
    assert (a.base_mode, a.system_status) == (65, 4)
    a.set_mode(Mode.GUIDED)
    assert a.base_mode == 9
    a.arm()
    assert a.base_mode == 137
    a.set_mode(Mode.HOLD)
    assert (a.base_mode, a.system_status) == (129, 3)
    a.mode = Mode.INITIALISING
    assert a.system_status == 2


def test_arming_checks_and_force_values() -> None:
    a = _ap()
    a.gps_fix_ok = False
    assert a.arm() == ap_mod.FAILED and a.texts[-1] == (2, "PreArm: Need 3D Fix")
    assert a.arm(2989) == ap_mod.ACCEPTED and a.texts[-1] == (6, "Throttle armed") and a.first_arm_s == 0.0
    assert a.arm() == ap_mod.ACCEPTED  # already armed
    assert a.disarm(21196) == ap_mod.ACCEPTED and a.texts[-1] == (6, "Throttle disarmed")
    b = _ap(ARMING_CHECK=0)
    b.gps_fix_ok = False
    assert b.arm() == ap_mod.ACCEPTED
    c = _ap()
    c.gps_fix_ok = False
    for i in range(1, 3100):
        c.update(i * 0.02, EST)
    assert c.texts.count((2, "PreArm: Need 3D Fix")) == 2  # every 30 s while disarmed (at 30 s and 60 s)


@pytest.mark.parametrize(
    ("mask", "sub", "speed", "heading"),
    [
        (0x0DE7, Submode.HEADING_SPEED, 1.0, math.atan2(0.5, -0.8)),  # velocity only: forward along v
        (0x09E7, Submode.HEADING_SPEED, -1.0, 0.7),  # velocity + yaw: reverse because vx < 0
        (0x09FF, Submode.HEADING_SPEED, 0.0, 0.7),  # yaw only: turn on the spot
        (0x05FF, Submode.TURNRATE_SPEED, 0.0, None),  # yaw rate only
        (0x05E7, Submode.TURNRATE_SPEED, -1.0, None),  # velocity + yaw rate
        (0x0DFC, Submode.WP, None, None),  # position wins over everything
        (0x0000 | (0b11 << 6), Submode.WP, None, None),
    ],
)
def test_position_target_type_mask_rules(mask: int, sub: Submode, speed: float | None, heading: float | None) -> None:
    a = _ap()
    a.set_mode(Mode.GUIDED)
    v = (-0.8, 0.5)
    assert a.position_target("SET_POSITION_TARGET_LOCAL_NED", mask, 10.0, 20.0, v[0], v[1], 0.7, 0.3, vx_body=v[0])
    t = a.target
    assert t is not None and t.sub == sub
    if speed is not None:
        assert t.speed_mps == pytest.approx(speed * math.hypot(*v) if speed else 0.0)
    if heading is not None:
        assert t.heading_rad == pytest.approx(heading)
    if sub == Submode.WP:
        assert (t.north_m, t.east_m) == (10.0, 20.0)


def test_acc_rule_wp_speed_clamp_and_guided_only() -> None:
    a = _ap()
    assert not a.position_target("SET_POSITION_TARGET_LOCAL_NED", 0x0DE7, None, None, 1, 0, 0, 0)  # not GUIDED
    a.set_mode(Mode.GUIDED)
    assert not a.position_target("SET_POSITION_TARGET_LOCAL_NED", 0x0D27, None, None, 1, 0, 0, 0)
    assert a.texts[-1] == (4, "Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask")
    assert a.position_target("SET_POSITION_TARGET_LOCAL_NED", 0x0DE7, None, None, 9.0, 0, 0, 0)
    assert a.target is not None and a.target.speed_mps == 2.0  # WP_SPEED


def test_attitude_target_thrust_times_wp_speed() -> None:
    a = _ap()
    a.set_mode(Mode.GUIDED)
    assert a.attitude_target(0b111, 1.2, 0.0, 0.25)
    assert a.target is not None and a.target.sub == Submode.HEADING_SPEED
    assert (a.target.speed_mps, a.target.heading_rad) == (0.5, 1.2)
    assert a.attitude_target(0b011, 0.0, 0.4, 2.0)
    assert a.target.sub == Submode.TURNRATE_SPEED and a.target.speed_mps == 2.0 and a.target.turn_rate_rad_s == 0.4
    assert not a.attitude_target(0b1000111, 0.0, 0.0, 0.5)  # THROTTLE_IGNORE set: refused


@pytest.mark.parametrize(("boat", "after"), [(False, Submode.STOP), (True, Submode.LOITER)])
def test_guided_timeout_on_sim_time(boat: bool, after: Submode) -> None:
    a = _ap(boat)
    a.set_mode(Mode.GUIDED)
    a.arm()
    a.update(1.0, EST)
    a.position_target("X", 0x0DE7, None, None, 1.0, 0.0, 0.0, 0.0)
    t = 1.0
    while t < 3.97:
        t += 0.02
        a.update(t, EST)
        assert a.target.sub == Submode.HEADING_SPEED
    a.update(4.02, EST)
    assert a.target.sub == after and a.texts[-1] == (4, "target not received last 3secs, stopping")
    b = _ap(boat, GUID_TIMEOUT=1.5)
    b.set_mode(Mode.GUIDED)
    b.position_target("X", 0x0DE7, None, None, 1.0, 0.0, 0.0, 0.0)
    b.update(1.52, EST)
    assert b.texts[-1] == (4, "target not received last 1.5 secs, stopping")


def _fs_run(a: Autopilot, until: float, t0: float = 0.0, dt: float = 0.02) -> float:
    t = t0
    while t < until:
        t += dt
        a.update(t, EST)
        if a.fs_triggered:
            return t
    return math.inf


def test_gcs_failsafe_timing_action_and_clear() -> None:
    a = _ap(FS_GCS_ENABLE=1)
    a.set_mode(Mode.GUIDED)
    assert _fs_run(a, 20.0) == math.inf  # never seen a GCS: never fires
    a.on_gcs_traffic(254)
    assert _fs_run(a, 40.0, 20.0) == math.inf  # wrong sysid
    a.on_gcs_traffic(255)  # at t = 40 s
    t = _fs_run(a, 60.0, 40.0)
    assert 46.5 <= t <= 46.7 and a.mode == Mode.HOLD and a.system_status == 5
    assert (4, "Radio Failsafe") in a.texts
    a.now_s = t
    a.on_gcs_traffic(255)
    a.update(t + 0.2, EST)
    assert not a.fs_triggered and a.texts[-1] == (6, "GCS Failsafe Cleared") and a.mode == Mode.HOLD
    b = _ap(FS_GCS_ENABLE=1)
    b.set_mode(Mode.HOLD)
    b.on_gcs_traffic(255)
    assert _fs_run(b, 20.0) == math.inf  # HOLD without FS_OPTIONS bit 0


def test_position_target_reaches_and_reports() -> None:
    a = _ap()
    a.set_mode(Mode.GUIDED)
    a.arm()
    a.set_wp_target(0.5, 0.0)
    a.update(0.02, EST)
    assert ("reached", 0) in a.events and a.target.sub == Submode.STOP


# ---------------------------------------------------------------------- GPS, geodesy
def test_gps_noise_sigma_and_bad_fixes() -> None:
    rng = np.random.default_rng(1)
    f = LocalFrame(-35.0, 149.0, 584.0)
    fixes = [sample_fix(rng, 1000 * i, 0.0, 0.0, 0.0, 0.0, 0.0, f, 1.5, 0.0, GpsFaults(), 0) for i in range(4000)]
    n = np.array([x.north_m for x in fixes])
    e = np.array([x.east_m for x in fixes])
    assert np.std(n) == pytest.approx(1.5, rel=0.05) and np.std(e) == pytest.approx(1.5, rel=0.05)
    assert abs(np.corrcoef(n, e)[0, 1]) < 0.05 and all(x.fix_type == 6 for x in fixes)
    kinds = {}
    for kind in (1, 2, 3, 4):
        g = GpsFaults(bads=((0.0, 10.0, kind),))
        kinds[kind] = sample_fix(rng, 5_000_000, 0.0, 0.0, 0.0, 0.0, 0.0, f, 1.5, 0.0, g, 4_000_000)
    assert kinds[1].lat_e7 == 2**31 - 1 and kinds[2].fix_type == 2 and kinds[3].time_us == 3_000_000
    assert kinds[4].fix_type == 0 and not any(k.usable for k in kinds.values())
    drop = sample_fix(rng, 1_000_000, 0, 0, 0, 0, 0, f, 1.5, 0, GpsFaults(drops=((0.5, 1.0, False),)), 0)
    assert drop.fix_type == 1 and drop.lat_e7 == 0 and drop.send
    glitch = sample_fix(np.random.default_rng(2), 1_000_000, 0, 0, 0, 0, 0, f, 0.0, 0,
                        GpsFaults(glitches=((0.0, 5.0, 30.0, 0.0),)), 0)
    assert glitch.north_m == 30.0 and glitch.usable
    several = GpsFaults(bads=((0.0, 0.0, 1), (30.0, 2.0, 1), (40.0, 2.0, 2)), drops=((0.0, 0.0, False), (50.0, 1.0, True)))
    kinds_at = {t: sample_fix(rng, int(t * 1e6), 0, 0, 0, 0, 0, f, 1.5, 0, several, 0) for t in (29.0, 31.0, 41.0, 50.5)}
    assert kinds_at[29.0].usable and kinds_at[31.0].lat_e7 == 2**31 - 1 and kinds_at[41.0].fix_type == 2
    assert kinds_at[50.5].fix_type == 1 and not kinds_at[50.5].send


@pytest.mark.parametrize("ned", [(0.0, 0.0, 0.0), (1500.0, -2000.0, 3.0), (-12.5, 7.25, -1.0)])
def test_fast_geodesy_matches_pymap3d(ned: tuple[float, float, float]) -> None:
    lat0, lon0, alt0 = -35.363261, 149.165230, 584.0
    f = LocalFrame(lat0, lon0, alt0)
    lat, lon, alt = f.to_geodetic(*ned)
    rlat, rlon, ralt = pymap3d.enu2geodetic(ned[1], ned[0], -ned[2], lat0, lon0, alt0)
    assert abs(lat - rlat) * 111e3 < 1e-5 and abs(lon - rlon) * 91e3 < 1e-5 and abs(alt - ralt) < 1e-5
    back = f.to_local(lat, lon, alt)
    assert np.allclose(back, ned, atol=1e-6)


# ---------------------------------------------------------------------- params, streams, faults
def test_parameter_table_order_types_and_storage() -> None:
    p = make_param_store("boat")
    assert len(p) == 1235 + len(EXTRA_PARAMS)
    assert p.names[:3] == ["FORMAT_VERSION", "LOG_BITMASK", "RST_SWITCH_CH"] and p.names[1234] == "MAV3_OPTIONS"
    assert p["FRAME_CLASS"] == 2 and make_param_store("rover")["FRAME_CLASS"] == 1
    assert p["FS_GCS_TIMEOUT"] == 5 and p["FS_TIMEOUT"] == 1.5 and p["MAV_GCS_SYSID"] == 255 and p["GUID_TIMEOUT"] == 3
    assert p.types["FS_GCS_ENABLE"] == INT8
    assert p.set("FS_GCS_ENABLE", 300.7) and p["FS_GCS_ENABLE"] == 127
    assert not p.set("NO_SUCH_PARAM", 1)
    assert to_stored(0.1, 9) == pytest.approx(0.1, rel=1e-7) and to_stored(0.1, 9) != 0.1
    with pytest.raises(KeyError):
        make_param_store("rover", {"NOPE": 1})


def test_stream_table_semantics() -> None:
    st = StreamTable.rover_defaults(100_000)
    gpi = msg_id("GLOBAL_POSITION_INT")
    assert st.get_interval(gpi) == 1_000_000
    assert st.set_interval(gpi, 200_000, 0) and st.get_interval(gpi) == 200_000
    assert not st.set_interval(gpi, 10_000, 0)  # faster than the 50 Hz loop
    assert not st.set_interval(31999, 100_000, 0)
    n = sum(st.due(t).count(gpi) for t in range(0, 10_000_000, 20_000))
    assert n == 49  # due at 0.2, 0.4, ..., 9.8 s
    assert st.set_interval(gpi, -1, 0) and st.get_interval(gpi) == -1
    assert st.set_interval(gpi, 0, 0) and st.get_interval(gpi) == 1_000_000
    st.set_group(6, 4, 0)
    assert st.get_interval(gpi) == 250_000
    st.set_group(0, 0, 0)
    assert st.get_interval(msg_id("ATTITUDE")) == -1


def test_link_faults() -> None:
    clean = LinkFaults(1)
    assert clean.outgoing(b"abc", 5) == [(5, b"abc")] and clean.incoming(5) == 5
    f = LinkFaults(1, LinkFaultConfig(loss_out_pct=30.0, dup_pct=10.0, corrupt_pct=20.0, latency_ms=50, outages=((10.0, 2.0),)))
    outs = [f.outgoing(b"\xfd" + bytes(20), 1_000_000) for _ in range(5000)]
    lost = sum(1 for o in outs if not o)
    assert 1350 < lost < 1650
    assert all(due == 1_050_000 for o in outs for due, _ in o)
    assert 250 < sum(1 for o in outs if len(o) == 2) < 450
    assert f.counters.corrupted > 500
    assert f.outgoing(b"x", 11_000_000) == [] and f.incoming(11_500_000) is None and f.incoming(12_000_001) is not None


def test_disturbance_spec_units() -> None:
    assert DeviationSpec(0.1, 0.2).clip_rad == 0.2


# ---------------------------------------------------------------------- isolation from the controller
def test_sitl_never_imports_the_controller() -> None:
    code = (
        "import sys, pkgutil, importlib, sitl\n"
        "for m in pkgutil.iter_modules(sitl.__path__):\n"
        "    importlib.import_module('sitl.' + m.name)\n"
        "bad = [n for n in sys.modules if n.startswith(('tvpomdp_hil.estimation', 'tvpomdp_hil.model', "
        "'tvpomdp_hil.belief', 'tvpomdp_hil.evidence', 'tvpomdp_hil.mav', 'tvpomdp_hil.mcaplog', "
        "'tvpomdp_hil.planning', 'tvpomdp_hil.planner', 'tvpomdp_hil.controller', 'pymavlink.mavutil', 'mavsdk'))]\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


# ---------------------------------------------------------------------- mission protocol, AUTO and RTL
def test_mission_protocol_upload_retry_abandon_and_fence() -> None:
    from sitl.mavlink import mavlink
    from sitl.missionproto import Item, MissionProtocol

    sent: list[tuple[str, object]] = []
    changed: list[list[Item]] = []
    home = Item(0, 16, 1, 0, 0, 0, 0, 10, 20, 0.0)
    mp = MissionProtocol(lambda ch, m: sent.append((m.get_type(), m)), lambda: home, changed.append, lambda it: True)

    def msg(m: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
        m.pack(mavlink.MAVLink(None, 255, 190))  # gives it a source system/component
        return m

    mp.handle("ch", msg(mavlink.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    assert sent[-1][0] == "MISSION_REQUEST" and sent[-1][1].seq == 0
    mp.tick(0.5)
    assert len(sent) == 1
    mp.tick(1.01)
    assert sent[-1][1].seq == 0 and len(sent) == 2  # re-requested after 1 s of silence
    for seq in range(3):
        mp.handle("ch", msg(mavlink.MAVLink_mission_item_int_message(1, 1, seq, 6, 16, 0, 1, 0, 0, 0, 0, 100 + seq, 200, 0, 0)), 1.1)
    assert sent[-1][0] == "MISSION_ACK" and sent[-1][1].type == 0
    assert [it.x for it in changed[-1]] == [101, 102]  # seq 0 is home, not stored
    assert mp.count() == 3 and mp.all_items(0)[0] == home
    mp.handle("ch", msg(mavlink.MAVLink_mission_count_message(1, 1, 2, 1)), 2.0)  # a fence upload
    mp.tick(11.0)
    assert sent[-1][0] == "MISSION_ACK" and sent[-1][1].type == 15 and sent[-1][1].mission_type == 1  # abandoned
    assert mp.count(1) == 0


def test_auto_follows_the_mission_and_rtl_returns_home() -> None:
    a = _ap()
    a.set_mission([(5.0, 0.0), (5.0, 5.0)])
    assert a.set_mode(Mode.AUTO)
    a.arm()
    pos = [0.0, 0.0]
    t = 0.0
    for _ in range(3000):
        t += 0.02
        act = a.update(t, NavEstimate(pos[0], pos[1], 0, 0, a.demand_heading_rad or 0.0, 0.0))
        if a.demand_heading_rad is not None and act.throttle > 0:
            pos[0] += 0.02 * 1.0 * math.cos(a.demand_heading_rad)
            pos[1] += 0.02 * 1.0 * math.sin(a.demand_heading_rad)
    assert ("reached", 1) in a.events and ("reached", 2) in a.events and (6, "Mission Complete") in a.texts
    assert a.set_mode(Mode.RTL) and a.nav_target == (0.0, 0.0)
    for _ in range(3000):
        t += 0.02
        act = a.update(t, NavEstimate(pos[0], pos[1], 0, 0, a.demand_heading_rad or 0.0, 0.0))
        if a.demand_heading_rad is not None and act.throttle > 0:
            pos[0] += 0.02 * math.cos(a.demand_heading_rad)
            pos[1] += 0.02 * math.sin(a.demand_heading_rad)
    assert (6, "Reached destination") in a.texts and math.hypot(*pos) <= 3.0 + 1e-6


# ---------------------------------------------------------------------- properties (hypothesis)
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

finite = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(finite, finite), min_size=1, max_size=40), st.floats(-0.2, 0.2))
def test_boat_speed_and_turn_rate_stay_within_the_hull_limits(acts: list[tuple[float, float]], theta: float) -> None:
    s = VehicleState()
    vmax = math.sqrt(BOAT_P.max_thrust_n / BOAT_P.drag_n_s2_per_m2)
    for thr, steer in acts:
        for _ in range(25):
            s = boat_step(s, Actuation(thr, steer), Environment(theta), BOAT_P, 0.02)
            assert 0.0 <= s.speed_mps <= vmax + 1e-9
            assert abs(s.yaw_rate_rad_s) <= BOAT_P.yaw_rate_max_rad_s + 1e-12
            assert s.ground_speed_mps == pytest.approx(s.speed_mps, abs=1e-9)  # the drift rotates, never speeds up
            assert 0.0 <= s.yaw_rad < 2 * math.pi


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 10**6), st.floats(0.0, 1.0), st.floats(0.01, 0.5), st.floats(0.01, 0.5))
def test_a_period_draw_is_pure_and_within_the_clip(seed: int, k: int, t: float, sigma: float, clip: float) -> None:
    from sitl.disturbance import draw_period

    spec = DeviationSpec(sigma, clip)
    a, b = draw_period(seed, k, 10.0, t, spec), draw_period(seed, k, 10.0, t, spec)
    assert a == b and abs(a.theta_rad) <= clip
    if t == 1.0:
        assert not a.deviated
    if t == 0.0:
        assert a.deviated


def test_ardupilot_boot_timeline_as_recorded() -> None:
    from sitl.autopilot import ARDUPILOT_BOOT

    sim = VehicleSim(SimConfig(ROVER, load_scenario("rover-s1"), boot=ARDUPILOT_BOOT))
    ap = sim.autopilot
    when: dict[str, float] = {}
    while sim.now_s < 45.0:
        sim.tick()
        for key, flag in (("ready", ap.mode != Mode.INITIALISING), ("fix", ap.gps_fix_ok), ("origin", ap.origin_set),
                          ("ekf", ap.ekf_using_gps), ("armable", ap.prearm_failure() is None)):
            if flag and key not in when:
                when[key] = sim.now_s
    assert when["ready"] == pytest.approx(1.4, abs=0.03) and when["fix"] == pytest.approx(10.0, abs=0.03)
    assert when["origin"] == pytest.approx(19.9, abs=0.11) and when["ekf"] == pytest.approx(42.1, abs=0.03)
    assert when["armable"] == when["ekf"]
    texts = [t for _, t in ap.texts]
    assert texts.index("ArduPilot Ready") < texts.index("GPS 1: detected u-blox") < texts.index("EKF3 IMU0 origin set")
