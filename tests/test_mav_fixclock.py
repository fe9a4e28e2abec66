"""FixClock: the time of a fix, repeats told from new readings (tvpomdp_hil.mav.fixclock)."""

from __future__ import annotations

import math

from tvpomdp_hil.mav.codec import Fix
from tvpomdp_hil.mav.fixclock import FixClock, FixVerdict, TimeSource


def fix(time_usec: int, lat: float = 47.0, *, boot_ms: int | None = None, arrival_ms: int | None = None) -> Fix:
    return Fix(time_usec, lat, 8.0, 400.0, 3, 0.7, 10, 1.0, 0.5, time_boot_ms=boot_ms, arrival_boot_ms=arrival_ms)


def run(clock: FixClock, f: Fix) -> FixVerdict:
    timed = clock.judge(f)
    if timed.verdict is FixVerdict.NEW:
        clock.accept(f, timed)
    return timed.verdict


def test_ardupilot_style_repeat_is_a_repeat_and_backwards_is_rejected():
    c = FixClock()
    assert run(c, fix(44_435_000)) is FixVerdict.NEW
    assert c.judge(fix(44_435_000)).verdict is FixVerdict.REPEAT  # same reading streamed again
    assert run(c, fix(44_635_000, 47.00001)) is FixVerdict.NEW
    back = c.judge(fix(44_435_000))
    assert back.verdict is FixVerdict.REJECT and "time went backwards (44.435 s after 44.635 s)" in back.reason
    other = c.judge(fix(44_635_000, 47.1))
    assert other.verdict is FixVerdict.REJECT and "another position" in other.reason
    assert c.last_t_ns == 44_635_000_000


def test_px4_style_zero_time_uses_the_boot_clock_then_the_arrival():
    c = FixClock()
    first = c.judge(fix(0, boot_ms=11_256, arrival_ms=11_260))
    assert first.verdict is FixVerdict.NEW and first.source is TimeSource.TIME_BOOT_MS and first.t_ns == 11_256_000_000
    c.accept(fix(0, boot_ms=11_256, arrival_ms=11_260), first)
    # the boot clock has not moved since (no newer ATTITUDE): the arrival on the vehicle clock times it
    second = c.judge(fix(0, 47.00002, boot_ms=11_256, arrival_ms=11_380))
    assert second.verdict is FixVerdict.NEW and second.source is TimeSource.ARRIVAL
    assert second.t_s == 11.38
    c.accept(fix(0, 47.00002, boot_ms=11_256, arrival_ms=11_380), second)
    # the same reading again (identical in every field) is a repeat
    assert c.judge(fix(0, 47.00002, boot_ms=11_500, arrival_ms=11_501)).verdict is FixVerdict.REPEAT
    stuck = c.judge(fix(0, 47.00003, boot_ms=11_300, arrival_ms=11_380))
    assert stuck.verdict is FixVerdict.REJECT and "has not advanced" in stuck.reason and math.isnan(stuck.t_s)


def test_zero_time_without_any_vehicle_clock_is_rejected():
    c = FixClock()
    r = c.judge(fix(0))
    assert r.verdict is FixVerdict.REJECT and r.reason == "no timestamp (time_usec 0) and no vehicle clock yet"

