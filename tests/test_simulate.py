"""The pure step-wise simulator: seeded, paired across planners, scored on truth, and it flies."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tvpomdp_hil.brain import BrainSettings
from tvpomdp_hil.missions import Mission, track_mission
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.schedules import schedule_from_dict
from tvpomdp_hil.simulate import SimResult, simulate


def _constant(T: float):  # type: ignore[no-untyped-def]
    return schedule_from_dict({"delta_max": 0.02, "piece": [{"form": "constant", "start": 0.0, "end": 2000.0, "value": T}]})


def _usv_track() -> Mission:
    return track_mission(4, 25.0, 0.0, 1000.0)


def _run(planner: str, seed: int, T: float = 0.7, duration_s: float = 120.0) -> SimResult:
    return simulate(load_profile("usv"), _usv_track(), _constant(T), BrainSettings(planner=planner, seed=seed),
                    np.random.default_rng(seed), duration_s=duration_s)


def test_same_seed_same_run_and_seeds_differ() -> None:
    a, b, c = _run("mpse", 3), _run("mpse", 3), _run("mpse", 4)
    assert a == b
    assert dataclasses.astuple(a) != dataclasses.astuple(c)


def test_a_short_track_is_flown_to_the_goal_and_scored_on_truth() -> None:
    r = _run("oracle", 0, T=1.0)
    assert r.goal_reached and r.end_reason.startswith("controller judged the goal reached")
    assert r.waypoints_total == 4 and r.waypoints_reached >= 2
    assert r.reward == pytest.approx(10.0 * r.waypoints_reached + 50.0)  # scored on truth: +10 each, +50 the goal
    assert r.goal_distance_m <= 3.0
    assert r.mae == 0.0  # the oracle's estimator is fed the schedule
    # 125 m at 2.5 m/s is 5 decision steps of 10 s, plus the turn-in and slowing for the goal
    assert 5 <= r.decisions <= 9 and r.duration_s < 90.0
    # the steps: one per decision, 10 s apart, the truth moving toward the goal, T̂ the truth
    assert len(r.steps) == r.decisions and [s.t_s for s in r.steps] == pytest.approx(
        [10.0 * k for k in range(r.decisions)])
    assert all(s.T_hat == s.T_true == 1.0 for s in r.steps)
    assert r.steps[-1].east_m > r.steps[0].east_m + 50.0
    assert [s.next_waypoint for s in r.steps] == sorted(s.next_waypoint for s in r.steps)


def test_nominal_estimate_errs_by_the_prior_and_the_time_limit_ends_a_run() -> None:
    r = _run("nominal", 1, T=0.9, duration_s=15.0)
    assert r.mae == pytest.approx(0.4)  # T̂ is held at the prior 0.5
    assert not r.goal_reached and r.end_reason == "time limit (15 s) reached"
    assert r.duration_s == pytest.approx(15.0)


def test_the_disturbance_is_paired_across_planners_and_gps_rates() -> None:
    """Same seed: every run meets the same per-period draws, whatever the planner or the number of
    fixes drawn in between (its own stream); another seed draws others."""
    def devs(planner: str, seed: int, rate: float) -> tuple[float, ...]:
        return simulate(load_profile("usv"), _usv_track(), _constant(0.5), BrainSettings(planner=planner),
                        np.random.default_rng(seed), duration_s=40.0, gps_rate_hz=rate).deviations_rad

    ref = devs("oracle", 7, 10.0)
    assert len(ref) >= 4 and any(d != 0.0 for d in ref) and any(d == 0.0 for d in ref)
    assert all(abs(d) <= load_profile("usv").disturbance.clip_rad for d in ref)
    for other in (devs("nominal", 7, 10.0), devs("oracle", 7, 5.0)):
        n = min(len(ref), len(other))
        assert other[:n] == ref[:n]
    assert devs("oracle", 8, 10.0)[:4] != ref[:4]


def test_a_rover_corridor_run_charges_its_step_costs() -> None:
    from tvpomdp_hil.missions import corridor_mission

    p = load_profile("turtlebot")
    r = simulate(p, corridor_mission(15.0, 6.0, 1.0, 5.0), _constant(0.8), BrainSettings(planner="mpse", seed=2),
                 np.random.default_rng(2), duration_s=200.0)
    # one safe step's cost per decision in the corridor, the goal's +5 once reached
    assert r.cost == pytest.approx(-(r.decisions - r.unsafe_steps) - 10 * r.unsafe_steps + 5 * r.goal_reached)
    assert r.goal_reached


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="duration_s=0"):
        simulate(load_profile("usv"), _usv_track(), _constant(0.5), BrainSettings(), np.random.default_rng(0),
                 duration_s=0.0)
    with pytest.raises(ValueError, match="sigma=-1"):
        simulate(load_profile("usv"), _usv_track(), _constant(0.5), BrainSettings(), np.random.default_rng(0),
                 duration_s=10.0, gps_sigma_m=-1.0)
