"""Pure translation between small frozen dataclasses and MAVLink 2 (ardupilotmega) messages.

No sockets, no clocks: every decoder takes a parsed pymavlink message and returns a dataclass in SI
units (m, s, rad; latitude/longitude in degrees), every encoder takes SI values and returns a
pymavlink message ready for :meth:`Link.send`.

Facts used here (ArduPilot Rover 4.7-dev, PX4; see the project's MAVLink notes):

* Rover mode numbers live in ``HEARTBEAT.custom_mode``; the same table serves boat and rover frames.
* PX4 packs its mode as ``custom_mode = main << 16 | sub << 24``.
* Rover acts on SET_POSITION_TARGET_* only when the acceleration group is masked (ACC_IGNORE), and a
  velocity-only target drives along the velocity vector; velocity + yaw is mask 2535, velocity only
  is mask 3559.
* SET_ATTITUDE_TARGET on Rover: ``speed = thrust × WP_SPEED``; with BODY_YAW_RATE_IGNORE set the yaw
  comes from the quaternion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from tvpomdp_hil.errors import TvpomdpError
from tvpomdp_hil.mav.dialect import mavlink

TRUE_T_NAME = "TRUE_T"
"""NAMED_VALUE_FLOAT name under which the SITL sends the true transition probability T_t."""

UINT16_UNKNOWN = 0xFFFF
SATS_UNKNOWN = 0xFF

MAV_AUTOPILOT_ARDUPILOTMEGA = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
MAV_AUTOPILOT_PX4 = mavlink.MAV_AUTOPILOT_PX4  # 12
MAV_AUTOPILOT_INVALID = mavlink.MAV_AUTOPILOT_INVALID  # 8
MAV_TYPE_GROUND_ROVER = mavlink.MAV_TYPE_GROUND_ROVER  # 10
MAV_TYPE_SURFACE_BOAT = mavlink.MAV_TYPE_SURFACE_BOAT  # 11
MAV_TYPE_GCS = mavlink.MAV_TYPE_GCS  # 6
MAV_TYPE_ONBOARD_CONTROLLER = mavlink.MAV_TYPE_ONBOARD_CONTROLLER  # 18
MODE_FLAG_CUSTOM_MODE_ENABLED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
MODE_FLAG_GUIDED_ENABLED = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED  # 8
MODE_FLAG_MANUAL_INPUT_ENABLED = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED  # 64
MODE_FLAG_SAFETY_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128

# Vehicle-side "not a vehicle" types: a heartbeat of one of these is another GCS or companion.
NON_VEHICLE_TYPES = frozenset(
    {
        mavlink.MAV_TYPE_GCS,
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink.MAV_TYPE_GIMBAL,
        mavlink.MAV_TYPE_ADSB,
        mavlink.MAV_TYPE_CAMERA,
    }
)

# --- type_mask bits of SET_POSITION_TARGET_* (POSITION_TARGET_TYPEMASK) --------------------------
PT_POS_IGNORE = 0b111  # x, y, z
PT_Z_IGNORE = 1 << 2
PT_VEL_IGNORE = 0b111 << 3  # vx, vy, vz
PT_VZ_IGNORE = 1 << 5
PT_ACC_IGNORE = 0b111 << 6  # afx, afy, afz
PT_FORCE_SET = 1 << 9
PT_YAW_IGNORE = 1 << 10
PT_YAW_RATE_IGNORE = 1 << 11
# Rover ignores z and vz; masking them keeps the documented values.
MASK_VEL_YAW = PT_POS_IGNORE | PT_VZ_IGNORE | PT_ACC_IGNORE | PT_YAW_RATE_IGNORE  # 2535
MASK_VEL_ONLY = MASK_VEL_YAW | PT_YAW_IGNORE  # 3559
MASK_POSITION_ONLY = PT_Z_IGNORE | PT_VEL_IGNORE | PT_ACC_IGNORE | PT_YAW_IGNORE | PT_YAW_RATE_IGNORE  # 3580

# --- type_mask bits of SET_ATTITUDE_TARGET (ATTITUDE_TARGET_TYPEMASK) ----------------------------
AT_BODY_ROLL_RATE_IGNORE = 1
AT_BODY_PITCH_RATE_IGNORE = 2
AT_BODY_YAW_RATE_IGNORE = 4
AT_THROTTLE_IGNORE = 64
AT_ATTITUDE_IGNORE = 128
MASK_ATTITUDE_HEADING_SPEED = AT_BODY_ROLL_RATE_IGNORE | AT_BODY_PITCH_RATE_IGNORE | AT_BODY_YAW_RATE_IGNORE  # 7

# --- COMPONENT_ARM_DISARM magic values (ArduPilot) ----------------------------------------------
ARM_FORCE_MAGIC = 2989
ARM_DISARM_FORCE_MAGIC = 21196

# --- ArduPilot Rover modes (HEARTBEAT.custom_mode) ----------------------------------------------
ROVER_MODES: dict[int, str] = {
    0: "MANUAL",
    1: "ACRO",
    2: "LEARNING",
    3: "STEERING",
    4: "HOLD",
    5: "LOITER",
    6: "FOLLOW",
    7: "SIMPLE",
    8: "DOCK",
    9: "CIRCLE",
    10: "AUTO",
    11: "RTL",
    12: "SMART_RTL",
    15: "GUIDED",
    16: "INITIALISING",
}
ROVER_MODE_NUMBERS: dict[str, int] = {name: num for num, name in ROVER_MODES.items()}

# --- PX4 custom modes (main << 16 | sub << 24) --------------------------------------------------
PX4_MAIN_MODES: dict[int, str] = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
    9: "SIMPLE",
    10: "TERMINATION",
}
PX4_AUTO_SUB_MODES: dict[int, str] = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
    10: "VTOL_TAKEOFF",
}
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_AUTO = 4

# MAV_DATA_STREAM group carrying each message on ArduPilot (fallback for SET_MESSAGE_INTERVAL).
DATA_STREAM_OF_MESSAGE: dict[int, int] = {
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: mavlink.MAV_DATA_STREAM_POSITION,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: mavlink.MAV_DATA_STREAM_POSITION,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: mavlink.MAV_DATA_STREAM_EXTRA1,
    mavlink.MAVLINK_MSG_ID_SIMSTATE: mavlink.MAV_DATA_STREAM_EXTRA1,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: mavlink.MAV_DATA_STREAM_EXTRA2,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: mavlink.MAV_DATA_STREAM_EXTRA3,
}


class CodecError(TvpomdpError, ValueError):
    """A value cannot be encoded (names the field and the value)."""


class Autopilot(StrEnum):
    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    OTHER = "other"


class VehicleKind(StrEnum):
    BOAT = "boat"
    ROVER = "rover"
    OTHER = "other"


def enum_name(enum: str, value: int) -> str:
    """Name of ``value`` in MAVLink enum ``enum`` (e.g. ``MAV_RESULT`` 3 → ``UNSUPPORTED``)."""
    entry = mavlink.enums.get(enum, {}).get(value)
    if entry is None:
        return str(value)
    name = entry.name
    prefix = enum + "_"
    return name[len(prefix) :] if name.startswith(prefix) else name


def command_name(command: int) -> str:
    """``MAV_CMD`` name without its prefix, e.g. 176 → ``DO_SET_MODE``."""
    return enum_name("MAV_CMD", command)


# ================================ decoded telemetry =============================================


@dataclass(frozen=True, slots=True)
class Fix:
    """A GNSS fix from GPS_RAW_INT.

    ``eph`` is the HDOP (dimensionless, None if unknown); ``h_acc_m``/``v_acc_m`` are the receiver's
    1-σ accuracies when it reports them. ``time_boot_ms`` is the vehicle's boot time of the newest
    message that carried one (SYSTEM_TIME, GLOBAL_POSITION_INT, ...), when known;
    ``arrival_boot_ms`` is the fix's arrival on the vehicle's boot clock (that boot time plus the
    time since it arrived, or the lockstep simulation time), when known. They time a fix whose
    ``time_usec`` is 0 (:mod:`tvpomdp_hil.mav.fixclock`).
    """

    time_usec: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    fix_type: int
    eph: float | None
    satellites: int | None
    ground_speed_mps: float | None = None
    course_rad: float | None = None
    h_acc_m: float | None = None
    v_acc_m: float | None = None
    time_boot_ms: int | None = None
    arrival_boot_ms: int | None = None

    @property
    def has_3d_fix(self) -> bool:
        return self.fix_type >= 3


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """The autopilot's fused position (GLOBAL_POSITION_INT); velocities NED in m/s."""

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    heading_rad: float | None


