"""The planner interface every planner implements (MPSE here; DT-POMDP, TA-PBVI, TA-DESPOT elsewhere)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from ..missions import Mission
from ..profiles import VehicleProfile
from ..progress import MissionProgress

if TYPE_CHECKING:
    from ..belief import GridBelief

__all__ = ["Decision", "MissionProgress", "Planner", "reference_bearing"]


@dataclass(frozen=True)
class Decision:
    """One decision: the profile's action index and what the planner thought of it.

    ``course_rad`` (ENU, CCW from east) and ``speed_mps`` are the setpoint: the action's course
    offset added to ``reference_bearing_rad`` (the leg the planner used), and its speed. ``value``
    is the planner's expected discounted return of the chosen action; ``q_values`` (one per
    action, or ``None``) the same for every action. ``info`` holds JSON-ready diagnostics.
    """

    action_index: int
    value: float
    q_values: np.ndarray | None
    course_rad: float
    speed_mps: float
    reference_bearing_rad: float
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Planner(Protocol):
    """Chooses one action per decision step from the belief and the current estimate ``T̂_t``.

    The controller calls :meth:`reset` once per mission and :meth:`decide` once per decision step,
    after the belief has been predicted with the last action and updated with the step's fix(es).
    ``t_s`` is mission time (s, vehicle clock); ``rng`` is the only source of randomness a planner
    may use (the MPSE planner is deterministic and ignores it).
    """

    name: str

    def reset(self, mission: Mission, profile: VehicleProfile) -> None: ...

    def decide(
        self,
        belief: GridBelief,
        t_s: float,
        T_hat: float,
        progress: MissionProgress,
        rng: np.random.Generator,
    ) -> Decision: ...


def reference_bearing(
    mission: Mission, progress: MissionProgress, position_enu: np.ndarray | None = None, radius_m: float = 0.0
) -> float:
    """Bearing (rad, ENU) the actions' course offsets are relative to: the leg to the next waypoint.

    With a position that is already past the target's station along that leg — the goal, which
    cannot be skipped, or another waypoint by at most ``radius_m`` (the scorer's band before it
    counts as missed) —
    the bearing from the position to the target instead, so the action set (offsets within ±90°)
    can still reach it and the planner's crossing rule still sees it ahead. On a mission with
    ``skip_missed`` that band is empty: only the goal is turned back to.
    """
    i = min(progress.next_index, len(mission.waypoints) - 1)
    leg = mission.leg_bearing(i)
    if position_enu is None:
        return leg
    a = np.asarray(mission.start if i == 0 else mission.waypoints[i - 1], float)
    b = np.asarray(mission.waypoints[i], float)
    p = np.asarray(position_enu, float)
    ab = b - a
    length = float(np.hypot(*ab))
    along = float(np.dot(p - a, ab)) / length if length > 0.0 else 0.0
    is_goal = i == len(mission.waypoints) - 1
    band = 0.0 if mission.skip_missed else radius_m
    if length > 0.0 and along > length and (is_goal or along <= length + band):
        d = b - p
        return float(np.arctan2(d[1], d[0]))
    return leg
