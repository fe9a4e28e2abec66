"""The run's records: one frozen type per log topic, made once where its event happens.

A record flows one way: the brain (:mod:`tvpomdp_hil.brain`) or the run loop
(:mod:`tvpomdp_hil.runloop`) makes it, and the same object is handed to the log writer, the
metrics (:class:`~tvpomdp_hil.metrics.RunMetrics`) and the live view (:mod:`tvpomdp_hil.live`).
Each type has its log form next to it: ``to_log`` is the JSON object written to the MCAP log (the
field names, order and values the loop wrote before these types existed: the log's bytes did not
change), and ``from_log`` the one parser of that object, which the replayer uses to turn a log back into the same records. Which topic
a type is logged on is said in :mod:`tvpomdp_hil.mcaplog.topics` (the edge); this module is pure.

The ``foxglove.LocationFix`` and ``foxglove.Log`` shapes (:func:`location_fix`, :func:`log_entry`)
are built here, where the fix and event records serialise to them;
:mod:`tvpomdp_hil.mcaplog.schemas` re-exports them and holds the JSON schemas.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "COVARIANCE_DIAGONAL_KNOWN", "COVARIANCE_UNKNOWN", "LOG_INFO", "AutoStep", "BeliefRecord", "DecisionRecord",
    "EstimateRecord", "Event", "EvidenceRecord", "GpsFix", "MissionItemReached", "Record", "RecordError",
    "RejectedFix", "RepeatedFix", "SetpointRecord", "StatusText", "TrackPoint", "TruthDeviation", "TruthPosition",
    "TruthT", "enu_course_to_compass", "location_fix", "log_entry", "stamp",
]

# Foxglove LocationFix.position_covariance_type
COVARIANCE_UNKNOWN = 0
COVARIANCE_APPROXIMATED = 1
COVARIANCE_DIAGONAL_KNOWN = 2
COVARIANCE_KNOWN = 3

# Foxglove Log.level
LOG_UNKNOWN, LOG_DEBUG, LOG_INFO, LOG_WARNING, LOG_ERROR, LOG_FATAL = range(6)


class RecordError(ValueError):
    """A log object that is not the record it should be (a missing or mistyped field), named."""


def _field(data: Mapping[str, Any], name: str, kind: str) -> Any:
    try:
        return data[name]
    except KeyError:
        raise RecordError(f"{kind}: no {name!r} field (has {sorted(data)})") from None
    except TypeError:
        raise RecordError(f"{kind}: not a JSON object: {data!r}") from None


def _float(data: Mapping[str, Any], name: str, kind: str) -> float:
    v = _field(data, name, kind)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise RecordError(f"{kind}: {name!r} must be a number, got {v!r}")
    return float(v)


def _opt_float(v: Any) -> float | None:
    return None if v is None else float(v)


def enu_course_to_compass(course_rad: float) -> float:
    """ENU course (counter-clockwise from east) → compass heading (clockwise from north) in [0, 2π)."""
    return (math.pi / 2.0 - course_rad) % (2.0 * math.pi)


# --------------------------------------------------------------------------- Foxglove message shapes

def stamp(t_ns: int) -> dict[str, int]:
    """Foxglove time object from integer nanoseconds."""
    t_ns = int(t_ns)
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _stamp_ns(data: Mapping[str, Any], kind: str) -> int:
    ts = _field(data, "timestamp", kind)
    try:
        return int(ts["sec"]) * 1_000_000_000 + int(ts["nsec"])
    except (KeyError, TypeError, ValueError):
        raise RecordError(f"{kind}: 'timestamp' must be {{sec, nsec}}, got {ts!r}") from None


def location_fix(
    t_ns: int,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    *,
    h_sigma_m: float | None = None,
    v_sigma_m: float | None = None,
    frame_id: str = "gps",
) -> dict[str, Any]:
    """A ``foxglove.LocationFix`` message; diagonal covariance when 1-σ accuracies are known."""
    cov = [0.0] * 9
    cov_type = COVARIANCE_UNKNOWN
    if h_sigma_m is not None and math.isfinite(h_sigma_m):
        cov[0] = cov[4] = float(h_sigma_m) ** 2
        vs = v_sigma_m if v_sigma_m is not None and math.isfinite(v_sigma_m) else h_sigma_m
        cov[8] = float(vs) ** 2
        cov_type = COVARIANCE_DIAGONAL_KNOWN
    return {
        "timestamp": stamp(t_ns),
        "frame_id": frame_id,
        "latitude": float(lat_deg),
        "longitude": float(lon_deg),
        "altitude": float(alt_m),
        "position_covariance": cov,
        "position_covariance_type": cov_type,
    }


def log_entry(
    t_ns: int, message: str, *, level: int = LOG_INFO, name: str = "tvpomdp", kind: str | None = None,
    data: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A ``foxglove.Log`` message (with optional event ``kind``/``data``)."""
    entry: dict[str, Any] = {
        "timestamp": stamp(t_ns), "level": int(level), "message": str(message), "name": name, "file": "", "line": 0,
    }
    if kind is not None:
        entry["kind"] = kind
    if data:
        entry["data"] = data
    return entry


