"""What a run against a vehicle does whoever steers: vehicle time, records, fixes judged, HOLD, summary.

:class:`RunLoop` is the shared base of :class:`~tvpomdp_hil.controller.MissionController` (our
planner steers) and :class:`~tvpomdp_hil.automission.AutoMissionRunner` (the autopilot's AUTO
steers): the vehicle clock in ns (:meth:`RunLoop._now_ns`, never backwards), mission time from the
arming ACK, the run's typed records (:mod:`tvpomdp_hil.records`), each handed once to
:meth:`RunLoop.emit`, which serialises it to its topic's JSON for the log, scores it and passes it to
the extra sinks (the live view), the raw MAVLink tap,
the fix rules both apply (:meth:`RunLoop._judge_fix`: a repeat is logged on ``/fix/repeated`` and
counted, a fix without a 3D fix, with bad coordinates or no usable time is logged on
``/fix/rejected`` with its reason; :class:`~tvpomdp_hil.mav.fixclock.FixClock` times it), and the
end of every run (:meth:`RunLoop._finish`: stop commanding, HOLD if the vehicle was last seen armed
and still ours, the summary into the log's metadata, the log closed). A subclass supplies
:meth:`RunLoop.prepare`, :meth:`RunLoop._begin` and :meth:`RunLoop._loop`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from .errors import TvpomdpError
from .geodesy import GeoOrigin
from .interrupts import critical
from .mav import codec
from .mav.fixclock import FixClock, FixVerdict, TimedFix
from .mav.vehicle import Vehicle
from .mcaplog.topics import topic_of
from .mcaplog.writer import LogWriter
from .metrics import RunMetrics
from .records import Event, GpsFix, Record, RejectedFix, RepeatedFix

__all__ = ["RunLoop", "RunResult", "Sink"]

Sink = Callable[[Record, int], None]
"""An extra consumer of the run's records, ``sink(record, log_time_ns)`` (e.g. the live view)."""


@dataclass
class RunResult:
    summary: dict[str, Any]
    end_reason: str
    log_path: str | None


