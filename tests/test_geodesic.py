"""The geodesic value-to-go of a corridor: shortest distance through H_safe, its bearing, the missions
that use it, and that the planner plans on it only when the mission asks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tvpomdp_hil.brain import BrainSettings
from tvpomdp_hil.config import Table
from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.metrics import mission_from_metadata, mission_to_metadata
from tvpomdp_hil.missions import (
    Mission,
    corridor_mission,
    meander_corridor_mission,
    mission_from_table,
    zigzag_corridor_mission,
)
from tvpomdp_hil.planning.geodesic import CorridorGeodesic
from tvpomdp_hil.planning.problem import GridTVPOMDP
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.schedules import schedule_from_dict
from tvpomdp_hil.simulate import SimResult, simulate


def _straight(value_to_go: str = "geodesic") -> Mission:
    m = corridor_mission(60.0, 6.0, 0.0, 10.0)
    return Mission(m.kind, m.waypoints, m.start, m.corridor_centerline, m.corridor_half_width_m, value_to_go)


def test_in_a_straight_corridor_the_geodesic_is_the_straight_distance() -> None:
    g = CorridorGeodesic(_straight())
    pts = np.array([[0.0, 0.0], [10.0, 2.5], [30.0, -2.0], [55.0, 1.0], [60.0, 0.0]])
    want = np.hypot(*(pts - [60.0, 0.0]).T)
    np.testing.assert_allclose(g(pts), want, rtol=0.027, atol=0.2)  # 16-neighbour graph: <= 2.7 % long


def test_outside_the_corridor_the_way_back_in_is_added() -> None:
    g = CorridorGeodesic(_straight())
    inside, outside = g(np.array([20.0, 3.0])), g(np.array([20.0, 8.0]))  # the edge is at 3 m
    assert float(outside) == pytest.approx(float(inside) + 5.0, abs=0.3)
    far = g(np.array([20.0, 80.0]))  # beyond the table's reach: its straight distance to the edge added
    assert float(far) == pytest.approx(float(inside) + 77.0, abs=0.5)


def test_a_zigzag_geodesic_runs_through_the_inner_corners() -> None:
    # legs at 45 degrees: the inner corner of each bend lies w / cos 45 deg from the centreline's corner
    m = zigzag_corridor_mission(60.0, 6.0, 15.0, 4, 10.0, value_to_go="geodesic")
    off = 3.0 / math.cos(math.pi / 4)
    route = np.array([[0, 0], [15, 15 - off], [30, off], [45, 15 - off], [60, 0]], float)
    want = float(np.sum(np.hypot(*np.diff(route, axis=0).T)))
    centreline = float(np.sum(np.hypot(*np.diff(m.corridor_centerline, axis=0).T)))
    got = float(CorridorGeodesic(m)(m.start))
    assert got == pytest.approx(want, rel=0.02)
    assert got < centreline - 12.0  # far shorter than the centreline (84.9 m; the route is 70.9 m)
    # a straight line to the goal would leave H_safe: the geodesic is longer than it
    assert got > 60.0 + 5.0


def test_descent_bearing_points_along_the_shortest_route() -> None:
    g = CorridorGeodesic(_straight())
    assert g.descent_bearing(np.array([10.0, 0.0])) == pytest.approx(0.0, abs=math.radians(5.1))
    m = zigzag_corridor_mission(60.0, 6.0, 15.0, 4, 10.0, value_to_go="geodesic")
    gz = CorridorGeodesic(m)
    corner = np.array([15.0, 15.0 - 3.0 / math.cos(math.pi / 4)])
    p = np.array([5.0, 5.0])  # on the first leg's centreline: head for the first inner corner
    want = math.atan2(*(corner - p)[::-1])
    assert gz.descent_bearing(p) == pytest.approx(want, abs=math.radians(7.6))


def test_zigzag_and_meander_missions() -> None:
    z = zigzag_corridor_mission(60.0, 6.0, 15.0, 4, 10.0)
    np.testing.assert_allclose(z.corridor_centerline, [[0, 0], [15, 15], [30, 0], [45, 15], [60, 0]])
    assert z.value_to_go == "centreline" and len(z.waypoints) == 4 * 3  # 21.2 m legs, <= 10 m apart
    assert np.all(z.in_safe(z.waypoints)) and np.allclose(z.goal, [60.0, 0.0])
    assert np.max(np.hypot(*np.diff(np.vstack([z.start, z.waypoints]), axis=0).T)) <= 10.0
    zg = zigzag_corridor_mission(60.0, 6.0, 15.0, 4, 10.0, value_to_go="geodesic")
    np.testing.assert_allclose(zg.waypoints, [[60.0, 0.0]])  # the goal alone
    mz = meander_corridor_mission(96.0, 6.0, 4, value_to_go="geodesic")
    assert mz.value_to_go == "geodesic" and np.allclose(mz.waypoints, [[96.0, 0.0]])
    c = mz.corridor_centerline
    r = np.hypot(c[:37, 0] - 12.0, c[:37, 1])  # the first semicircle: radius 96 / 8 around (12, 0)
    np.testing.assert_allclose(r, 12.0)
    assert c[:37, 1].min() >= -1e-9 and c[37:73, 1].max() <= 1e-9  # north, then south of the line
    with pytest.raises(ValueError, match="value_to_go"):
        Mission("corridor", z.waypoints, z.start, z.corridor_centerline, 3.0, "straight")


def test_mission_table_fields_and_metadata_round_trip() -> None:
    m = mission_from_table(Table({"kind": "corridor", "shape": "meander", "length_m": 96.0, "width_m": 6.0,
                                  "legs": 4, "value_to_go": "geodesic"}, "test"))
    back = mission_from_metadata(mission_to_metadata(m))
    assert back.value_to_go == "geodesic"
    np.testing.assert_array_equal(back.corridor_centerline, m.corridor_centerline)
    old = mission_to_metadata(corridor_mission(300.0, 6.0, 15.0, 10.0))
    del old["value_to_go"]  # a log written before the field: the centreline, as then
    assert mission_from_metadata(old).value_to_go == "centreline"
    # every shape in geodesic mode scores the goal alone, the s-bend too
    sb = mission_from_table(Table({"kind": "corridor", "length_m": 300.0, "width_m": 6.0, "bend_m": 15.0,
                                   "value_to_go": "geodesic"}, "test"))
    np.testing.assert_allclose(sb.waypoints, [[300.0, 0.0]], atol=1e-9)
    with pytest.raises(ConfigError, match="legs"):
        mission_from_table(Table({"kind": "corridor", "length_m": 300.0, "width_m": 6.0, "legs": 3}, "test"))
    with pytest.raises(ConfigError, match="bend_m"):
        mission_from_table(Table({"kind": "corridor", "shape": "meander", "length_m": 96.0, "width_m": 6.0,
                                  "legs": 4, "bend_m": 15.0}, "test"))
    with pytest.raises(ConfigError, match="value_to_go"):
        mission_from_table(Table({"kind": "corridor", "length_m": 300.0, "width_m": 6.0,
                                  "value_to_go": "straight"}, "test"))


def test_the_planner_uses_the_geodesic_only_when_the_mission_asks() -> None:
    p = load_profile("turtlebot")
    assert GridTVPOMDP(corridor_mission(300.0, 6.0, 15.0, 10.0), p).geodesic is None
    pb = GridTVPOMDP(meander_corridor_mission(96.0, 6.0, 4, value_to_go="geodesic"), p)
    assert pb.geodesic is not None


def _meander_run(value_to_go: str) -> SimResult:
    m = meander_corridor_mission(96.0, 6.0, 4, value_to_go=value_to_go)
    sched = schedule_from_dict({"delta_max": 0.02, "piece": [{"form": "constant", "start": 0.0, "end": 1200.0,
                                                              "value": 1.0}]})
    return simulate(load_profile("turtlebot"), m, sched, BrainSettings(planner="oracle", seed=0),
                    np.random.default_rng(0), duration_s=1200.0)


def test_on_a_meander_the_geodesic_rover_takes_the_short_route() -> None:
    # the centreline is pi/2 * 96 = 151 m; the shortest route through the 6 m corridor is 126 m (19.1
    # steps of 6.6 m): measured 21 decisions against 22 on the centreline's value-to-go
    m = meander_corridor_mission(96.0, 6.0, 4, value_to_go="centreline")
    assert len(m.waypoints) == 16 and np.all(m.in_safe(m.waypoints))  # every 9.4 m along the arcs
    short, long_ = _meander_run("geodesic"), _meander_run("centreline")
    assert short.goal_reached and long_.goal_reached
    assert short.unsafe_steps == 0
    assert short.decisions < long_.decisions
    assert short.decisions <= math.ceil(float(CorridorGeodesic(
        meander_corridor_mission(96.0, 6.0, 4, value_to_go="geodesic"))(np.zeros(2))) / 6.6) + 2
