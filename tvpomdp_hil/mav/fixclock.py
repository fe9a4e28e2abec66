"""Which clock a GPS fix is on, and whether it is a new reading or a repeat of the last one.

Autopilots do not all stamp GPS_RAW_INT the same way (measured, ``shared/reference``):

- ArduPilot Rover stamps ``time_usec`` with the boot time of the receiver's last reading. Its
  simulated u-blox updates at 5 Hz, so a GPS_RAW_INT stream asked for at 10 Hz carries each reading
  twice with the same ``time_usec``. The second copy is a **repeat**: dropped and counted, never fed
  to the estimator twice, never called a bad fix.
- PX4 (SIH) sends ``time_usec = 0`` on every frame but fills ``time_boot_ms`` of ATTITUDE /
  GLOBAL_POSITION_INT / SYSTEM_TIME.

The time of a fix, in seconds of the vehicle's boot clock, is the first of these that exists and
is later than the last accepted fix:

1. ``time_usec`` when it is non-zero (source ``time_usec``);
2. the ``time_boot_ms`` of the newest message that carried one before the fix (source
   ``time_boot_ms``; PX4 sends ATTITUDE at ~95 Hz, so it is within ~10 ms of the fix);
3. the fix's arrival mapped onto the vehicle clock: that newest boot time plus the time since it
   arrived, or the lockstep simulation time (source ``arrival``; see
   :attr:`~tvpomdp_hil.mav.codec.Fix.arrival_boot_ms`).

A fix with none of them is rejected ("no timestamp"). A fix whose ``time_usec`` is not later than
the last accepted one is a repeat when its position is the same, and rejected otherwise ("time
went backwards", or the same timestamp with another position). With ``time_usec = 0`` a repeat is
a fix identical in position, altitude, velocity and course to the last accepted one.

Pure: no clock is read here; the vehicle facade stamps the fix, :class:`FixClock` only compares.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from .codec import Fix


class FixVerdict(StrEnum):
    NEW = "new"
    """A new reading: goes on to the fix checks and the estimator."""
    REPEAT = "repeat"
    """The same reading as the last accepted fix, sent again: dropped and counted."""
    REJECT = "reject"
    """Its time cannot be placed after the last accepted fix: rejected with ``reason``."""


class TimeSource(StrEnum):
    TIME_USEC = "time_usec"
    TIME_BOOT_MS = "time_boot_ms"
    ARRIVAL = "arrival"


@dataclass(frozen=True, slots=True)
class TimedFix:
    """A fix placed on the vehicle clock: ``t_ns`` since the vehicle booted (None if unknown)."""

    verdict: FixVerdict
    t_ns: int | None
    source: TimeSource | None = None
    reason: str = ""

    @property
    def t_s(self) -> float:
        """The fix time in seconds (nan if unknown)."""
        return float("nan") if self.t_ns is None else self.t_ns / 1e9


def _reading(fix: Fix) -> tuple[object, ...]:
    """What identifies one reading of the receiver apart from its timestamp."""
    return (fix.lat_deg, fix.lon_deg, fix.alt_m, fix.fix_type, fix.ground_speed_mps, fix.course_rad, fix.eph)


class FixClock:
    """Places each fix on the vehicle's boot clock and tells repeats from new readings (module doc).

    Call :meth:`judge` for every fix and :meth:`accept` for the ones the caller goes on to use; the
    comparison is always against the last accepted fix.
    """

    def __init__(self) -> None:
        self.last_t_ns: int | None = None
        self._last_usec: int | None = None
        self._last_reading: tuple[object, ...] | None = None

    def judge(self, fix: Fix) -> TimedFix:
        reading = _reading(fix)
        last = self.last_t_ns
        if fix.time_usec > 0:
            t = fix.time_usec * 1000
            if last is None or t > last:
                return TimedFix(FixVerdict.NEW, t, TimeSource.TIME_USEC)
            if fix.time_usec == self._last_usec:
                if reading == self._last_reading:
                    return TimedFix(FixVerdict.REPEAT, t, TimeSource.TIME_USEC)
                return TimedFix(FixVerdict.REJECT, t, TimeSource.TIME_USEC,
                                f"same timestamp as the previous fix ({t / 1e9:.3f} s) but another position")
            return TimedFix(FixVerdict.REJECT, t, TimeSource.TIME_USEC,
                            f"time went backwards ({t / 1e9:.3f} s after {last / 1e9:.3f} s)")
        if self._last_usec == 0 and reading == self._last_reading:
            return TimedFix(FixVerdict.REPEAT, last)
        for source, ms in ((TimeSource.TIME_BOOT_MS, fix.time_boot_ms), (TimeSource.ARRIVAL, fix.arrival_boot_ms)):
            if ms is not None and ms > 0 and (last is None or ms * 1_000_000 > last):
                return TimedFix(FixVerdict.NEW, ms * 1_000_000, source)
        if fix.time_boot_ms is None and fix.arrival_boot_ms is None:
            return TimedFix(FixVerdict.REJECT, None, None, "no timestamp (time_usec 0) and no vehicle clock yet")
        return TimedFix(FixVerdict.REJECT, None, None,
                        "no timestamp (time_usec 0) and the vehicle clock has not advanced since the last fix")

    def accept(self, fix: Fix, timed: TimedFix) -> None:
        """``fix`` (judged as ``timed``) was used: later fixes are compared with it."""
        self.last_t_ns = timed.t_ns
        self._last_usec = fix.time_usec
        self._last_reading = _reading(fix)