class RunLoop:
    """The shared run machinery (see the module docstring); ``metrics`` scores every emitted record."""

    def __init__(
        self,
        vehicle: Vehicle,
        log: LogWriter,
        metrics: RunMetrics,
        *,
        duration_s: float,
        lockstep: bool,
        truth: bool,
        wait_timeout_s: float,
        on_ready: Callable[[dict[str, Any]], None] | None,
        log_path: str | None,
        sinks: Sequence[Sink] = (),
    ) -> None:
        self.vehicle = vehicle
        self.log = log
        self.metrics = metrics
        self.duration_s = duration_s
        self.lockstep = lockstep
        self.truth = truth
        self.wait_timeout_s = wait_timeout_s
        self.on_ready = on_ready
        self.log_path = log_path
        self.sinks = tuple(sinks)
        self.sink_errors = 0
        self.origin: GeoOrigin | None = None
        self.t0_boot_s: float | None = None
        self.fix_clock = FixClock()  # repeats and time_usec = 0 judged alike by every run
        self._vehicle_ns = 0
        self.end_reason = ""
        vehicle.link.add_tap(self._raw_tap)

    # ------------------------------------------------------------------ time and records

    def _now_ns(self) -> int:
        """Vehicle time (ns): the newest simulation or boot time seen, never backwards."""
        v = self.vehicle
        ns = self._vehicle_ns  # called for every logged frame: plain comparisons, no max() calls
        sim_ns, boot_ms = v.sim_time_ns, v.boot_time_ms
        if sim_ns is not None and sim_ns > ns:
            ns = int(sim_ns)
        if boot_ms is not None and boot_ms * 1_000_000 > ns:
            ns = int(boot_ms) * 1_000_000
        self._vehicle_ns = ns
        return ns

    def mission_time(self, boot_s: float) -> float:
        return boot_s - (self.t0_boot_s or 0.0)

    def emit(self, record: Record, t_ns: int) -> None:
        """Log one record on its topic (serialised here, at the writer), score it, hand it to the sinks;
        the replayer parses the log back into the same records and scores them with the same metrics.

        One critical section, so a Ctrl-C cannot log a record without scoring it (or the reverse).
        """
        topic = topic_of(record)
        data = record.to_log()
        with critical:
            self.log.write(topic, data, t_ns)
            self.metrics.on(record)
        for sink in self.sinks:
            try:
                sink(record, t_ns)
            except Exception:  # noqa: BLE001 - a viewer's fault must not cost the mission
                self.sink_errors += 1

    def _raw_tap(self, frame: Any) -> None:
        self.log.write_mavlink(frame.direction, frame.data, self._now_ns())

    def event(self, kind: str, message: str, level: int = 2, **data: Any) -> None:
        t_ns = self._now_ns()
        self.emit(Event(t_ns, message, level, kind, data or None), t_ns)

    # ------------------------------------------------------------------ fixes

    def _judge_fix(self, fix: codec.Fix) -> tuple[float, TimedFix] | None:
        """The fix's mission time (s) and timing when it is a new, usable reading; otherwise logs it
        (a repeat on ``/fix/repeated``, a bad fix on ``/fix/rejected`` with the reason) and returns None."""
        timed = self.fix_clock.judge(fix)
        boot_s = timed.t_s
        t = self.mission_time(boot_s) if math.isfinite(boot_s) else self.mission_time(self._now_ns() / 1e9)
        if timed.verdict is FixVerdict.REPEAT:
            self.emit(RepeatedFix(t, fix.time_usec), self._now_ns())
            return None
        reason = timed.reason
        if fix.fix_type < 3:
            reason = f"no 3D fix (fix_type {fix.fix_type})"
        elif not (math.isfinite(fix.lat_deg) and math.isfinite(fix.lon_deg)) or abs(fix.lat_deg) > 90 \
                or abs(fix.lon_deg) > 180:
            reason = f"invalid coordinates ({fix.lat_deg}, {fix.lon_deg})"
        if reason:
            self._log_rejected(fix, t, reason)
            return None
        return t, timed

    def _accept_fix(self, fix: codec.Fix, timed: TimedFix) -> int:
        """Mark the fix accepted (its time becomes the vehicle clock's newest); its time (ns)."""
        self.fix_clock.accept(fix, timed)
        t_ns = int(timed.t_ns)  # type: ignore[arg-type]  # a NEW fix always has a time
        self._vehicle_ns = max(self._vehicle_ns, t_ns)
        return t_ns

    def _emit_fix(self, fix: codec.Fix, t_ns: int, sigma_m: float) -> None:
        """Log and score an accepted fix on ``/fix`` (σ: the receiver's ``h_acc`` or ``sigma_m``)."""
        sigma = fix.h_acc_m if fix.h_acc_m else sigma_m
        self.emit(GpsFix(t_ns, fix.lat_deg, fix.lon_deg, fix.alt_m, sigma), t_ns)

    def _log_rejected(self, fix: codec.Fix, t: float, reason: str) -> None:
        self.emit(RejectedFix(t, reason, fix.fix_type, fix.time_usec,
                              fix.lat_deg if math.isfinite(fix.lat_deg) else None,
                              fix.lon_deg if math.isfinite(fix.lon_deg) else None), self._now_ns())

    # ------------------------------------------------------------------ the run

    def prepare(self) -> dict[str, Any]:
        """Wait for the vehicle and set up; return the safety summary handed to ``on_ready``."""
        raise NotImplementedError

    def _begin(self) -> None:
        """Everything between the safety summary and the loop (mode, upload, arming)."""
        raise NotImplementedError

    def _loop(self) -> str:
        """Run until the mission ends; the end reason."""
        raise NotImplementedError

    def run(self) -> RunResult:
        """prepare → ``on_ready`` → begin → loop until it ends or Ctrl-C → finish (HOLD, summary, log closed)."""
        try:
            safety = self.prepare()
            if self.on_ready is not None:
                self.on_ready(safety)
            self._begin()
            self.end_reason = self._loop()
        except KeyboardInterrupt:
            self.end_reason = "interrupted (Ctrl-C)"
        finally:
            self._finish()
        return RunResult(self.summary(), self.end_reason, self.log_path)

    def _stop_commanding(self) -> None:
        """Before HOLD at the end: stop whatever this run sends (nothing by default)."""

    def _finish(self) -> None:
        v = self.vehicle
        try:
            self._stop_commanding()
            # HOLD is tried whenever the vehicle was last seen armed and still ours, even with the link
            # down (a flickering radio often carries the command; else hold_failed says so); never after
            # a pilot took over: the mode is then theirs
            if v.state is not None and v.armed and not v.pilot_took_over:
                try:
                    v.hold(timeout_s=5.0)
                    self.event("hold", "vehicle left in HOLD")
                except (TvpomdpError, OSError) as exc:
                    self.event("hold_failed", f"could not switch to HOLD: {exc}", level=3)
        finally:
            try:
                self.log.add_metadata("summary", {**self.summary(), "end_reason": self.end_reason})
            finally:
                self.log.close()

    def summary(self) -> dict[str, Any]:
        return self.metrics.summary()