# --------------------------------------------------------------------------- fixes and ground truth

@dataclass(frozen=True, slots=True)
class GpsFix:
    """An accepted GNSS fix at vehicle time ``t_ns`` (its timestamp); ``h_sigma_m`` its 1-σ (m) or None."""

    t_ns: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    h_sigma_m: float | None = None

    def to_log(self) -> dict[str, Any]:
        return location_fix(self.t_ns, self.lat_deg, self.lon_deg, self.alt_m, h_sigma_m=self.h_sigma_m)

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> GpsFix:
        kind = "/fix (foxglove.LocationFix)"
        sigma = None
        if data.get("position_covariance_type") == COVARIANCE_DIAGONAL_KNOWN:
            sigma = math.sqrt(float(data["position_covariance"][0]))  # exact: the log holds sigma² rounded once
        return cls(_stamp_ns(data, kind), _float(data, "latitude", kind), _float(data, "longitude", kind),
                   _float(data, "altitude", kind), sigma)


@dataclass(frozen=True, slots=True)
class TruthPosition:
    """The simulator's true position (SIMSTATE) at vehicle time ``t_ns``."""

    t_ns: int
    lat_deg: float
    lon_deg: float

    def to_log(self) -> dict[str, Any]:
        return location_fix(self.t_ns, self.lat_deg, self.lon_deg, 0.0, frame_id="truth")

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> TruthPosition:
        kind = "/truth/position (foxglove.LocationFix)"
        return cls(_stamp_ns(data, kind), _float(data, "latitude", kind), _float(data, "longitude", kind))


@dataclass(frozen=True, slots=True)
class RejectedFix:
    """A fix refused before the estimator, at mission time ``t_s``, with the reason; non-finite
    coordinates are None."""

    t_s: float
    reason: str
    fix_type: int | None = None
    time_usec: int | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "reason": self.reason, "fix_type": self.fix_type, "time_usec": self.time_usec,
                "latitude": self.lat_deg, "longitude": self.lon_deg}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> RejectedFix:
        # a missing t_s reads as 0, as the metrics read it before: a rejected fix is counted whatever its time
        return cls(float(data.get("t_s") or 0.0), str(data.get("reason", "")), data.get("fix_type"),
                   data.get("time_usec"), _opt_float(data.get("latitude")), _opt_float(data.get("longitude")))


@dataclass(frozen=True, slots=True)
class RepeatedFix:
    """A GPS reading sent again (same ``time_usec``) at mission time ``t_s``: dropped, counted."""

    t_s: float
    time_usec: int | None

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "time_usec": self.time_usec}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> RepeatedFix:
        return cls(float(data.get("t_s") or 0.0), data.get("time_usec"))


@dataclass(frozen=True, slots=True)
class TrackPoint:
    """The filtered position (ENU m) after an accepted fix at mission time ``t_s``: the controller's
    track filter, or on an AUTO run the autopilot's own fused position."""

    t_s: float
    east_m: float
    north_m: float

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "east_m": self.east_m, "north_m": self.north_m}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> TrackPoint:
        kind = "/track"
        return cls(_float(data, "t_s", kind), _float(data, "east_m", kind), _float(data, "north_m", kind))


@dataclass(frozen=True, slots=True)
class TruthT:
    """The simulator's true ``T_t`` (NAMED_VALUE_FLOAT TRUE_T) at mission time ``t_s``."""

    t_s: float
    T: float

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "T": self.T}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> TruthT:
        kind = "/truth/T"
        v = _field(data, "T", kind)
        return cls(_float(data, "t_s", kind), math.nan if v is None else float(v))  # NaN is logged as null


