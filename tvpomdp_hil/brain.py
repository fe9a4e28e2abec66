"""The pure mission logic: fix in, records out — evidence, estimator, belief, planner, scoring.

:class:`MissionBrain` is driven by fixes in vehicle time (mission time: ``t = 0`` at arming). Each
accepted fix (:meth:`MissionBrain.on_fix` → :class:`FixOutcome`) feeds the course evidence and the
track filter and advances the mission scorer on the estimate; its outcome carries the filtered
position as a :class:`~tvpomdp_hil.records.TrackPoint`. At each decision step
(:meth:`MissionBrain.decide` → :class:`DecisionStep`) the step's evidence updates ``T̂``, the belief is
predicted with the last action and updated with the recent fixes, and the planner chooses the next
action; the step's records (:class:`~tvpomdp_hil.records.EstimateRecord`,
:class:`~tvpomdp_hil.records.BeliefRecord`, :class:`~tvpomdp_hil.records.DecisionRecord`) are made
here, frozen, and flow one way, to whoever logs or scores them. It opens nothing and reads no clock
(the wall-clock latency of a decision is measured by its caller, which stamps it on the decision
record: :class:`~tvpomdp_hil.controller.MissionController` on a vehicle; :mod:`tvpomdp_hil.simulate`
on the pure model leaves it None).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .belief import GridBelief
from .estimation import make_estimator, takes_step_dt
from .evidence import CourseEvidence, EvidenceConfig
from .missions import Mission
from .model import TransitionModel
from .planning import ESTIMATOR_FOR, make_planner, reference_bearing
from .profiles import VehicleProfile
from .progress import MissionScorer
from .records import (
    BeliefRecord,
    DecisionRecord,
    EstimateRecord,
    EvidenceRecord,
    TrackPoint,
    enu_course_to_compass,
)

__all__ = [
    "ESTIMATOR_FOR_PLANNER",
    "GOAL_CONFIDENCE_Z",
    "BrainSettings",
    "DecisionRecord",
    "DecisionStep",
    "FixOutcome",
    "MissionBrain",
    "build_estimator",
    "enu_course_to_compass",
]

GOAL_CONFIDENCE_Z = 1.645
"""A waypoint counts once the estimate is this many σ (of its distance to the waypoint) inside the
radius, at most half the radius: the true position is then inside with ~95 % confidence. The goal,
which ends the mission, counts only with the estimate within half the radius (the track filter's
error when the vehicle slows down for it exceeds its σ). Judged on the bare estimate, a mission
ends where the estimate first touches the radius, and the vehicle truly stops outside it about
half of the time (in the 200-run sweep of ``bench/paper_tables.md`` before this rule: 42 of 80
USV and 88 of 120 rover missions ended with the true position outside the goal radius)."""

#: which estimator each planner is paired with (the paper's pairing)
ESTIMATOR_FOR_PLANNER = ESTIMATOR_FOR


def build_estimator(name: str, profile: VehicleProfile, prior_T: float, params: dict[str, Any] | None = None) -> Any:
    """An estimator by name for this vehicle: ``Δmax`` from its profile, and for the rate-bounded ones
    (``mpse``, ``rb-path``) the decision step (so a skipped, unusable step counts as elapsed time for
    the rate bound)."""
    p = dict(params or {})
    if takes_step_dt(name):
        p.setdefault("step_dt", profile.decision_step_s)
    return make_estimator(name, profile.planner.delta_max, (prior_T, 1.0 - prior_T), **p)


@dataclass(frozen=True)
class BrainSettings:
    """Choices of one run: estimator and planner by name, with their options, and the prior ``T``."""

    planner: str = "mpse"
    estimator: str | None = None  # None: the planner's own (ESTIMATOR_FOR_PLANNER)
    estimator_params: dict[str, Any] = field(default_factory=dict)
    planner_options: dict[str, Any] = field(default_factory=dict)
    prior_T: float = 0.5
    belief_fix_window_s: float = 1.0
    seed: int = 0

    @property
    def estimator_name(self) -> str:
        return self.estimator or ESTIMATOR_FOR_PLANNER.get(self.planner, "mpse")


@dataclass(frozen=True, slots=True)
class FixOutcome:
    """What one fix did: accepted or not (with the reason), whether a decision is due, and the
    filtered position after it (``track``; None when rejected)."""

    accepted: bool
    reason: str = ""
    decision_due: bool = False
    track: TrackPoint | None = None


@dataclass(frozen=True, slots=True)
class DecisionStep:
    """The records of one decision step: ``T̂`` with its evidence, the belief, and the decision."""

    estimate: EstimateRecord
    belief: BeliefRecord
    decision: DecisionRecord


class MissionBrain:
    """Pure mission logic on vehicle time; see the module docstring."""

    def __init__(self, profile: VehicleProfile, mission: Mission, settings: BrainSettings | None = None) -> None:
        self.profile = profile
        self.settings = settings or BrainSettings()
        s = self.settings
        self.rng = np.random.default_rng(s.seed)
        self.evidence = CourseEvidence(EvidenceConfig.from_profile(profile))
        self.estimator = build_estimator(s.estimator_name, profile, s.prior_T, s.estimator_params)
        self.T_hat = float(s.prior_T)
        self.planner = make_planner(s.planner, **s.planner_options)
        self.belief_model = TransitionModel.from_profile(profile)
        self.belief: GridBelief | None = None
        self.set_mission(mission)
        self._recent: deque[tuple[float, float, float]] = deque()
        self.position: tuple[float, float] | None = None
        self.next_decision_t: float | None = None
        self._last_action: int | None = None
        self._last_reference: float = 0.0

    def set_mission(self, mission: Mission) -> None:
        """Fly ``mission`` (before the first fix of the mission: e.g. a file loaded once home is known)."""
        self.mission = mission
        self.planner.reset(mission, self.profile)
        self.scorer = MissionScorer(mission, self.profile.reward)

    # ------------------------------------------------------------------ inputs

    def on_fix(self, t_s: float, east_m: float, north_m: float) -> FixOutcome:
        """One fix at mission time ``t_s`` (s) in the local frame (m)."""
        r = self.evidence.add_fix(t_s, east_m, north_m)
        if not r.accepted:
            return FixOutcome(False, r.reason)
        track = self.evidence.estimate(t_s)
        pos = (track.east_m, track.north_m) if track is not None else (east_m, north_m)
        self.position = pos
        # every waypoint, not only the goal, counts once the estimate is confidently inside: the
        # controller moving on from a waypoint its truth missed by a fraction of a metre loses it.
        # The goal ends the mission, so it counts only within half the radius of the estimate: the
        # track filter's error when the vehicle slows down for it (~1 m on the SITL) exceeds its σ
        goal_floor_m = 0.5 * self.profile.reward.radius_m if track is not None else 0.0
        self.scorer.observe(*pos, goal_margin_m=goal_floor_m, margin_m=self._target_margin_m(track))
        self._recent.append((t_s, east_m, north_m))
        while self._recent and self._recent[0][0] < t_s - self.settings.belief_fix_window_s:
            self._recent.popleft()
        if self.next_decision_t is None:
            # decision k falls at k·step of mission time (the disturbance periods of a simulator, and
            # the natural clock of a real one, start at arming), at the first fix at or past it
            self.next_decision_t = 0.0
        return FixOutcome(True, "", t_s >= self.next_decision_t - 1e-9, TrackPoint(t_s, pos[0], pos[1]))

    def _target_margin_m(self, track: Any) -> float:
        """``GOAL_CONFIDENCE_Z`` σ of the track's distance to the next waypoint (m), at most half the
        radius; 0 without a track (the raw fix then stands for the position)."""
        if track is None:
            return 0.0
        w = self.scorer.target()
        de, dn = track.east_m - float(w[0]), track.north_m - float(w[1])
        r = math.hypot(de, dn)
        if r < 1e-9:
            return 0.0
        ue, un = de / r, dn / r
        c = track.covariance
        var = ue * ue * float(c[0, 0]) + ue * un * float(c[0, 1] + c[1, 0]) + un * un * float(c[1, 1])  # uᵀ Σ u
        return min(GOAL_CONFIDENCE_Z * math.sqrt(max(var, 0.0)), 0.5 * self.profile.reward.radius_m)

    @property
    def done(self) -> bool:
        return self.scorer.progress.done

    # ------------------------------------------------------------------ ground truth (reference rows)

    @property
    def needs_truth(self) -> bool:
        """The estimator is the oracle: it must be fed the simulator's true ``T_t``."""
        return bool(getattr(self.estimator, "needs_truth", False))

    @property
    def truth_seen(self) -> bool:
        return bool(getattr(self.estimator, "truth_seen", False))

    def on_truth(self, t_s: float, true_T: float) -> None:
        """Ground-truth ``T_t`` from the simulator: handed only to an estimator that takes it (the oracle)."""
        if self.needs_truth:
            self.T_hat = float(self.estimator.observe_truth(t_s, true_T)[0])

    # ------------------------------------------------------------------ decision

    def _fix_for_belief(self, t_s: float) -> tuple[np.ndarray, float] | None:
        """The recent fixes carried to ``t_s`` along the track velocity, as one fix of ``σ/√n``."""
        if not self._recent:
            return None
        track = self.evidence.estimate(t_s)
        v = np.zeros(2) if track is None else np.array([track.v_east_mps, track.v_north_mps])
        pts = np.array([[e + v[0] * (t_s - t), n + v[1] * (t_s - t)] for t, e, n in self._recent])
        return pts.mean(axis=0), self.profile.gps.sigma_m / math.sqrt(len(pts))

    def decide(self, t_s: float) -> DecisionStep:
        """Close the step that ends at ``t_s``, update ``T̂`` and the belief, and choose the next action."""
        evidence = EvidenceRecord(False, "first step")
        if self.evidence.step_open:
            se = self.evidence.finish_step(t_s)
            evidence = EvidenceRecord(
                usable=bool(se.usable),
                reason=se.reason,
                step_start_s=se.t_s,
                likelihood=(float(se.likelihood[0]), float(se.likelihood[1])),
                z=float(se.z),
                residual_deg=math.degrees(se.residual_rad) if math.isfinite(se.residual_rad) else None,
                sigma_deg=math.degrees(se.sigma_rad) if math.isfinite(se.sigma_rad) else None,
                n_fixes=int(se.n_fixes),
            )
            if se.usable:
                p = self.estimator.update(se.t_s, se.likelihood, se.z)
                self.T_hat = float(np.clip(p[0], 0.0, 1.0))
        fix = self._fix_for_belief(t_s)
        progress = self.scorer.progress
        if self.belief is None:
            centre = fix[0] if fix is not None else np.zeros(2)
            bearing = reference_bearing(self.mission, progress, centre)
            self.belief = GridBelief.from_fix(
                self.belief_model, centre, fix[1] if fix else self.profile.gps.sigma_m,
                self.profile.planner.extent_m, bearing,
            )
        else:
            if self._last_action is not None:
                self.belief.predict(self._last_action, self.T_hat, self._last_reference)
            if fix is not None:
                self.belief.update(fix[0], fix[1])
            # the belief's window follows the vehicle by whole-cell shifts in its own frame; the
            # planner resamples it onto the current leg's frame, so it is never rotated here
        decision = self.planner.decide(self.belief, t_s, self.T_hat, progress, self.rng)
        self._last_action = decision.action_index
        self._last_reference = decision.reference_bearing_rad
        self.evidence.start_step(t_s, decision.course_rad, decision.speed_mps)
        step = self.profile.decision_step_s
        nd = self.next_decision_t if self.next_decision_t is not None else t_s
        while nd <= t_s + 1e-9:
            nd += step
        self.next_decision_t = nd
        s = self.settings
        return DecisionStep(
            EstimateRecord(t_s, self.T_hat, s.estimator_name, evidence),
            BeliefRecord(t_s, **self.belief.summary()),
            DecisionRecord(
                t_s=t_s,
                T_hat=self.T_hat,
                action_index=decision.action_index,
                action_label=self.profile.actions[decision.action_index].label,
                course_rad=decision.course_rad,
                speed_mps=decision.speed_mps,
                value=float(decision.value),
                next_waypoint=progress.next_index,
                planner=s.planner,
                planner_info=dict(decision.info),
            ),
        )
