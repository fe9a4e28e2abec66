"""Topic names of a run log, and which record type each carries, in one place so the run loop, the
live view and the replayer agree."""

from __future__ import annotations

from tvpomdp_hil import records as r

FIX = "/fix"
"""Accepted GNSS fixes, ``foxglove.LocationFix``."""
FIX_REJECTED = "/fix/rejected"
"""Fixes the controller refused (NaN, no 3D fix, jump, time going backwards), ``tvpomdp.RejectedFix``."""
FIX_REPEATED = "/fix/repeated"
"""A GPS_RAW_INT that repeated the last accepted reading (``t_s``, ``time_usec``): dropped, counted."""
TRACK = "/track"
"""The controller's filtered position (ENU m) after each accepted fix (on an AUTO run the autopilot's)."""
TRUTH_POSITION = "/truth/position"
"""Simulator ground-truth position (SIMSTATE), ``foxglove.LocationFix``."""
TRUTH_T = "/truth/T"
"""True transition probability T_t sent by the SITL, ``tvpomdp.TruthT``."""
TRUTH_DEVIATION = "/truth/deviation"
"""The SITL's per-period course deviation (TRUE_DEV, deg), for evaluation."""
ESTIMATE = "/estimate"
"""The estimator's T̂_t and the evidence of the step behind it, ``tvpomdp.Estimate``."""
BELIEF = "/belief"
"""Belief summary, ``tvpomdp.Belief``."""
DECISION = "/decision"
"""Each decision: action, value, latency, ``tvpomdp.Decision``."""
SETPOINT = "/setpoint"
"""Each setpoint sent, ``tvpomdp.Setpoint``."""
AUTO_STEP = "/auto/step"
"""A decision-step boundary of a run flown in the autopilot's AUTO mode (no decision of ours):
scored like a decision step (cost, step count) without an estimate (:mod:`tvpomdp_hil.automission`)."""
MISSION_REACHED = "/mission/reached"
"""Each MISSION_ITEM_REACHED the autopilot sent on an AUTO run: ``{"t_s", "seq"}``."""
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

RECORD_TOPIC: dict[type, str] = {
    r.GpsFix: FIX, r.RejectedFix: FIX_REJECTED, r.RepeatedFix: FIX_REPEATED, r.TrackPoint: TRACK,
    r.TruthPosition: TRUTH_POSITION, r.TruthT: TRUTH_T, r.TruthDeviation: TRUTH_DEVIATION,
    r.EstimateRecord: ESTIMATE, r.BeliefRecord: BELIEF, r.DecisionRecord: DECISION, r.SetpointRecord: SETPOINT,
    r.AutoStep: AUTO_STEP, r.MissionItemReached: MISSION_REACHED, r.Event: EVENT, r.StatusText: STATUSTEXT,
}
"""The topic each record type is logged on (:mod:`tvpomdp_hil.records`)."""

RECORD_TYPE: dict[str, type] = {topic: t for t, topic in RECORD_TOPIC.items()}
"""The record type of each JSON topic the run loop writes: its ``from_log`` parses that topic's objects."""

__all__ = [
    "ALL_TOPICS", "AUTO_STEP", "BELIEF", "DECISION", "ESTIMATE", "EVENT", "FIX", "FIX_REJECTED", "FIX_REPEATED",
    "MAVLINK_ENCODING", "MAVLINK_IN", "MAVLINK_OUT", "MISSION_REACHED", "RAW_TOPICS", "RECORD_TOPIC", "RECORD_TYPE",
    "SETPOINT", "STATUSTEXT", "TRACK", "TRUTH_DEVIATION", "TRUTH_POSITION", "TRUTH_T", "topic_of",
]


def topic_of(record: r.Record) -> str:
    """The topic ``record`` is logged on; a type without one is a programming error, named."""
    try:
        return RECORD_TOPIC[type(record)]
    except KeyError:
        raise TypeError(f"{type(record).__name__} is not a run-log record type") from None
