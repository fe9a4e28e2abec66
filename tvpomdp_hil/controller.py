"""The mission loop: fix → evidence/estimate → (each decision step) belief, plan → setpoint → log.

Two layers:

- :class:`~tvpomdp_hil.brain.MissionBrain` (pure, :mod:`tvpomdp_hil.brain`) — evidence, estimator,
  belief, planner, mission scoring — driven by fixes in vehicle time.
- :class:`MissionController` drives a brain from a :class:`~tvpomdp_hil.mav.vehicle.Vehicle`: waits
  for the vehicle, home and GPS, enters GUIDED (ArduPilot) / OFFBOARD (PX4), arms, runs the mission
  on vehicle time, hands every record (:mod:`tvpomdp_hil.records`, made once: the fix and setpoint
  records here, the track and decision-step records by the brain) to the log, the metrics and the
  sinks, and stops cleanly (no more setpoints, HOLD, log closed).

Time. The mission clock starts when the vehicle reports armed: ``t = 0`` there, in seconds of the
vehicle's own boot clock (in lockstep the simulation clock). A fix is timed by GPS_RAW_INT
``time_usec``, or when that is 0 (PX4) by the vehicle's boot clock or its arrival on it
(:mod:`tvpomdp_hil.mav.fixclock`). Decisions fall every ``profile.decision_step_s`` of that clock,
at the first fix at or past each boundary.

Repeats (the same reading sent again: ArduPilot streams its 5 Hz GPS twice at 10 Hz) are dropped,
logged on ``/fix/repeated`` and counted. Bad fixes (fix_type < 3, non-finite or out-of-range
coordinates, no usable timestamp, time going backwards, a jump no vehicle of this top speed could
make) are rejected, logged on ``/fix/rejected`` with the reason and counted; neither reaches the
estimator or the belief.

What the controller does when things go wrong: a pilot mode change under it, a disarm, or a reboot
of the autopilot ends the mission (it stops commanding and says so; it never re-arms or switches
the mode back); a link loss suspends commanding and it keeps listening, resuming only if the vehicle
is still in the commanded mode and armed (the vehicle facade's rules); no usable fix for
``GPS_LOSS_S`` makes it command speed 0 until fixes return (``gps_lost`` / ``gps_restored``
events); Ctrl-C ends the mission the same way as a normal stop.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from .brain import (  # noqa: F401  (re-exported: the brain's names were defined here before)
    ESTIMATOR_FOR_PLANNER,
    GOAL_CONFIDENCE_Z,
    BrainSettings,
    DecisionRecord,
    DecisionStep,
    FixOutcome,
    MissionBrain,
    build_estimator,
    enu_course_to_compass,
)
from .errors import CommandRefused, ConfigError, WaitTimeout
from .geodesy import GeoOrigin
from .mav import codec
from .mav.dialect import mavlink
from .mav.vehicle import EventKind, Setpoint, Vehicle
from .mcaplog.schemas import log_level_from_mav_severity
from .mcaplog.writer import LogWriter
from .metrics import RunMetrics, mission_to_metadata
from .missions import Mission
from .records import SetpointRecord, StatusText, TruthDeviation, TruthPosition, TruthT
from .runloop import RunLoop, RunResult, Sink  # noqa: F401  (RunResult re-exported)

GPS_LOSS_S = 3.0
"""With no usable fix for this long (s of vehicle time) while commanding, the controller commands
speed 0 on the last heading until a fix is accepted again: the vehicle must not run on blind at the
last speed (ArduPilot's guided timeout does not fire, setpoints keep coming)."""

END_REASON_PRIORITY = (EventKind.VEHICLE_REBOOTED, EventKind.PILOT_TOOK_OVER, EventKind.DISARMED,
                       EventKind.COMMANDING_STOPPED)
"""When several events end the mission in one pass, the end reason is the first kind here (a reboot
also shows as a disarm and a mode change)."""

TRUE_DEV_NAME = "TRUE_DEV"

# ====================================================================================== I/O loop


class MissionController(RunLoop):
    """Runs one mission against a vehicle; every record goes to ``log``.

    ``wall_ns`` is the clock decision latency is measured with (fix arrival → setpoint send).
    ``on_tick(t_mission_s, brain)`` is called about once per loop iteration (progress bars).
    """

    def __init__(
        self,
        vehicle: Vehicle,
        brain: MissionBrain,
        log: LogWriter,
        *,
        duration_s: float,
        lockstep: bool = False,
        wall_ns: Callable[[], int] = time.perf_counter_ns,
        on_tick: Callable[[float, MissionController], None] | None = None,
        on_ready: Callable[[dict[str, Any]], None] | None = None,
        mission_loader: Callable[[GeoOrigin], Mission] | None = None,
        truth: bool = True,
        wait_timeout_s: float = 60.0,
        arm_timeout_s: float = 60.0,
        log_path: str | None = None,
        sinks: Sequence[Sink] = (),
    ) -> None:
        super().__init__(
            vehicle, log, RunMetrics(brain.mission, brain.profile.reward), duration_s=duration_s,
            lockstep=lockstep, truth=truth, wait_timeout_s=wait_timeout_s, on_ready=on_ready, log_path=log_path,
            sinks=sinks,
        )
        self.brain = brain
        self.wall_ns = wall_ns
        self.on_tick = on_tick
        self.mission_loader = mission_loader
        self.arm_timeout_s = arm_timeout_s
        self._last_good_fix_ns: int | None = None
        self._gps_lost = False
        self._mission_setpoint: Setpoint | None = None

    # ------------------------------------------------------------------ setup

    def prepare(self) -> dict[str, Any]:
        """Wait for heartbeat, 3D fix and home; request streams; return a safety summary."""
        v = self.vehicle
        state = v.wait_heartbeat(self.wait_timeout_s)
        self.event("vehicle", f"{state.autopilot} {state.kind} sysid {state.sysid} in {state.mode}")
        fix = v.wait_gps_fix(3, self.wait_timeout_s)
        home = v.wait_home(self.wait_timeout_s)
        self.origin = GeoOrigin(home.lat_deg, home.lon_deg, home.alt_m)
        if self.mission_loader is not None:
            self.brain.set_mission(self.mission_loader(self.origin))
        self.metrics = RunMetrics(self.brain.mission, self.brain.profile.reward, self.origin)
        if self.mission_loader is not None:
            self.log.add_metadata("mission", mission_to_metadata(self.brain.mission))
        self.log.add_metadata("origin", {"lat_deg": home.lat_deg, "lon_deg": home.lon_deg, "alt_m": home.alt_m})
        rates = {
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: self.brain.profile.gps.rate_hz,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
        }
        if self.truth:
            rates[mavlink.MAVLINK_MSG_ID_SIMSTATE] = 10.0
        streams = v.request_streams(rates)
        summary = {
            "autopilot": str(state.autopilot),
            "vehicle": str(state.kind),
            "sysid": state.sysid,
            "mode": state.mode,
            "armed": state.armed,
            "fix_type": fix.fix_type,
            "satellites": fix.satellites,
            "home": [home.lat_deg, home.lon_deg, home.alt_m],
            "guided_mode": v.guided_mode_name,
            "max_speed_mps": float(self.brain.profile.speeds.max()),
            "decision_step_s": self.brain.profile.decision_step_s,
            "mission_waypoints": int(len(self.brain.mission.waypoints)),
            "duration_limit_s": self.duration_s,
            "streams": {str(k): str(r) for k, r in streams.items()},
        }
        self.log.add_metadata("safety", summary)
        return summary

    def require_truth(self, wait_s: float = 3.0) -> None:
        """An oracle run needs the simulator's TRUE_T: ask for it, wait ``wait_s``, refuse to go on without."""
        if not self.brain.needs_truth or self.brain.truth_seen:
            return
        if not self.truth:
            raise ConfigError("the oracle planner needs ground truth (TRUE_T) and this run has truth off")
        v = self.vehicle
        try:
            v.command(codec.cmd_request_message(mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, target_system=v.target_system,
                                                target_component=v.target_component or 1))
        except (CommandRefused, WaitTimeout):
            pass  # a real autopilot may refuse; the wait below decides
        self._idle(wait_s)
        if not self.brain.truth_seen:
            raise ConfigError("the oracle planner needs the simulator's ground truth T_t (NAMED_VALUE_FLOAT TRUE_T) "
                              f"and none arrived in {wait_s:g} s: not arming (a real autopilot sends none)")

    def start(self) -> None:
        """Enter GUIDED/OFFBOARD with a zero-speed setpoint, arm (retrying while pre-arm checks fail)."""
        self.require_truth()
        v = self.vehicle
        bearing = self.brain.mission.leg_bearing(0)
        deadline_wall = time.monotonic() + self.arm_timeout_s
        while True:  # on a lossy link the mode change or its heartbeat can be lost: try again
            try:
                v.start_guided(Setpoint(enu_course_to_compass(bearing), 0.0))
                break
            except (CommandRefused, WaitTimeout) as exc:
                if time.monotonic() > deadline_wall:
                    raise
                self.event("mode_retry", f"entering {v.guided_mode_name} failed, retrying: {exc}", level=3)
                self._idle(1.0)
        while True:
            try:
                # the ACK marks the moment the autopilot armed (its heartbeat may come up to 1 s later)
                v.command(codec.cmd_arm(True, target_system=v.target_system, target_component=v.target_component or 1))
                t_armed_ns = self._now_ns()
                v.arm()  # already armed: ACCEPTED again, and waits for the heartbeat to show it
                break
            except (CommandRefused, WaitTimeout) as exc:
                if time.monotonic() > deadline_wall:
                    raise
                self.event("arm_retry", f"arming refused, retrying: {exc}", level=3)
                self._idle(1.0)
        self.t0_boot_s = t_armed_ns / 1e9
        self.event("mission_start", f"armed; mission clock starts at vehicle time {self.t0_boot_s:.3f} s")

    def _idle(self, seconds: float) -> None:
        """Let ``seconds`` of vehicle time pass while servicing the link."""
        if self.lockstep:
            end = self._now_ns() + int(seconds * 1e9)
            while self._now_ns() < end:
                self.vehicle.step()
                self._handle_all(self.vehicle.poll(), self.wall_ns())
        else:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                self._handle_all(self.vehicle.pump(0.05), self.wall_ns())

    # ------------------------------------------------------------------ the loop

    def _begin(self) -> None:
        self.start()

    def _loop(self) -> str:
        v = self.vehicle
        while True:
            if self.lockstep:
                v.step()
                items = v.poll()
            else:
                items = v.pump(0.02)
            arrival = self.wall_ns()
            reason = self._handle_all(items, arrival)
            if reason:
                return reason
            self.log.maybe_flush()
            t = self.mission_time(self._now_ns() / 1e9)
            if self.on_tick is not None:
                self.on_tick(t, self)
            self._watch_gps()
            if self.brain.done:  # on the controller's own estimate, with GOAL_CONFIDENCE_Z σ to spare
                return ("controller judged the goal reached on its estimate (confidently within "
                        f"{self.brain.profile.reward.radius_m:g} m)")
            if t >= self.duration_s:
                return f"time limit ({self.duration_s:g} s) reached"

    def _handle_all(self, items: list[Any], arrival_ns: int) -> str:
        reason = ""
        for rec in items:
            reason = self._handle(rec.item, arrival_ns) or reason
        enders: dict[EventKind, str] = {}
        for ev in self.vehicle.drain_events():
            level = 3 if ev.kind in (EventKind.LINK_LOST, EventKind.PILOT_TOOK_OVER, EventKind.COMMAND_REFUSED,
                                     EventKind.VEHICLE_REBOOTED) else 2
            self.event(str(ev.kind), ev.message, level=level, **ev.data)
            if self.t0_boot_s is not None and ev.kind in END_REASON_PRIORITY:
                enders.setdefault(ev.kind, ev.message)
        for kind in END_REASON_PRIORITY:
            if kind in enders:
                return enders[kind]
        return reason

    def _handle(self, item: Any, arrival_ns: int) -> str:
        if isinstance(item, codec.Fix):
            self._on_fix(item, arrival_ns)
        elif isinstance(item, codec.SimState) and self.truth and self.origin is not None:
            t_ns = self._now_ns()
            self.emit(TruthPosition(t_ns, item.lat_deg, item.lon_deg), t_ns)
        elif isinstance(item, codec.NamedValue) and self.truth:
            t_ns = self._now_ns()
            if item.name == codec.TRUE_T_NAME:
                self.emit(TruthT(self.mission_time(t_ns / 1e9), item.value), t_ns)
                self.brain.on_truth(self.mission_time(t_ns / 1e9), item.value)
            elif item.name == TRUE_DEV_NAME:
                self.emit(TruthDeviation(self.mission_time(t_ns / 1e9), item.value), t_ns)
        elif isinstance(item, codec.StatusText):
            t_ns = self._now_ns()
            self.emit(StatusText(t_ns, item.text, log_level_from_mav_severity(item.severity)), t_ns)
        return ""

    def _on_fix(self, fix: codec.Fix, arrival_ns: int) -> None:
        if self.t0_boot_s is None or self.origin is None:
            return  # before the mission: the vehicle facade tracks fixes itself
        judged = self._judge_fix(fix)
        if judged is None:
            return
        t, timed = judged
        e, n, _ = self.origin.to_enu(fix.lat_deg, fix.lon_deg)
        out = self.brain.on_fix(t, e, n)
        if not out.accepted:
            self._log_rejected(fix, t, out.reason)
            return
        t_ns = self._accept_fix(fix, timed)
        self._last_good_fix_ns = t_ns
        if self._gps_lost:
            self._gps_lost = False
            self.event("gps_restored", f"fixes back at mission time {t:.1f} s ({timed.source}); "
                       "mission setpoints resume", source=str(timed.source))
            if self._mission_setpoint is not None:
                self.vehicle.send_setpoint(self._mission_setpoint)
        self._emit_fix(fix, t_ns, self.brain.profile.gps.sigma_m)
        if out.track is not None:
            self.emit(out.track, t_ns)
        if out.decision_due and t >= 0.0:
            self._decide(t, t_ns, arrival_ns)

    def _watch_gps(self) -> None:
        """No usable fix for ``GPS_LOSS_S`` while commanding: command speed 0 until fixes return."""
        if self._gps_lost or self.t0_boot_s is None or not self.vehicle.commanding:
            return
        now_ns = self._now_ns()
        since_ns = self._last_good_fix_ns if self._last_good_fix_ns is not None else round(self.t0_boot_s * 1e9)
        if now_ns - since_ns < GPS_LOSS_S * 1e9:
            return
        self._gps_lost = True
        last = self.vehicle.last_setpoint
        heading = last.heading_rad if last is not None else 0.0
        self.vehicle.send_setpoint(Setpoint(heading, 0.0))
        self.event("gps_lost", f"no usable fix for {(now_ns - since_ns) / 1e9:.1f} s: commanding speed 0 "
                   "until fixes return", level=3, silence_s=(now_ns - since_ns) / 1e9)

    def _decide(self, t: float, t_ns: int, arrival_ns: int) -> None:
        step = self.brain.decide(t)
        sp = Setpoint(step.decision.heading_rad, step.decision.speed_mps)
        self._mission_setpoint = sp
        sent = self.vehicle.send_setpoint(sp)
        decision = replace(step.decision, latency_ms=(self.wall_ns() - arrival_ns) / 1e6)
        self.emit(step.estimate, t_ns)
        self.emit(step.belief, t_ns)
        self.emit(decision, t_ns)
        self.emit(SetpointRecord(t, sp.heading_rad, sp.speed_mps, sent), t_ns)

    # ------------------------------------------------------------------ stop

    def _stop_commanding(self) -> None:
        self.vehicle.stop_commanding("mission ended")
