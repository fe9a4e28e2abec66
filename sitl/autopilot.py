"""ArduPilot Rover's behaviour as a state machine on simulated time, free of sockets and MAVLink.

Modes and their numbers, arming with pre-arm checks and the force values, GUIDED with its submodes
(WP, HeadingAndSpeed, TurnRateAndSpeed, and the stop/loiter it falls back to), the guided timeout,
the GCS failsafe, RTL/AUTO waypoint following, and the speed and steering controllers that turn a
demand into :class:`~sitl.physics.Actuation`. Text the firmware would send goes to :attr:`texts`
with ArduPilot's own wording; state changes the wire should announce go to :attr:`events`.
The autopilot sees only its own estimate (:class:`NavEstimate`), never the true state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import NamedTuple

from .params import ParamStore
from .physics import Actuation, wrap_pi


class Mode(IntEnum):
    MANUAL = 0
    ACRO = 1
    STEERING = 3
    HOLD = 4
    LOITER = 5
    FOLLOW = 6
    SIMPLE = 7
    DOCK = 8
    CIRCLE = 9
    AUTO = 10
    RTL = 11
    SMART_RTL = 12
    GUIDED = 15
    INITIALISING = 16


# Modes this emulator can fly; the others are refused like a mode whose enter() fails.
SUPPORTED_MODES = frozenset(
    {Mode.MANUAL, Mode.ACRO, Mode.STEERING, Mode.HOLD, Mode.LOITER, Mode.AUTO, Mode.RTL, Mode.SMART_RTL, Mode.GUIDED}
)
MANUAL_INPUT_MODES = frozenset({Mode.MANUAL, Mode.ACRO, Mode.STEERING, Mode.INITIALISING})
GUIDED_FLAG_MODES = frozenset({Mode.AUTO, Mode.GUIDED, Mode.RTL, Mode.SMART_RTL, Mode.LOITER, Mode.FOLLOW, Mode.DOCK, Mode.CIRCLE})
POSITION_MODES = frozenset({Mode.AUTO, Mode.GUIDED, Mode.RTL, Mode.SMART_RTL, Mode.LOITER})


class Severity(IntEnum):
    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class Submode(Enum):
    STOP = "stop"  # rover: hold still
    LOITER = "loiter"  # boat: hold position
    WP = "wp"  # drive to a point, no timeout
    HEADING_SPEED = "heading_speed"
    TURNRATE_SPEED = "turnrate_speed"


# type_mask groups (Rover/defines.h): a group counts as ignored if any of its bits is set
POS_IGNORE = 0b11
VEL_IGNORE = 0b11 << 3
ACC_IGNORE = 0b11 << 6
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11
ATT_BODY_YAW_RATE_IGNORE = 1 << 2
ATT_THROTTLE_IGNORE = 1 << 6

PREARM_REPORT_PERIOD_S = 30.0  # a disarmed vehicle failing its checks says why this often
ARM_MAGIC_FORCE = 2989
ARM_MAGIC_FORCE_ANY = 21196

# ArduPilot's MAV_RESULT values used here
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4


# a NamedTuple, as the per-tick values of sitl.physics (immutable, cheap to build at 50 Hz)
class NavEstimate(NamedTuple):
    """The autopilot's own estimate: position (m from the EKF origin), velocity (m/s), yaw (rad),
    speed along the hull (m/s)."""

    north_m: float
    east_m: float
    vn_mps: float
    ve_mps: float
    yaw_rad: float
    speed_mps: float


@dataclass(frozen=True, slots=True)
class BootTimeline:
    """Simulated seconds after power-on at which the firmware reaches each stage (default: fast)."""

    ready_s: float = 1.0
    gps_detected_s: float = 1.5
    gps_fix_s: float = 2.0
    origin_s: float = 3.0
    ekf_gps_s: float = 5.0


# The real Rover SITL's boot as recorded: ready 1.4 s, u-blox detected 9.7 s, first fix 10 s, EKF origin
# 19.9 s, EKF using GPS (pre-arm passes) 42.1 s.
ARDUPILOT_BOOT = BootTimeline(ready_s=1.4, gps_detected_s=9.7, gps_fix_s=10.0, origin_s=19.9, ekf_gps_s=42.1)
BOOT_PROFILES = {"fast": BootTimeline(), "ardupilot": ARDUPILOT_BOOT}


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    is_boat: bool
    max_speed_mps: float
    yaw_rate_max_rad_s: float
    mass_kg: float = 1.0
    drag_n_s2_per_m2: float = 1.0
    max_thrust_n: float = 1.0


@dataclass(slots=True)
class GuidedTarget:
    sub: Submode
    north_m: float = 0.0
    east_m: float = 0.0
    heading_rad: float = 0.0
    speed_mps: float = 0.0
    turn_rate_rad_s: float = 0.0
    set_at_s: float = 0.0
    reached: bool = False


@dataclass(frozen=True, slots=True)
class RcOverride:
    steering_pwm: int | None
    throttle_pwm: int | None
    until_s: float


class Autopilot:
    """Rover firmware behaviour. Call :meth:`update` at the loop rate with the current estimate."""

    def __init__(self, params: ParamStore, limits: VehicleLimits, boot: BootTimeline | None = None) -> None:
        self.p = params
        self.lim = limits
        self.boot = boot or BootTimeline()
        self.now_s = 0.0
        self.mode = Mode.INITIALISING
        self.armed = False
        self.first_arm_s: float | None = None
        self.texts: list[tuple[int, str]] = []
        self.events: list[tuple[str, int]] = []  # ("home"|"mode"|"armed"|"reached"|"mission_current", value)
        self.gps_fix_ok = False
        self.gps_detected = False
        self.origin_set = False
        self.ekf_using_gps = False
        self.home_ne: tuple[float, float] | None = None
        self.gcs_seen = False
        self.gcs_last_s = 0.0
        self.fs_gcs_active = False
        self.fs_start_s = 0.0
        self.fs_triggered = False
        self._fs_next_check_s = 0.0
        self._next_prearm_report_s = PREARM_REPORT_PERIOD_S
        self.target: GuidedTarget | None = None
        self.nav_target: tuple[float, float] | None = None  # current location target of any mode
        self.mission_wps: list[tuple[float, float]] = []  # AUTO: seq 1.. as local NE
        self.mission_seq = 0
        self.leg_origin: tuple[float, float] | None = None  # AUTO: start of the current leg (local NE)
        self.speed_override_mps: float | None = None
        self.rc: RcOverride | None = None
        self.demand_speed_mps = 0.0
        self.demand_heading_rad: float | None = None
        self.est: NavEstimate | None = None
        self.last_actuation = Actuation()

    # ------------------------------------------------------------------ helpers
    def say(self, severity: Severity, text: str) -> None:
        self.texts.append((int(severity), text[:150]))

    def _event(self, kind: str, value: int = 0) -> None:
        self.events.append((kind, value))

    @property
    def wp_speed(self) -> float:
        return max(0.0, self.p.get("WP_SPEED", 2.0))

    @property
    def guided_timeout_s(self) -> float:
        return max(self.p.get("GUID_TIMEOUT", 3.0), 0.1)

    def mission_time_s(self) -> float | None:
        """Seconds since the first arming (the schedule clock), None before it."""
        return None if self.first_arm_s is None else self.now_s - self.first_arm_s

    @property
    def base_mode(self) -> int:
        b = 1  # CUSTOM_MODE_ENABLED
        if self.mode in MANUAL_INPUT_MODES:
            b |= 64
        if self.mode in GUIDED_FLAG_MODES:
            b |= 8
        if self.armed:
            b |= 128
        return b

    @property
    def system_status(self) -> int:
        """MAV_STATE: CALIBRATING while initialising, CRITICAL with a failsafe latched, STANDBY in HOLD."""
        if self.mode == Mode.INITIALISING:
            return 2
        if self.fs_triggered:
            return 5
        if self.mode == Mode.HOLD:
            return 3
        return 4

    def prearm_failure(self) -> str | None:
        """Why arming would be refused now (ArduPilot's text without the prefix), None if ready."""
        if self.mode == Mode.INITIALISING:
            return "System not initialised"
        if self.p.get("ARMING_CHECK", 1) == 0:
            return None
        if not self.gps_fix_ok:
            return "Need 3D Fix"
        if not self.ekf_using_gps:
            return "AHRS: not using configured AHRS type"
        if self.home_ne is None:
            return "AHRS: waiting for home"
        return None

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode_num: int) -> bool:
        """Change mode like ``Rover::set_mode``; False (and a text) if refused."""
        try:
            mode = Mode(mode_num)
        except ValueError:
            return False
        if mode == self.mode:
            return True
        if mode not in SUPPORTED_MODES or (mode in POSITION_MODES and not self.origin_set):
            self.say(Severity.WARNING, "Flight mode change failed")
            return False
        self.mode = mode
        self.target = None
        self.nav_target = None
        self.speed_override_mps = None
        if mode == Mode.GUIDED:
            self._guided_stop()
        elif mode == Mode.LOITER:
            self._loiter_here()
        elif mode in (Mode.RTL, Mode.SMART_RTL):
            if self.home_ne is not None:
                self.nav_target = self.home_ne
        elif mode == Mode.AUTO:
            if self.mission_seq < 1:
                self.mission_seq = 1
            self._leg_from_here()
            self._auto_target()
        self._event("mode", int(mode))
        return True

    def _loiter_here(self) -> None:
        e = self.est
        pt = (e.north_m, e.east_m) if e else (0.0, 0.0)
        self.target = GuidedTarget(Submode.LOITER, pt[0], pt[1], set_at_s=self.now_s)

    def _guided_stop(self) -> None:
        """GUIDED's entry and fallback: a boat loiters where it is, a ground rover stops."""
        if self.lim.is_boat:
            self._loiter_here()
        else:
            self.target = GuidedTarget(Submode.STOP, set_at_s=self.now_s)

    def in_guided(self) -> bool:
        return self.mode == Mode.GUIDED

    # ------------------------------------------------------------------ arming
    def arm(self, force_code: float = 0.0) -> int:
        """COMPONENT_ARM_DISARM param1 = 1; returns a MAV_RESULT."""
        if self.armed:
            return ACCEPTED
        force = int(force_code) in (ARM_MAGIC_FORCE, ARM_MAGIC_FORCE_ANY)
        if self.mode == Mode.INITIALISING:
            self.say(Severity.CRITICAL, "PreArm: System not initialised")
            return FAILED
        if not force:
            why = self.prearm_failure()
            if why is not None:
                self.say(Severity.CRITICAL, f"PreArm: {why}")
                return FAILED
        self.armed = True
        if self.first_arm_s is None:
            self.first_arm_s = self.now_s
        self.say(Severity.INFO, "Throttle armed")
        self._event("armed", 1)
        return ACCEPTED

    def disarm(self, force_code: float = 0.0) -> int:
        if not self.armed:
            return ACCEPTED
        self.armed = False
        self.say(Severity.INFO, "Throttle disarmed")
        self._event("armed", 0)
        if self.est is not None and self.origin_set:  # ArduPilot re-homes on disarm
            self.set_home((self.est.north_m, self.est.east_m))
        return ACCEPTED

    def set_home(self, ne: tuple[float, float]) -> None:
        self.home_ne = ne
        self._event("home")

    # ------------------------------------------------------------------ GCS and failsafe
    def on_gcs_traffic(self, sysid: int) -> None:
        """A HEARTBEAT, MANUAL_CONTROL or RC_CHANNELS_OVERRIDE from ``sysid``."""
        if sysid == int(self.p.get("MAV_GCS_SYSID", 255)):
            self.gcs_seen = True
            self.gcs_last_s = self.now_s

    def _failsafe_check(self) -> None:
        """``gcs_failsafe_check`` + ``failsafe_trigger``, at 10 Hz."""
        enabled = self.p.get("FS_GCS_ENABLE", 0) != 0
        timeout = self.p.get("FS_GCS_TIMEOUT", 5.0)
        lost = enabled and self.gcs_seen and (self.now_s - self.gcs_last_s) >= timeout
        if lost and not self.fs_gcs_active:
            self.fs_gcs_active = True
            self.fs_start_s = self.now_s
        elif not lost and self.fs_gcs_active:
            self.fs_gcs_active = False
            if self.fs_triggered:
                self.fs_triggered = False
                self.say(Severity.INFO, "GCS Failsafe Cleared")
        if self.fs_gcs_active and not self.fs_triggered and self.now_s - self.fs_start_s > self.p.get("FS_TIMEOUT", 1.5):
            hold_exempt = self.mode == Mode.HOLD and not (int(self.p.get("FS_OPTIONS", 0)) & 1)
            if self.mode == Mode.RTL or hold_exempt:
                return
            self.fs_triggered = True
            self.rc = None  # a failsafe clears RC overrides
            # The recorded 4.7.0-dev firmware names the *radio* check here (see module docs).
            self.say(Severity.WARNING, "Radio Failsafe")
            if self.mode == Mode.AUTO and self.p.get("FS_GCS_ENABLE", 0) == 2:
                self.say(Severity.WARNING, "Failsafe - Continuing Auto Mode")
                return
            self._failsafe_action(int(self.p.get("FS_ACTION", 2)))

    def _failsafe_action(self, action: int) -> None:
        if action == 0:
            return
        if action in (1, 3, 4):
            if not self.set_mode(Mode.RTL):
                self.set_mode(Mode.HOLD)
        elif action == 5:
            self.disarm()
        elif action == 6 and self.lim.is_boat:
            if not self.set_mode(Mode.LOITER):
                self.set_mode(Mode.HOLD)
        else:
            self.set_mode(Mode.HOLD)

    # ------------------------------------------------------------------ guided setpoints
    def position_target(
        self,
        msg_name: str,
        type_mask: int,
        north_m: float | None,
        east_m: float | None,
        vn: float,
        ve: float,
        yaw_rad: float,
        yaw_rate: float,
        vx_body: float | None = None,
    ) -> bool:
        """SET_POSITION_TARGET_* after frame conversion (``north_m`` None: the frame was unusable).

        ``vx_body`` is the forward velocity component used for ArduPilot's reverse rule."""
        if not self.in_guided():
            return False
        if not (type_mask & ACC_IGNORE):
            self.say(Severity.WARNING, f"Ignoring {msg_name}; set ACC_IGNORE in mask")
            return False
        pos = not (type_mask & POS_IGNORE)
        vel = not (type_mask & VEL_IGNORE)
        yaw = not (type_mask & YAW_IGNORE)
        rate = not (type_mask & YAW_RATE_IGNORE)
        if pos:
            if north_m is None or east_m is None:
                return False
            self.set_wp_target(north_m, east_m)
            return True
        speed = math.hypot(vn, ve)
        fwd = vn if vx_body is None else vx_body
        if (yaw or rate) and fwd < 0:
            speed = -speed
        speed = max(-self.wp_speed, min(self.wp_speed, speed))
        if vel and rate:
            self._set_target(Submode.TURNRATE_SPEED, speed=speed, rate=yaw_rate)
        elif vel and yaw:
            self._set_target(Submode.HEADING_SPEED, speed=speed, heading=yaw_rad)
        elif vel:
            self._set_target(Submode.HEADING_SPEED, speed=abs(speed), heading=math.atan2(ve, vn))
        elif yaw:
            self._set_target(Submode.HEADING_SPEED, speed=0.0, heading=yaw_rad)
        elif rate:
            self._set_target(Submode.TURNRATE_SPEED, speed=0.0, rate=yaw_rate)
        else:
            return False
        return True

    def attitude_target(self, type_mask: int, yaw_rad: float, body_yaw_rate: float, thrust: float) -> bool:
        """SET_ATTITUDE_TARGET: speed = thrust × WP_SPEED; heading from q or a body yaw rate."""
        if not self.in_guided() or (type_mask & ATT_THROTTLE_IGNORE):
            return False
        if not math.isfinite(thrust):
            return False
        speed = max(-1.0, min(1.0, thrust)) * self.wp_speed
        if type_mask & ATT_BODY_YAW_RATE_IGNORE:
            if not math.isfinite(yaw_rad):
                return False
            self._set_target(Submode.HEADING_SPEED, speed=speed, heading=yaw_rad)
        else:
            self._set_target(Submode.TURNRATE_SPEED, speed=speed, rate=body_yaw_rate)
        return True

    def _set_target(self, sub: Submode, *, speed: float, heading: float = 0.0, rate: float = 0.0) -> None:
        self.target = GuidedTarget(sub, heading_rad=heading, speed_mps=speed, turn_rate_rad_s=rate, set_at_s=self.now_s)
        self.nav_target = None

    def set_wp_target(self, north_m: float, east_m: float, speed_mps: float | None = None) -> None:
        self.target = GuidedTarget(Submode.WP, north_m, east_m, set_at_s=self.now_s)
        self.nav_target = (north_m, east_m)
        if speed_mps is not None and speed_mps > 0:
            self.speed_override_mps = speed_mps

    def reposition(self, north_m: float, east_m: float, speed_mps: float, change_mode: bool) -> int:
        """MAV_CMD_DO_REPOSITION; returns a MAV_RESULT."""
        if not (math.isfinite(north_m) and math.isfinite(east_m)):
            return FAILED
        if change_mode and not self.in_guided() and not self.set_mode(Mode.GUIDED):
            return FAILED
        if not self.in_guided():
            return FAILED
        self.set_wp_target(north_m, east_m, speed_mps if speed_mps > 0 else None)
        return ACCEPTED

    def change_speed(self, speed_mps: float) -> int:
        """MAV_CMD_DO_CHANGE_SPEED: in GUIDED only in the WP submode; also AUTO and RTL."""
        if not math.isfinite(speed_mps) or speed_mps < 0:
            return FAILED
        if (self.in_guided() and self.target is not None and self.target.sub == Submode.WP) or self.mode in (
            Mode.AUTO,
            Mode.RTL,
            Mode.SMART_RTL,
        ):
            self.speed_override_mps = speed_mps
            return ACCEPTED
        return FAILED

    def rc_override(self, steering_pwm: int | None, throttle_pwm: int | None) -> None:
        self.rc = RcOverride(steering_pwm, throttle_pwm, self.now_s + self.p.get("RC_OVERRIDE_TIME", 3.0))

    # ------------------------------------------------------------------ AUTO mission
    def set_mission(self, wps: list[tuple[float, float]]) -> None:
        self.mission_wps = list(wps)
        if self.mission_seq > len(self.mission_wps):
            self.mission_seq = 0

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq <= len(self.mission_wps):
            return False
        self.mission_seq = seq
        self._event("mission_current", seq)
        if self.mode == Mode.AUTO:
            self._leg_from_here()
            self._auto_target()
        return True

    def _leg_from_here(self) -> None:
        e = self.est
        self.leg_origin = (e.north_m, e.east_m) if e is not None else None

    def _auto_target(self) -> None:
        if 1 <= self.mission_seq <= len(self.mission_wps):
            self.nav_target = self.mission_wps[self.mission_seq - 1]
        else:
            self.nav_target = None

    # ------------------------------------------------------------------ the loop
    def boot_step(self) -> None:
        b = self.boot
        t = self.now_s
        if self.mode == Mode.INITIALISING and t >= b.ready_s:
            self.say(Severity.INFO, "ArduPilot Ready")
            self.say(Severity.INFO, "AHRS: DCM active")
            self.mode = Mode(int(self.p.get("INITIAL_MODE", 0))) if int(self.p.get("INITIAL_MODE", 0)) in (0, 4) else Mode.MANUAL
            self._event("mode", int(self.mode))
            self.say(Severity.INFO, "EKF3 IMU0 initialised")
            self.say(Severity.INFO, "EKF3 IMU1 initialised")
        if not self.gps_detected and t >= b.gps_detected_s:
            self.gps_detected = True
            self.say(Severity.INFO, "GPS 1: detected u-blox")
        if not self.origin_set and t >= b.origin_s and self.gps_fix_ok:
            self.origin_set = True
            self.say(Severity.INFO, "EKF3 IMU0 origin set")
            self.say(Severity.INFO, "EKF3 IMU1 origin set")
            self.set_home((self.est.north_m, self.est.east_m) if self.est else (0.0, 0.0))
            self._event("origin")
        if self.origin_set and not self.ekf_using_gps and t >= b.ekf_gps_s:
            self.ekf_using_gps = True
            self.say(Severity.INFO, "EKF3 IMU0 is using GPS")
            self.say(Severity.INFO, "EKF3 IMU1 is using GPS")
            self.say(Severity.INFO, "AHRS: EKF3 active")

    def update(self, now_s: float, est: NavEstimate) -> Actuation:
        """One control-loop iteration at ``now_s``; returns the actuator demand."""
        self.now_s = now_s
        self.est = est
        if self.mode == Mode.INITIALISING or not self.ekf_using_gps:
            self.boot_step()
        if now_s >= self._fs_next_check_s:
            self._fs_next_check_s = now_s + 0.1
            self._failsafe_check()
        self._guided_timeout_check()
        if not self.armed and now_s >= self._next_prearm_report_s:
            self._next_prearm_report_s = now_s + PREARM_REPORT_PERIOD_S
            why = self.prearm_failure()
            if why is not None and self.mode != Mode.INITIALISING:
                self.say(Severity.CRITICAL, f"PreArm: {why}")
        act = self._control(est)
        self.last_actuation = act
        return act

    def _guided_timeout_check(self) -> None:
        t = self.target
        if not self.in_guided() or t is None or t.sub not in (Submode.HEADING_SPEED, Submode.TURNRATE_SPEED):
            return
        timeout = self.guided_timeout_s
        if self.now_s - t.set_at_s > timeout:
            if abs(timeout - 3.0) < 1e-6:
                self.say(Severity.WARNING, "target not received last 3secs, stopping")
            else:
                self.say(Severity.WARNING, f"target not received last {timeout:.1f} secs, stopping")
            self._guided_stop()

    # speed demand (m/s, signed) and a heading (rad) or turn rate (rad/s)
    def _control(self, est: NavEstimate) -> Actuation:
        speed, heading, rate = self._demand(est)
        self.demand_speed_mps = speed
        self.demand_heading_rad = heading
        if not self.armed:
            return Actuation(0.0, 0.0)
        if self.mode in MANUAL_INPUT_MODES:
            return self._manual()
        if heading is not None:
            err = wrap_pi(heading - est.yaw_rad)
            k = 1.0 if self.lim.is_boat else 2.0
            rate = max(-self.lim.yaw_rate_max_rad_s, min(self.lim.yaw_rate_max_rad_s, k * err))
        steering = 0.0 if rate is None else max(-1.0, min(1.0, rate / self.lim.yaw_rate_max_rad_s))
        return Actuation(self._throttle_for(speed, est.speed_mps), steering)

    def _manual(self) -> Actuation:
        rc = self.rc
        if rc is None or self.now_s > rc.until_s:
            return Actuation(0.0, 0.0)
        steer = 0.0 if rc.steering_pwm is None else (rc.steering_pwm - 1500) / 500.0
        thr = 0.0 if rc.throttle_pwm is None else (rc.throttle_pwm - 1500) / 500.0
        return Actuation(max(-1.0, min(1.0, thr)), max(-1.0, min(1.0, steer)))

    def _throttle_for(self, speed: float, current: float) -> float:
        lim = self.lim
        if lim.is_boat:
            if speed <= 0.0:
                return 0.0
            force = lim.drag_n_s2_per_m2 * speed * speed + 2.0 * lim.mass_kg * (speed - current)
            return max(0.0, min(1.0, force / lim.max_thrust_n))
        return max(-1.0, min(1.0, speed / lim.max_speed_mps))

    def _demand(self, est: NavEstimate) -> tuple[float, float | None, float | None]:
        """(speed m/s, heading rad or None, turn rate rad/s or None) for the current mode."""
        m = self.mode
        if m == Mode.GUIDED and self.target is not None:
            t = self.target
            if t.sub == Submode.HEADING_SPEED:
                return t.speed_mps, t.heading_rad, None
            if t.sub == Submode.TURNRATE_SPEED:
                return t.speed_mps, None, t.turn_rate_rad_s
            if t.sub == Submode.WP:
                return self._goto(est, (t.north_m, t.east_m), arrival=True)
            if t.sub == Submode.LOITER:
                return self._loiter(est, (t.north_m, t.east_m))
            return 0.0, None, 0.0
        if m == Mode.LOITER and self.target is not None:
            if self.lim.is_boat:
                return self._loiter(est, (self.target.north_m, self.target.east_m))
            return 0.0, None, 0.0
        if m == Mode.AUTO and self.nav_target is not None:
            return self._follow_leg(est)
        if m in (Mode.RTL, Mode.SMART_RTL) and self.nav_target is not None:
            return self._goto(est, self.nav_target, arrival=True)
        if m in (Mode.RTL, Mode.SMART_RTL, Mode.AUTO) and self.lim.is_boat and self.target is not None:
            return self._loiter(est, (self.target.north_m, self.target.east_m))
        return 0.0, None, 0.0

    def _goto(self, est: NavEstimate, pt: tuple[float, float], arrival: bool) -> tuple[float, float | None, float | None]:
        dn, de = pt[0] - est.north_m, pt[1] - est.east_m
        dist = math.hypot(dn, de)
        if arrival and dist <= max(self.p.get("WP_RADIUS", 2.0), 0.1):
            self._arrived(pt)
            return 0.0, None, 0.0
        cruise = self.speed_override_mps if self.speed_override_mps else self.wp_speed
        speed = min(cruise, self.lim.max_speed_mps, 0.5 * dist)
        bearing = math.atan2(de, dn)
        if not self.lim.is_boat and abs(wrap_pi(bearing - est.yaw_rad)) > math.radians(self.p.get("WP_PIVOT_ANGLE", 60)):
            speed = 0.0  # pivot turn on the spot
        return speed, bearing, None

    # ------------------------------------------------------------------ AUTO: path following
    def _follow_leg(self, est: NavEstimate) -> tuple[float, float | None, float | None]:
        """AUTO along the leg from :attr:`leg_origin` to the current mission item.

        The item counts as reached within ``WP_RADIUS`` of it, or once the vehicle has passed it
        (its along-leg position beyond the item, as ArduPilot's ``location_passed_point``); the next
        leg then starts at the item. Speed: ``WP_SPEED`` (or a DO_CHANGE_SPEED), limited so the
        vehicle can slow at ``ATC_DECEL_MAX`` (``ATC_ACCEL_MAX`` when 0) to the speed it may carry
        through the corner at the item (0 at the last one) — the corner speed keeps a turn of
        angle Δ within ``WP_RADIUS`` of the item: radius ``r = WP_RADIUS / (1 − cos Δ)``,
        ``v ≤ √(ATC_TURN_MAX_G·g·r)`` and ``v ≤ ω_max·r``. Cross-track: the velocity demand is the
        along-leg velocity plus ``PSC_POS_P`` × the offset back to the leg (ArduPilot 4.3+'s
        position controller with its path's feed-forward, without the S-curve shaping); the
        heading is that velocity's direction, and a rover pivots on the spot beyond ``WP_PIVOT_ANGLE``.
        """
        for _ in range(len(self.mission_wps) + 1):  # several items may be passed in one iteration
            dest = self.nav_target
            if dest is None:
                return 0.0, None, 0.0
            origin = self.leg_origin or (est.north_m, est.east_m)
            dn, de = dest[0] - est.north_m, dest[1] - est.east_m
            ln, le = dest[0] - origin[0], dest[1] - origin[1]
            length = math.hypot(ln, le)
            along = ((est.north_m - origin[0]) * ln + (est.east_m - origin[1]) * le) / length if length > 1e-6 else 0.0
            if math.hypot(dn, de) <= max(self.p.get("WP_RADIUS", 2.0), 0.1) or (length > 1e-6 and along >= length):
                self._arrived(dest)
                if self.mode != Mode.AUTO or self.nav_target is None:
                    return 0.0, None, 0.0
                continue
            break
        else:  # pragma: no cover - every item passed at once
            return 0.0, None, 0.0
        radius = max(self.p.get("WP_RADIUS", 2.0), 0.1)
        cruise = self.speed_override_mps if self.speed_override_mps else self.wp_speed
        cruise = min(cruise, self.lim.max_speed_mps)
        final = self._corner_speed(origin, dest, radius, cruise)
        decel = self.p.get("ATC_DECEL_MAX", 0.0) or self.p.get("ATC_ACCEL_MAX", 1.0)
        to_go = max(length - along, 0.0) if length > 1e-6 else math.hypot(dn, de)
        speed = min(cruise, math.sqrt(final * final + 2.0 * max(decel, 0.05) * to_go))
        if length > 1e-6:
            un, ue = ln / length, le / length
            cross = (est.north_m - origin[0]) * -ue + (est.east_m - origin[1]) * un  # right of the leg, m
            kp = max(self.p.get("PSC_POS_P", 0.2), 0.0)
            vn, ve = un * speed + ue * kp * cross, ue * speed - un * kp * cross
        else:
            vn, ve = dn, de
        heading = math.atan2(ve, vn)
        speed = min(math.hypot(vn, ve), cruise)
        if not self.lim.is_boat and abs(wrap_pi(heading - est.yaw_rad)) > math.radians(self.p.get("WP_PIVOT_ANGLE", 60)):
            speed = 0.0  # pivot turn on the spot
        return speed, heading, None

    def _corner_speed(self, origin: tuple[float, float], dest: tuple[float, float], radius: float, cruise: float) -> float:
        """Speed the vehicle may carry through ``dest`` into the next leg (0 at the last item)."""
        seq = self.mission_seq
        if seq >= len(self.mission_wps):
            return 0.0
        nxt = self.mission_wps[seq]  # item seq + 1
        a = math.atan2(dest[1] - origin[1], dest[0] - origin[0])
        b = math.atan2(nxt[1] - dest[1], nxt[0] - dest[0])
        turn = abs(wrap_pi(b - a))
        if turn < 1e-3:
            return cruise
        r = radius / max(1.0 - math.cos(turn), 1e-9)
        lateral = max(self.p.get("ATC_TURN_MAX_G", 0.6), 0.01) * 9.80665
        return min(cruise, math.sqrt(lateral * r), self.lim.yaw_rate_max_rad_s * r)

    def _loiter(self, est: NavEstimate, pt: tuple[float, float]) -> tuple[float, float | None, float | None]:
        dn, de = pt[0] - est.north_m, pt[1] - est.east_m
        dist = math.hypot(dn, de)
        radius = max(self.p.get("LOIT_RADIUS", 2.0), 0.5)
        if dist <= radius:
            return 0.0, None, 0.0
        return min(self.wp_speed, self.lim.max_speed_mps, 0.5 * (dist - radius) + 0.2), math.atan2(de, dn), None

    def _arrived(self, pt: tuple[float, float]) -> None:
        m = self.mode
        if m == Mode.GUIDED and self.target is not None and not self.target.reached:
            self.target.reached = True
            self._event("reached", 0)
            self.nav_target = None
            self._guided_stop_at(pt)
        elif m in (Mode.RTL, Mode.SMART_RTL):
            self.say(Severity.INFO, "Reached destination")
            self.nav_target = None
            self._stop_at(pt)
        elif m == Mode.AUTO:
            self._event("reached", self.mission_seq)
            self.leg_origin = pt
            if self.mission_seq < len(self.mission_wps):
                self.mission_seq += 1
                self._event("mission_current", self.mission_seq)
                self._auto_target()
            else:
                self.nav_target = None
                self.say(Severity.INFO, "Mission Complete")
                self._stop_at(pt)

    def _guided_stop_at(self, pt: tuple[float, float]) -> None:
        if self.lim.is_boat:
            self.target = GuidedTarget(Submode.LOITER, pt[0], pt[1], set_at_s=self.now_s)
        else:
            self.target = GuidedTarget(Submode.STOP, set_at_s=self.now_s)

    def _stop_at(self, pt: tuple[float, float]) -> None:
        self.target = GuidedTarget(Submode.LOITER if self.lim.is_boat else Submode.STOP, pt[0], pt[1], set_at_s=self.now_s)