@dataclass(frozen=True, slots=True)
class TruthDeviation:
    """The simulator's course deviation of the current period (TRUE_DEV, deg) at mission time ``t_s``."""

    t_s: float
    deviation_deg: float

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "deviation_deg": self.deviation_deg}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> TruthDeviation:
        v = data.get("deviation_deg")
        return cls(_float(data, "t_s", "/truth/deviation"), math.nan if v is None else float(v))


# --------------------------------------------------------------------------- a decision step

@dataclass(frozen=True, slots=True)
class EvidenceRecord:
    """The evidence of the step a decision closed: likelihood pair, ``z``, the course residual and its σ
    (deg, None when not finite), the fixes used, and whether it was usable (with the reason when not).
    ``step_start_s`` None: no step was open (the first decision), only ``usable``/``reason`` are set."""

    usable: bool
    reason: str
    step_start_s: float | None = None
    likelihood: tuple[float, float] | None = None
    z: float | None = None
    residual_deg: float | None = None
    sigma_deg: float | None = None
    n_fixes: int | None = None

    def to_log(self) -> dict[str, Any]:
        if self.step_start_s is None:
            return {"usable": self.usable, "reason": self.reason}
        return {"step_start_s": self.step_start_s, "likelihood": list(self.likelihood or ()), "z": self.z,
                "residual_deg": self.residual_deg, "sigma_deg": self.sigma_deg, "n_fixes": self.n_fixes,
                "usable": self.usable, "reason": self.reason}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> EvidenceRecord:
        usable, reason = bool(data.get("usable", False)), str(data.get("reason", ""))
        if "step_start_s" not in data:
            return cls(usable, reason)
        kind = "/estimate evidence"
        lik = _field(data, "likelihood", kind)
        if not isinstance(lik, list | tuple) or len(lik) != 2:
            raise RecordError(f"{kind}: 'likelihood' must be a pair, got {lik!r}")
        n = data.get("n_fixes")
        return cls(usable, reason, _float(data, "step_start_s", kind), (float(lik[0]), float(lik[1])),
                   _opt_float(data.get("z")), _opt_float(data.get("residual_deg")), _opt_float(data.get("sigma_deg")),
                   None if n is None else int(n))


@dataclass(frozen=True, slots=True)
class EstimateRecord:
    """``T̂`` after the decision step at mission time ``t_s``, the estimator's name, and the evidence."""

    t_s: float
    T_hat: float
    estimator: str
    evidence: EvidenceRecord

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "T_hat": self.T_hat, "estimator": self.estimator, **self.evidence.to_log()}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> EstimateRecord:
        kind = "/estimate"
        return cls(_float(data, "t_s", kind), _float(data, "T_hat", kind), str(data.get("estimator", "")),
                   EvidenceRecord.from_log(data))


@dataclass(frozen=True, slots=True)
class BeliefRecord:
    """The belief at a decision (:meth:`~tvpomdp_hil.belief.GridBelief.summary`): mean (ENU m), covariance
    (m²), entropy (nats), cells with probability > 1e-9, and the largest cell probability."""

    t_s: float
    mean_e_m: float
    mean_n_m: float
    cov_ee_m2: float
    cov_en_m2: float
    cov_nn_m2: float
    entropy_nats: float
    support_cells: int
    max_prob: float

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "mean_e_m": self.mean_e_m, "mean_n_m": self.mean_n_m, "cov_ee_m2": self.cov_ee_m2,
                "cov_en_m2": self.cov_en_m2, "cov_nn_m2": self.cov_nn_m2, "entropy_nats": self.entropy_nats,
                "support_cells": self.support_cells, "max_prob": self.max_prob}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> BeliefRecord:
        kind = "/belief"
        f = [_float(data, k, kind) for k in ("t_s", "mean_e_m", "mean_n_m", "cov_ee_m2", "cov_en_m2", "cov_nn_m2",
                                              "entropy_nats")]
        return cls(*f, int(_float(data, "support_cells", kind)), _float(data, "max_prob", kind))


