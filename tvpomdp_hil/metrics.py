"""Run metrics, accumulated from a stream of run records: the same code scores a live run and its log.

The run loop hands each typed record (:mod:`tvpomdp_hil.records`) to :meth:`RunMetrics.on` as it logs
it; the replayer parses the log's objects into the same record types and hands them to a fresh
:class:`RunMetrics`. Equal figures from both are how a postmortem knows the log is whole.

Figures (the paper's, plus what an operator needs):

- ``mae``: mean over decision steps of ``|T̂_t − T_t|``, ``T_t`` the latest ground-truth value the
  simulator published before the decision (``None`` without ground truth, e.g. a real vehicle);
- ``waypoints_reached`` / ``waypoints_total``, ``goal_reached``: scored on the true position when the
  simulator sends it, otherwise on the controller's own estimate (``scored_on`` says which);
- ``goal_distance_m``: the scored position's distance to the goal at the end of the run (m). The
  controller ends a mission when its *estimate* comes within the goal radius, as an autopilot
  does on its EKF position, so in simulation the true position can stop just outside it; this
  says by how much;
- ``cost``: the paper's "cost incurred" (per decision step −1 in ``H_safe``, −10 outside, +5 at the
  goal), scored on the same position;
- ``goal_radius_m``: the goal radius the mission is scored against (m);
- decision latency percentiles (ms, fix arrival to setpoint send), fixes accepted, repeated (the
  same reading sent again, e.g. ArduPilot's 5 Hz GPS streamed at 10 Hz) and rejected, mission
  duration;
- ``fix_rate_hz``: the rate of accepted fixes, from their vehicle times (``(n − 1)`` over the time
  from the first to the last), i.e. the receiver's real update rate when the link loses nothing.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .geodesy import GeoOrigin
from .missions import Mission
from .profiles import RewardSpec
from .progress import MissionScorer
from .records import (
    AutoStep,
    DecisionRecord,
    GpsFix,
    RejectedFix,
    RepeatedFix,
    TrackPoint,
    TruthPosition,
    TruthT,
)


@dataclass
class RunMetrics:
    """Accumulates one run's figures from its events (see module docstring)."""

    mission: Mission
    reward: RewardSpec
    origin: GeoOrigin | None = None
    truth_scorer: MissionScorer = field(init=False)
    estimate_scorer: MissionScorer = field(init=False)
    errors: list[float] = field(default_factory=list)
    latencies_ms: list[float] = field(default_factory=list)
    fixes: int = 0
    fixes_rejected: int = 0
    fixes_repeated: int = 0
    first_fix_s: float | None = None
    last_fix_s: float | None = None
    decisions: int = 0
    truth_T: float | None = None
    truth_position: tuple[float, float] | None = None
    estimate_position: tuple[float, float] | None = None
    start_s: float | None = None
    end_s: float | None = None
    truncated: bool = False

    def __post_init__(self) -> None:
        self.truth_scorer = MissionScorer(self.mission, self.reward)
        self.estimate_scorer = MissionScorer(self.mission, self.reward)

    def _seen(self, t_s: float) -> None:
        if self.start_s is None:
            self.start_s = t_s
        self.end_s = t_s if self.end_s is None else max(self.end_s, t_s)

    def on_fix(self, t_s: float, accepted: bool) -> None:
        """A fix arrived (accepted into the estimator, or rejected)."""
        if accepted:
            self.fixes += 1
            if self.first_fix_s is None:
                self.first_fix_s = t_s
            self.last_fix_s = t_s
        else:
            self.fixes_rejected += 1

    def on_truth_T(self, t_s: float, value: float) -> None:
        if math.isfinite(value):
            self.truth_T = value

    def on_truth_position(self, t_s: float, east_m: float, north_m: float) -> None:
        self.truth_position = (east_m, north_m)
        self.truth_scorer.observe(east_m, north_m)

    def on_decision(self, t_s: float, T_hat: float, latency_ms: float | None) -> None:
        """A decision step: charge its step cost, and its estimation error when truth is known."""
        if latency_ms is not None:
            self.latencies_ms.append(latency_ms)
        if self.truth_T is not None:
            self.errors.append(abs(T_hat - self.truth_T))
        self.on_step(t_s)

    def on_step(self, t_s: float) -> None:
        """A decision step's scoring without an estimate: its step cost, on the scored positions."""
        self.decisions += 1
        self._seen(t_s)
        if self.truth_position is not None:
            self.truth_scorer.step(*self.truth_position)
        if self.estimate_position is not None:
            self.estimate_scorer.step(*self.estimate_position)

    def on(self, record: Any) -> None:
        """Score one run record (the live loop and the replayer both call this, in log order); a record
        type the metrics do not score (events, setpoints, ...) is ignored."""
        handler = _HANDLERS.get(type(record))
        if handler is not None:
            handler(self, record)

    def _on_gps_fix(self, rec: GpsFix) -> None:
        self.on_fix(rec.t_ns / 1e9, True)

    def _on_rejected_fix(self, rec: RejectedFix) -> None:
        self.on_fix(rec.t_s, False)

    def _on_repeated_fix(self, rec: RepeatedFix) -> None:
        self.fixes_repeated += 1

    def _on_track_point(self, rec: TrackPoint) -> None:
        self.on_track(rec.t_s, rec.east_m, rec.north_m)

    def _on_truth_T(self, rec: TruthT) -> None:
        self.on_truth_T(rec.t_s, rec.T)

    def _on_truth_position(self, rec: TruthPosition) -> None:
        if self.origin is not None:
            e, n, _ = self.origin.to_enu(rec.lat_deg, rec.lon_deg)
            self.on_truth_position(rec.t_ns / 1e9, e, n)

    def _on_decision(self, rec: DecisionRecord) -> None:
        self.on_decision(rec.t_s, rec.T_hat, rec.latency_ms)

    def _on_auto_step(self, rec: AutoStep) -> None:
        self.on_step(rec.t_s)

    def on_track(self, t_s: float, east_m: float, north_m: float) -> None:
        """The controller's filtered position after an accepted fix: advances the estimate-based score."""
        self._seen(t_s)
        self.estimate_position = (east_m, north_m)
        self.estimate_scorer.observe(east_m, north_m)

    @property
    def scorer(self) -> MissionScorer:
        """The truth scorer when ground truth was seen, else the estimate scorer."""
        return self.truth_scorer if self.truth_position is not None else self.estimate_scorer

    def _goal_distance_m(self) -> float | None:
        pos = self.truth_position if self.truth_position is not None else self.estimate_position
        if pos is None or len(self.mission.waypoints) == 0:
            return None
        goal = self.mission.waypoints[-1]
        return float(math.hypot(pos[0] - goal[0], pos[1] - goal[1]))

    def _fix_rate_hz(self) -> float | None:
        if self.fixes < 2 or self.first_fix_s is None or self.last_fix_s is None:
            return None
        span = self.last_fix_s - self.first_fix_s
        return (self.fixes - 1) / span if span > 0 else None

    def summary(self) -> dict[str, Any]:
        sc = self.scorer
        lat = np.asarray(self.latencies_ms, dtype=float)
        return {
            "mae": float(np.mean(self.errors)) if self.errors else None,
            "waypoints_reached": sc.progress.waypoints_reached,
            "waypoints_total": sc.waypoints_total,
            "goal_reached": sc.progress.goal_reached,
            "goal_distance_m": self._goal_distance_m(),
            "goal_radius_m": float(self.reward.radius_m),
            "cost": sc.progress.cost,
            "reward": sc.progress.reward,
            "unsafe_steps": sc.progress.unsafe_steps,
            "scored_on": "truth" if self.truth_position is not None else "estimate",
            "decisions": self.decisions,
            "decision_latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
            "decision_latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
            "fixes": self.fixes,
            "fixes_rejected": self.fixes_rejected,
            "fixes_repeated": self.fixes_repeated,
            "fix_rate_hz": self._fix_rate_hz(),
            "duration_s": (self.end_s - self.start_s) if self.start_s is not None and self.end_s is not None else 0.0,
            "truncated": self.truncated,
        }