@dataclass(frozen=True, slots=True)
class Attitude:
    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rps: float
    pitch_rate_rps: float
    yaw_rate_rps: float


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What one HEARTBEAT says about a vehicle."""

    sysid: int
    compid: int
    autopilot: Autopilot
    kind: VehicleKind
    mav_type: int
    base_mode: int
    custom_mode: int
    mode: str
    armed: bool
    system_status: int
    system_status_name: str

    @property
    def guided_enabled(self) -> bool:
        return bool(self.base_mode & MODE_FLAG_GUIDED_ENABLED)


@dataclass(frozen=True, slots=True)
class StatusText:
    severity: int
    severity_name: str
    text: str
    id: int = 0
    chunk_seq: int = 0


@dataclass(frozen=True, slots=True)
class CommandAck:
    command: int
    command_name: str
    result: int
    result_name: str
    progress: int = 0
    result_param2: int = 0
    target_system: int = 0
    target_component: int = 0

    @property
    def accepted(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED


@dataclass(frozen=True, slots=True)
class SystemTime:
    time_unix_usec: int
    time_boot_ms: int


@dataclass(frozen=True, slots=True)
class HomePosition:
    lat_deg: float
    lon_deg: float
    alt_m: float
    time_usec: int = 0


@dataclass(frozen=True, slots=True)
class SimState:
    """Simulator ground truth (ArduPilot SIMSTATE): true position and attitude."""

    lat_deg: float
    lon_deg: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class NamedValue:
    """NAMED_VALUE_FLOAT; the SITL sends the true T_t under :data:`TRUE_T_NAME`."""

    time_boot_ms: int
    name: str
    value: float


@dataclass(frozen=True, slots=True)
class TimeSync:
    """TIMESYNC: a request has ``tc1 == 0``; a reply carries the responder's time in ``tc1`` (ns)."""

    tc1: int
    ts1: int

    @property
    def is_request(self) -> bool:
        return self.tc1 == 0


