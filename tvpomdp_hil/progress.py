"""Mission progress and the paper's task metrics, scored position by position.

One scorer serves the controller (on its own position estimate, to know which waypoint is next)
and the postmortem (on ground truth when the SITL provides it), so "waypoints followed" and "cost
incurred" mean the same thing everywhere:

- waypoints are taken in order; the next one counts as *reached* when a position comes within
  ``radius_m`` of it (+``reward.waypoint``), and as *missed* once the vehicle has passed it — its
  along-leg coordinate is beyond the waypoint by more than ``radius_m`` — so a vehicle blown off the
  track moves on instead of circling back (the paper's "marked with x"); on a mission with
  ``skip_missed`` it is missed as soon as its station is crossed (along-leg coordinate beyond the
  waypoint), so there is no band in which the controller turns back to it;
- the last waypoint is the goal (+``reward.goal``), which ends the mission;
- each decision step costs ``reward.safe_step`` inside ``H_safe`` and ``reward.unsafe_step`` outside
  it (the rover's cost; zero for the USV).
Pure: positions and times are arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .missions import Mission
from .profiles import RewardSpec


@dataclass
class MissionProgress:
    """Where a vehicle is in its mission and what it has earned so far."""

    next_index: int = 0
    reached: list[int] = field(default_factory=list)
    missed: list[int] = field(default_factory=list)
    goal_reached: bool = False
    waypoint_reward: float = 0.0
    goal_reward: float = 0.0
    step_reward: float = 0.0
    steps: int = 0
    unsafe_steps: int = 0

    @property
    def waypoints_reached(self) -> int:
        """Waypoints reached in order, the goal excluded."""
        return len(self.reached) - int(self.goal_reached)

    @property
    def reward(self) -> float:
        return self.waypoint_reward + self.goal_reward + self.step_reward

    @property
    def cost(self) -> float:
        """The paper's "cost incurred" (rover): per-step costs plus the goal bonus."""
        return self.step_reward + self.goal_reward

    @property
    def done(self) -> bool:
        return self.goal_reached


class MissionScorer:
    """Advances :class:`MissionProgress` with each position and each decision step."""

    def __init__(self, mission: Mission, reward: RewardSpec) -> None:
        self.mission = mission
        self.reward = reward
        self.progress = MissionProgress()
        self._wps = np.asarray(mission.waypoints, dtype=float)
        # plain floats for the per-fix tests: called three times per GPS fix (controller, estimate
        # and truth scorers), where numpy's per-call overhead on 2-vectors dominated
        self._wp_xy = [(float(x), float(y)) for x, y in self._wps]
        self._start_xy = (float(mission.start[0]), float(mission.start[1]))

    @property
    def waypoints_total(self) -> int:
        """Waypoints before the goal (the paper's 150 for the USV)."""
        return len(self._wps) - 1

    def target(self) -> np.ndarray:
        i = min(self.progress.next_index, len(self._wps) - 1)
        return self._wps[i]

    def leg(self) -> tuple[np.ndarray, np.ndarray]:
        """The current leg as (from, to) in ENU metres."""
        i = min(self.progress.next_index, len(self._wps) - 1)
        a = self.mission.start if i == 0 else self._wps[i - 1]
        return np.asarray(a, dtype=float), self._wps[i]

    def observe(
        self, east_m: float, north_m: float, goal_margin_m: float = 0.0, margin_m: float = 0.0
    ) -> list[int]:
        """Score one position; returns the indices newly reached (may be several, or the goal).

        ``goal_margin_m`` shrinks the goal's radius for this position, ``margin_m`` every waypoint's
        (a controller judging an uncertain estimate); scoring ground truth leaves both at 0.
        """
        pr = self.progress
        newly: list[int] = []
        e, n = float(east_m), float(north_m)
        last = len(self._wps) - 1
        while not pr.goal_reached and pr.next_index <= last:
            i = pr.next_index
            wx, wy = self._wp_xy[i]
            radius = self.reward.radius_m - max(margin_m, goal_margin_m if i == last else 0.0)
            if math.hypot(e - wx, n - wy) <= radius:
                pr.reached.append(i)
                newly.append(i)
                pr.next_index += 1
                if i == last:
                    pr.goal_reached = True
                    pr.goal_reward += self.reward.goal
                else:
                    pr.waypoint_reward += self.reward.waypoint
                continue
            if i < last and self._passed(e, n, i):
                pr.missed.append(i)
                pr.next_index += 1
                continue
            break
        return newly

    def _passed(self, east_m: float, north_m: float, i: int) -> bool:
        ax, ay = self._start_xy if i == 0 else self._wp_xy[i - 1]
        bx, by = self._wp_xy[i]
        dx, dy = bx - ax, by - ay
        length = math.hypot(dx, dy)
        if length == 0.0:
            return False
        along = ((east_m - ax) * dx + (north_m - ay) * dy) / length
        return along > length + (0.0 if self.mission.skip_missed else self.reward.radius_m)

    def step(self, east_m: float, north_m: float) -> float:
        """Charge one decision step at this position; returns the step's cost (reward)."""
        pr = self.progress
        pr.steps += 1
        safe = bool(self.mission.in_safe(np.array([east_m, north_m])))
        if not safe:
            pr.unsafe_steps += 1
        r = self.reward.safe_step if safe else self.reward.unsafe_step
        pr.step_reward += r
        return r
