"""Topic names of a run log, in one place so the controller loop and the replayer agree."""

from __future__ import annotations

FIX = "/fix"
"""Accepted GNSS fixes, ``foxglove.LocationFix``."""
FIX_REJECTED = "/fix/rejected"
"""Fixes the controller refused (NaN, no 3D fix, jump, time going backwards), ``tvpomdp.RejectedFix``."""
TRUTH_POSITION = "/truth/position"
"""Simulator ground-truth position (SIMSTATE), ``foxglove.LocationFix``."""
TRUTH_T = "/truth/T"
"""True transition probability T_t sent by the SITL, ``tvpomdp.TruthT``."""
ESTIMATE = "/estimate"
"""The estimator's T̂_t and weights, ``tvpomdp.Estimate``."""
BELIEF = "/belief"
"""Belief summary, ``tvpomdp.Belief``."""
DECISION = "/decision"
"""Each decision: action, value, latency, ``tvpomdp.Decision``."""
SETPOINT = "/setpoint"
"""Each setpoint sent, ``tvpomdp.Setpoint``."""
EVENT = "/event"
"""Mode/arm/link/takeover events, ``foxglove.Log`` (plus ``kind`` and ``data``)."""
STATUSTEXT = "/statustext"
"""Autopilot STATUSTEXT, ``foxglove.Log``."""
MAVLINK_IN = "/mavlink/in"
"""Raw MAVLink frames received, schemaless, message encoding :data:`MAVLINK_ENCODING`."""
MAVLINK_OUT = "/mavlink/out"
"""Raw MAVLink frames sent, schemaless, message encoding :data:`MAVLINK_ENCODING`."""

MAVLINK_ENCODING = "mavlink2"
"""MCAP message encoding of raw frames: one complete MAVLink (2 or 1) frame per message."""

RAW_TOPICS = frozenset({MAVLINK_IN, MAVLINK_OUT})

ALL_TOPICS = (
    FIX, FIX_REJECTED, TRUTH_POSITION, TRUTH_T, ESTIMATE, BELIEF, DECISION, SETPOINT, EVENT, STATUSTEXT,
    MAVLINK_IN, MAVLINK_OUT,
)

__all__ = [
    "ALL_TOPICS", "BELIEF", "DECISION", "ESTIMATE", "EVENT", "FIX", "FIX_REJECTED", "MAVLINK_ENCODING",
    "MAVLINK_IN", "MAVLINK_OUT", "RAW_TOPICS", "SETPOINT", "STATUSTEXT", "TRUTH_POSITION", "TRUTH_T",
]