Telemetry = (
    Fix | GlobalPosition | Attitude | VehicleState | StatusText | CommandAck | SystemTime | HomePosition
    | SimState | NamedValue | TimeSync
)


def _text(value: Any) -> str:
    if isinstance(value, bytes | bytearray):
        value = value.decode("utf-8", errors="replace")
    return str(value).split("\x00", 1)[0]


def classify_autopilot(autopilot: int) -> Autopilot:
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Autopilot.ARDUPILOT
    if autopilot == MAV_AUTOPILOT_PX4:
        return Autopilot.PX4
    return Autopilot.OTHER


def classify_vehicle(mav_type: int) -> VehicleKind:
    if mav_type == MAV_TYPE_SURFACE_BOAT:
        return VehicleKind.BOAT
    if mav_type == MAV_TYPE_GROUND_ROVER:
        return VehicleKind.ROVER
    return VehicleKind.OTHER


def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode name from custom_mode, e.g. ``OFFBOARD`` or ``AUTO.MISSION``."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main, f"MAIN_{main}")
    if main == PX4_MAIN_AUTO and sub:
        name += "." + PX4_AUTO_SUB_MODES.get(sub, f"SUB_{sub}")
    return name


def px4_custom_mode(name: str) -> tuple[int, int]:
    """(main, sub) for a PX4 mode name such as ``OFFBOARD`` or ``AUTO.LOITER``."""
    main_name, _, sub_name = name.upper().partition(".")
    mains = {v: k for k, v in PX4_MAIN_MODES.items()}
    subs = {v: k for k, v in PX4_AUTO_SUB_MODES.items()}
    if main_name not in mains or (sub_name and (main_name != "AUTO" or sub_name not in subs)):
        raise CodecError(f"mode: unknown PX4 mode {name!r}; known: {sorted(px4_mode_names())}")
    return mains[main_name], subs.get(sub_name, 0)


def px4_mode_names() -> list[str]:
    return [n for n in PX4_MAIN_MODES.values() if n != "AUTO"] + [f"AUTO.{s}" for s in PX4_AUTO_SUB_MODES.values()]


