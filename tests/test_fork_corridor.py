"""The forks corridor: a narrow channel beside a wide detour, as segments with their own half-widths,
seen alike by the scorer (Mission.in_safe), the planner's corridor distance and the geodesic."""

from __future__ import annotations

import numpy as np
import pytest

from tvpomdp_hil.config import Table
from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.metrics import mission_from_metadata, mission_to_metadata
from tvpomdp_hil.missions import Mission, fork_corridor_mission, mission_from_table
from tvpomdp_hil.planning.geodesic import CorridorGeodesic
from tvpomdp_hil.planning.geometry import PathGeometry

# a 40 m lead-in 6 m wide, three forks of 40 m (channel 2 m wide on y = 0, detour 6 m wide along
# y = 16, -16, 16), the goal at 160 m, a 40 m run-out
FORKS = dict(length_m=160.0, width_m=6.0, channel_width_m=2.0, bend_m=16.0, legs=3)

# (point, inside H_safe): the channel's edge at |y| = 1, the detour's band 13..19 and the square legs
POINTS = [
    ((60.0, 0.0), True), ((60.0, 0.9), True), ((60.0, -0.9), True), ((60.0, 1.1), False),
    ((60.0, -1.5), False), ((60.0, 8.0), False), ((60.0, 13.2), True), ((60.0, 18.8), True),
    ((60.0, 19.3), False), ((80.0, 8.0), True), ((82.8, 0.0), True), ((83.3, 8.0), False),
    ((83.5, 0.5), True), ((100.0, 1.2), False), ((157.5, 10.0), True),
    ((100.0, -16.0), True), ((100.0, 16.0), False), ((82.0, -10.0), True), ((122.0, 10.0), True),
    ((140.0, 16.0), True), ((140.0, -16.0), False),
]


def _forks() -> Mission:
    return fork_corridor_mission(**FORKS)


def test_a_fork_corridor_is_a_narrow_channel_beside_a_wide_detour() -> None:
    m = _forks()
    assert m.value_to_go == "geodesic" and np.allclose(m.waypoints, [[160.0, 0.0]]) and np.allclose(m.start, 0.0)
    # the lead-in and the run-out past the goal are wide
    np.testing.assert_array_equal(m.in_safe(np.array([[20.0, 2.8], [20.0, 3.2], [190.0, -2.8], [190.0, 3.2]])),
                                  [True, False, True, False])
    pts = np.array([p for p, _ in POINTS])
    want = np.array([inside for _, inside in POINTS])
    np.testing.assert_array_equal(m.in_safe(pts), want)
    hw = m.segment_half_widths()
    assert hw.shape == (len(m.corridor_centerline) - 1,) and set(hw.tolist()) == {1.0, 3.0}


def test_the_planners_corridor_distance_and_the_geodesic_see_the_same_channel() -> None:
    m = _forks()
    pts = np.array([p for p, _ in POINTS])
    want = np.array([inside for _, inside in POINTS])
    met = PathGeometry(m).metrics(pts, 0, np.array([100.0, 8.0]), 80.0)
    np.testing.assert_array_equal(met.outside_m == 0.0, want)
    assert met.outside_m[3] == pytest.approx(0.1) and met.outside_m[6] == pytest.approx(0.0)
    assert met.outside_m[5] == pytest.approx(5.0)  # 5 m below the detour's band, 7 above the channel
    g = CorridorGeodesic(m)
    xs = g.origin[0] + g.cell_m * np.arange(g.inside.shape[0])
    ys = g.origin[1] + g.cell_m * np.arange(g.inside.shape[1])
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1)
    np.testing.assert_array_equal(g.inside, m.in_safe(grid))  # every cell of the table
    # along the channel the way to the goal is straight; from the detour's far side it is longer
    assert float(g(np.array([0.0, 0.0]))) == pytest.approx(160.0, rel=0.01)
    assert float(g(np.array([60.0, 16.0]))) > float(g(np.array([60.0, 0.0]))) + 5.0  # down a square leg first


