"""JSON schemas of the run log (schema encoding ``jsonschema``, message encoding ``json``).

Foxglove well-known names are used where one fits so its panels work: ``foxglove.LocationFix``
(Map panel) for fixes and ground truth, ``foxglove.Log`` (Log panel) for STATUSTEXT and events.
Those two schemas are written here from Foxglove's documented field lists. Every other JSON topic has
its own ``tvpomdp.*`` schema, which lists exactly the fields its record type writes
(:mod:`tvpomdp_hil.records`; ``tests/test_records.py`` checks them against each other).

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


def _own(title: str, description: str, properties: dict[str, Any], required: list[str]) -> dict:
    """One of our schemas: exactly the fields its record type writes (:mod:`tvpomdp_hil.records`), no
    others; the message's time is the MCAP log time, not a field."""
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
        "additionalProperties": False,
    }


def _num(description: str, **limits: float) -> dict[str, Any]:
    # non-finite floats are logged as null (writer.encode_json), so every float field may be null
    return {"type": ["number", "null"], "description": description, **limits}


def _int(description: str, *, nullable: bool = False) -> dict[str, Any]:
    return {"type": ["integer", "null"] if nullable else "integer", "description": description}


_T_S = _num("mission time, s (from arming)")

REJECTED_FIX = _own(
    "tvpomdp.RejectedFix",
    "A GNSS fix the controller refused to feed to the estimator",
    {
        "t_s": _T_S,
        "reason": {"type": "string", "description": "why, e.g. no 3D fix (fix_type 2), jump, time going backwards"},
        "fix_type": _int("GPS_RAW_INT fix_type", nullable=True),
        "time_usec": _int("the fix's own time, us (GPS_RAW_INT time_usec)", nullable=True),
        "latitude": _num("deg; null when not finite"),
        "longitude": _num("deg; null when not finite"),
    },
    ["t_s", "reason"],
)
REPEATED_FIX = _own(
    "tvpomdp.RepeatedFix",
    "A GPS reading sent again with the same time_usec: dropped, counted, never fed twice",
    {"t_s": _T_S, "time_usec": _int("the repeated reading's time_usec, us", nullable=True)},
    ["t_s", "time_usec"],
)
TRACK = _own(
    "tvpomdp.Track",
    "The filtered position after an accepted fix (on an AUTO run the autopilot's own)",
    {"t_s": _T_S, "east_m": _num("ENU east of home, m"), "north_m": _num("ENU north of home, m")},
    ["t_s", "east_m", "north_m"],
)
TRUTH_T = _own(
    "tvpomdp.TruthT",
    "True transition probability T_t as sent by the simulator",
    {"t_s": _T_S, "T": _num("probability of the nominal transition", minimum=0, maximum=1)},
    ["t_s", "T"],
)
TRUTH_DEVIATION = _own(
    "tvpomdp.TruthDeviation",
    "The simulator's course deviation of the current disturbance period (0 when nominal)",
    {"t_s": _T_S, "deviation_deg": _num("course rotation, deg")},
    ["t_s", "deviation_deg"],
)
ESTIMATE = _own(
    "tvpomdp.Estimate",
    "The estimator's T-hat after a decision step, and the evidence of that step",
    {
        "t_s": _T_S,
        "T_hat": _num("estimated T_t", minimum=0, maximum=1),
        "estimator": {"type": "string", "description": "estimator name, e.g. mpse"},
        "step_start_s": _num("mission time the step began, s (absent at the first decision)"),
        "likelihood": {"type": "array", "items": _num("likelihood density"), "maxItems": 2,
                       "description": "[nominal, deviated] likelihood of the step's course residual"},
        "z": _num("evidence l_nom / (l_nom + l_dev)", minimum=0, maximum=1),
        "residual_deg": _num("fitted course minus commanded course, deg"),
        "sigma_deg": _num("standard deviation of the fitted course, deg"),
        "n_fixes": _int("fixes the course fit used", nullable=True),
        "usable": {"type": "boolean", "description": "whether the step fed the estimator"},
        "reason": {"type": "string", "description": "why not usable (empty when usable)"},
    },
    ["t_s", "T_hat", "estimator", "usable", "reason"],
)
BELIEF = _own(
    "tvpomdp.Belief",
    "Summary of the grid belief at a decision",
    {
        "t_s": _T_S,
        "mean_e_m": _num("mean east, m"),
        "mean_n_m": _num("mean north, m"),
        "cov_ee_m2": _num("covariance east-east, m^2"),
        "cov_en_m2": _num("covariance east-north, m^2"),
        "cov_nn_m2": _num("covariance north-north, m^2"),
        "entropy_nats": _num("entropy, nats"),
        "support_cells": _int("cells with probability above 1e-9"),
        "max_prob": _num("largest cell probability", minimum=0, maximum=1),
    },
    ["t_s", "mean_e_m", "mean_n_m", "cov_ee_m2", "cov_en_m2", "cov_nn_m2", "entropy_nats", "support_cells",
     "max_prob"],
)
DECISION = _own(
    "tvpomdp.Decision",
    "One planning decision",
    {
        "t_s": _T_S,
        "action": _int("index into the vehicle profile's actions"),
        "label": {"type": "string", "description": "the action's label"},
        "value": _num("the planner's value of the action"),
        "latency_ms": _num("fix arrival to setpoint send, ms (wall clock)"),
        "planner": {"type": "string", "description": "planner name, e.g. mpse"},
        "T_hat": _num("T-hat the planner planned with", minimum=0, maximum=1),
        "next_waypoint": _int("index of the waypoint being steered to"),
        "course_rad": _num("commanded course, rad counter-clockwise from east (ENU)"),
        "speed_mps": _num("commanded speed, m/s"),
        "info": {"type": "object", "description": "planner diagnostics"},
    },
    ["t_s", "action", "label", "value", "latency_ms", "planner", "T_hat", "next_waypoint", "course_rad",
     "speed_mps", "info"],
)
SETPOINT = _own(
    "tvpomdp.Setpoint",
    "A setpoint sent to the autopilot",
    {
        "t_s": _T_S,
        "heading_rad": _num("course, rad clockwise from north"),
        "speed_mps": _num("m/s"),
        "sent": {"type": "boolean", "description": "false if commanding was not allowed"},
    },
    ["t_s", "heading_rad", "speed_mps", "sent"],
)
AUTO_STEP = _own(
    "tvpomdp.AutoStep",
    "A decision-step boundary of a run flown in the autopilot's AUTO mode",
    {"t_s": _T_S, "mission_seq": _int("the autopilot's current mission item", nullable=True)},
    ["t_s", "mission_seq"],
)
MISSION_REACHED = _own(
    "tvpomdp.MissionItemReached",
    "A MISSION_ITEM_REACHED the autopilot sent on an AUTO run",
    {"t_s": _T_S, "seq": _int("mission item sequence number")},
    ["t_s", "seq"],
)
GENERIC = {"title": "tvpomdp.Record", "type": "object"}

SCHEMAS: dict[str, dict] = {
    s["title"]: s for s in (LOCATION_FIX, LOG, REJECTED_FIX, REPEATED_FIX, TRACK, TRUTH_T, TRUTH_DEVIATION, ESTIMATE,
                            BELIEF, DECISION, SETPOINT, AUTO_STEP, MISSION_REACHED, GENERIC)
}

# Default schema per topic (others fall back to tvpomdp.Record unless the writer is told).
TOPIC_SCHEMA: dict[str, str] = {
    "/fix": "foxglove.LocationFix",
    "/truth/position": "foxglove.LocationFix",
    "/fix/rejected": "tvpomdp.RejectedFix",
    "/fix/repeated": "tvpomdp.RepeatedFix",
    "/track": "tvpomdp.Track",
    "/truth/T": "tvpomdp.TruthT",
    "/truth/deviation": "tvpomdp.TruthDeviation",
    "/estimate": "tvpomdp.Estimate",
    "/belief": "tvpomdp.Belief",
    "/decision": "tvpomdp.Decision",
    "/setpoint": "tvpomdp.Setpoint",
    "/auto/step": "tvpomdp.AutoStep",
    "/mission/reached": "tvpomdp.MissionItemReached",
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
