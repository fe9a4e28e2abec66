"""JSON schemas of the run log (schema encoding ``jsonschema``, message encoding ``json``).

Foxglove well-known names are used where one fits so its panels work: ``foxglove.LocationFix``
(Map panel) for fixes and ground truth, ``foxglove.Log`` (Log panel) for STATUSTEXT and events.
Those two schemas are written here from Foxglove's documented field lists. Everything else uses our
own ``tvpomdp.*`` schemas: they name the fields the loop is expected to write and allow extra ones,
so the loop can add detail without a schema change.

Helpers build messages in the right shape: :func:`stamp`, :func:`location_fix`, :func:`log_entry` (defined
with the records that serialise to them, :mod:`tvpomdp_hil.records`), :func:`location_fix_from`.
"""

from __future__ import annotations

from typing import Any

# the message shapes are built where the records serialise to them (tvpomdp_hil.records); re-exported here
from tvpomdp_hil.records import (  # noqa: F401
    COVARIANCE_APPROXIMATED,
    COVARIANCE_DIAGONAL_KNOWN,
    COVARIANCE_KNOWN,
    COVARIANCE_UNKNOWN,
    LOG_DEBUG,
    LOG_ERROR,
    LOG_FATAL,
    LOG_INFO,
    LOG_UNKNOWN,
    LOG_WARNING,
    location_fix,
    log_entry,
    stamp,
)

# --------------------------------------------------------------------------- shared pieces
_TIME = {
    "type": "object",
    "title": "time",
    "description": "Timestamp of the message",
    "properties": {
        "sec": {"type": "integer", "minimum": 0, "description": "whole seconds"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999, "description": "nanoseconds"},
    },
    "required": ["sec", "nsec"],
}
_NUMBER_OR_NULL = {"type": ["number", "null"]}


LOCATION_FIX = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string", "description": "Frame for the sensor"},
        "latitude": {"type": "number", "description": "Latitude in degrees"},
        "longitude": {"type": "number", "description": "Longitude in degrees"},
        "altitude": {"type": "number", "description": "Altitude in metres"},
        "position_covariance": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 9,
            "maxItems": 9,
            "description": "Position covariance (m²), row-major, east-north-up",
        },
        "position_covariance_type": {
            "type": "integer",
            "enum": [COVARIANCE_UNKNOWN, COVARIANCE_APPROXIMATED, COVARIANCE_DIAGONAL_KNOWN, COVARIANCE_KNOWN],
            "description": "0 UNKNOWN, 1 APPROXIMATED, 2 DIAGONAL_KNOWN, 3 KNOWN",
        },
        "color": {
            "type": "object",
            "properties": {k: {"type": "number", "minimum": 0, "maximum": 1} for k in ("r", "g", "b", "a")},
            "description": "Optional display colour",
        },
    },
    "required": [
        "timestamp", "frame_id", "latitude", "longitude", "altitude", "position_covariance",
        "position_covariance_type",
    ],
}

LOG = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {
            "type": "integer",
            "enum": [LOG_UNKNOWN, LOG_DEBUG, LOG_INFO, LOG_WARNING, LOG_ERROR, LOG_FATAL],
            "description": "0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL",
        },
        "message": {"type": "string"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
        "kind": {"type": "string", "description": "(tvpomdp) event kind, e.g. link_lost"},
        "data": {"type": "object", "description": "(tvpomdp) structured event details"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}


def _own(title: str, description: str, properties: dict[str, Any], required: list[str] | None = None) -> dict:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": {"timestamp": _TIME, **properties},
        "required": required or [],
    }