def test_fork_fields_in_a_table_and_the_log_metadata() -> None:
    m = mission_from_table(Table({"kind": "corridor", "shape": "forks", "value_to_go": "geodesic", **FORKS}, "t"))
    np.testing.assert_array_equal(m.segment_half_widths(), _forks().segment_half_widths())
    back = mission_from_metadata(mission_to_metadata(m))
    np.testing.assert_array_equal(back.corridor_half_widths_m, m.corridor_half_widths_m)
    np.testing.assert_array_equal(back.in_safe(np.array([p for p, _ in POINTS])), m.in_safe(np.array([p for p, _ in POINTS])))
    with pytest.raises(ConfigError, match="geodesic"):
        mission_from_table(Table({"kind": "corridor", "shape": "forks", **FORKS}, "t"))
    with pytest.raises(ConfigError, match="channel_width_m"):
        mission_from_table(Table({"kind": "corridor", "shape": "forks", "value_to_go": "geodesic",
                                  **{**FORKS, "channel_width_m": 7.0}}, "t"))
    with pytest.raises(ConfigError, match="channel_width_m"):
        mission_from_table(Table({"kind": "corridor", "length_m": 300.0, "width_m": 6.0, "channel_width_m": 2.0}, "t"))
    with pytest.raises(ValueError, match="one positive half-width per"):
        Mission("corridor", m.waypoints, m.start, m.corridor_centerline, 3.0, "geodesic", np.ones(2))


def test_the_leg_frame_holds_the_planners_courses_to_the_start_goal_line() -> None:
    from tvpomdp_hil.planning.problem import GridTVPOMDP
    from tvpomdp_hil.profiles import load_profile
    from tvpomdp_hil.progress import MissionProgress

    p = load_profile("turtlebot")
    route = _forks()
    leg = Mission(route.kind, route.waypoints, route.start, route.corridor_centerline, route.corridor_half_width_m,
                  route.value_to_go, route.corridor_half_widths_m, "leg")

    class _At:  # what reference_bearing reads of a belief: its mean
        mean_enu = np.array([40.0, 10.0])  # up a detour's square leg: the shortest way on runs back down it

    progress = MissionProgress()
    b_route = GridTVPOMDP(route, p).reference_bearing(_At(), progress)
    b_leg = GridTVPOMDP(leg, p).reference_bearing(_At(), progress)
    assert b_leg == pytest.approx(0.0)  # east: start to goal
    assert abs(b_route) > np.radians(45.0)  # the shortest route's direction is not east there
    m = mission_from_table(Table({"kind": "corridor", "shape": "forks", "value_to_go": "geodesic", "frame": "leg",
                                  **FORKS}, "t"))
    assert m.frame == "leg" and mission_from_metadata(mission_to_metadata(m)).frame == "leg"
    assert _forks().frame == "route"
    with pytest.raises(ValueError, match="frame"):
        Mission(route.kind, route.waypoints, route.start, frame="north")


def test_the_replay_draws_each_segments_own_edges() -> None:
    """The plot's H_safe edges of a fork corridor are each segment's two sides at its own half-width,
    and they lie on the boundary of H_safe: just inside a side's midpoint is safe, just outside is not
    (except where another segment's band covers it, at the junctions)."""
    from tvpomdp_hil.replay import corridor_edges

    m = _forks()
    centre = np.asarray(m.corridor_centerline, dtype=float)
    edges = corridor_edges(m)
    assert len(edges) == 2 * (len(centre) - 1)
    on_boundary = 0
    for k, e in enumerate(edges):
        seg_mid = (centre[k // 2] + centre[k // 2 + 1]) / 2
        mid = e.mean(axis=0)
        offset = float(np.hypot(*(mid - seg_mid)))
        assert offset == pytest.approx(m.segment_half_widths()[k // 2])
        out = (mid - seg_mid) / offset
        inside, outside = m.in_safe(np.array([mid - 0.05 * out, mid + 0.05 * out]))
        on_boundary += bool(inside and not outside)
    assert on_boundary >= len(edges) // 2
