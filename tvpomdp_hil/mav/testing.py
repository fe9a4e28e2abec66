"""A scripted autopilot peer for driver tests: real pymavlink on the far end of a real link.

It answers the way the ArduPilot Rover 4.7-dev SITL recordings show (HEARTBEAT layout, COMMAND_ACK
results, STATUSTEXT strings, the 3 s guided timeout), or PX4-style for ``autopilot="px4"``
(OFFBOARD refused unless setpoints are streaming). It is *not* the project's SITL: no physics, just
the protocol, so driver tests can exercise success, refusal, timeout and link-loss paths quickly.

Runs in a daemon thread that stops by itself after ``max_lifetime_s``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

from tvpomdp_hil.mav import codec
from tvpomdp_hil.mav.dialect import mavlink, mavutil

GUIDED_TIMEOUT_TEXT = "target not received last 3secs, stopping"
GUIDED_TIMEOUT_S = 3.0
ROVER_GUIDED_MODES = {"GUIDED", "AUTO", "RTL", "SMART_RTL"}
ROVER_MANUAL_INPUT_MODES = {"MANUAL", "ACRO", "STEERING"}


@dataclass
class PeerLog:
    commands: list[tuple[int, list[float]]] = field(default_factory=list)
    setpoints: list[Any] = field(default_factory=list)
    gcs_heartbeats: int = 0
    gcs_sysids: set[int] = field(default_factory=set)
    ignored_targets: int = 0


class ScriptedAutopilot:
    """A protocol-level ArduPilot Rover (or PX4) on ``url`` (a mavutil string, e.g. ``udpout:...``)."""

    def __init__(
        self,
        url: str,
        *,
        autopilot: str = "ardupilot",
        boat: bool = False,
        sysid: int = 1,
        heartbeat_period_s: float = 0.2,
        gps_period_s: float = 0.1,
        arm_refusal: str | None = None,
        refused_modes: tuple[str, ...] = (),
        max_lifetime_s: float = 30.0,
        answer_commands: bool = True,
    ) -> None:
        self.url = url
        self.autopilot = autopilot
        self.boat = boat
        self.sysid = sysid
        self.heartbeat_period_s = heartbeat_period_s
        self.gps_period_s = gps_period_s
        self.arm_refusal = arm_refusal
        self.refused_modes = set(refused_modes)
        self.max_lifetime_s = max_lifetime_s
        self.answer_commands = answer_commands
        self.mode = "MANUAL"
        self.armed = False
        self.log = PeerLog()
        self.silent_until = 0.0
        self._last_target_s: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._boot = time.monotonic()
        mu = mavutil()
        self.conn = mu.mavlink_connection(url, source_system=sysid, source_component=1, retries=20,
                                           reconnect_delay=0.1)
        self.conn.mav.robust_parsing = True

    # ----------------------------------------------------------- control from the test
    def start(self) -> ScriptedAutopilot:
        self._thread = threading.Thread(target=self._run, name="scripted-autopilot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        try:
            self.conn.close()
        except Exception:
            pass

    def __enter__(self) -> ScriptedAutopilot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def go_silent(self, duration_s: float) -> None:
        """Send nothing (and ignore input) for ``duration_s``: a link cut."""
        self.silent_until = time.monotonic() + duration_s

    def pilot_set_mode(self, mode: str) -> None:
        """Change mode as an RC pilot would (no command involved)."""
        with self._lock:
            self.mode = mode

    def pilot_disarm(self) -> None:
        with self._lock:
            self.armed = False

    # ----------------------------------------------------------- protocol
    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._boot) * 1000)

    def _send(self, msg: Any) -> None:
        if time.monotonic() < self.silent_until:
            return
        try:
            self.conn.mav.send(msg)
        except OSError:
            pass

    def _heartbeat(self) -> Any:
        with self._lock:
            mode, armed = self.mode, self.armed
        if self.autopilot == "px4":
            main, sub = codec.px4_custom_mode(mode)
            base = codec.MODE_FLAG_CUSTOM_MODE_ENABLED | (codec.MODE_FLAG_SAFETY_ARMED if armed else 0)
            return codec.vehicle_heartbeat(type=codec.MAV_TYPE_GROUND_ROVER, autopilot=codec.MAV_AUTOPILOT_PX4,
                                           base_mode=base, custom_mode=(main << 16) | (sub << 24),
                                           system_status=mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY)
        base = codec.MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode in ROVER_MANUAL_INPUT_MODES:
            base |= codec.MODE_FLAG_MANUAL_INPUT_ENABLED
        if mode in ROVER_GUIDED_MODES:
            base |= codec.MODE_FLAG_GUIDED_ENABLED
        if armed:
            base |= codec.MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_STANDBY if mode == "HOLD" else mavlink.MAV_STATE_ACTIVE
        return codec.vehicle_heartbeat(
            type=codec.MAV_TYPE_SURFACE_BOAT if self.boat else codec.MAV_TYPE_GROUND_ROVER,
            autopilot=codec.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode=base,
            custom_mode=codec.ROVER_MODE_NUMBERS[mode], system_status=status,
        )

    def _gps(self) -> Any:
        return codec.encode_fix(codec.Fix(time_usec=self._boot_ms() * 1000, lat_deg=-35.363261, lon_deg=149.16523,
                                          alt_m=584.0, fix_type=6, eph=0.7, satellites=10))

    def _ack(self, msg: Any, result: int) -> None:
        self._send(codec.encode_command_ack(msg.command, result, target_system=msg.get_srcSystem(),
                                            target_component=msg.get_srcComponent()))

    def _on_command(self, msg: Any) -> None:
        self.log.commands.append((msg.command, [msg.param1, msg.param2, msg.param3, msg.param4]))
        if not self.answer_commands:
            return
        c = msg.command
        if c == mavlink.MAV_CMD_DO_SET_MODE:
            self._on_set_mode(msg)
        elif c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self._on_arm(msg)
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            too_fast = 0 < msg.param2 < 25_000  # Rover's 50 Hz loop caps at ~40 Hz
            self._ack(msg, mavlink.MAV_RESULT_DENIED if too_fast or msg.param3 else mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            if int(msg.param1) == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
                self._send(codec.encode_home(codec.HomePosition(-35.363261, 149.1652299, 0.19)))
            else:
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        else:
            self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)  # incl. 213 NAV_SET_YAW_SPEED (compiled out)

    def _on_set_mode(self, msg: Any) -> None:
        if not int(msg.param1) & codec.MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._ack(msg, mavlink.MAV_RESULT_FAILED)
            return
        if self.autopilot == "px4":
            main, sub = int(msg.param2), int(msg.param3)
            name = codec.px4_mode_name((main << 16) | (sub << 24))
            streaming = self._last_target_s is not None and time.monotonic() - self._last_target_s < 1.0
            if name == "OFFBOARD" and not streaming:
                self._ack(msg, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
                return
        else:
            name = codec.ROVER_MODES.get(int(msg.param2), "")
        if not name or name in self.refused_modes or name.startswith("MAIN_"):
            self._ack(msg, mavlink.MAV_RESULT_FAILED)
            return
        with self._lock:
            self.mode = name
        self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        self._send(self._heartbeat())

    def _on_arm(self, msg: Any) -> None:
        arm = msg.param1 >= 0.5
        if arm and self.arm_refusal and int(msg.param2) != codec.ARM_FORCE_MAGIC:
            self._ack(msg, mavlink.MAV_RESULT_FAILED)
            # ArduPilot queues the reason; it goes out right after the ACK.
            self._send(codec.encode_statustext(mavlink.MAV_SEVERITY_CRITICAL, self.arm_refusal))
            return
        was = self.armed
        with self._lock:
            self.armed = arm
        self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        if arm != was:
            self._send(codec.encode_statustext(mavlink.MAV_SEVERITY_INFO,
                                               "Throttle armed" if arm else "Throttle disarmed"))

    def _on_target(self, msg: Any) -> None:
        with self._lock:
            mode = self.mode
        acc_ignored = msg.get_type() != "SET_POSITION_TARGET_LOCAL_NED" or msg.type_mask & codec.PT_ACC_IGNORE
        if mode in ("GUIDED", "OFFBOARD") or self.autopilot == "px4":
            if acc_ignored:
                self.log.setpoints.append(msg)
                self._last_target_s = time.monotonic()
            else:
                self.log.ignored_targets += 1

    def _handle(self, msg: Any) -> None:
        if time.monotonic() < self.silent_until:
            return
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type in (codec.MAV_TYPE_GCS, codec.MAV_TYPE_ONBOARD_CONTROLLER):
                self.log.gcs_heartbeats += 1
                self.log.gcs_sysids.add(msg.get_srcSystem())
        elif kind == "COMMAND_LONG" and msg.target_system in (0, self.sysid):
            self._on_command(msg)
        elif kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"):
            self._on_target(msg)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            boot_ns = int((time.monotonic() - self._boot) * 1e9)
            self._send(mavlink.MAVLink_timesync_message(max(1, boot_ns), msg.ts1))

    def _run(self) -> None:
        end = time.monotonic() + self.max_lifetime_s
        next_hb = next_gps = next_time = 0.0
        while not self._stop.is_set() and time.monotonic() < end:
            now = time.monotonic()
            if now >= next_hb:
                self._send(self._heartbeat())
                next_hb = now + self.heartbeat_period_s
            if now >= next_gps:
                self._send(self._gps())
                next_gps = now + self.gps_period_s
            if now >= next_time:
                self._send(mavlink.MAVLink_system_time_message(int(time.time() * 1e6), self._boot_ms()))
                next_time = now + 1.0
            if (self.autopilot == "ardupilot" and self.mode == "GUIDED" and self._last_target_s is not None
                    and now - self._last_target_s > GUIDED_TIMEOUT_S):
                self._send(codec.encode_statustext(mavlink.MAV_SEVERITY_WARNING, GUIDED_TIMEOUT_TEXT))
                self._last_target_s = None
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.01)
            except Exception:
                msg = None
            if msg is not None and msg.get_type() != "BAD_DATA":
                self._handle(msg)
