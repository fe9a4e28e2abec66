"""The task's time limit in the planning problem: what lies beyond reach by then is worth nothing."""

from __future__ import annotations

import numpy as np
import pytest

from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.brain import BrainSettings, MissionBrain
from tvpomdp_hil.missions import track_mission
from tvpomdp_hil.model import TransitionModel
from tvpomdp_hil.planning.problem import TIE_BREAK, GridTVPOMDP, ProblemOptions
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.progress import MissionProgress


def _problem(limit: float | None) -> GridTVPOMDP:
    return GridTVPOMDP(track_mission(60, 10.0, 0.0, 1000.0), load_profile("usv"), ProblemOptions(time_limit_s=limit))


def test_reach_is_full_speed_travel_left_after_the_horizon() -> None:
    pb = _problem(200.0)
    assert pb.step_len_m == pytest.approx(25.0) and pb.horizon == 4 and pb.step_s == 10.0
    assert pb.reach_m(0.0) == pytest.approx(25.0 * (200.0 - 40.0) / 10.0)
    assert pb.reach_m(170.0) == 0.0  # the limit falls inside the horizon
    assert _problem(None).reach_m(0.0) is None and pb.reach_m(None) is None


@pytest.mark.parametrize("reach", [0.0, 7.0, 33.0, 140.0, 1e6])
def test_reachable_value_is_the_discounted_sum_over_waypoints_in_reach(reach: float) -> None:
    pb = _problem(1000.0)
    s, v, g, L = pb._stations, pb._values, pb.gamma, pb.step_len_m
    rng = np.random.default_rng(1)
    target = rng.integers(0, s.size, 40)
    togo = rng.uniform(0.0, 30.0, 40)
    got = pb._reachable_value(target, togo, reach)
    for j, d, x in zip(target, togo, got, strict=True):
        full = sum(v[k] * g ** ((s[k] - s[j]) / L) for k in range(j, s.size))
        want = sum(v[k] * g ** ((s[k] - s[j]) / L) for k in range(j, s.size) if s[k] - s[j] + d <= reach)
        want += TIE_BREAK * full  # nothing in reach: progress still breaks the tie
        assert x == pytest.approx(want, abs=1e-9)


def test_the_terminal_value_falls_as_the_limit_nears_and_no_limit_keeps_it() -> None:
    p = load_profile("usv")
    tm = TransitionModel.from_profile(p)
    b = GridBelief.from_fix(tm, np.zeros(2), 0.5, p.planner.extent_m, 0.0)
    free = _problem(None).layout_for(b, MissionProgress(), 0.0, 0.0).terminal
    pb = _problem(150.0)
    early = pb.layout_for(b, MissionProgress(), 0.0, 0.0).terminal  # 275 m of reach on a 610 m track
    late = pb.layout_for(b, MissionProgress(), 0.0, 120.0).terminal  # the limit inside the horizon
    assert np.all(early <= free + 1e-9) and np.all(late <= early + 1e-9)
    assert late.max() < early.max() < free.max()
    far = _problem(1e5).layout_for(b, MissionProgress(), 0.0, 0.0).terminal  # never binds: same as none
    np.testing.assert_array_equal(far, free)


def test_every_planner_takes_the_time_limit_as_an_option() -> None:
    p = load_profile("usv")
    m = track_mission(20, 10.0, 0.0, 1000.0)
    for planner in ("mpse", "oracle", "nominal", "dt-pomdp", "ta-pbvi", "ta-despot"):
        brain = MissionBrain(p, m, BrainSettings(planner=planner, planner_options={"time_limit_s": 120.0}))
        assert brain.planner.problem.time_limit_s == 120.0, planner
        assert MissionBrain(p, m, BrainSettings(planner=planner)).planner.problem.time_limit_s is None  # off by default
    with pytest.raises(ValueError, match="time_limit_s"):
        ProblemOptions(time_limit_s=0.0)