def mode_name(autopilot: Autopilot, custom_mode: int, base_mode: int = MODE_FLAG_CUSTOM_MODE_ENABLED) -> str:
    """Human mode name from HEARTBEAT fields for the given autopilot."""
    if not base_mode & MODE_FLAG_CUSTOM_MODE_ENABLED:
        return "UNKNOWN"
    if autopilot is Autopilot.ARDUPILOT:
        return ROVER_MODES.get(custom_mode, f"MODE_{custom_mode}")
    if autopilot is Autopilot.PX4:
        return px4_mode_name(custom_mode)
    return f"MODE_{custom_mode}"


def decode_heartbeat(msg: Any) -> VehicleState:
    autopilot = classify_autopilot(msg.autopilot)
    return VehicleState(
        sysid=msg.get_srcSystem(),
        compid=msg.get_srcComponent(),
        autopilot=autopilot,
        kind=classify_vehicle(msg.type),
        mav_type=msg.type,
        base_mode=msg.base_mode,
        custom_mode=msg.custom_mode,
        mode=mode_name(autopilot, msg.custom_mode, msg.base_mode),
        armed=bool(msg.base_mode & MODE_FLAG_SAFETY_ARMED),
        system_status=msg.system_status,
        system_status_name=enum_name("MAV_STATE", msg.system_status),
    )


def decode_fix(msg: Any, time_boot_ms: int | None = None, arrival_boot_ms: int | None = None) -> Fix:
    def opt_mm(value: int) -> float | None:
        return value / 1000.0 if value else None

    return Fix(
        time_usec=int(msg.time_usec),
        lat_deg=msg.lat * 1e-7,
        lon_deg=msg.lon * 1e-7,
        alt_m=msg.alt / 1000.0,
        fix_type=int(msg.fix_type),
        eph=None if msg.eph == UINT16_UNKNOWN else msg.eph / 100.0,
        satellites=None if msg.satellites_visible == SATS_UNKNOWN else int(msg.satellites_visible),
        ground_speed_mps=None if msg.vel == UINT16_UNKNOWN else msg.vel / 100.0,
        course_rad=None if msg.cog == UINT16_UNKNOWN else math.radians(msg.cog / 100.0),
        h_acc_m=opt_mm(getattr(msg, "h_acc", 0)),
        v_acc_m=opt_mm(getattr(msg, "v_acc", 0)),
        time_boot_ms=time_boot_ms,
        arrival_boot_ms=arrival_boot_ms,
    )


def decode_global_position(msg: Any) -> GlobalPosition:
    return GlobalPosition(
        time_boot_ms=int(msg.time_boot_ms),
        lat_deg=msg.lat * 1e-7,
        lon_deg=msg.lon * 1e-7,
        alt_m=msg.alt / 1000.0,
        relative_alt_m=msg.relative_alt / 1000.0,
        vn_mps=msg.vx / 100.0,
        ve_mps=msg.vy / 100.0,
        vd_mps=msg.vz / 100.0,
        heading_rad=None if msg.hdg == UINT16_UNKNOWN else math.radians(msg.hdg / 100.0),
    )


def decode_attitude(msg: Any) -> Attitude:
    return Attitude(
        int(msg.time_boot_ms), msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed
    )


def decode_statustext(msg: Any) -> StatusText:
    return StatusText(
        severity=int(msg.severity),
        severity_name=enum_name("MAV_SEVERITY", msg.severity),
        text=_text(msg.text),
        id=int(getattr(msg, "id", 0)),
        chunk_seq=int(getattr(msg, "chunk_seq", 0)),
    )


def decode_command_ack(msg: Any) -> CommandAck:
    return CommandAck(
        command=int(msg.command),
        command_name=command_name(msg.command),
        result=int(msg.result),
        result_name=enum_name("MAV_RESULT", msg.result),
        progress=int(getattr(msg, "progress", 0)),
        result_param2=int(getattr(msg, "result_param2", 0)),
        target_system=int(getattr(msg, "target_system", 0)),
        target_component=int(getattr(msg, "target_component", 0)),
    )


def decode_system_time(msg: Any) -> SystemTime:
    return SystemTime(int(msg.time_unix_usec), int(msg.time_boot_ms))


