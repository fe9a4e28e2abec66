"""MAVLink messages the vehicle sends, built from a :class:`~sitl.vehicle.VehicleSim`.

Field values follow the real Rover SITL where the emulator has no reason to differ (sensor bitmasks,
static IMU/baro/battery readings, AUTOPILOT_VERSION, HOME_POSITION's NaN quaternion). Ground truth
for evaluation is only in SIMSTATE and the ``TRUE_*`` NAMED_VALUE_FLOATs; every other position is the
GPS receiver's raw fix (GPS_RAW_INT) or the autopilot's own estimate (GLOBAL_POSITION_INT,
LOCAL_POSITION_NED, AHRS2).
"""

from __future__ import annotations

import hashlib
import math

from .autopilot import GUIDED_FLAG_MODES, Mode
from .mavlink import mavlink
from .physics import wave_attitude
from .vehicle import VehicleSim

FIRMWARE_BANNER = "ArduRover V4.7.0-dev (90700977)"
FLIGHT_SW_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | 0  # 4.7.0, type byte 0 = dev
FLIGHT_CUSTOM_VERSION = list(b"90700977")
CAPABILITIES = 61935  # MISSION_FLOAT|PARAM_FLOAT|MISSION_INT|COMMAND_INT|FTP|SET_ATTITUDE_TARGET|...|MAVLINK2|FENCE|RALLY
BOARD_ID = hashlib.md5(b"tvpomdp-hil sitl").hexdigest()  # this emulator's own 32-hex board id
UID2 = list(BOARD_ID[:17].encode()) + [0]

# SYS_STATUS sensor bits as the real Rover SITL reports them, plus the state-dependent ones
SENSORS_PRESENT = 322034703
SENSORS_ENABLED = 302088207
SENSORS_HEALTH = 51478799
BIT_GPS = mavlink.MAV_SYS_STATUS_SENSOR_GPS
BIT_AHRS = mavlink.MAV_SYS_STATUS_AHRS
BIT_PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
BIT_CONTROL = 23552  # angular rate, attitude, yaw position, xy position control (position modes)
BIT_MOTORS_ARMED = 1 << 24

EKF_FLAGS_OK = 831  # as the real SITL reports once the EKF uses GPS (attitude, velocity, position ok)
EKF_FLAGS_UNINIT = 1024

NAN4 = [math.nan] * 4


def wire_yaw(yaw_rad: float) -> float:
    """Yaw in (-π, π] as ATTITUDE reports it."""
    return (yaw_rad + math.pi) % (2.0 * math.pi) - math.pi


