"""Mission files: QGroundControl ``.plan`` (JSON) and ``QGC WPL 110`` ``.waypoints`` (text).

Both are read into a :class:`~tvpomdp_hil.missions.Mission` in the local ENU frame of a geodetic
origin (the vehicle's home), and the built-in missions can be written out in either format to
upload to a real autopilot or to inspect in a ground station. Only plain ``MAV_CMD_NAV_WAYPOINT``
items (16) carry positions here; other commands are skipped, and any malformed line or item is a
:class:`~tvpomdp_hil.errors.ConfigError` naming the file and the item.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .geodesy import GeoOrigin
from .missions import Mission

NAV_WAYPOINT = 16
FRAME_GLOBAL = 0
FRAME_GLOBAL_RELATIVE_ALT = 3


def load_mission_file(path: str | Path, origin: GeoOrigin, corridor_width_m: float | None = None) -> Mission:
    """Read a ``.plan`` or ``.waypoints`` file; with ``corridor_width_m`` the track becomes ``H_safe``."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("mission file not found", source=str(p)) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read mission file ({e})", source=str(p)) from None
    if text.lstrip().startswith("QGC WPL"):
        latlon = _parse_wpl(text, str(p))
    else:
        latlon = _parse_plan(text, str(p))
    if not latlon:
        raise ConfigError("mission has no NAV_WAYPOINT items", source=str(p))
    wps = np.array([origin.to_enu(lat, lon)[:2] for lat, lon in latlon])
    if corridor_width_m is None:
        return Mission("track", wps, np.zeros(2))
    center = np.vstack([np.zeros(2), wps])
    return Mission("corridor", wps, np.zeros(2), center, corridor_width_m / 2.0)


def _coord(value: object, what: str, source: str, lo: float, hi: float) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"{what} is not a number: {value!r}", source=source) from None
    if not math.isfinite(x) or not lo <= x <= hi:
        raise ConfigError(f"{what} out of range [{lo}, {hi}]: {value!r}", source=source)
    return x


def _parse_wpl(text: str, source: str) -> list[tuple[float, float]]:
    lines = text.splitlines()
    header = lines[0].split()
    if header[:3] != ["QGC", "WPL", "110"]:
        raise ConfigError(f"unsupported header {lines[0]!r} (expected 'QGC WPL 110')", source=source)
    out: list[tuple[float, float]] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cols = line.split("\t") if "\t" in line else line.split()
        if len(cols) != 12:
            raise ConfigError(f"line {n}: expected 12 columns, got {len(cols)}", source=source)
        try:
            index, command = int(cols[0]), int(cols[3])
        except ValueError:
            raise ConfigError(f"line {n}: index and command must be integers", source=source) from None
        if index == 0 or command != NAV_WAYPOINT:
            continue  # index 0 is home (ArduPilot convention); non-position commands are skipped
        lat = _coord(cols[8], f"line {n}: latitude", source, -90, 90)
        lon = _coord(cols[9], f"line {n}: longitude", source, -180, 180)
        out.append((lat, lon))
    return out


def _parse_plan(text: str, source: str) -> list[tuple[float, float]]:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"not a QGC .plan (invalid JSON: {e})", source=source) from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise ConfigError('not a QGC .plan (no "fileType": "Plan")', source=source)
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise ConfigError(f"mission must be an object, got {type(mission).__name__}", source=source)
    items = mission.get("items")
    if not isinstance(items, list):
        raise ConfigError("mission.items missing or not a list", source=source)
    out: list[tuple[float, float]] = []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise ConfigError(f"mission.items[{i}] is not an object", source=source)
        if item.get("type") != "SimpleItem":
            raise ConfigError(f"mission.items[{i}]: only SimpleItem is supported, got {item.get('type')!r}", source=source)
        if item.get("command") != NAV_WAYPOINT:
            continue
        params = item.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise ConfigError(f"mission.items[{i}].params must be 7 values", source=source)
        lat = _coord(params[4], f"mission.items[{i}] latitude", source, -90, 90)
        lon = _coord(params[5], f"mission.items[{i}] longitude", source, -180, 180)
        out.append((lat, lon))
    return out


def mission_latlon(mission: Mission, origin: GeoOrigin) -> list[tuple[float, float]]:
    return [origin.to_geodetic(float(e), float(n))[:2] for e, n in mission.waypoints]


def write_wpl(path: str | Path, mission: Mission, origin: GeoOrigin, alt_m: float = 0.0) -> None:
    """Write ``QGC WPL 110`` with home at index 0 (ArduPilot's convention)."""
    rows = [f"0\t1\t{FRAME_GLOBAL}\t{NAV_WAYPOINT}\t0\t0\t0\t0\t{origin.lat_deg:.8f}\t{origin.lon_deg:.8f}\t{origin.alt_m:.3f}\t1"]
    for i, (lat, lon) in enumerate(mission_latlon(mission, origin), start=1):
        rows.append(f"{i}\t0\t{FRAME_GLOBAL_RELATIVE_ALT}\t{NAV_WAYPOINT}\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t{alt_m:.3f}\t1")
    Path(path).write_text("QGC WPL 110\n" + "\n".join(rows) + "\n", encoding="utf-8")


def write_plan(path: str | Path, mission: Mission, origin: GeoOrigin, vehicle_type: int = 10, alt_m: float = 0.0) -> None:
    """Write a QGroundControl ``.plan`` with one SimpleItem NAV_WAYPOINT per waypoint."""
    items = [
        {
            "type": "SimpleItem",
            "command": NAV_WAYPOINT,
            "frame": FRAME_GLOBAL_RELATIVE_ALT,
            "params": [0, 0, 0, None, lat, lon, alt_m],
            "autoContinue": True,
            "doJumpId": i,
        }
        for i, (lat, lon) in enumerate(mission_latlon(mission, origin), start=1)
    ]
    doc = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "tvpomdp-hil",
        "mission": {
            "version": 2,
            "firmwareType": 3,
            "vehicleType": vehicle_type,
            "cruiseSpeed": 2,
            "hoverSpeed": 2,
            "plannedHomePosition": [origin.lat_deg, origin.lon_deg, origin.alt_m],
            "items": items,
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }
    Path(path).write_text(json.dumps(doc, indent=2), encoding="utf-8")