def decode_home(msg: Any) -> HomePosition:
    return HomePosition(
        msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000.0, int(getattr(msg, "time_usec", 0))
    )


def decode_simstate(msg: Any) -> SimState:
    return SimState(msg.lat * 1e-7, msg.lng * 1e-7, msg.roll, msg.pitch, msg.yaw)


def decode_named_value(msg: Any) -> NamedValue:
    return NamedValue(int(msg.time_boot_ms), _text(msg.name), float(msg.value))


def decode_timesync(msg: Any) -> TimeSync:
    return TimeSync(int(msg.tc1), int(msg.ts1))


_DECODERS = {
    "TIMESYNC": decode_timesync,
    "HEARTBEAT": decode_heartbeat,
    "GLOBAL_POSITION_INT": decode_global_position,
    "ATTITUDE": decode_attitude,
    "STATUSTEXT": decode_statustext,
    "COMMAND_ACK": decode_command_ack,
    "SYSTEM_TIME": decode_system_time,
    "HOME_POSITION": decode_home,
    "SIMSTATE": decode_simstate,
    "NAMED_VALUE_FLOAT": decode_named_value,
}

DECODED_TYPES = frozenset(_DECODERS) | {"GPS_RAW_INT"}


def decode(msg: Any, *, time_boot_ms: int | None = None, arrival_boot_ms: int | None = None) -> Telemetry | None:
    """Decode any supported message; None for types we do not translate (boot times: :class:`Fix`)."""
    kind = msg.get_type()
    if kind == "GPS_RAW_INT":
        return decode_fix(msg, time_boot_ms, arrival_boot_ms)
    decoder = _DECODERS.get(kind)
    return decoder(msg) if decoder else None


# ================================ encoders ======================================================


def _check_finite(**values: float) -> None:
    for name, value in values.items():
        if not isinstance(value, int | float) or not math.isfinite(value):
            raise CodecError(f"{name}: must be a finite number, got {value!r}")


def yaw_quaternion(yaw_rad: float) -> list[float]:
    """Unit quaternion [w, x, y, z] for a pure yaw rotation (NED, clockwise from north)."""
    return [math.cos(yaw_rad / 2.0), 0.0, 0.0, math.sin(yaw_rad / 2.0)]


def quaternion_yaw(q: list[float]) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def wrap_pi(angle_rad: float) -> float:
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


def heading_speed_local_ned(
    heading_rad: float,
    speed_mps: float,
    *,
    target_system: int,
    target_component: int = 1,
    time_boot_ms: int = 0,
    with_yaw: bool = False,
) -> Any:
    """ArduPilot GUIDED heading-and-speed as a SET_POSITION_TARGET_LOCAL_NED velocity target.

    Velocity is NED (``vx`` north, ``vy`` east); ACC_IGNORE is always set (4.7 drops the target
    otherwise). Default mask 3559 (velocity only): Rover drives forward along the vector, speed
    clamped to WP_SPEED. ``with_yaw=True`` gives mask 2535 (yaw overrides the direction) — but then
    Rover *reverses* whenever ``vx < 0``, i.e. for any southward heading; use it only if you mean that.
    """
    _check_finite(heading_rad=heading_rad, speed_mps=speed_mps)
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms=time_boot_ms & 0xFFFFFFFF,
        target_system=target_system,
        target_component=target_component,
        coordinate_frame=mavlink.MAV_FRAME_LOCAL_NED,
        type_mask=MASK_VEL_YAW if with_yaw else MASK_VEL_ONLY,
        x=0.0,
        y=0.0,
        z=0.0,
        vx=speed_mps * math.cos(heading_rad),
        vy=speed_mps * math.sin(heading_rad),
        vz=0.0,
        afx=0.0,
        afy=0.0,
        afz=0.0,
        yaw=wrap_pi(heading_rad) if with_yaw else 0.0,
        yaw_rate=0.0,
    )


def px4_velocity_setpoint(
    heading_rad: float,
    speed_mps: float,
    *,
    target_system: int,
    target_component: int = 1,
    time_boot_ms: int = 0,
) -> Any:
    """PX4 offboard velocity setpoint (LOCAL_NED, vel only; PX4 rovers ignore yaw)."""
    return heading_speed_local_ned(
        heading_rad,
        speed_mps,
        target_system=target_system,
        target_component=target_component,
        time_boot_ms=time_boot_ms,
        with_yaw=False,
    )


