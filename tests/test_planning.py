"""MPSE planner: sensible actions, safer under lower T, determinism, and equality with brute-force expectimax."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.missions import corridor_mission, track_mission
from tvpomdp_hil.model import TransitionModel, deviation_quadrature
from tvpomdp_hil.planning import Decision, MPSEPlanner, Planner, T_schedule, make_planner, reference_bearing
from tvpomdp_hil.profiles import Action, RewardSpec, load_profile
from tvpomdp_hil.progress import MissionProgress, MissionScorer

RNG = np.random.default_rng(0)


def _belief(profile, at, sigma=0.3, bearing=0.0) -> GridBelief:
    tm = TransitionModel.from_profile(profile)
    return GridBelief.from_fix(tm, np.asarray(at, float), sigma, profile.planner.extent_m, bearing)


def test_interface() -> None:
    pl = make_planner("mpse")
    assert isinstance(pl, Planner) and pl.name == "mpse"
    with pytest.raises(ValueError):
        make_planner("nope")


@pytest.mark.parametrize("bearing", [0.0, 0.9])
def test_straight_leg_full_T_heads_along_the_leg_at_full_speed(bearing: float) -> None:
    p = load_profile("usv")
    m0 = track_mission(40, 10.0, 0.0, 1000.0)
    rot = np.array([[math.cos(bearing), -math.sin(bearing)], [math.sin(bearing), math.cos(bearing)]])
    m = dataclasses.replace(m0, waypoints=m0.waypoints @ rot.T)
    pl = MPSEPlanner()
    pl.reset(m, p)
    d = pl.decide(_belief(p, [0.0, 0.0]), 0.0, 1.0, MissionProgress(), RNG)
    a = p.actions[d.action_index]
    assert a.course_offset_rad == 0.0 and a.speed_mps == p.speeds.max()
    assert d.course_rad == pytest.approx(bearing) and d.reference_bearing_rad == pytest.approx(bearing)
    assert d.q_values is not None and d.q_values.shape == (len(p.actions),)
    assert d.value == pytest.approx(d.q_values.max())


def test_off_track_usv_steers_back() -> None:
    p = load_profile("usv")
    m = track_mission(40, 10.0, 0.0, 1000.0)
    pl = MPSEPlanner()
    pl.reset(m, p)
    d = pl.decide(_belief(p, [0.0, 8.0]), 0.0, 1.0, MissionProgress(), RNG)
    assert p.actions[d.action_index].course_offset_rad < 0  # the track is to the right


def test_closed_loop_usv_reaches_every_waypoint_at_full_T() -> None:
    p = load_profile("usv")
    m = track_mission(20, 10.0, 15.0, 300.0)
    pl = MPSEPlanner()
    pl.reset(m, p)
    scorer = MissionScorer(m, p.reward)
    b = _belief(p, m.start, 1.5, m.leg_bearing(0))
    pos = np.array(m.start, float)
    rng = np.random.default_rng(5)
    for k in range(20):
        d = pl.decide(b, k * p.decision_step_s, 1.0, scorer.progress, rng)
        if d.info.get("done"):
            break
        new = pos + d.speed_mps * p.decision_step_s * np.array(
            [math.cos(d.course_rad), math.sin(d.course_rad)]
        )
        for f in np.linspace(0.0, 1.0, 50):
            scorer.observe(*(pos + f * (new - pos)))
        pos = new
        b.predict(d.action_index, 1.0, d.reference_bearing_rad)
        b.update(pos + rng.normal(0, 0.5, 2), 0.5)
    pr = scorer.progress
    assert pr.goal_reached and pr.waypoints_reached >= 19, (pr.reached, pr.missed)


def _rover_at(v: float, T: float) -> Action:
    p = load_profile("turtlebot")
    m = corridor_mission(300.0, 6.0, 0.0, 10.0)
    pl = MPSEPlanner(extrapolate=False)
    pl.reset(m, p)
    d = pl.decide(_belief(p, [50.3, v], 0.2), 0.0, T, MissionProgress(next_index=5), RNG)
    return p.actions[d.action_index]


def test_lower_T_keeps_the_rover_away_from_the_corridor_edge() -> None:
    # on the centreline the rover goes straight whatever T is
    assert _rover_at(0.0, 1.0).course_offset_rad == 0.0
    assert _rover_at(0.0, 0.2).course_offset_rad == 0.0
    # 2 m left of the centre (edge at 3 m): straight is safe only if it never slips
    assert _rover_at(2.0, 1.0).course_offset_rad == 0.0
    assert _rover_at(2.0, 0.3).course_offset_rad < 0.0


def test_same_inputs_same_decision() -> None:
    p = load_profile("usv")
    m = track_mission(40, 10.0, 20.0, 400.0)
    runs = []
    for _ in range(2):
        pl = MPSEPlanner()
        pl.reset(m, p)
        out = []
        for k, T in enumerate([0.9, 0.88, 0.86]):
            b = _belief(p, [k * 20.0, 1.0], 1.0)
            out.append(pl.decide(b, 10.0 * k, T, MissionProgress(next_index=2 * k), np.random.default_rng(k)))
        runs.append(out)
    for d1, d2 in zip(*runs, strict=True):
        assert d1.action_index == d2.action_index and d1.value == d2.value
        np.testing.assert_array_equal(d1.q_values, d2.q_values)
        assert d1.info == d2.info


def test_T_schedule_respects_the_rate_bound() -> None:
    s = T_schedule(0.5, 0.1, 6, 0.02)
    np.testing.assert_allclose(np.diff(s), 0.02)
    s = T_schedule(0.99, 0.02, 5, 0.02)
    assert s.max() <= 1.0 and s[0] == 0.99
    np.testing.assert_array_equal(T_schedule(0.4, 0.0, 3, 0.02), [0.4, 0.4, 0.4])


def test_extrapolation_uses_the_trend_of_T_hat() -> None:
    p = load_profile("usv")
    m = track_mission(40, 10.0, 0.0, 1000.0)
    pl = MPSEPlanner()
    pl.reset(m, p)
    b = _belief(p, [0.0, 0.0])
    pl.decide(b, 0.0, 0.9, MissionProgress(), RNG)
    d = pl.decide(b, 10.0, 0.89, MissionProgress(), RNG)
    np.testing.assert_allclose(d.info["T_seq"], [0.89, 0.88, 0.87, 0.86])


def test_done_mission_stops() -> None:
    p = load_profile("usv")
    m = track_mission(3, 10.0, 0.0, 1000.0)
    pl = MPSEPlanner()
    pl.reset(m, p)
    d = pl.decide(_belief(p, [40.0, 0.0]), 0.0, 1.0, MissionProgress(next_index=4, goal_reached=True), RNG)
    assert isinstance(d, Decision) and d.speed_mps == 0.0 and d.info["done"]


# ------------------------------------------------------------------------------------------------
# brute force


def _tiny_problem(courses_deg=(-30.0, 0.0, 30.0)):
    base = load_profile("turtlebot")
    acts = tuple(Action(i, 0.22, math.radians(d), f"steer={d:+g}") for i, d in enumerate(courses_deg))
    p = dataclasses.replace(
        base,
        actions=acts,
        decision_step_s=10.0,
        reward=RewardSpec(waypoint=3.0, goal=5.0, radius_m=0.8, safe_step=-1.0, unsafe_step=-10.0),
        planner=dataclasses.replace(base.planner, cell_m=1.0, extent_m=8.0, horizon_steps=3, discount=0.9),
    )
    m = corridor_mission(12.0, 4.0, 0.0, 1.5)
    return p, m


def _crossing_share(su: float, du: float, uw: float, cell: float) -> float:
    """Brute force of the crossing rule: share of the landing mass (bilinear rows fl, fl+1) at or past
    the station, minus 1 if the start already was."""
    fl = math.floor(du / cell)
    f = du / cell - fl
    after = (1 - f) * (su + fl * cell >= uw - 1e-9) + f * (su + (fl + 1) * cell >= uw - 1e-9)
    return float(after) - float(su >= uw)


def _seg_dist(q, a, b) -> float:
    ab = b - a
    L2 = float(ab @ ab)
    t = 0.0 if L2 == 0 else min(1.0, max(0.0, float((q - a) @ ab) / L2))
    return float(np.linalg.norm(q - (a + t * ab)))


@pytest.mark.parametrize("start", [(2.0, 0.5), (3.0, 1.5), (4.0, -1.5), (10.0, 0.5), (6.0, 2.5)])
@pytest.mark.parametrize("T_hat", [1.0, 0.6])
@pytest.mark.parametrize("variant", ["separate", "shared"])
def test_value_iteration_equals_brute_force_expectimax(start, T_hat, variant) -> None:
    # "shared": courses 10° apart and clip 10°, so deviation nodes coincide with neighbours' moves
    courses, n_deep = ((-30.0, 0.0, 30.0), 2) if variant == "separate" else ((-10.0, 0.0, 10.0), 1)
    p, m = _tiny_problem(courses)
    # straight moves (the brute force below takes every course at once)
    pl = MPSEPlanner(
        deep_speeds=9, deeper_speeds=9, n_quad=3, n_quad_deep=n_deep, extrapolate=False, model_turns=False
    )
    pl.reset(m, p)
    pb = pl.problem
    tm = pb.tm
    progress = MissionProgress(next_index=1)
    beta = reference_bearing(m, progress)
    b0 = GridBelief.from_fix(tm, np.asarray(start, float), 0.05, 8.0, beta)
    lay = pb.layout_for(b0, progress, beta)
    g = lay.grid
    fi = g.fractional_index(g.frame.to_frame(np.asarray(start, float)))
    i0, j0 = int(round(fi[0])), int(round(fi[1]))
    onehot = np.zeros(g.shape)
    onehot[i0, j0] = 1.0
    d = pl.decide(GridBelief(tm, g, onehot), 0.0, T_hat, progress, RNG)
    assert pb._layout is lay  # same placement

    na, nc, M = pb.n_along, pb.n_cross, pb.margin
    ph, pw = na + 2 * M, nc + 2 * M
    gamma, H = pb.gamma, pb.horizon
    quad = {0: deviation_quadrature(p.disturbance.sigma_rad, p.disturbance.clip_rad, 3)}
    quad[1] = deviation_quadrature(p.disturbance.sigma_rad, p.disturbance.clip_rad, n_deep)
    L = 0.22 * 10.0
    wps, vals, radii = lay.wps_uv, lay.wp_values, pb.aim_radii_m

    def centre(i, j):  # padded index -> frame coordinates
        return np.array([g.u0 + (i - M + 0.5) * g.cell_m, g.v0 + (j - M + 0.5) * g.cell_m])

    def crossing(i, j, course):
        s = centre(i, j)
        e = s + L * np.array([math.cos(course), math.sin(course)])
        tot = 0.0
        for w in range(len(wps)):
            share = _crossing_share(s[0], e[0] - s[0], wps[w, 0], g.cell_m)
            if share != 0:
                hit = float(np.mean([_seg_dist(wps[w], s, e) <= r for r in radii]))
                tot += share * vals[w] * hit
        return tot

    memo: dict = {}

    def V(i, j, depth):
        flat = i * pw + j
        interior = M <= i < M + na and M <= j < M + nc
        if lay.done[flat]:
            return 0.0
        if depth == H or not interior or lay.absorbing[flat]:
            return float(lay.terminal[flat])
        key = (i, j, depth)
        if key not in memo:
            memo[key] = max(Q(i, j, a, depth) for a in range(len(p.actions)))
        return memo[key]

    def Q(i, j, a, depth):
        if lay.done[i * pw + j]:
            return 0.0
        T = T_hat
        off = p.actions[a].course_offset_rad
        model = tm if depth == 0 else pb.tm_deep
        th, wq = quad[min(depth, 1)]
        total = 0.0
        for kern, weight, rew in (
            (model.nominal[a], T, crossing(i, j, off)),
            (
                model.deviation[a],
                1 - T,
                sum(w * crossing(i, j, off + t) for t, w in zip(th, wq, strict=True)),
            ),
        ):
            future = 0.0
            for di, dj, w in zip(kern.di, kern.dj, kern.w, strict=True):
                ti, tj = i + di, j + dj
                future += w * (lay.step_reward[ti * pw + tj] + gamma * V(ti, tj, depth + 1))
            total += weight * (rew + future)
        return total

    want = np.array([Q(i0 + M, j0 + M, a, 0) for a in range(3)])
    assert ph * pw == lay.terminal.size
    np.testing.assert_allclose(d.q_values, want, rtol=1e-10, atol=1e-9)
    assert d.action_index == int(np.argmax(want))


def test_path_geometry_matches_the_mission() -> None:
    from tvpomdp_hil.planning.geometry import PathGeometry

    m = corridor_mission(300.0, 6.0, 15.0, 10.0)
    geo = PathGeometry(m)
    rng = np.random.default_rng(2)
    centre = np.array([120.0, 8.0])
    pts = centre + rng.uniform(-40, 40, (500, 2))
    met = geo.metrics(pts, 5, centre, 60.0)
    want_out = np.maximum(m.distance_to_corridor(pts) - 3.0, 0.0)
    np.testing.assert_allclose(met.outside_m, want_out, atol=0.01)  # centreline simplified to 1 cm
    # points on the path: no cross-track, remaining = total − path length so far
    on = m.waypoints[8] + 0.3 * (m.waypoints[9] - m.waypoints[8])
    one = geo.metrics(on[None, :], 5, centre, 60.0)
    assert one.cross_track_m[0] == pytest.approx(0.0, abs=1e-9)
    s = geo.station_m(8) + 0.3 * np.linalg.norm(m.waypoints[9] - m.waypoints[8])
    assert one.remaining_m[0] == pytest.approx(geo.total_m - s)


_USV = load_profile("usv")
_TRACK = track_mission(60, 10.0, 20.0, 400.0)
_PLANNER = MPSEPlanner(extrapolate=False)
_PLANNER.reset(_TRACK, _USV)


@settings(max_examples=25, deadline=None)
@given(
    k=st.integers(0, 59),
    du=st.floats(-8.0, 8.0),
    dv=st.floats(-15.0, 15.0),
    T=st.floats(0.0, 1.0),
    sigma=st.floats(0.2, 3.0),
)
def test_decisions_are_valid_and_repeatable(k: int, du: float, dv: float, T: float, sigma: float) -> None:
    prev = _TRACK.start if k == 0 else _TRACK.waypoints[k - 1]
    at = np.asarray(prev) + np.array([du, dv])
    b = _belief(_USV, at, sigma, _TRACK.leg_bearing(k))
    d1 = _PLANNER.decide(b, 0.0, T, MissionProgress(next_index=k), RNG)
    d2 = _PLANNER.decide(b.copy(), 0.0, T, MissionProgress(next_index=k), RNG)
    assert 0 <= d1.action_index < len(_USV.actions)
    assert np.all(np.isfinite(d1.q_values)) and d1.value == d1.q_values.max()
    assert d1.action_index == d2.action_index and np.array_equal(d1.q_values, d2.q_values)
    assert -math.pi <= d1.course_rad < math.pi


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), n_radii=st.integers(1, 4))
def test_crossing_rewards_over_several_radii_are_the_mean_of_single_radius_ones(seed: int, n_radii: int) -> None:
    from tvpomdp_hil.model import Grid, LegFrame, waypoint_crossing_rewards

    rng = np.random.default_rng(seed)
    g = Grid(LegFrame(np.zeros(2), 0.3), -4.0, -8.0, 1.0, 14, 16)
    ang = rng.uniform(-1.7, 1.7, 6)
    L = rng.uniform(0.0, 12.0, 6)
    disp = np.stack([L * np.cos(ang), L * np.sin(ang)], -1)
    act, wt = np.array([0, 0, 1, 1, 2, 2]), rng.random(6)
    wps = np.stack([rng.uniform(-4, 15, 5), rng.uniform(-8, 8, 5)], -1)
    vals = rng.uniform(1, 10, 5)
    radii = np.sort(rng.uniform(0.5, 5.0, n_radii))
    rows = np.arange(g.n_along)
    got = waypoint_crossing_rewards(rows, g, disp, act, wt, 3, wps, vals, radii)
    want = np.mean([waypoint_crossing_rewards(rows, g, disp, act, wt, 3, wps, vals, float(r)) for r in radii], axis=0)
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert np.any(want != 0.0)


def test_turn_offsets_match_the_pure_slew_arc() -> None:
    from tvpomdp_hil.planning.mpse import turn_offsets

    v, w, step = 2.5, math.radians(30.0), 10.0
    R = v / w
    moves = np.array([[0.0, v * step], [v * step, 0.0], [0.0, -v * step], [0.0, 0.0]])
    off = turn_offsets(moves, 0.0, step, w, None, n_samples=4001)
    # a 90° left turn from east: the track after the arc runs north, R to the east of the move, and
    # R(π/2 − 1) behind it; no turn, no offset; mirrored for the right turn
    np.testing.assert_allclose(off[0], [R, -R * (math.pi / 2 - 1.0)], atol=1e-3)
    np.testing.assert_allclose(off[1], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(off[2], [R, R * (math.pi / 2 - 1.0)], atol=1e-3)
    np.testing.assert_allclose(off[3], [0.0, 0.0], atol=1e-12)
    # with the gain's exponential tail the turn ends later: further out than the pure slew
    assert turn_offsets(moves[:1], 0.0, step, w, 1.0)[0, 0] > R


def test_turn_model_credits_a_sharp_pass_at_speed_less() -> None:
    """3 m short of a waypoint's station and 5 m right of it, on the leg's bearing: taken at once, the
    full-speed course through the waypoint earns it; with the boat's turn modelled (~5 m radius at
    2.5 m/s) the same pass misses, while a move along the leg keeps its credit where it had one."""
    from tvpomdp_hil.missions import Mission
    from tvpomdp_hil.model import Grid, LegFrame

    profile = load_profile("usv")
    mission = Mission("track", np.array([[0.0, 40.0], [40.0, 40.0]]), np.zeros(2))
    grid = Grid(LegFrame(np.zeros(2), math.pi / 2), 30.0, -10.0, 2.0, 10, 10)
    i, j = 3, 2  # cell centre (u, v) = (37, -5)
    wps = grid.frame.to_frame(np.array([[0.0, 40.0]]))
    out = {}
    for turns in (False, True):
        planner = MPSEPlanner(model_turns=turns)
        planner.reset(mission, profile)
        disp, row, weight = planner.problem.root_outcomes
        A = len(profile.actions)
        out[turns] = planner.problem.crossing_rewards(np.array([i]), grid, disp, row, weight, 2 * A, wps, np.array([10.0]))
    fast = [a.index for a in profile.actions if a.speed_mps == profile.speeds.max()]
    best_fast = max(fast, key=lambda a: out[False][a, 0, j])
    assert out[False][best_fast, 0, j] > 5.0
    assert out[True][best_fast, 0, j] < out[False][best_fast, 0, j] - 5.0
    # the offsets are 0 for a move along the leg: that credit is the same either way
    along = [a.index for a in profile.actions if a.course_offset_rad == 0.0 and a.speed_mps > 0]
    np.testing.assert_allclose(out[True][along, 0, :], out[False][along, 0, :], atol=1e-9)


def test_a_leg_rising_less_than_the_radius_in_the_frame_is_a_turn() -> None:
    """The random USV mission of seed 11 as the SITL's home placed it: after a 6.6 m second leg the goal
    lies 56 m away at 89° to the first leg's frame, its station only 0.9 m past the second waypoint's.
    Paid by crossing, the rows past that station would be 'done' (value 0) however far from the goal,
    and the boat waited short of the corner; as a turn, the goal is valued by its distance instead and
    the plan heads down the leg under way."""
    p = load_profile("usv")
    from tvpomdp_hil.missions import Mission

    wps = np.array([[-24.688, -24.363], [-25.510, -30.890], [-65.887, 7.995]])
    m = Mission("track", wps, np.zeros(2))
    pl = MPSEPlanner()
    pl.reset(m, p)
    beta = math.atan2(wps[0, 1], wps[0, 0])
    tm = TransitionModel.from_profile(p)
    b = GridBelief.from_fix(tm, np.array([-16.0, -1.6]), 0.6, p.planner.extent_m, beta)
    d = pl.decide(b, 0.0, 0.5, MissionProgress(), RNG)
    near = pl.problem.near_waypoints(pl.problem._layout.grid, 0)
    assert near.turn and near.idx_all.tolist() == [0, 1, 2] and near.uv.shape[0] == 2
    assert not pl.problem._layout.done.any()
    assert d.speed_mps > 0.0
    to_wp = math.atan2(wps[0, 1] - b.mean_enu[1], wps[0, 0] - b.mean_enu[0])
    assert abs(math.remainder(d.course_rad - to_wp, 2 * math.pi)) < math.radians(45)
