"""A vehicle facade over a :class:`~tvpomdp_hil.mav.link.Link`, driven by the caller's loop.

Single-threaded and deterministic: nothing happens unless the loop calls :meth:`Vehicle.pump`
(or one of the ``wait_*``/command methods, which pump internally). Each pump

* reads every available message, updates the tracked vehicle state and queues typed telemetry;
* sends our own heartbeat when one is due (1 Hz; GCS sysid 255 by default so ArduPilot's GCS
  failsafe sees us);
* re-sends the last setpoint when due (default 5 Hz, well inside Rover's 3 s guided timeout and
  PX4's 1 s offboard loss timeout);
* declares the link lost after ``link_timeout_s`` without a vehicle heartbeat, and restored on the
  next one.

Commanding stops by itself (and an event says why) when the vehicle leaves the commanded mode
(``pilot_took_over``), is disarmed under us, or reboots (``vehicle_rebooted``: its boot clock,
``time_boot_ms``, went back by more than ``REBOOT_BACKSTEP_MS``); on link loss it is suspended and
resumes only if the vehicle is still in the commanded mode and armed. A heartbeat after a link
loss that shows another mode or arm state is judged only once the boot clock has been seen again
(or ``REBOOT_CHECK_S`` later), so a vehicle that comes back from a reboot disarmed in MANUAL is
reported as rebooted, not as a pilot takeover. Telemetry, events and refusals are returned or
raised as typed values; policy is the loop's.

All times are seconds of the injected monotonic ``clock``. Against a simulator running K times
faster than real time on a wall clock, divide ``setpoint_period_s`` by K (the guided timeout is 3 s
of *vehicle* time), or use ``lockstep=True`` with the bundled SITL's ``--lockstep``: then the clock
is the vehicle's own time from TIMESYNC replies, :meth:`Vehicle.step` advances one frame, and every
wait (heartbeat, ACK, mode confirmation) steps the simulation instead of sleeping — deterministic
and independent of machine load.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from tvpomdp_hil.errors import CommandRefused, TvpomdpError, WaitTimeout
from tvpomdp_hil.mav import codec
from tvpomdp_hil.mav.codec import Autopilot, CommandAck, Fix, HomePosition, Telemetry, VehicleState
from tvpomdp_hil.mav.dialect import mavlink
from tvpomdp_hil.mav.link import Link

Clock = Callable[[], float]

MAV_RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
MAV_RESULT_IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
MAV_RESULT_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

GUIDED_MODE = {Autopilot.ARDUPILOT: "GUIDED", Autopilot.PX4: "OFFBOARD"}
HOLD_MODE = {Autopilot.ARDUPILOT: "HOLD", Autopilot.PX4: "AUTO.LOITER"}


REBOOT_BACKSTEP_MS = 1000
"""A boot clock that goes back by more than this (ms) means the autopilot rebooted; smaller steps
back are messages of different rates arriving slightly out of order."""
REBOOT_CHECK_S = 2.0
"""How long after a link loss the returning heartbeat waits for a boot-clock reading before it is
judged anyway (ArduPilot's default stream set carries one at 1 Hz)."""


class VehicleError(TvpomdpError):
    """The vehicle cannot do what was asked in its current state (e.g. no heartbeat seen yet)."""


@dataclass(frozen=True, slots=True)
class Setpoint:
    """Desired course over ground (rad, clockwise from north) and speed (m/s)."""

    heading_rad: float
    speed_mps: float

    def __post_init__(self) -> None:
        for name in ("heading_rad", "speed_mps"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise codec.CodecError(f"Setpoint.{name}: must be a finite number, got {value!r}")


class ArduPilotSetpointForm(StrEnum):
    """How heading+speed is encoded for ArduPilot Rover."""

    VELOCITY = "velocity"
    """SET_POSITION_TARGET_LOCAL_NED, velocity only (mask 3559): always forward along the vector."""
    ATTITUDE = "attitude"
    """SET_ATTITUDE_TARGET, yaw quaternion + thrust = speed / WP_SPEED."""


class EventKind(StrEnum):
    VEHICLE_FOUND = "vehicle_found"
    LINK_LOST = "link_lost"
    LINK_RESTORED = "link_restored"
    MODE_CHANGED = "mode_changed"
    ARMED = "armed"
    DISARMED = "disarmed"
    PILOT_TOOK_OVER = "pilot_took_over"
    COMMANDING_STARTED = "commanding_started"
    COMMANDING_STOPPED = "commanding_stopped"
    COMMANDING_SUSPENDED = "commanding_suspended"
    COMMANDING_RESUMED = "commanding_resumed"
    COMMAND_REFUSED = "command_refused"
    VEHICLE_REBOOTED = "vehicle_rebooted"


@dataclass(frozen=True, slots=True)
class VehicleEvent:
    t_s: float
    kind: EventKind
    message: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Received:
    """A decoded message from the vehicle with its arrival time (clock seconds)."""

    t_s: float
    item: Telemetry


class StreamResult(StrEnum):
    ACCEPTED = "accepted"
    """SET_MESSAGE_INTERVAL was ACKed ACCEPTED."""
    FALLBACK = "fallback"
    """Interval not supported/answered; the message's REQUEST_DATA_STREAM group was requested."""
    DENIED = "denied"
    """The vehicle refused the interval (e.g. faster than its scheduler allows)."""
    UNAVAILABLE = "unavailable"
    """Neither worked and there is no stream group for it."""


_TIMER_SLACK_S = 1e-6


def _due(last_s: float | None, period_s: float, now_s: float) -> bool:
    """True if a periodic action last done at ``last_s`` is due (tolerant of float clock steps)."""
    return last_s is None or now_s - last_s >= period_s - _TIMER_SLACK_S


def _wall_guard(timeout_s: float) -> float:
    """A wall-clock bound for waits, so an injected clock that stands still cannot hang a wait."""
    return time.monotonic() + max(2.0 * timeout_s, timeout_s + 2.0)


class Vehicle:
    """One autopilot seen through a Link. Create, then ``wait_heartbeat()``, then drive ``pump()``."""

    def __init__(
        self,
        link: Link,
        *,
        clock: Clock = time.monotonic,
        gcs_type: int = codec.MAV_TYPE_GCS,
        target_system: int | None = None,
        target_component: int | None = None,
        heartbeat_period_s: float = 1.0,
        link_timeout_s: float = 3.0,
        setpoint_period_s: float = 0.2,
        command_timeout_s: float = 3.0,
        command_retry_s: float = 1.0,
        statustext_grace_s: float = 0.3,
        ardupilot_setpoint: ArduPilotSetpointForm = ArduPilotSetpointForm.VELOCITY,
        wp_speed_mps: float = 5.0,
        lockstep: bool = False,
        inbox_size: int = 100_000,
    ) -> None:
        if gcs_type not in (codec.MAV_TYPE_GCS, codec.MAV_TYPE_ONBOARD_CONTROLLER):
            raise VehicleError(f"gcs_type: must be MAV_TYPE_GCS (6) or ONBOARD_CONTROLLER (18), got {gcs_type}")
        for name, value in (("heartbeat_period_s", heartbeat_period_s), ("link_timeout_s", link_timeout_s),
                            ("setpoint_period_s", setpoint_period_s), ("wp_speed_mps", wp_speed_mps)):
            if not value > 0:
                raise VehicleError(f"{name}: must be > 0, got {value!r}")
        self.link = link
        self.lockstep = lockstep
        self.sim_time_ns: int | None = None
        """Vehicle (simulated) time of the last TIMESYNC reply, ns."""
        self.clock = self._sim_clock if lockstep else clock
        self.gcs_type = gcs_type
        self.target_system = target_system
        self.target_component = target_component
        self.heartbeat_period_s = heartbeat_period_s
        self.link_timeout_s = link_timeout_s
        self.setpoint_period_s = setpoint_period_s
        self.command_timeout_s = command_timeout_s
        self.command_retry_s = command_retry_s
        self.statustext_grace_s = statustext_grace_s
        self.ardupilot_setpoint = ArduPilotSetpointForm(ardupilot_setpoint)
        self.wp_speed_mps = wp_speed_mps

        self.state: VehicleState | None = None
        self.last_fix: Fix | None = None
        self.last_position: codec.GlobalPosition | None = None
        self.home: HomePosition | None = None
        self.boot_time_ms: int | None = None
        self.boot_time_received_s: float | None = None
        """Clock time at which :attr:`boot_time_ms` arrived."""
        self.reboots = 0
        self.last_heartbeat_s: float | None = None
        self.link_ok = False
        self.pilot_took_over = False
        self.commanded_mode: str | None = None
        self.last_setpoint: Setpoint | None = None
        self.last_setpoint_sent_s: float | None = None
        self.setpoints_sent = 0

        self._commanding = False
        self._armed_while_commanding = False
        self._suspended = False
        self._last_gcs_heartbeat_s: float | None = None
        self._inbox: deque[Received] = deque(maxlen=inbox_size)
        self._events: deque[VehicleEvent] = deque(maxlen=10_000)
        self._statustexts: deque[tuple[float, codec.StatusText]] = deque(maxlen=64)
        self._acks: deque[tuple[float, CommandAck]] = deque(maxlen=64)
        self._timesync_token = 0
        self._timesync_replies: dict[int, int] = {}
        self._returned_from: VehicleState | None = None  # state before a link loss, while its return is judged
        self._return_deadline_s = 0.0

    # =============================================================== properties
    @property
    def autopilot(self) -> Autopilot:
        return self.state.autopilot if self.state else Autopilot.OTHER

    @property
    def guided_mode_name(self) -> str:
        """The mode in which we command setpoints: GUIDED (ArduPilot) or OFFBOARD (PX4)."""
        return GUIDED_MODE.get(self.autopilot, "GUIDED")

    @property
    def hold_mode_name(self) -> str:
        return HOLD_MODE.get(self.autopilot, "HOLD")

    @property
    def mode(self) -> str | None:
        return self.state.mode if self.state else None

    @property
    def armed(self) -> bool:
        return bool(self.state and self.state.armed)

    @property
    def commanding(self) -> bool:
        """True while we own the vehicle's guidance (until stop, takeover or disarm)."""
        return self._commanding

    @property
    def can_command(self) -> bool:
        """True if a setpoint sent now would go out (commanding, link up, not taken over)."""
        return self._commanding and self.link_ok and not self.pilot_took_over and not self._suspended

    # =============================================================== pumping
    def pump(self, timeout_s: float = 0.0) -> list[Received]:
        """Service the link once (wait up to ``timeout_s`` for input); return telemetry since last pump."""
        self._pump_once(timeout_s)
        out = list(self._inbox)
        self._inbox.clear()
        return out

    def poll(self) -> list[Received]:
        """:meth:`pump` without waiting."""
        return self.pump(0.0)

    def drain_events(self) -> list[VehicleEvent]:
        """Mode/arm/link/takeover events since the last call, oldest first."""
        out = list(self._events)
        self._events.clear()
        return out

    def recent_statustexts(self, since_s: float = -math.inf) -> list[codec.StatusText]:
        return [st for t, st in self._statustexts if t >= since_s]

    def _pump_once(self, timeout_s: float) -> None:
        # Read what is already queued before judging the link, so a stalled loop that finds a
        # backlog of heartbeats does not report a spurious loss; then wait for more if asked.
        messages = self.link.recv_all(0.0)
        for msg in messages:
            self._handle(msg)
        self._service_timers()
        if messages or timeout_s <= 0:
            return
        for msg in self.link.recv_all(timeout_s):
            self._handle(msg)
        self._service_timers()

    # =============================================================== lockstep (bundled SITL)
    def _sim_clock(self) -> float:
        return 0.0 if self.sim_time_ns is None else self.sim_time_ns / 1e9

    def _idle(self, timeout_s: float) -> None:
        """Let time pass inside a wait: real waiting, or one lockstep frame."""
        if self.lockstep:
            try:
                self.step()
            except WaitTimeout:
                pass
        else:
            self._pump_once(timeout_s)

    def step(self, timeout_s: float = 10.0) -> int:
        """Send TIMESYNC(tc1=0) and pump until its reply; return the vehicle's time in ns.

        Against the bundled SITL in ``--lockstep`` mode this advances simulated time by one frame
        (everything the frame produced arrives before the reply); otherwise it is a time probe.
        ``timeout_s`` is wall time.
        """
        self._timesync_token += 1
        token = self._timesync_token
        with self.link.batch():  # the frame's due heartbeat/setpoint and its TIMESYNC in one write
            self._service_timers()
            self.link.send(codec.timesync_request(token))
        wall_end = time.monotonic() + timeout_s
        while token not in self._timesync_replies:
            remaining = wall_end - time.monotonic()
            if remaining <= 0:
                raise WaitTimeout(f"TIMESYNC reply: nothing within {timeout_s:g} s")
            for msg in self.link.recv_all(min(remaining, 0.05)):
                self._handle(msg)
        t_ns = self._timesync_replies.pop(token)
        self._timesync_replies.clear()
        self.sim_time_ns = t_ns
        self._service_timers()
        return t_ns

    def _service_timers(self) -> None:
        now = self.clock()
        if _due(self._last_gcs_heartbeat_s, self.heartbeat_period_s, now):
            self.link.send(codec.gcs_heartbeat(self.gcs_type))
            self._last_gcs_heartbeat_s = now
        if self.link_ok and self.last_heartbeat_s is not None and now - self.last_heartbeat_s > self.link_timeout_s:
            self.link_ok = False
            self._event(EventKind.LINK_LOST, f"no vehicle heartbeat for {now - self.last_heartbeat_s:.1f} s",
                        silence_s=now - self.last_heartbeat_s)
            if self._commanding:
                self._suspended = True
                self._event(EventKind.COMMANDING_SUSPENDED, "link lost: setpoints stopped, still listening")
        if self._returned_from is not None and now >= self._return_deadline_s:
            self._judge_return()
        if (
            self.can_command
            and self.last_setpoint is not None
            and _due(self.last_setpoint_sent_s, self.setpoint_period_s, now)
        ):
            self._transmit_setpoint(self.last_setpoint, now)

    def _event(self, kind: EventKind, message: str, **data: Any) -> None:
        self._events.append(VehicleEvent(self.clock(), kind, message, data))

    # =============================================================== message handling
    def _is_vehicle_heartbeat(self, msg: Any) -> bool:
        if msg.autopilot == codec.MAV_AUTOPILOT_INVALID or msg.type in codec.NON_VEHICLE_TYPES:
            return False
        if self.target_system is not None and msg.get_srcSystem() != self.target_system:
            return False
        return self.target_component is None or msg.get_srcComponent() == self.target_component

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        now = self.clock()
        if kind == "HEARTBEAT":
            if self._is_vehicle_heartbeat(msg):
                self._on_vehicle_heartbeat(msg, now)
            return
        if kind == "TIMESYNC" and msg.tc1 != 0 and msg.get_srcSystem() != self.link.source_system:
            self._timesync_replies[msg.ts1] = msg.tc1  # also before the vehicle is known (lockstep start)
        if self.target_system is None or msg.get_srcSystem() != self.target_system:
            return
        boot_ms = getattr(msg, "time_boot_ms", None)
        if isinstance(boot_ms, int):
            self._on_boot_time(boot_ms, now)
        arrival_ms = self._arrival_boot_ms(now) if kind == "GPS_RAW_INT" else None
        item = codec.decode(msg, time_boot_ms=self.boot_time_ms, arrival_boot_ms=arrival_ms)
        if item is None:
            return
        if isinstance(item, Fix):
            self.last_fix = item
        elif isinstance(item, codec.GlobalPosition):
            self.last_position = item
        elif isinstance(item, HomePosition):
            self.home = item
        elif isinstance(item, codec.StatusText):
            self._statustexts.append((now, item))
        elif isinstance(item, CommandAck):
            if item.target_system in (0, self.link.source_system):
                self._acks.append((now, item))
        self._inbox.append(Received(now, item))

    def _arrival_boot_ms(self, now: float) -> int | None:
        """``now`` on the vehicle's boot clock (ms): the lockstep simulation time, or the newest boot
        time plus the time since it arrived (on a sped-up simulator that lag is in wall seconds)."""
        if self.lockstep and self.sim_time_ns is not None:
            return self.sim_time_ns // 1_000_000
        if self.boot_time_ms is None or self.boot_time_received_s is None:
            return None
        return self.boot_time_ms + max(0, round((now - self.boot_time_received_s) * 1000.0))

    def _on_boot_time(self, boot_ms: int, now: float) -> None:
        """A boot-clock reading: a big step back is a reboot; it also settles a pending link return."""
        previous = self.boot_time_ms
        self.boot_time_ms = boot_ms
        self.boot_time_received_s = now
        if previous is not None and boot_ms < previous - REBOOT_BACKSTEP_MS:
            self.reboots += 1
            self._event(EventKind.VEHICLE_REBOOTED,
                        f"autopilot rebooted: its boot clock went back from {previous / 1e3:.3f} s to "
                        f"{boot_ms / 1e3:.3f} s", previous_boot_s=previous / 1e3, boot_s=boot_ms / 1e3)
            self._stop("autopilot rebooted: commanding stopped (it is not re-armed or put back in "
                       f"{self.commanded_mode or self.guided_mode_name} by the controller)")
        if self._returned_from is not None:
            self._judge_return()

    def _judge_return(self) -> None:
        """Report what changed over a link loss and judge control (after the boot clock was checked)."""
        old, new = self._returned_from, self.state
        self._returned_from = None
        if old is None or new is None:
            return
        self._report_changes(old, new)
        if self._commanding:
            self._check_control(new)

    def _report_changes(self, old: VehicleState, new: VehicleState) -> None:
        if old.mode != new.mode:
            self._event(EventKind.MODE_CHANGED, f"{old.mode} -> {new.mode}", old=old.mode, new=new.mode)
        if old.armed != new.armed:
            self._event(EventKind.ARMED if new.armed else EventKind.DISARMED,
                        "armed" if new.armed else "disarmed")

    def _on_vehicle_heartbeat(self, msg: Any, now: float) -> None:
        new = codec.decode_heartbeat(msg)
        old = self.state
        if old is None:
            self._last_gcs_heartbeat_s = None  # answer a new vehicle at once (udpin learns its address now)
            self.target_system = new.sysid
            self.target_component = new.compid
            self._event(EventKind.VEHICLE_FOUND,
                        f"{new.autopilot} {new.kind} sysid {new.sysid} compid {new.compid} in {new.mode}",
                        sysid=new.sysid, compid=new.compid, autopilot=str(new.autopilot), vehicle=str(new.kind))
        self.state = new
        self.last_heartbeat_s = now
        self._inbox.append(Received(now, new))
        if not self.link_ok:
            self.link_ok = True
            if old is not None:
                self._event(EventKind.LINK_RESTORED, f"vehicle heartbeat back in {new.mode}",
                            mode=new.mode, armed=new.armed)
                if self._returned_from is None and (old.mode != new.mode or old.armed != new.armed):
                    self._returned_from = old  # a reboot, or a takeover while we could not see it
                    self._return_deadline_s = now + REBOOT_CHECK_S
        if self._returned_from is not None:
            return  # judged with the next boot-clock reading (or at the deadline)
        if old is not None:
            self._report_changes(old, new)
        if self._commanding:
            self._check_control(new)

    def _check_control(self, state: VehicleState) -> None:
        if self.commanded_mode is not None and state.mode != self.commanded_mode:
            self.pilot_took_over = True
            self._stop(f"vehicle left {self.commanded_mode} for {state.mode}: pilot took over",
                       EventKind.PILOT_TOOK_OVER)
            return
        if state.armed:
            self._armed_while_commanding = True
        elif self._armed_while_commanding:
            self._stop("vehicle disarmed while commanding")
            return
        if self._suspended and self.link_ok:
            self._suspended = False
            self._event(EventKind.COMMANDING_RESUMED, f"link back, still {state.mode} and armed={state.armed}")

    def _stop(self, reason: str, kind: EventKind = EventKind.COMMANDING_STOPPED) -> None:
        was = self._commanding
        self._commanding = False
        self._suspended = False
        if was:
            self._event(kind, reason)

    # =============================================================== waiting
    def _wait_for(self, predicate: Callable[[], Any], timeout_s: float, what: str) -> Any:
        deadline = self.clock() + timeout_s
        wall_deadline = _wall_guard(timeout_s)
        while True:
            result = predicate()
            if result:
                return result
            remaining = deadline - self.clock()
            if remaining <= 0:
                raise WaitTimeout(f"{what}: nothing within {timeout_s:g} s")
            if time.monotonic() > wall_deadline:
                raise WaitTimeout(f"{what}: nothing within {timeout_s:g} s (and the injected clock is not advancing)")
            self._idle(min(remaining, 0.05))

    def _require_vehicle(self) -> VehicleState:
        if self.state is None or self.target_system is None:
            raise VehicleError("no vehicle heartbeat seen yet: call wait_heartbeat() first")
        return self.state

    def wait_heartbeat(self, timeout_s: float = 10.0) -> VehicleState:
        """Wait for a vehicle (not GCS) heartbeat; fixes the target sysid/compid from it."""
        return self._wait_for(lambda: self.state, timeout_s, "vehicle HEARTBEAT")

    def wait_gps_fix(self, min_fix_type: int = 3, timeout_s: float = 30.0) -> Fix:
        """Wait for a GPS_RAW_INT with ``fix_type >= min_fix_type`` (3 = 3D)."""
        self._require_vehicle()

        def good() -> Fix | None:
            fix = self.last_fix
            return fix if fix is not None and fix.fix_type >= min_fix_type else None

        return self._wait_for(good, timeout_s, f"GPS fix with fix_type >= {min_fix_type}")

    def wait_home(self, timeout_s: float = 10.0) -> HomePosition:
        """Request HOME_POSITION (REQUEST_MESSAGE 242, re-sent each second) and wait for it."""
        self._require_vehicle()
        self.home = None
        deadline = self.clock() + timeout_s
        wall_deadline = _wall_guard(timeout_s)
        last_refusal = ""
        while True:
            try:
                self.command(codec.cmd_request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                                                       target_system=self.target_system,
                                                       target_component=self.target_component or 1),
                             timeout_s=max(0.1, min(self.command_timeout_s, deadline - self.clock())))
            except WaitTimeout:
                pass
            except CommandRefused as exc:  # FAILED while the vehicle has no home yet: keep asking
                last_refusal = f" (last request: {exc.result_name})"
                if exc.result == MAV_RESULT_UNSUPPORTED:
                    self.link.send(codec.command_long(mavlink.MAV_CMD_GET_HOME_POSITION,
                                                      target_system=self.target_system,
                                                      target_component=self.target_component or 1))
            try:
                return self._wait_for(lambda: self.home, max(0.0, min(1.0, deadline - self.clock())),
                                      "HOME_POSITION")
            except WaitTimeout:
                if self.clock() >= deadline or time.monotonic() > wall_deadline:
                    raise WaitTimeout(f"HOME_POSITION: nothing within {timeout_s:g} s{last_refusal}") from None

    # =============================================================== commands
    def command(self, msg: Any, *, timeout_s: float | None = None) -> CommandAck:
        """Send a COMMAND_LONG, retry each ``command_retry_s`` until its ACK; raise on refusal.

        Raises :class:`CommandRefused` (with the MAV_RESULT name and the STATUSTEXT the vehicle sent
        around the ACK) or :class:`WaitTimeout`.
        """
        self._require_vehicle()
        timeout_s = self.command_timeout_s if timeout_s is None else timeout_s
        name = codec.command_name(msg.command)
        sent_s = self.clock()
        deadline = sent_s + timeout_s
        wall_deadline = _wall_guard(timeout_s)
        self.link.send(msg)
        last_send = sent_s
        while True:
            ack = self._find_ack(msg.command, sent_s)
            if ack is not None and ack.result != MAV_RESULT_IN_PROGRESS:
                if ack.accepted:
                    return ack
                text = self._statustext_after(sent_s)
                self._event(EventKind.COMMAND_REFUSED, f"{name}: {ack.result_name} {text}".strip(),
                            command=ack.command, result=ack.result, statustext=text)
                raise CommandRefused(name, ack.result, ack.result_name, text)
            now = self.clock()
            if now >= deadline or time.monotonic() > wall_deadline:
                raise WaitTimeout(f"COMMAND_ACK for {name}: nothing within {timeout_s:g} s")
            if now - last_send >= self.command_retry_s:
                msg.confirmation = (msg.confirmation + 1) & 0xFF
                self.link.send(msg)
                last_send = now
            self._idle(min(deadline - now, 0.05))

    def _find_ack(self, command: int, since_s: float) -> CommandAck | None:
        for t, ack in reversed(self._acks):
            if t < since_s:
                break
            if ack.command == command:
                return ack
        return None

    def _statustext_after(self, since_s: float) -> str:
        """STATUSTEXT sent with a refusal: WARNING or worse, since the command plus a short grace.

        ArduPilot queues the reason (e.g. CRITICAL "PreArm: ...") and sends it just after the ACK;
        INFO texts that happen to arrive meanwhile ("EKF3 IMU0 origin set") are not reasons.
        """
        grace_end = self.clock() + self.statustext_grace_s
        wall_end = _wall_guard(self.statustext_grace_s)
        while self.clock() < grace_end and time.monotonic() < wall_end:
            self._idle(min(0.02, max(0.0, grace_end - self.clock())))
        return "; ".join(st.text for st in self.recent_statustexts(since_s)
                         if st.severity <= mavlink.MAV_SEVERITY_WARNING)

    def set_mode(self, name: str, *, timeout_s: float = 5.0) -> VehicleState:
        """DO_SET_MODE to ``name`` (autopilot's own names) and wait until HEARTBEAT shows it."""
        state = self._require_vehicle()
        upper = name.upper()
        if self._commanding and upper != self.guided_mode_name:
            self._stop(f"mode change to {upper} requested")
        msg = codec.cmd_set_mode(state.autopilot, upper, target_system=self.target_system,
                                 target_component=self.target_component or 1)
        start = self.clock()
        self.command(msg, timeout_s=timeout_s)
        remaining = max(0.1, timeout_s - (self.clock() - start))
        self._wait_for(lambda: self.state is not None and self.state.mode == upper, remaining,
                       f"HEARTBEAT in mode {upper}")
        self.commanded_mode = upper
        return self.state  # type: ignore[return-value]

    def arm(self, *, force: bool = False, timeout_s: float = 5.0) -> VehicleState:
        """COMPONENT_ARM_DISARM(1) and wait until HEARTBEAT shows armed."""
        return self._arm_disarm(True, force, timeout_s)

    def disarm(self, *, force: bool = False, timeout_s: float = 5.0) -> VehicleState:
        """COMPONENT_ARM_DISARM(0) and wait until HEARTBEAT shows disarmed; stops commanding."""
        self._stop("disarm requested")
        return self._arm_disarm(False, force, timeout_s)

    def _arm_disarm(self, arm: bool, force: bool, timeout_s: float) -> VehicleState:
        self._require_vehicle()
        msg = codec.cmd_arm(arm, force=force, target_system=self.target_system,
                            target_component=self.target_component or 1)
        start = self.clock()
        self.command(msg, timeout_s=timeout_s)
        remaining = max(0.1, timeout_s - (self.clock() - start))
        word = "armed" if arm else "disarmed"
        self._wait_for(lambda: self.state is not None and self.state.armed == arm, remaining,
                       f"HEARTBEAT showing {word}")
        return self.state  # type: ignore[return-value]

    def request_streams(self, rates_hz: Mapping[int, float], *, timeout_s: float = 1.5) -> dict[int, StreamResult]:
        """Ask for each message id at its rate via SET_MESSAGE_INTERVAL; fall back to REQUEST_DATA_STREAM."""
        self._require_vehicle()
        results: dict[int, StreamResult] = {}
        fallback_groups: dict[int, float] = {}
        for msg_id, hz in rates_hz.items():
            try:
                self.command(codec.cmd_set_message_interval(msg_id, hz, target_system=self.target_system,
                                                            target_component=self.target_component or 1),
                             timeout_s=timeout_s)
                results[msg_id] = StreamResult.ACCEPTED
                continue
            except CommandRefused as exc:
                if exc.result != MAV_RESULT_UNSUPPORTED:
                    results[msg_id] = StreamResult.DENIED
                    continue
            except WaitTimeout:
                pass
            group = codec.DATA_STREAM_OF_MESSAGE.get(msg_id)
            if group is None:
                results[msg_id] = StreamResult.UNAVAILABLE
                continue
            fallback_groups[group] = max(fallback_groups.get(group, 0.0), hz)
            results[msg_id] = StreamResult.FALLBACK
        for group, hz in fallback_groups.items():
            self.link.send(codec.request_data_stream(group, math.ceil(hz), target_system=self.target_system,
                                                     target_component=self.target_component or 1))
        return results

    # =============================================================== guidance
    def start_guided(self, initial: Setpoint, *, prestream_s: float = 1.0, timeout_s: float = 5.0) -> VehicleState:
        """Enter the autopilot's setpoint mode and start commanding.

        ArduPilot: DO_SET_MODE GUIDED, then setpoints. PX4: the setpoint stream runs for
        ``prestream_s`` *before* switching to OFFBOARD (PX4 rejects OFFBOARD without it).
        """
        state = self._require_vehicle()
        self.pilot_took_over = False
        self._armed_while_commanding = False
        self.last_setpoint = initial
        if state.autopilot is Autopilot.PX4:
            self._commanding = True
            self.commanded_mode = None  # not judged until OFFBOARD is confirmed
            end = self.clock() + prestream_s
            wall_end = _wall_guard(prestream_s)
            self.send_setpoint(initial)
            while self.clock() < end and time.monotonic() < wall_end:
                self._idle(min(0.05, max(0.0, end - self.clock())))
            try:
                result = self.set_mode(self.guided_mode_name, timeout_s=timeout_s)
            except Exception:
                self._commanding = False
                raise
        else:
            result = self.set_mode(self.guided_mode_name, timeout_s=timeout_s)
            self._commanding = True
            self.send_setpoint(initial)
        self._event(EventKind.COMMANDING_STARTED, f"commanding in {self.commanded_mode}",
                    mode=self.commanded_mode)
        return result

    def stop_commanding(self, reason: str = "stopped by controller") -> None:
        """Stop sending setpoints (the vehicle's own guided timeout then stops or loiters it)."""
        self._stop(reason)

    def hold(self, *, timeout_s: float = 5.0) -> VehicleState:
        """Stop commanding and switch to HOLD (ArduPilot) / AUTO.LOITER (PX4)."""
        self._stop("hold requested")
        return self.set_mode(self.hold_mode_name, timeout_s=timeout_s)

    def send_setpoint(self, setpoint: Setpoint) -> bool:
        """Make ``setpoint`` current and send it now; False (nothing sent) if we may not command."""
        self.last_setpoint = setpoint
        if not self.can_command:
            return False
        self._transmit_setpoint(setpoint, self.clock())
        return True

    def resend_due(self) -> bool:
        """Re-send the last setpoint if the re-send period has elapsed (pump() does this too)."""
        now = self.clock()
        if not self.can_command or self.last_setpoint is None:
            return False
        if not _due(self.last_setpoint_sent_s, self.setpoint_period_s, now):
            return False
        self._transmit_setpoint(self.last_setpoint, now)
        return True

    def encode_setpoint(self, setpoint: Setpoint) -> Any:
        """The MAVLink message :meth:`send_setpoint` would send for this autopilot."""
        target = {"target_system": self.target_system or 1, "target_component": self.target_component or 1,
                  "time_boot_ms": self.boot_time_ms or 0}
        if self.autopilot is Autopilot.PX4:
            return codec.px4_velocity_setpoint(setpoint.heading_rad, setpoint.speed_mps, **target)
        if self.ardupilot_setpoint is ArduPilotSetpointForm.ATTITUDE:
            return codec.attitude_heading_speed(setpoint.heading_rad, setpoint.speed_mps, self.wp_speed_mps,
                                                **target)
        return codec.heading_speed_local_ned(setpoint.heading_rad, setpoint.speed_mps, with_yaw=False, **target)

    def _transmit_setpoint(self, setpoint: Setpoint, now: float) -> None:
        self.link.send(self.encode_setpoint(setpoint))
        self.last_setpoint_sent_s = now
        self.setpoints_sent += 1

    def close(self) -> None:
        self._stop("closed")
        self.link.close()

