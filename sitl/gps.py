"""The simulated GPS receiver: raw fixes with i.i.d. Gaussian noise, plus injected faults.

Each fix is the true position plus N(0, σ²) per horizontal axis (σ = SIM_GPS1_HSIGMA, from the
scenario), the true ground velocity plus N(0, σ_v²) per axis (σ_v = SIM_GPS1_VERR_X/Y), fix_type 6
(RTK fixed, as ArduPilot's SITL reports) with 10 satellites. Faults, by simulated boot time:

- dropout (SIM_GPS_DROP_*): no fix (type 0 messages, or no messages at all);
- glitch (SIM_GPS_GLT_*): the reported position jumps by (N, E) metres for the window;
- bad fixes (SIM_GPS_BAD_*): lat/lon INT32_MAX and eph/epv/vel/cog UINT16_MAX (MAVLink's "unknown"),
  fix_type 2, a timestamp that goes
  backwards by 1 s, or fix_type 0 with coordinates — things a controller must reject.

Pure apart from the generator passed in; a fix's noise is drawn whatever the fault, so faults never
shift the noise stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .geo import LocalFrame

INT32_MAX = 2**31 - 1
BAD_INVALID_LATLON, BAD_FIX2D, BAD_TIME_BACK, BAD_NOFIX = 1, 2, 3, 4


@dataclass(frozen=True, slots=True)
class GpsFaults:
    """Fault windows in simulated seconds since boot; any number of each (a duration of 0 is off).

    ``drops``: (start, duration, silent); ``glitches``: (start, duration, north m, east m);
    ``bads``: (start, duration, kind); plus ArduPilot's static offsets in degrees and a random
    percentage of bad fixes of kind ``bad_kind``."""

    enabled: bool = True
    drops: tuple[tuple[float, float, bool], ...] = ()
    glitches: tuple[tuple[float, float, float, float], ...] = ()
    bads: tuple[tuple[float, float, int], ...] = ()
    glitch_lat_deg: float = 0.0  # SIM_GPS1_GLTCH_X/Y
    glitch_lon_deg: float = 0.0
    bad_kind: int = BAD_INVALID_LATLON
    bad_pct: float = 0.0


def _in(t: float, start: float, dur: float) -> bool:
    return dur > 0.0 and start <= t < start + dur


@dataclass(frozen=True, slots=True)
class GpsFix:
    """One GPS_RAW_INT worth of data; ``usable`` says whether the autopilot's filter fuses it and
    ``north_m``/``east_m`` is the reported position in the local frame."""

    time_us: int
    fix_type: int
    lat_e7: int
    lon_e7: int
    alt_mm: int
    eph: int
    epv: int
    vel_cms: int
    cog_cdeg: int
    satellites: int
    h_acc_mm: int
    v_acc_mm: int
    vel_acc_mm: int
    north_m: float
    east_m: float
    vn_mps: float
    ve_mps: float
    usable: bool
    send: bool = True


def sample_fix(
    rng: np.random.Generator,
    t_us: int,
    north_m: float,
    east_m: float,
    down_m: float,
    vn_mps: float,
    ve_mps: float,
    frame: LocalFrame,
    sigma_m: float,
    vel_sigma_mps: float,
    faults: GpsFaults,
    last_time_us: int,
) -> GpsFix:
    """A raw fix at boot time ``t_us`` of the true state given (NED metres, m/s)."""
    z = rng.standard_normal(4)
    t = t_us * 1e-6
    n = north_m + sigma_m * float(z[0])
    e = east_m + sigma_m * float(z[1])
    vn = vn_mps + vel_sigma_mps * float(z[2])
    ve = ve_mps + vel_sigma_mps * float(z[3])
    bad_draw = float(rng.random())
    for g0, gd, gn, ge in faults.glitches:
        if _in(t, g0, gd):
            n += gn
            e += ge
    lat, lon, alt = frame.to_geodetic(n, e, down_m)
    lat += faults.glitch_lat_deg
    lon += faults.glitch_lon_deg
    speed = math.hypot(vn, ve)
    cog = math.degrees(math.atan2(ve, vn)) % 360.0 if speed > 0.01 else 0.0
    h_acc = max(int(round(sigma_m * 1000.0)), 1)
    eph = max(int(round(sigma_m * 80.0)), 1) if sigma_m > 0 else 121
    fix = GpsFix(
        t_us, 6, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)), eph, 200,
        int(round(speed * 100.0)), int(round(cog * 100.0)) % 36000, 10, h_acc, 300,
        int(round(vel_sigma_mps * 1000.0)), n, e, vn, ve, True,
    )
    if not faults.enabled:
        return _no_fix(t_us, send=False)
    for d0, dd, silent in faults.drops:
        if _in(t, d0, dd):
            return _no_fix(t_us, send=not silent)
    for b0, bd, kind in faults.bads:
        if _in(t, b0, bd):
            return _bad(fix, kind, last_time_us)
    if bad_draw * 100.0 < faults.bad_pct:
        return _bad(fix, faults.bad_kind, last_time_us)
    return fix


def _no_fix(t_us: int, send: bool) -> GpsFix:
    return GpsFix(t_us, 1, 0, 0, 0, 65535, 65535, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, False, send)


def _bad(fix: GpsFix, kind: int, last_time_us: int) -> GpsFix:
    if kind == BAD_INVALID_LATLON:
        # every field at MAVLink's "unknown" value
        return replace(fix, lat_e7=INT32_MAX, lon_e7=INT32_MAX, eph=65535, epv=65535, vel_cms=65535, cog_cdeg=65535,
                       satellites=255, usable=False)
    if kind == BAD_FIX2D:
        return replace(fix, fix_type=2, satellites=4, eph=450, usable=False)
    if kind == BAD_TIME_BACK:
        return replace(fix, time_us=max(0, last_time_us - 1_000_000), usable=False)
    return replace(fix, fix_type=0, satellites=0, usable=False)