def attitude_heading_speed(
    heading_rad: float,
    speed_mps: float,
    wp_speed_mps: float,
    *,
    target_system: int,
    target_component: int = 1,
    time_boot_ms: int = 0,
) -> Any:
    """ArduPilot GUIDED heading-and-speed as SET_ATTITUDE_TARGET.

    Rover reads ``thrust`` (−1..1) as a fraction of WP_SPEED, so ``thrust = speed / WP_SPEED``
    (clamped); the heading goes in the quaternion with BODY_YAW_RATE_IGNORE set.
    """
    _check_finite(heading_rad=heading_rad, speed_mps=speed_mps, wp_speed_mps=wp_speed_mps)
    if wp_speed_mps <= 0:
        raise CodecError(f"wp_speed_mps: must be > 0 (the vehicle's WP_SPEED), got {wp_speed_mps!r}")
    thrust = max(-1.0, min(1.0, speed_mps / wp_speed_mps))
    return mavlink.MAVLink_set_attitude_target_message(
        time_boot_ms=time_boot_ms & 0xFFFFFFFF,
        target_system=target_system,
        target_component=target_component,
        type_mask=MASK_ATTITUDE_HEADING_SPEED,
        q=yaw_quaternion(heading_rad),
        body_roll_rate=0.0,
        body_pitch_rate=0.0,
        body_yaw_rate=0.0,
        thrust=thrust,
    )


def gcs_heartbeat(mav_type: int = MAV_TYPE_GCS) -> Any:
    """Our own heartbeat: GCS or onboard controller, autopilot INVALID, no modes."""
    return mavlink.MAVLink_heartbeat_message(
        type=mav_type,
        autopilot=MAV_AUTOPILOT_INVALID,
        base_mode=0,
        custom_mode=0,
        system_status=mavlink.MAV_STATE_ACTIVE,
        mavlink_version=3,
    )


def command_long(
    command: int, *params: float, target_system: int, target_component: int = 1, confirmation: int = 0
) -> Any:
    """COMMAND_LONG with up to seven params (missing ones are 0)."""
    if len(params) > 7:
        raise CodecError(f"params: COMMAND_LONG takes at most 7, got {len(params)}")
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, command, confirmation & 0xFF, *p
    )


