"""The risk value-to-go: value iteration of the rover MDP over a whole fork corridor, per T bucket."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.missions import Mission, fork_corridor_mission
from tvpomdp_hil.planning.problem import GridTVPOMDP
from tvpomdp_hil.planning.risk_to_go import CorridorRiskToGo
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.progress import MissionProgress

PROFILE = Path(__file__).parent / "data" / "turtlebot-90s-forks.toml"
# one fork: a 60 m lead-in 6 m wide, a 60 m channel 2 m wide on y = 0 beside a detour 6 m wide along
# y = 20 (40 m, two steps, longer), the goal at 120 m, a 60 m run-out
FORK = dict(length_m=120.0, width_m=6.0, channel_width_m=2.0, bend_m=20.0, legs=1, value_to_go="risk")
JUNCTION = np.array([57.0, 0.0])  # 3 m before the fork, on the start line


@pytest.fixture(scope="module")
def risk() -> CorridorRiskToGo:
    return CorridorRiskToGo(fork_corridor_mission(**FORK), load_profile(PROFILE))


def _course_deg(risk: CorridorRiskToGo, point: np.ndarray, T: float) -> float:
    q = risk.action_values(point, T)
    return float(np.degrees(load_profile(PROFILE).course_offsets[int(np.argmax(q))]))


def test_at_a_fork_the_value_prefers_the_channel_when_slips_are_rare_and_the_detour_when_they_are_common(
    risk: CorridorRiskToGo,
) -> None:
    assert _course_deg(risk, JUNCTION, 1.0) == pytest.approx(0.0, abs=5.0)  # straight into the channel
    assert _course_deg(risk, JUNCTION, 0.1) >= 45.0  # up into the detour


def test_the_value_iteration_converged_to_its_own_backup(risk: CorridorRiskToGo) -> None:
    rng = np.random.default_rng(5)
    for T in (1.0, 0.1):
        table = risk.table(T)
        assert risk.sweeps[risk.bucket(T)] < risk.max_sweeps
        n_u, n_v = table.shape
        goal_u = 120.0
        for _ in range(25):
            i, j = int(rng.integers(0, n_u)), int(rng.integers(0, n_v))
            u, v = risk.grid.u_centres[i], risk.grid.v_centres[j]
            if u >= goal_u:
                continue  # absorbing rows
            best = float(np.max(risk.action_values(risk.frame.to_enu(np.array([u, v])), T)))
            # a Gauss-Seidel sweep that moved nothing by more than tol: the Bellman residual is that small
            assert best == pytest.approx(float(table[i, j]), abs=20 * risk.tol)


def test_no_route_is_worth_more_than_a_straight_run_at_the_goal(risk: CorridorRiskToGo) -> None:
    """Every step costs at least 1 (only where it lands counts, so a step may cut a corner of ``H_safe``)
    and the goal pays 5 once, on the step that crosses its station within the reach radius: from a cell
    at least ``n`` steps from the goal's radius the return is at most ``−Σ_{k<n−1} γ^k + 5·γ^(n−1)``,
    and straight ahead along the wide lead-in at T = 1 it lies between the six- and the seven-step run
    (19.8 m steps from 0.5 m to 120 m: the bilinear splat lands part of the mass a cell further)."""
    g, L, c = risk.gamma, risk.step_len_m, risk.cell_m
    goal = np.array([120.0, 0.0])
    n_u, n_v = risk.grid.shape

    def bound(n: int) -> float:
        return -(1.0 - g ** (n - 1)) / (1.0 - g) + 5.0 * g ** (n - 1)

    for T in (1.0, 0.5, 0.1):
        table = risk.table(T)
        for i in range(0, n_u, 7):
            for j in range(0, n_v, 5):
                uv = np.array([risk.grid.u_centres[i], risk.grid.v_centres[j]])
                if uv[0] >= goal[0]:
                    continue
                # a move's splat lands up to a cell's diagonal beyond the move
                n = max(1, math.ceil((float(np.hypot(*(uv - goal))) - 2.0) / (L + 1.5 * c) - 1e-9))
                assert float(table[i, j]) <= bound(n) + 1e-9, (uv, T)
    i0, j0 = np.round(risk.grid.fractional_index(np.array([0.5, 0.5]))).astype(int)
    assert bound(7) - 1e-9 <= float(risk.table(1.0)[i0, j0]) <= bound(6)


def test_slips_cost_value_and_values_are_cached_per_bucket(risk: CorridorRiskToGo) -> None:
    v_hi, v_lo = float(risk(JUNCTION, 1.0)), float(risk(JUNCTION, 0.1))
    assert v_hi > v_lo + 1.0  # a slip can only add risk to the same route
    assert risk.table(0.51) is risk.table(0.49)  # one bucket of 0.05
    assert risk.table(0.53) is not risk.table(0.49)
    with pytest.raises(ValueError, match="T must be in"):
        risk.table(1.2)


def test_a_point_off_the_table_costs_a_step_outside_per_step_length_of_the_way(risk: CorridorRiskToGo) -> None:
    edge_v = risk.grid.v0 + risk.grid.n_cross * risk.cell_m
    near, far = np.array([20.0, edge_v - 0.5 * risk.cell_m]), np.array([20.0, edge_v + 19.8 - 0.5 * risk.cell_m])
    assert float(risk(far, 0.5)) == pytest.approx(float(risk(near, 0.5)) - 10.0, abs=1e-6)


def test_the_planner_uses_it_as_its_terminal_value_under_the_estimate() -> None:
    profile = load_profile(PROFILE)
    m = fork_corridor_mission(**FORK)
    m = Mission(m.kind, m.waypoints, m.start, m.corridor_centerline, m.corridor_half_width_m, m.value_to_go,
                m.corridor_half_widths_m, "leg")
    pb = GridTVPOMDP(m, profile)
    assert pb.risk_to_go is not None
    belief = GridBelief.from_profile(profile, np.array([40.0, 0.0]))
    progress = MissionProgress()
    beta = pb.reference_bearing(belief, progress)
    with pytest.raises(ValueError, match="needs T_hat"):
        pb.layout_for(belief, progress, beta, 0.0)
    hi = pb.layout_for(belief, progress, beta, 0.0, T_hat=0.98)
    pts = pb.local(belief, progress, beta, 0.0, T_hat=0.98).padded.centres_enu().reshape(-1, 2)
    live = ~hi.done
    np.testing.assert_allclose(hi.terminal[live], pb.risk_to_go(pts, 1.0)[live])
    lo = pb.layout_for(belief, progress, beta, 0.0, T_hat=0.1)
    assert lo is not hi and not np.allclose(lo.terminal[live], hi.terminal[live])
    assert pb.layout_for(belief, progress, beta, 0.0, T_hat=0.11) is lo  # same bucket: the layout is reused


def test_a_mission_table_asks_for_it_and_a_track_mission_is_refused() -> None:
    from tvpomdp_hil.config import Table
    from tvpomdp_hil.missions import mission_from_table, track_mission

    fork = {k: v for k, v in FORK.items() if k != "value_to_go"}
    m = mission_from_table(Table({"kind": "corridor", "shape": "forks", "value_to_go": "risk", "frame": "leg", **fork}, "t"))
    assert m.value_to_go == "risk" and m.frame == "leg" and np.allclose(m.waypoints, [[120.0, 0.0]])
    with pytest.raises(ValueError, match="needs a corridor mission"):
        CorridorRiskToGo(track_mission(3, 10.0, 0.0, 100.0), load_profile(PROFILE))