_HANDLERS: dict[type, Any] = {
    GpsFix: RunMetrics._on_gps_fix, RejectedFix: RunMetrics._on_rejected_fix, RepeatedFix: RunMetrics._on_repeated_fix,
    TrackPoint: RunMetrics._on_track_point, TruthT: RunMetrics._on_truth_T, TruthPosition: RunMetrics._on_truth_position,
    DecisionRecord: RunMetrics._on_decision, AutoStep: RunMetrics._on_auto_step,
}
"""The record types the metrics score, and how."""


def mission_to_metadata(mission: Mission) -> dict[str, Any]:
    return {
        "kind": mission.kind,
        "waypoints": mission.waypoints.tolist(),
        "start": mission.start.tolist(),
        "corridor_centerline": None if mission.corridor_centerline is None else mission.corridor_centerline.tolist(),
        "corridor_half_width_m": mission.corridor_half_width_m,
        "value_to_go": mission.value_to_go,
        "corridor_half_widths_m": (
            None if mission.corridor_half_widths_m is None else np.asarray(mission.corridor_half_widths_m).tolist()
        ),
        "frame": mission.frame,
        "skip_missed": mission.skip_missed,
    }


def mission_from_metadata(meta: dict[str, Any]) -> Mission:
    def arr(v: Any) -> Any:
        return json.loads(v) if isinstance(v, str) else v

    cl = arr(meta.get("corridor_centerline"))
    return Mission(
        str(meta["kind"]),
        np.asarray(arr(meta["waypoints"]), dtype=float),
        np.asarray(arr(meta["start"]), dtype=float),
        None if cl is None else np.asarray(cl, dtype=float),
        float(arr(meta.get("corridor_half_width_m", 0.0))),
        str(meta.get("value_to_go", "centreline")),
        None if (hw := arr(meta.get("corridor_half_widths_m"))) is None else np.asarray(hw, dtype=float),
        str(meta.get("frame", "route")),
        _flag(arr(meta.get("skip_missed", False)), "skip_missed"),  # absent in logs before the option: False
    )


def _flag(v: Any, name: str) -> bool:
    """A boolean of the mission metadata; anything else is a corrupt log, named."""
    if isinstance(v, bool):
        return v
    raise ValueError(f"mission metadata {name} must be true or false, got {v!r}")


