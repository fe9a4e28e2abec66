"""Per-link telemetry rates: ArduPilot Rover's default 1 Hz set, stream groups, message intervals.

Each link (channel) has its own :class:`StreamTable`, as in ArduPilot. SET_MESSAGE_INTERVAL sets one
message (0 = default, -1 = off, faster than 50 Hz DENIED); REQUEST_DATA_STREAM sets a whole group.
Due times are aligned to multiples of the interval in simulated time, so a run's message order is
deterministic. GPS_RAW_INT is special: it is sent when a new fix exists and its interval has
elapsed, so at an interval equal to the fix period every fix goes out exactly once; with
``repeat=True`` it goes out at its interval whatever the fix, as ArduPilot streams it, so a 5 Hz GPS
asked for at 10 Hz sends each reading twice (same ``time_usec``; measured on the real Rover SITL).
"""

from __future__ import annotations

from .mavlink import mavlink

# Rover's 1 Hz default set (what the real SITL streamed before any request), plus the emulator's
# ground truth. Messages that only exist in some states (LOCAL_POSITION_NED after the EKF origin,
# NAV_CONTROLLER_OUTPUT in GUIDED/AUTO/RTL, POSITION_TARGET_GLOBAL_INT with a location target) are
# scheduled at 1 Hz and skipped while they do not apply.
DEFAULT_1HZ: tuple[str, ...] = (
    "SYS_STATUS", "POWER_STATUS", "MEMINFO", "MISSION_CURRENT", "GPS_RAW_INT", "NAV_CONTROLLER_OUTPUT",
    "POSITION_TARGET_GLOBAL_INT", "NAMED_VALUE_FLOAT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
    "ATTITUDE", "SIMSTATE", "AHRS2", "AHRS", "VFR_HUD", "SERVO_OUTPUT_RAW", "RC_CHANNELS", "RC_CHANNELS_SCALED",
    "RAW_IMU", "SCALED_IMU2", "SCALED_IMU3", "SCALED_PRESSURE", "SCALED_PRESSURE2", "SYSTEM_TIME",
    "VIBRATION", "BATTERY_STATUS", "EKF_STATUS_REPORT",
)

# REQUEST_DATA_STREAM groups (MAV_DATA_STREAM id -> messages), ArduPilot's assignment
GROUPS: dict[int, tuple[str, ...]] = {
    1: ("RAW_IMU", "SCALED_IMU2", "SCALED_IMU3", "SCALED_PRESSURE", "SCALED_PRESSURE2"),
    2: ("SYS_STATUS", "POWER_STATUS", "MEMINFO", "MISSION_CURRENT", "GPS_RAW_INT", "NAV_CONTROLLER_OUTPUT",
        "POSITION_TARGET_GLOBAL_INT", "NAMED_VALUE_FLOAT"),
    3: ("SERVO_OUTPUT_RAW", "RC_CHANNELS"),
    4: ("RC_CHANNELS_SCALED",),
    6: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    10: ("ATTITUDE", "SIMSTATE", "AHRS2"),
    11: ("VFR_HUD",),
    12: ("AHRS", "SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT", "VIBRATION"),
}
STREAM_ALL = 0

# messages REQUEST_MESSAGE can produce beyond the streamed ones
ON_REQUEST: tuple[str, ...] = ("AUTOPILOT_VERSION", "HOME_POSITION", "GPS_GLOBAL_ORIGIN", "HEARTBEAT", "TIMESYNC")

MIN_INTERVAL_US = 20_000  # Rover's 50 Hz loop: anything faster is DENIED
HALF_TICK_US = MIN_INTERVAL_US // 2  # a message falls on the loop tick nearest its due time


def msg_id(name: str) -> int:
    return int(getattr(mavlink, f"MAVLINK_MSG_ID_{name}"))


STREAMABLE: dict[int, str] = {msg_id(n): n for n in DEFAULT_1HZ}
GPS_RAW_INT_ID = msg_id("GPS_RAW_INT")


