"""Mission scoring: waypoints in order within the radius, passed waypoints missed, corridor costs."""

from __future__ import annotations

import math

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


def test_goal_margin_shrinks_only_the_goal_radius() -> None:
    m = track_mission(2, 10.0, 0.0, 100.0)  # waypoints at 10, 20 m; goal at 30 m east
    s = MissionScorer(m, load_profile("usv").reward)  # radius 3 m
    s.observe(7.5, 0.0, goal_margin_m=1.0)  # 2.5 m from waypoint 0: the margin does not apply
    s.observe(17.5, 0.0, goal_margin_m=1.0)
    assert s.progress.reached == [0, 1]
    s.observe(27.5, 0.0, goal_margin_m=1.0)  # 2.5 m from the goal: outside 3 - 1 m
    assert not s.progress.goal_reached
    s.observe(28.1, 0.0, goal_margin_m=1.0)
    assert s.progress.goal_reached


def test_the_brain_ends_a_mission_only_when_its_estimate_is_confidently_inside_the_goal() -> None:
    """Fixes straight along the last leg: the estimate crosses the 3 m radius before the goal counts, and
    the goal counts only with the estimate within half the radius; the waypoint before it counts inside
    the radius by GOAL_CONFIDENCE_Z sigma of the track (at most half the radius)."""
    from tvpomdp_hil.controller import MissionBrain

    profile = load_profile("usv")
    radius = profile.reward.radius_m
    m = track_mission(1, 20.0, 0.0, 100.0)  # one waypoint at 20 m, the goal at 40 m east
    brain = MissionBrain(profile, m)
    rng = np.random.default_rng(3)
    speed, t, accepted_at, wp_at, wp_margin = 2.5, 0.0, None, None, None
    touched_radius = False
    while t < 30.0 and accepted_at is None:
        x = speed * t
        before = brain.scorer.progress.next_index
        brain.on_fix(t, x + rng.normal(0.0, profile.gps.sigma_m), rng.normal(0.0, profile.gps.sigma_m))
        track = brain.evidence.estimate(t)
        if before == 0 and brain.scorer.progress.next_index == 1:
            wp_at = math.hypot(track.east_m - 20.0, track.north_m)
            wp_margin = brain._target_margin_m(track)
        if brain.scorer.progress.next_index == 1 and math.hypot(track.east_m - 40.0, track.north_m) <= radius:
            touched_radius = touched_radius or not brain.done
        if brain.done:
            accepted_at = math.hypot(track.east_m - 40.0, track.north_m)
        t += 0.1
    assert wp_at is not None and 0.0 < wp_margin <= 0.5 * radius
    assert wp_at <= radius - wp_margin + 1e-9  # the waypoint: inside by the margin its covariance asked for
    assert accepted_at is not None, "the goal was never accepted"
    assert touched_radius  # the estimate was inside the radius before the goal counted ...
    assert accepted_at <= 0.5 * radius + 1e-9  # ... which it did only within half of it