def cmd_set_mode(autopilot: Autopilot, name: str, *, target_system: int, target_component: int = 1) -> Any:
    """DO_SET_MODE for a mode name of the given autopilot."""
    upper = name.upper()
    if autopilot is Autopilot.PX4:
        main, sub = px4_custom_mode(upper)
        params: tuple[float, ...] = (MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
    else:
        if upper not in ROVER_MODE_NUMBERS:
            raise CodecError(f"mode: unknown ArduPilot Rover mode {name!r}; known: {sorted(ROVER_MODE_NUMBERS)}")
        params = (MODE_FLAG_CUSTOM_MODE_ENABLED, ROVER_MODE_NUMBERS[upper])
    return command_long(
        mavlink.MAV_CMD_DO_SET_MODE, *params, target_system=target_system, target_component=target_component
    )


def cmd_arm(arm: bool, *, force: bool = False, target_system: int, target_component: int = 1) -> Any:
    """COMPONENT_ARM_DISARM; ``force`` uses ArduPilot's magic (2989 arm, 21196 disarm)."""
    magic = (ARM_FORCE_MAGIC if arm else ARM_DISARM_FORCE_MAGIC) if force else 0
    return command_long(
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        1.0 if arm else 0.0,
        magic,
        target_system=target_system,
        target_component=target_component,
    )


def cmd_set_message_interval(msg_id: int, rate_hz: float, *, target_system: int, target_component: int = 1) -> Any:
    """SET_MESSAGE_INTERVAL: ``rate_hz`` > 0 sets 1e6/rate µs, 0 restores default, < 0 stops."""
    _check_finite(rate_hz=rate_hz)
    if rate_hz > 0:
        interval_us = 1e6 / rate_hz
    elif rate_hz == 0:
        interval_us = 0.0
    else:
        interval_us = -1.0
    return command_long(
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        msg_id,
        interval_us,
        target_system=target_system,
        target_component=target_component,
    )


def cmd_request_message(msg_id: int, *, target_system: int, target_component: int = 1) -> Any:
    """REQUEST_MESSAGE (512), e.g. 242 HOME_POSITION or 148 AUTOPILOT_VERSION."""
    return command_long(
        mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id, target_system=target_system, target_component=target_component
    )


def request_data_stream(stream_id: int, rate_hz: int, *, target_system: int, target_component: int = 1) -> Any:
    """Legacy REQUEST_DATA_STREAM for a MAV_DATA_STREAM group."""
    return mavlink.MAVLink_request_data_stream_message(
        target_system, target_component, stream_id, max(0, min(0xFFFF, int(rate_hz))), 1 if rate_hz > 0 else 0
    )


# ---- encoders for the vehicle side (used by tests and scripted peers) ---------------------------


def vehicle_heartbeat(state: VehicleState | None = None, **fields: int) -> Any:
    """A vehicle HEARTBEAT from explicit fields (type, autopilot, base_mode, custom_mode, system_status)."""
    f = {
        "type": MAV_TYPE_GROUND_ROVER,
        "autopilot": MAV_AUTOPILOT_ARDUPILOTMEGA,
        "base_mode": MODE_FLAG_CUSTOM_MODE_ENABLED,
        "custom_mode": 0,
        "system_status": mavlink.MAV_STATE_ACTIVE,
    }
    if state is not None:
        f.update(
            type=state.mav_type,
            autopilot=MAV_AUTOPILOT_PX4 if state.autopilot is Autopilot.PX4 else MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode=state.base_mode,
            custom_mode=state.custom_mode,
            system_status=state.system_status,
        )
    f.update(fields)
    return mavlink.MAVLink_heartbeat_message(mavlink_version=3, **f)


def encode_fix(fix: Fix) -> Any:
    """GPS_RAW_INT from a :class:`Fix` (inverse of :func:`decode_fix`)."""
    _check_finite(lat_deg=fix.lat_deg, lon_deg=fix.lon_deg, alt_m=fix.alt_m)
    return mavlink.MAVLink_gps_raw_int_message(
        time_usec=fix.time_usec,
        fix_type=fix.fix_type,
        lat=round(fix.lat_deg * 1e7),
        lon=round(fix.lon_deg * 1e7),
        alt=round(fix.alt_m * 1000),
        eph=UINT16_UNKNOWN if fix.eph is None else round(fix.eph * 100),
        epv=UINT16_UNKNOWN,
        vel=UINT16_UNKNOWN if fix.ground_speed_mps is None else round(fix.ground_speed_mps * 100),
        cog=UINT16_UNKNOWN if fix.course_rad is None else round(math.degrees(fix.course_rad) % 360 * 100),
        satellites_visible=SATS_UNKNOWN if fix.satellites is None else fix.satellites,
        alt_ellipsoid=0,
        h_acc=0 if fix.h_acc_m is None else round(fix.h_acc_m * 1000),
        v_acc=0 if fix.v_acc_m is None else round(fix.v_acc_m * 1000),
        vel_acc=0,
        hdg_acc=0,
        yaw=0,
    )


def timesync_request(ts1: int) -> Any:
    """TIMESYNC request (tc1 = 0); the bundled SITL's lockstep advances one frame per request."""
    return mavlink.MAVLink_timesync_message(0, int(ts1))


def encode_statustext(severity: int, text: str) -> Any:
    data = text.encode("utf-8")[:50]
    return mavlink.MAVLink_statustext_message(severity, data, 0, 0)


def encode_command_ack(command: int, result: int, *, target_system: int = 255, target_component: int = 190) -> Any:
    return mavlink.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component)


def encode_named_value(name: str, value: float, time_boot_ms: int = 0) -> Any:
    return mavlink.MAVLink_named_value_float_message(time_boot_ms & 0xFFFFFFFF, name.encode()[:10], value)


def encode_home(home: HomePosition) -> Any:
    return mavlink.MAVLink_home_position_message(
        round(home.lat_deg * 1e7),
        round(home.lon_deg * 1e7),
        round(home.alt_m * 1000),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        home.time_usec,
    )