class StreamTable:
    """Intervals (µs; 0 = off) and next due times (µs of sim time) of one link's streams."""

    def __init__(self, defaults_us: dict[int, int]) -> None:
        self.defaults = dict(defaults_us)
        self.interval: dict[int, int] = dict(defaults_us)
        self.next_due: dict[int, int] = {}
        self._min_due = 0
        self.last_gps_sent_us = -(10**12)
        self.last_gps_fix_seq = 0

    @classmethod
    def rover_defaults(cls, gps_interval_us: int) -> StreamTable:
        d = {msg_id(n): 1_000_000 for n in DEFAULT_1HZ}
        d[GPS_RAW_INT_ID] = gps_interval_us
        return cls(d)

    def get_interval(self, mid: int) -> int:
        """MESSAGE_INTERVAL semantics: -1 off, else µs."""
        iv = self.interval.get(mid, 0)
        return iv if iv > 0 else -1

    def set_interval(self, mid: int, interval_us: float, now_us: int) -> bool:
        """SET_MESSAGE_INTERVAL; False if the message cannot be streamed or the rate is too high."""
        if mid not in STREAMABLE:
            return False
        if interval_us == 0:
            iv = self.defaults.get(mid, 0)
        elif interval_us < 0:
            iv = 0
        else:
            if interval_us < MIN_INTERVAL_US:
                return False
            iv = int(interval_us)
        self._set(mid, iv, now_us)
        return True

    def set_group(self, stream_id: int, rate_hz: int, now_us: int) -> None:
        """REQUEST_DATA_STREAM: ``rate_hz`` 0 stops the group; ALL sets every group."""
        groups = GROUPS.values() if stream_id == STREAM_ALL else [GROUPS.get(stream_id, ())]
        iv = 0 if rate_hz <= 0 else max(MIN_INTERVAL_US, int(1_000_000 / min(rate_hz, 50)))
        for names in groups:
            for n in names:
                self._set(msg_id(n), iv, now_us)

    def _set(self, mid: int, iv: int, now_us: int) -> None:
        self.interval[mid] = iv
        if iv > 0:
            self.next_due[mid] = (now_us // iv + 1) * iv
            self._min_due = min(self._min_due, self.next_due[mid])
        else:
            self.next_due.pop(mid, None)

    def due(self, now_us: int) -> list[int]:
        """Ids due at ``now_us`` (GPS_RAW_INT excluded), advancing their next due time."""
        if now_us < self._min_due:
            return []
        out: list[int] = []
        nd = self.next_due
        nxt = 1 << 62
        for mid, iv in self.interval.items():
            if iv <= 0 or mid == GPS_RAW_INT_ID:
                continue
            t = nd.get(mid)
            if t is None:
                t = nd[mid] = (now_us // iv + 1) * iv
            elif t <= now_us:
                out.append(mid)
                t += iv
                if t <= now_us:
                    t = (now_us // iv + 1) * iv
                nd[mid] = t
            if t < nxt:
                nxt = t
        self._min_due = nxt
        return out

    def gps_due(self, now_us: int, fix_seq: int, fix_period_us: int, repeat: bool = False) -> bool:
        """True if the fix should go out now as GPS_RAW_INT on this link (a new one, or with
        ``repeat`` the latest one again once the interval has elapsed)."""
        iv = self.interval.get(GPS_RAW_INT_ID, 0)
        if repeat:
            if iv <= 0 or fix_seq == 0 or now_us - self.last_gps_sent_us < iv - HALF_TICK_US:
                return False
            self.last_gps_fix_seq = fix_seq
            self.last_gps_sent_us = now_us
            return True
        if iv <= 0 or fix_seq == self.last_gps_fix_seq:
            return False
        if now_us - self.last_gps_sent_us < iv - fix_period_us // 2:
            return False
        self.last_gps_fix_seq = fix_seq
        self.last_gps_sent_us = now_us
        return True