@dataclass(frozen=True, slots=True)
class DecisionRecord:
    """One decision at mission time ``t_s``: the action (index into the profile's actions, its label),
    its setpoint (ENU course, rad; speed, m/s), the planner's value, ``T̂`` it planned with, the target
    waypoint index, the planner's name and diagnostics; ``latency_ms`` (fix arrival to setpoint send,
    on the caller's wall clock) None until the caller measured it."""

    t_s: float
    T_hat: float
    action_index: int
    action_label: str
    course_rad: float
    speed_mps: float
    value: float
    next_waypoint: int
    planner: str
    planner_info: dict[str, Any] = field(default_factory=dict)
    latency_ms: float | None = None

    @property
    def heading_rad(self) -> float:
        """The setpoint's compass heading (clockwise from north) in [0, 2π)."""
        return enu_course_to_compass(self.course_rad)

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "action": self.action_index, "label": self.action_label, "value": self.value,
                "latency_ms": self.latency_ms, "planner": self.planner, "T_hat": self.T_hat,
                "next_waypoint": self.next_waypoint, "course_rad": self.course_rad, "speed_mps": self.speed_mps,
                "info": self.planner_info}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> DecisionRecord:
        kind = "/decision"
        lat = data.get("latency_ms")
        value = data.get("value")
        return cls(_float(data, "t_s", kind), _float(data, "T_hat", kind), int(_float(data, "action", kind)),
                   str(data.get("label", "")), _float(data, "course_rad", kind), _float(data, "speed_mps", kind),
                   math.nan if value is None else float(value), int(data.get("next_waypoint", 0)),
                   str(data.get("planner", "")), dict(data.get("info") or {}), None if lat is None else float(lat))


@dataclass(frozen=True, slots=True)
class SetpointRecord:
    """A setpoint at mission time ``t_s``: compass heading (rad), speed (m/s), and whether it was sent
    (False when commanding was not allowed)."""

    t_s: float
    heading_rad: float
    speed_mps: float
    sent: bool

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "heading_rad": self.heading_rad, "speed_mps": self.speed_mps, "sent": self.sent}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> SetpointRecord:
        kind = "/setpoint"
        return cls(_float(data, "t_s", kind), _float(data, "heading_rad", kind), _float(data, "speed_mps", kind),
                   bool(data.get("sent", True)))


@dataclass(frozen=True, slots=True)
class AutoStep:
    """A decision-step boundary of a run flown in the autopilot's AUTO mode (no decision of ours), with
    the autopilot's current mission item."""

    t_s: float
    mission_seq: int | None

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "mission_seq": self.mission_seq}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> AutoStep:
        return cls(_float(data, "t_s", "/auto/step"), data.get("mission_seq"))


@dataclass(frozen=True, slots=True)
class MissionItemReached:
    """A MISSION_ITEM_REACHED of an AUTO run: item ``seq`` at mission time ``t_s``."""

    t_s: float
    seq: int

    def to_log(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "seq": self.seq}

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> MissionItemReached:
        kind = "/mission/reached"
        return cls(_float(data, "t_s", kind), int(_float(data, "seq", kind)))


# --------------------------------------------------------------------------- log messages

@dataclass(frozen=True, slots=True)
class Event:
    """A run event at vehicle time ``t_ns`` (``foxglove.Log``, plus our ``kind`` and ``data``)."""

    t_ns: int
    message: str
    level: int = LOG_INFO
    kind: str | None = None
    data: dict[str, Any] | None = None
    name: str = "tvpomdp"

    def to_log(self) -> dict[str, Any]:
        return log_entry(self.t_ns, self.message, level=self.level, name=self.name, kind=self.kind, data=self.data)

    @classmethod
    def from_log(cls, data: Mapping[str, Any]) -> Event:
        kind = f"{cls.__name__} (foxglove.Log)"
        return cls(_stamp_ns(data, kind), str(_field(data, "message", kind)), int(data.get("level", LOG_UNKNOWN)),
                   data.get("kind"), data.get("data"), str(data.get("name", "")))


@dataclass(frozen=True, slots=True)
class StatusText(Event):
    """An autopilot STATUSTEXT at vehicle time ``t_ns`` (``foxglove.Log``, name ``autopilot``)."""

    name: str = "autopilot"


Record = (GpsFix | TruthPosition | RejectedFix | RepeatedFix | TrackPoint | TruthT | TruthDeviation | EstimateRecord
          | BeliefRecord | DecisionRecord | SetpointRecord | AutoStep | MissionItemReached | Event | StatusText)
"""Any record of a run."""