REJECTED_FIX = _own(
    "tvpomdp.RejectedFix",
    "A GNSS fix the controller refused to feed to the estimator",
    {
        "latitude": _NUMBER_OR_NULL,
        "longitude": _NUMBER_OR_NULL,
        "altitude": _NUMBER_OR_NULL,
        "fix_type": {"type": "integer"},
        "reason": {"type": "string", "description": "nan | no_3d_fix | jump | time_backwards | ..."},
    },
    ["reason"],
)
TRUTH_T = _own(
    "tvpomdp.TruthT",
    "True transition probability T_t as sent by the simulator",
    {"t_s": {"type": "number", "description": "scenario time, s"}, "T": {"type": "number", "minimum": 0, "maximum": 1}},
    ["T"],
)
ESTIMATE = _own(
    "tvpomdp.Estimate",
    "The estimator's T-hat and the evidence weights behind it",
    {
        "t_s": {"type": "number"},
        "estimator": {"type": "string"},
        "T_hat": {"type": "number", "minimum": 0, "maximum": 1},
        "z": {"type": ["number", "null"], "description": "evidence of the newest step"},
        "weights": {"type": "array", "items": {"type": "number"}},
    },
    ["T_hat"],
)
BELIEF = _own(
    "tvpomdp.Belief",
    "Summary of the belief over grid states",
    {
        "t_s": {"type": "number"},
        "entropy": {"type": "number"},
        "map_state": {"type": ["integer", "null"]},
        "map_probability": {"type": "number"},
        "mean_east_m": {"type": "number"},
        "mean_north_m": {"type": "number"},
    },
)
DECISION = _own(
    "tvpomdp.Decision",
    "One planning decision",
    {
        "t_s": {"type": "number"},
        "step": {"type": "integer"},
        "action": {"type": ["integer", "string", "array", "object"]},
        "value": {"type": ["number", "null"]},
        "latency_ms": {"type": "number", "description": "fix arrival to setpoint send, ms"},
        "waypoint_index": {"type": "integer"},
        "reward": {"type": "number"},
    },
)
SETPOINT = _own(
    "tvpomdp.Setpoint",
    "A setpoint sent to the autopilot",
    {
        "heading_rad": {"type": "number", "description": "course, rad clockwise from north"},
        "speed_mps": {"type": "number"},
        "sent": {"type": "boolean", "description": "false if commanding was not allowed"},
    },
    ["heading_rad", "speed_mps"],
)
GENERIC = {"title": "tvpomdp.Record", "type": "object"}

SCHEMAS: dict[str, dict] = {
    s["title"]: s for s in (LOCATION_FIX, LOG, REJECTED_FIX, TRUTH_T, ESTIMATE, BELIEF, DECISION, SETPOINT, GENERIC)
}

# Default schema per topic (others fall back to tvpomdp.Record unless the writer is told).
TOPIC_SCHEMA: dict[str, str] = {
    "/fix": "foxglove.LocationFix",
    "/truth/position": "foxglove.LocationFix",
    "/fix/rejected": "tvpomdp.RejectedFix",
    "/truth/T": "tvpomdp.TruthT",
    "/estimate": "tvpomdp.Estimate",
    "/belief": "tvpomdp.Belief",
    "/decision": "tvpomdp.Decision",
    "/setpoint": "tvpomdp.Setpoint",
    "/event": "foxglove.Log",
    "/statustext": "foxglove.Log",
}


# --------------------------------------------------------------------------- message helpers
def location_fix_from(fix: Any, t_ns: int, *, frame_id: str = "gps") -> dict[str, Any]:
    """``foxglove.LocationFix`` from any object with ``lat_deg``, ``lon_deg``, ``alt_m`` (and optional
    ``h_acc_m``/``v_acc_m`` 1-σ accuracies), e.g. :class:`tvpomdp_hil.mav.codec.Fix`."""
    return location_fix(t_ns, fix.lat_deg, fix.lon_deg, fix.alt_m, h_sigma_m=getattr(fix, "h_acc_m", None),
                        v_sigma_m=getattr(fix, "v_acc_m", None), frame_id=frame_id)


def log_level_from_mav_severity(severity: int) -> int:
    """MAV_SEVERITY (0 EMERGENCY .. 7 DEBUG) → Foxglove Log level."""
    if severity <= 1:
        return LOG_FATAL
    if severity <= 3:
        return LOG_ERROR
    if severity == 4:
        return LOG_WARNING
    if severity <= 6:
        return LOG_INFO
    return LOG_DEBUG
