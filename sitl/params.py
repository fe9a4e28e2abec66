"""The autopilot's parameter table: ArduPilot Rover's own set plus the emulator's extra ``SIM_*``.

Order, names, default values and types of the first 1235 entries are those of ArduPilot Rover
4.7.0-dev (see :mod:`sitl._rover_params`); the entries the emulator adds (``GUID_TIMEOUT`` from newer
Rover master, and the disturbance, GPS-fault and link-fault ``SIM_*`` parameters) follow them, so
``param_count`` is 1235 + :data:`EXTRA_PARAMS`. Values are stored as ArduPilot stores them: integer
types are rounded and saturated to the type's range, and PARAM_VALUE carries them C-cast to float.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from ._rover_params import BOAT_OVERRIDES, ROVER_PARAMS

INT8, INT16, INT32, REAL32 = 2, 4, 6, 9
_INT_RANGE = {1: (0, 255), 2: (-128, 127), 3: (0, 65535), 4: (-32768, 32767), 6: (-(2**31), 2**31 - 1)}


@dataclass(frozen=True)
class ExtraParam:
    name: str
    default: float
    ptype: int
    doc: str


# Parameters the real 4.7.0-dev build does not have. Time windows are in simulated seconds since boot;
# a window is off while its duration is 0. Percentages are per frame (MAVLink packet).
EXTRA_PARAMS: tuple[ExtraParam, ...] = (
    ExtraParam("GUID_TIMEOUT", 3.0, REAL32, "guided velocity/heading/rate target timeout, s (Rover master)"),
    ExtraParam("SIM_DIST_ENABLE", 1, INT8, "1: realise the scenario's course-deviation disturbance"),
    ExtraParam("SIM_DIST_PERIOD", 10.0, REAL32, "disturbance period, s (one draw per period)"),
    ExtraParam("SIM_DIST_SIGMA", 10.0, REAL32, "deviation sigma, deg"),
    ExtraParam("SIM_DIST_CLIP", 10.0, REAL32, "deviation clip, deg"),
    ExtraParam("SIM_DIST_T_OVR", -1.0, REAL32, "override T_t with this constant when in [0,1]; <0 uses the schedule"),
    ExtraParam("SIM_GPS1_HSIGMA", 1.5, REAL32, "horizontal GPS noise sigma per axis, m"),
    ExtraParam("SIM_GPS_DROP_T", 0.0, REAL32, "GPS dropout start, s"),
    ExtraParam("SIM_GPS_DROP_D", 0.0, REAL32, "GPS dropout duration, s"),
    ExtraParam("SIM_GPS_DROP_TYP", 0, INT8, "0: GPS_RAW_INT keeps coming with fix_type 0; 1: no GPS_RAW_INT at all"),
    ExtraParam("SIM_GPS_GLT_T", 0.0, REAL32, "GPS glitch (position jump) start, s"),
    ExtraParam("SIM_GPS_GLT_D", 0.0, REAL32, "GPS glitch duration, s"),
    ExtraParam("SIM_GPS_GLT_N", 0.0, REAL32, "GPS glitch jump north, m"),
    ExtraParam("SIM_GPS_GLT_E", 0.0, REAL32, "GPS glitch jump east, m"),
    ExtraParam("SIM_GPS_BAD_T", 0.0, REAL32, "bad-fix window start, s"),
    ExtraParam("SIM_GPS_BAD_D", 0.0, REAL32, "bad-fix window duration, s"),
    ExtraParam("SIM_GPS_BAD_KIND", 1, INT8, "bad fix: 1 lat/lon INT32_MAX, 2 fix_type 2, 3 time backwards, 4 fix_type 0"),
    ExtraParam("SIM_GPS_BAD_PCT", 0.0, REAL32, "percent of fixes made bad (kind SIM_GPS_BAD_KIND) outside the window"),
    ExtraParam("SIM_MAV_LOSS_OUT", 0.0, REAL32, "percent of outgoing frames dropped"),
    ExtraParam("SIM_MAV_LOSS_IN", 0.0, REAL32, "percent of incoming frames dropped"),
    ExtraParam("SIM_MAV_LAT_MS", 0, INT32, "added one-way latency each direction, ms of sim time"),
    ExtraParam("SIM_MAV_JIT_MS", 0, INT32, "uniform extra latency 0..JIT each direction, ms of sim time"),
    ExtraParam("SIM_MAV_DUP_PCT", 0.0, REAL32, "percent of outgoing frames sent twice"),
    ExtraParam("SIM_MAV_CORR_PCT", 0.0, REAL32, "percent of outgoing frames with one byte flipped"),
    ExtraParam("SIM_MAV_OUTAGE_T", 0.0, REAL32, "link outage start (both directions), s"),
    ExtraParam("SIM_MAV_OUTAGE_D", 0.0, REAL32, "link outage duration, s"),
)

Listener = Callable[[str, float], None]


def to_stored(value: float, ptype: int) -> float:
    """The value as the autopilot stores it for its type (ints rounded and saturated)."""
    if ptype in _INT_RANGE:
        lo, hi = _INT_RANGE[ptype]
        if not math.isfinite(value):
            return float(lo if value < 0 else hi) if not math.isnan(value) else 0.0
        return float(min(max(int(round(value)), lo), hi))
    # REAL32: round to single precision like the firmware's float storage
    return struct.unpack("<f", struct.pack("<f", value))[0] if math.isfinite(value) else value


class ParamStore:
    """Ordered parameter table with index/name lookup; set values are typed and listeners notified."""

    def __init__(self, rows: Iterable[tuple[str, float, int]]) -> None:
        self.names: list[str] = []
        self.types: dict[str, int] = {}
        self.values: dict[str, float] = {}
        self.index: dict[str, int] = {}
        for name, value, ptype in rows:
            self.index[name] = len(self.names)
            self.names.append(name)
            self.types[name] = ptype
            self.values[name] = to_stored(value, ptype)
        self._listeners: list[Listener] = []

    def __len__(self) -> int:
        return len(self.names)

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def get(self, name: str, default: float = 0.0) -> float:
        return self.values.get(name, default)

    def subscribe(self, fn: Listener) -> None:
        self._listeners.append(fn)

    def set(self, name: str, value: float) -> bool:
        """Set ``name``; unknown names are ignored (returns False), as ArduPilot does."""
        if name not in self.values:
            return False
        self.values[name] = to_stored(float(value), self.types[name])
        for fn in self._listeners:
            fn(name, self.values[name])
        return True

    def at(self, index: int) -> tuple[str, float, int] | None:
        if 0 <= index < len(self.names):
            n = self.names[index]
            return n, self.values[n], self.types[n]
        return None


def rover_param_rows(frame: str, overrides: dict[str, float] | None = None) -> list[tuple[str, float, int]]:
    """Rover's table for ``frame`` ('boat' or 'rover') plus :data:`EXTRA_PARAMS`, then ``overrides``."""
    rows = [(n, v, t) for n, v, t in ROVER_PARAMS]
    if frame == "boat":
        rows = [(n, BOAT_OVERRIDES.get(n, v), t) for n, v, t in rows]
    rows += [(p.name, float(p.default), p.ptype) for p in EXTRA_PARAMS]
    if overrides:
        rows = [(n, overrides.get(n, v), t) for n, v, t in rows]
    return rows


def make_param_store(frame: str, overrides: dict[str, float] | None = None) -> ParamStore:
    store = ParamStore(rover_param_rows(frame, overrides))
    if overrides:
        unknown = sorted(set(overrides) - set(store.values))
        if unknown:
            raise KeyError(f"unknown parameter(s): {', '.join(unknown)}")
    return store