class Telemetry:
    """Message builders bound to one simulation; ``epoch_us`` is the UNIX time of boot;
    ``gps_time_zero`` sends GPS_RAW_INT with ``time_usec = 0``, as PX4's SIH does."""

    def __init__(self, sim: VehicleSim, epoch_us: int, *, gps_time_zero: bool = False) -> None:
        self.sim = sim
        self.epoch_us = epoch_us
        self.gps_time_zero = gps_time_zero
        self.boot_offset_us = 0
        """Simulated time of the autopilot's last power-on: its boot clock (``time_boot_ms``, the
        GPS's ``time_usec``) counts from there, so it restarts at a simulated reboot."""

    def _boot_us(self) -> int:
        return max(0, self.sim.now_us - self.boot_offset_us)

    def _boot_ms(self) -> int:
        return self._boot_us() // 1000

    # ------------------------------------------------------------------ identity and state
    def heartbeat(self) -> mavlink.MAVLink_message:
        ap = self.sim.autopilot
        mav_type = 11 if int(self.sim.params.get("FRAME_CLASS", 1)) == 2 else 10
        return mavlink.MAVLink_heartbeat_message(mav_type, 3, ap.base_mode, int(ap.mode), ap.system_status, 3)

    def autopilot_version(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, FLIGHT_CUSTOM_VERSION, [0] * 8, [0] * 8, 0, 0, 0, UID2
        )

    def sys_status(self) -> mavlink.MAVLink_message:
        ap = self.sim.autopilot
        present, enabled, health = SENSORS_PRESENT, SENSORS_ENABLED, SENSORS_HEALTH
        if ap.gps_detected:
            present |= BIT_GPS
            enabled |= BIT_GPS
        if ap.gps_fix_ok:
            health |= BIT_GPS
        if ap.origin_set:
            enabled |= BIT_AHRS
        if ap.ekf_using_gps:
            health |= BIT_AHRS
        if ap.mode in GUIDED_FLAG_MODES:
            enabled |= BIT_CONTROL
            health |= BIT_CONTROL
        if ap.armed:
            enabled |= BIT_MOTORS_ARMED
        if ap.armed or ap.prearm_failure() is None:  # the real SITL keeps the bit while armed
            health |= BIT_PREARM
        thr = abs(ap.last_actuation.throttle)
        return mavlink.MAVLink_sys_status_message(
            present, enabled, health, 0, int(12600 - 35 * thr), int(250 + 2000 * thr) if ap.armed else 0, 100,
            0, 0, 0, 0, 0, 0, 0, 0, 0,
        )

    def power_status(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_power_status_message(5000, 0, 0)

    def meminfo(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_meminfo_message(0, 65535, 524288)

    def system_time(self) -> mavlink.MAVLink_message:
        s = self.sim
        unix = self.epoch_us + s.now_us if s.autopilot.gps_fix_ok or s.fix is not None else 0
        return mavlink.MAVLink_system_time_message(unix, self._boot_ms())

    def ekf_status_report(self) -> mavlink.MAVLink_message:
        ap = self.sim.autopilot
        if ap.ekf_using_gps:
            return mavlink.MAVLink_ekf_status_report_message(EKF_FLAGS_OK, 0.006, 0.006, 0.018, 0.02, 0.0, 0.0)
        return mavlink.MAVLink_ekf_status_report_message(EKF_FLAGS_UNINIT, 0.0, 0.0, 0.018, 0.0, 0.0, 0.0)

    def battery_status(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_battery_status_message(
            0, 0, 0, 32767, [12600] + [65535] * 9, 0, 0, 0, 100, 0, 1, [0, 0, 0, 0], 0, 0
        )

    def vibration(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_vibration_message(self._boot_us(), 0.0027, 0.0030, 0.0027, 0, 0, 0)

    def mission_current(self, total: int) -> mavlink.MAVLink_message:
        ap = self.sim.autopilot
        state = 1 if total <= 1 else (3 if ap.mode == Mode.AUTO else 2)
        return mavlink.MAVLink_mission_current_message(ap.mission_seq, max(total - 1, 0), state, 1 if ap.mode == Mode.AUTO else 0)

    # ------------------------------------------------------------------ attitude and sensors
    def _roll_pitch(self) -> tuple[float, float, float]:
        s = self.sim
        p = s.params
        if s.is_boat and p["SIM_WAVE_ENABLE"] != 0 and s.autopilot.armed:
            return wave_attitude(s.now_s, s.state.yaw_rad, p["SIM_WAVE_AMP"], p["SIM_WAVE_LENGTH"], math.radians(p["SIM_WAVE_DIR"]))
        return 0.0, 0.0, 0.0

    def attitude(self) -> mavlink.MAVLink_message:
        s = self.sim
        roll, pitch, _ = self._roll_pitch()
        st = s.state
        return mavlink.MAVLink_attitude_message(self._boot_ms(), roll, pitch, wire_yaw(st.yaw_rad), 0.0, 0.0, st.yaw_rate_rad_s)

    def ahrs(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_ahrs_message(0.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.02)

    def ahrs2(self) -> mavlink.MAVLink_message:
        s = self.sim
        roll, pitch, _ = self._roll_pitch()
        lat, lon = self._est_latlon()
        return mavlink.MAVLink_ahrs2_message(roll, pitch, wire_yaw(s.state.yaw_rad), 0.0, lat, lon)

    def _mag(self) -> tuple[int, int, int]:
        yaw = self.sim.state.yaw_rad
        c, sn = math.cos(yaw), math.sin(yaw)
        return int(240 * c), int(-240 * sn), -528

    def raw_imu(self) -> mavlink.MAVLink_message:
        mx, my, mz = self._mag()
        return mavlink.MAVLink_raw_imu_message(self._boot_us(), 0, 0, -1001, 0, 0, 0, mx, my, mz, 0, 2514)

    def scaled_imu2(self) -> mavlink.MAVLink_message:
        mx, my, mz = self._mag()
        return mavlink.MAVLink_scaled_imu2_message(self._boot_ms(), 0, 0, -1001, 0, 0, 0, mx, my, mz, 2514)

    def scaled_imu3(self) -> mavlink.MAVLink_message:
        mx, my, mz = self._mag()
        return mavlink.MAVLink_scaled_imu3_message(self._boot_ms(), 0, 0, 0, 0, 0, 0, mx, my, mz, 0)

    def _press(self) -> float:
        alt = self.sim.home_geo.alt_m
        return 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588

    def scaled_pressure(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_scaled_pressure_message(self._boot_ms(), self._press(), 0.0, 2578, 0)

    def scaled_pressure2(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_scaled_pressure2_message(self._boot_ms(), self._press() + 0.015, 0.0, 2578, 0)

    # ------------------------------------------------------------------ position
    def gps_raw_int(self) -> mavlink.MAVLink_message:
        f = self.sim.fix
        if f is None:
            return mavlink.MAVLink_gps_raw_int_message(0, 0, 0, 0, 0, 65535, 65535, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        return mavlink.MAVLink_gps_raw_int_message(
            0 if self.gps_time_zero else max(0, f.time_us - self.boot_offset_us), f.fix_type, f.lat_e7, f.lon_e7, f.alt_mm, f.eph, f.epv, f.vel_cms, f.cog_cdeg % 65536, f.satellites,
            f.alt_mm, f.h_acc_mm, f.v_acc_mm, f.vel_acc_mm, 0, 0,
        )

    def _est_latlon(self) -> tuple[int, int]:
        s = self.sim
        if not s.nav.initialised:
            return 0, 0
        lat, lon, _ = s.frame.to_geodetic(s.nav.north_m, s.nav.east_m, 0.0)
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def global_position_int(self) -> mavlink.MAVLink_message:
        s = self.sim
        lat, lon = self._est_latlon()
        alt_mm = int(round(s.home_geo.alt_m * 1000.0)) if s.nav.initialised else 0
        _, _, heave = self._roll_pitch()
        alt_mm += int(round(heave * 1000.0))
        home_alt = int(round(s.home_geo.alt_m * 1000.0)) if s.autopilot.home_ne is not None else 0
        hdg = int(round(math.degrees(s.state.yaw_rad) * 100.0)) % 36000
        return mavlink.MAVLink_global_position_int_message(
            self._boot_ms(), lat, lon, alt_mm, alt_mm - home_alt,
            int(round(s.nav.vn_mps * 100.0)), int(round(s.nav.ve_mps * 100.0)), 0, hdg,
        )

    def local_position_ned(self) -> mavlink.MAVLink_message | None:
        s = self.sim
        if not s.autopilot.origin_set:
            return None
        n = s.nav
        return mavlink.MAVLink_local_position_ned_message(self._boot_ms(), n.north_m, n.east_m, 0.0, n.vn_mps, n.ve_mps, 0.0)

    def vfr_hud(self) -> mavlink.MAVLink_message:
        s = self.sim
        gs = math.hypot(s.nav.vn_mps, s.nav.ve_mps)
        hdg = int(round(math.degrees(s.state.yaw_rad))) % 360
        thr = int(round(100.0 * abs(s.autopilot.last_actuation.throttle)))
        return mavlink.MAVLink_vfr_hud_message(abs(s.state.speed_mps), gs, hdg, thr, s.home_geo.alt_m, 0.0)

    def home_position(self) -> mavlink.MAVLink_message | None:
        s = self.sim
        h = s.autopilot.home_ne
        if h is None:
            return None
        lat, lon, _ = s.frame.to_geodetic(h[0], h[1], 0.0)
        return mavlink.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(s.home_geo.alt_m * 1000.0)), h[0], h[1], 0.0, NAN4,
            0.0, 0.0, 0.0, self._boot_us(),
        )

    def gps_global_origin(self) -> mavlink.MAVLink_message | None:
        s = self.sim
        if not s.autopilot.origin_set:
            return None
        g = s.home_geo
        return mavlink.MAVLink_gps_global_origin_message(
            int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)), int(round(g.alt_m * 1000.0)), self._boot_us()
        )

    # ------------------------------------------------------------------ control outputs
    def servo_output_raw(self) -> mavlink.MAVLink_message:
        s = self.sim
        a = s.autopilot.last_actuation
        steer = int(round(1500 + 500 * a.steering))
        thr = int(round(1500 + 500 * a.throttle))
        return mavlink.MAVLink_servo_output_raw_message(self._boot_us() & 0xFFFFFFFF, 0, steer, 0, thr, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)

    def rc_channels(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_rc_channels_message(
            self._boot_ms(), 8, 1500, 1500, 1500, 1500, 1800, 1000, 1000, 1800, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 255
        )

    def rc_channels_scaled(self) -> mavlink.MAVLink_message:
        a = self.sim.autopilot.last_actuation
        return mavlink.MAVLink_rc_channels_scaled_message(
            self._boot_ms(), 0, int(10000 * a.steering), 0, int(10000 * a.throttle), 0, 0, 0, 0, 0, 255
        )

    def nav_controller_output(self) -> mavlink.MAVLink_message | None:
        s = self.sim
        ap = s.autopilot
        if ap.mode not in (Mode.GUIDED, Mode.AUTO, Mode.RTL, Mode.SMART_RTL):
            return None
        bearing = 0
        dist = 0
        tgt = ap.nav_target
        if tgt is not None and s.nav.initialised:
            dn, de = tgt[0] - s.nav.north_m, tgt[1] - s.nav.east_m
            bearing = int(round(math.degrees(math.atan2(de, dn))))
            dist = int(min(math.hypot(dn, de), 65535))
        elif ap.demand_heading_rad is not None:
            bearing = int(round(math.degrees(wire_yaw(ap.demand_heading_rad))))
        return mavlink.MAVLink_nav_controller_output_message(0.0, 0.0, bearing, bearing, dist, 0.0, 0.0, 0.0)

    def position_target_global_int(self) -> mavlink.MAVLink_message | None:
        s = self.sim
        ap = s.autopilot
        tgt = ap.nav_target
        if tgt is None and ap.target is not None and ap.target.sub.value == "loiter":
            tgt = (ap.target.north_m, ap.target.east_m)  # a boat in GUIDED always has its loiter point
        if ap.mode != Mode.GUIDED or tgt is None:
            return None
        lat, lon, _ = s.frame.to_geodetic(tgt[0], tgt[1], 0.0)
        return mavlink.MAVLink_position_target_global_int_message(
            self._boot_ms(), 0, 65016, int(round(lat * 1e7)), int(round(lon * 1e7)), s.home_geo.alt_m, 0, 0, 0, 0, 0, 0, 0, 0
        )

    # ------------------------------------------------------------------ ground truth (evaluation only)
    def simstate(self) -> mavlink.MAVLink_message:
        s = self.sim
        st = s.state
        roll, pitch, _ = self._roll_pitch()
        lat, lon, _ = s.frame.to_geodetic(st.north_m, st.east_m, 0.0)
        lat_acc = st.yaw_rate_rad_s * st.speed_mps
        return mavlink.MAVLink_simstate_message(
            roll, pitch, wire_yaw(st.yaw_rad), 0.0, lat_acc, -9.80665, 0.0, 0.0, st.yaw_rate_rad_s,
            int(round(lat * 1e7)), int(round(lon * 1e7)),
        )

    def truth_values(self) -> list[mavlink.MAVLink_message]:
        """NAMED_VALUE_FLOAT ground truth: TRUE_T, TRUE_DEV (deg), TRUE_PER (period index), MISSION_T (s)."""
        s = self.sim
        ms = self._boot_ms()
        mt = s.mission_time_s()
        per = -1.0 if s.period is None else float(s.period.index)
        return [
            mavlink.MAVLink_named_value_float_message(ms, b"TRUE_T", s.true_t()),
            mavlink.MAVLink_named_value_float_message(ms, b"TRUE_DEV", math.degrees(s.true_deviation_rad())),
            mavlink.MAVLink_named_value_float_message(ms, b"TRUE_PER", per),
            mavlink.MAVLink_named_value_float_message(ms, b"MISSION_T", -1.0 if mt is None else mt),
        ]
