"""Fly a scenario's mission in the autopilot's own AUTO mode: the baseline a user would fly instead of us.

:func:`run_auto_mission` connects like :func:`~tvpomdp_hil.session.run_mission`, waits for the vehicle,
a 3D fix and home, uploads the mission (MISSION_COUNT → MISSION_REQUEST(_INT) → MISSION_ITEM_INT … →
MISSION_ACK; item 0 is home, then one NAV_WAYPOINT per mission waypoint, relative to home), switches
to AUTO, arms, and watches until the autopilot reports the last item reached (MISSION_ITEM_REACHED),
the time limit passes, the vehicle leaves AUTO or disarms, or Ctrl-C. It then switches to HOLD.

No decision is ours: the autopilot steers (its WP_RADIUS, WP_SPEED and path following). The log has
what a controller run's has for scoring — raw MAVLink, ``/fix``, ``/fix/rejected``, ``/truth/*``,
``/track`` (the autopilot's own fused position, GLOBAL_POSITION_INT), ``/event``, ``/statustext``,
``/mission/reached`` — and one ``/auto/step`` record per decision step of the vehicle profile (at the
first fix at or past each boundary of mission time, as the controller decides), which the metrics
charge like a decision step. So ``replay`` scores it with the same metrics (waypoints within the
radius in order, goal, the rover's H_safe cost) and reproduces its summary; the MAE is ``None``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from . import __version__
from .errors import CommandRefused, TvpomdpError, WaitTimeout
from .geodesy import GeoOrigin
from .mav import codec
from .mav.dialect import mavlink
from .mav.link import connect
from .mav.vehicle import EventKind, Vehicle
from .mcaplog.schemas import log_level_from_mav_severity
from .mcaplog.topics import MISSION_REACHED  # noqa: F401  (re-exported: defined here before)
from .mcaplog.writer import LogWriter
from .metrics import RunMetrics, mission_to_metadata
from .missions import Mission
from .profiles import VehicleProfile
from .records import AutoStep, MissionItemReached, StatusText, TrackPoint, TruthPosition, TruthT
from .runloop import RunLoop, RunResult
from .session import RunOptions, default_log_path

AUTO_PLANNER = "autopilot-auto"
"""The planner name of a run flown in AUTO (the experiment's ``--planners autopilot-auto``)."""

MISSION_TYPES = frozenset({"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_ITEM_REACHED",
                           "MISSION_CURRENT"})
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
NAV_WAYPOINT = 16
UPLOAD_RETRY_S = 1.5


class MissionUploadError(TvpomdpError):
    """The autopilot did not accept the mission (a MISSION_ACK error, or no answer in time)."""


class MissionVehicle(Vehicle):
    """A :class:`Vehicle` that also keeps the mission-protocol messages its target sends (the facade
    translates telemetry only), oldest first in :attr:`mission_inbox`."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.mission_inbox: list[Any] = []

    def _handle(self, msg: Any) -> None:
        if msg.get_type() in MISSION_TYPES and self.target_system is not None and \
                msg.get_srcSystem() == self.target_system:
            self.mission_inbox.append(msg)
        super()._handle(msg)

    def take_mission_messages(self) -> list[Any]:
        out, self.mission_inbox = self.mission_inbox, []
        return out


def mission_item_messages(mission: Mission, origin: GeoOrigin, target_system: int, target_component: int) -> list[Any]:
    """MISSION_ITEM_INT for seq 0 (home) and one NAV_WAYPOINT per waypoint (relative altitude 0)."""
    points = [(origin.lat_deg, origin.lon_deg)]
    for east, north in mission.waypoints:
        lat, lon, _ = origin.to_geodetic(float(east), float(north))
        points.append((lat, lon))
    return [
        mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, seq, FRAME_GLOBAL_RELATIVE_ALT_INT, NAV_WAYPOINT, 0, 1,
            0.0, 0.0, 0.0, 0.0, int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0, 0,
        )
        for seq, (lat, lon) in enumerate(points)
    ]


class AutoMissionRunner(RunLoop):
    """Upload, AUTO, arm, watch, HOLD; every record to ``log`` (see the module docstring)."""

    def __init__(
        self,
        vehicle: MissionVehicle,
        profile: VehicleProfile,
        mission: Mission,
        log: LogWriter,
        *,
        duration_s: float,
        lockstep: bool = False,
        truth: bool = True,
        wait_timeout_s: float = 60.0,
        upload_timeout_s: float | None = None,
        on_tick: Callable[[float, AutoMissionRunner], None] | None = None,
        on_ready: Callable[[dict[str, Any]], None] | None = None,
        log_path: str | None = None,
    ) -> None:
        super().__init__(
            vehicle, log, RunMetrics(mission, profile.reward), duration_s=duration_s, lockstep=lockstep,
            truth=truth, wait_timeout_s=wait_timeout_s, on_ready=on_ready, log_path=log_path,
        )
        self.vehicle: MissionVehicle = vehicle
        self.profile = profile
        self.mission = mission
        self.upload_timeout_s = upload_timeout_s or 10.0 + 0.2 * len(mission.waypoints)
        self.on_tick = on_tick
        self.next_step_t: float = 0.0
        self.items_total = len(mission.waypoints)  # mission items after home: seq 1..N
        self.reached: list[int] = []
        self.current_seq: int | None = None
        self._uploading = False

    # ------------------------------------------------------------------ time and records
    def _advance(self, seconds: float | None = None) -> None:
        """One lockstep frame, or up to ``seconds`` (default 20 ms) of waiting on a real link; handles input."""
        v = self.vehicle
        if self.lockstep:
            v.step()
            items = v.poll()
        else:
            items = v.pump(0.02 if seconds is None else seconds)
        for rec in items:
            self._handle(rec.item)
        if not self._uploading:  # during the upload its own loop reads them
            for msg in v.take_mission_messages():
                self._on_mission_message(msg)
        for ev in v.drain_events():
            level = 3 if ev.kind in (EventKind.LINK_LOST, EventKind.COMMAND_REFUSED) else 2
            self.event(str(ev.kind), ev.message, level=level, **ev.data)
        self.log.maybe_flush()

    def _clock_s(self) -> float:
        return self._now_ns() / 1e9 if self.lockstep else time.monotonic()

    # ------------------------------------------------------------------ set-up
    def prepare(self) -> dict[str, Any]:
        """Wait for heartbeat, 3D fix and home; request streams; return a safety summary."""
        v = self.vehicle
        state = v.wait_heartbeat(self.wait_timeout_s)
        self.event("vehicle", f"{state.autopilot} {state.kind} sysid {state.sysid} in {state.mode}")
        fix = v.wait_gps_fix(3, self.wait_timeout_s)
        home = v.wait_home(self.wait_timeout_s)
        self.origin = GeoOrigin(home.lat_deg, home.lon_deg, home.alt_m)
        self.metrics = RunMetrics(self.mission, self.profile.reward, self.origin)
        self.log.add_metadata("origin", {"lat_deg": home.lat_deg, "lon_deg": home.lon_deg, "alt_m": home.alt_m})
        rates = {
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: self.profile.gps.rate_hz,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
        }
        if self.truth:
            rates[mavlink.MAVLINK_MSG_ID_SIMSTATE] = 10.0
        streams = v.request_streams(rates)
        summary = {
            "autopilot": str(state.autopilot), "vehicle": str(state.kind), "sysid": state.sysid, "mode": state.mode,
            "armed": state.armed, "fix_type": fix.fix_type, "satellites": fix.satellites,
            "home": [home.lat_deg, home.lon_deg, home.alt_m], "flown_in": "AUTO",
            "mission_waypoints": self.items_total, "duration_limit_s": self.duration_s,
            "decision_step_s": self.profile.decision_step_s,
            "streams": {str(k): str(r) for k, r in streams.items()},
        }
        self.log.add_metadata("safety", summary)
        return summary

    def upload(self) -> None:
        """The mission upload handshake; raises :class:`MissionUploadError` naming what went wrong."""
        v = self.vehicle
        assert self.origin is not None and v.target_system is not None
        tc = v.target_component or 1
        items = mission_item_messages(self.mission, self.origin, v.target_system, tc)
        self._uploading = True
        try:
            self._upload(items)
        finally:
            self._uploading = False

    def _upload(self, items: list[Any]) -> None:
        v = self.vehicle
        assert v.target_system is not None
        tc = v.target_component or 1
        v.take_mission_messages()
        count_msg = mavlink.MAVLink_mission_count_message(v.target_system, tc, len(items), 0)
        v.link.send(count_msg)
        start = last_activity = self._clock_s()
        wall_end = time.monotonic() + 2.0 * self.upload_timeout_s + 2.0
        sent_any = False
        while True:
            for msg in v.take_mission_messages():
                kind = msg.get_type()
                if kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT") and int(getattr(msg, "mission_type", 0)) == 0:
                    seq = int(msg.seq)
                    if not 0 <= seq < len(items):
                        raise MissionUploadError(f"the autopilot asked for item {seq} of {len(items)}")
                    v.link.send(items[seq])
                    sent_any = True
                    last_activity = self._clock_s()
                elif kind == "MISSION_ACK" and int(getattr(msg, "mission_type", 0)) == 0:
                    if int(msg.type) == mavlink.MAV_MISSION_ACCEPTED:
                        self.event("mission_uploaded", f"{len(items) - 1} waypoints (+ home) accepted",
                                   items=len(items))
                        return
                    name = mavlink.enums["MAV_MISSION_RESULT"][int(msg.type)].name if int(msg.type) in \
                        mavlink.enums["MAV_MISSION_RESULT"] else str(int(msg.type))
                    raise MissionUploadError(f"the autopilot refused the mission upload: {name}")
                else:
                    self._on_mission_message(msg)
            now = self._clock_s()
            if now - start > self.upload_timeout_s or time.monotonic() > wall_end:
                raise MissionUploadError(f"mission upload: no MISSION_ACK within {self.upload_timeout_s:g} s")
            if not sent_any and now - last_activity > UPLOAD_RETRY_S:  # the count was lost: say it again
                v.link.send(count_msg)
                last_activity = now
            self._advance()

    def start(self) -> None:
        """AUTO, then arm; the mission clock starts at the ACK of the arming command."""
        v = self.vehicle
        v.set_mode("AUTO", timeout_s=10.0)
        self.event("auto", "vehicle in AUTO")
        deadline_wall = time.monotonic() + 60.0
        while True:
            try:
                v.command(codec.cmd_arm(True, target_system=v.target_system, target_component=v.target_component or 1))
                t_armed_ns = self._now_ns()
                v.arm()
                break
            except (CommandRefused, WaitTimeout) as exc:
                if time.monotonic() > deadline_wall:
                    raise
                self.event("arm_retry", f"arming refused, retrying: {exc}", level=3)
                resume = self._clock_s() + 1.0
                while self._clock_s() < resume:
                    self._advance(0.05)
        self.t0_boot_s = t_armed_ns / 1e9
        self.event("mission_start", f"armed in AUTO; mission clock starts at vehicle time {self.t0_boot_s:.3f} s")

    # ------------------------------------------------------------------ input
    def _handle(self, item: Any) -> None:
        if isinstance(item, codec.Fix):
            self._on_fix(item)
        elif isinstance(item, codec.SimState) and self.truth and self.origin is not None:
            t_ns = self._now_ns()
            self.emit(TruthPosition(t_ns, item.lat_deg, item.lon_deg), t_ns)
        elif isinstance(item, codec.NamedValue) and self.truth and item.name == codec.TRUE_T_NAME:
            t_ns = self._now_ns()
            self.emit(TruthT(self.mission_time(t_ns / 1e9), item.value), t_ns)
        elif isinstance(item, codec.GlobalPosition) and self.t0_boot_s is not None and self.origin is not None:
            if math.isfinite(item.lat_deg) and math.isfinite(item.lon_deg):
                t_ns = self._now_ns()
                e, n, _ = self.origin.to_enu(item.lat_deg, item.lon_deg)
                self.emit(TrackPoint(self.mission_time(t_ns / 1e9), e, n), t_ns)
        elif isinstance(item, codec.StatusText):
            t_ns = self._now_ns()
            self.emit(StatusText(t_ns, item.text, log_level_from_mav_severity(item.severity)), t_ns)

    def _on_fix(self, fix: codec.Fix) -> None:
        if self.t0_boot_s is None or self.origin is None:
            return
        judged = self._judge_fix(fix)  # the controller's rules: a repeat is not a bad fix, time_usec 0 is timed
        if judged is None:
            return
        t, timed = judged
        t_ns = self._accept_fix(fix, timed)
        self._emit_fix(fix, t_ns, self.profile.gps.sigma_m)
        if t >= self.next_step_t - 1e-9 and t >= 0.0:
            self.emit(AutoStep(t, self.current_seq), t_ns)
            step = self.profile.decision_step_s
            while self.next_step_t <= t + 1e-9:
                self.next_step_t += step

    def _on_mission_message(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "MISSION_ITEM_REACHED":
            seq = int(msg.seq)
            t_ns = self._now_ns()
            t = self.mission_time(t_ns / 1e9)
            if self.t0_boot_s is not None and seq not in self.reached:
                self.reached.append(seq)
            self.emit(MissionItemReached(t, seq), t_ns)
            self.event("mission_item_reached", f"mission item {seq} reached", seq=seq)
        elif kind == "MISSION_CURRENT":
            seq = int(msg.seq)
            if seq != self.current_seq:
                self.current_seq = seq
                self.event("mission_current", f"current mission item {seq}", seq=seq)

    # ------------------------------------------------------------------ the loop
    def _begin(self) -> None:
        self.upload()
        self.start()

    def _loop(self) -> str:
        v = self.vehicle
        while True:
            self._advance()
            t = self.mission_time(self._now_ns() / 1e9)
            if self.on_tick is not None:
                self.on_tick(t, self)
            if self.items_total and self.items_total in self.reached:
                return f"mission complete (the autopilot reached item {self.items_total}, the last)"
            st = v.state
            if st is not None and v.link_ok and st.mode != "AUTO":
                return f"vehicle left AUTO for {st.mode}: pilot took over"
            if st is not None and v.link_ok and not st.armed:
                return "vehicle disarmed"
            if t >= self.duration_s:
                return f"time limit ({self.duration_s:g} s) reached"

    def summary(self) -> dict[str, Any]:
        return {**self.metrics.summary(), "mission_items_reached": len(self.reached),
                "mission_items": self.items_total}


def run_auto_mission(
    profile: VehicleProfile,
    mission: Mission,
    options: RunOptions,
    *,
    on_tick: Callable[[float, AutoMissionRunner], None] | None = None,
    on_ready: Callable[[dict[str, Any]], None] | None = None,
) -> RunResult:
    """Connect, upload ``mission``, fly it in AUTO and log it like a controller run; return the metrics.

    ``options.brain`` is recorded (its seed names the run) but no planner or estimator runs;
    ``options.mission_file`` is not read (the mission is ``mission``).
    """
    s = options.brain
    log_path = options.log_path or default_log_path(profile.name, options.scenario, AUTO_PLANNER, s.seed)
    profile_text = Path(profile.source).read_text(encoding="utf-8") if Path(profile.source).exists() else ""
    metadata = {
        "vehicle": profile.name, "scenario": options.scenario, "planner": AUTO_PLANNER, "estimator": "none",
        "seed": s.seed, "connect": options.connect_url, "lockstep": options.lockstep, "speedup": options.speedup,
        "duration_limit_s": options.duration_s, "started_utc": datetime.now(UTC).isoformat(),
        "tvpomdp_hil": __version__, "profile_toml": profile_text, "profile_source": profile.source,
        "settings": json.dumps({**asdict(s), "planner": AUTO_PLANNER}), "mission_file": "",
        "mission": mission_to_metadata(mission), **options.extra_metadata,
    }
    link = connect(options.connect_url, source_system=options.gcs_sysid, signing_key=options.signing_key,
                   tcp_retries=20)
    k = max(1.0, float(options.speedup)) if not options.lockstep else 1.0
    t_start = time.monotonic()

    def vehicle_clock() -> float:  # vehicle seconds when the SITL runs K times faster than the wall (as run_mission)
        return (time.monotonic() - t_start) * k

    vehicle = MissionVehicle(link, clock=vehicle_clock, lockstep=options.lockstep, command_timeout_s=3.0 * k,
                             command_retry_s=1.0 * k)
    try:
        log = LogWriter(log_path, metadata=metadata)
    except Exception:
        link.close()
        raise
    runner = AutoMissionRunner(vehicle, profile, mission, log, duration_s=options.duration_s,
                               lockstep=options.lockstep, truth=options.truth, wait_timeout_s=options.wait_timeout_s,
                               on_tick=on_tick, on_ready=on_ready, log_path=str(log_path))
    try:
        return runner.run()
    finally:
        vehicle.close()
