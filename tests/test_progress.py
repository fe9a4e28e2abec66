"""Mission scoring: waypoints in order within the radius, passed waypoints missed, corridor costs."""

from __future__ import annotations

import numpy as np

from tvpomdp_hil.missions import corridor_mission, track_mission
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.progress import MissionScorer


def test_straight_pass_reaches_every_waypoint_and_the_goal() -> None:
    m = track_mission(5, 10.0, 0.0, 100.0)
    s = MissionScorer(m, load_profile("usv").reward)
    for x in np.arange(0.0, 70.0, 0.5):
        s.observe(x, 1.0)
    pr = s.progress
    assert pr.waypoints_reached == 5 and pr.goal_reached and pr.missed == []
    assert pr.reward == 5 * 10 + 50


def test_offset_track_misses_waypoints_and_moves_on() -> None:
    m = track_mission(5, 10.0, 0.0, 100.0)
    s = MissionScorer(m, load_profile("usv").reward)
    for x in np.arange(0.0, 35.0, 0.5):
        s.observe(x, 5.0)  # 5 m off the track: outside the 3 m radius
    for x in np.arange(35.0, 70.0, 0.5):
        s.observe(x, 0.0)
    pr = s.progress
    assert pr.missed == [0, 1, 2]
    assert pr.reached == [3, 4, 5] and pr.waypoints_reached == 2 and pr.goal_reached


def test_rover_costs_per_step_inside_and_outside_the_corridor() -> None:
    m = corridor_mission(100.0, 6.0, 0.0, 10.0)
    s = MissionScorer(m, load_profile("turtlebot").reward)
    assert s.step(10.0, 0.0) == -1
    assert s.step(10.0, 10.0) == -10
    for x in np.arange(0.0, 101.0, 0.5):
        s.observe(x, 0.0)
    pr = s.progress
    assert pr.goal_reached and pr.unsafe_steps == 1
    assert pr.cost == -1 - 10 + 5


def test_run_metrics_say_how_far_the_scored_position_ended_from_the_goal() -> None:
    from tvpomdp_hil.metrics import RunMetrics

    m = track_mission(5, 10.0, 0.0, 100.0)
    goal = m.waypoints[-1]
    rm = RunMetrics(m, load_profile("usv").reward)
    assert rm.summary()["goal_distance_m"] is None  # nothing seen yet
    rm.on_track(1.0, goal[0] - 2.0, goal[1])  # the estimate is inside the 3 m radius...
    assert rm.summary()["goal_distance_m"] == 2.0 and rm.summary()["scored_on"] == "estimate"
    rm.on_truth_position(1.0, goal[0] - 3.0, goal[1] - 1.0)  # ...the truth stops just outside it
    s = rm.summary()
    assert s["scored_on"] == "truth" and not s["goal_reached"]
    assert np.isclose(s["goal_distance_m"], np.hypot(3.0, 1.0))
