"""QGC .plan and WPL 110 mission files round-trip through the local frame; bad files name the item."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.geodesy import GeoOrigin
from tvpomdp_hil.missionfiles import load_mission_file, write_plan, write_wpl
from tvpomdp_hil.scenarios import load_scenario

HOME = GeoOrigin(-35.363261, 149.165230, 584.0)


@pytest.mark.parametrize("writer", [write_plan, write_wpl])
def test_builtin_mission_round_trips(tmp_path: Path, writer) -> None:
    m = load_scenario("usv-s2").mission
    f = tmp_path / ("m.plan" if writer is write_plan else "m.waypoints")
    writer(f, m, HOME)
    back = load_mission_file(f, HOME)
    assert back.waypoints.shape == m.waypoints.shape
    np.testing.assert_allclose(back.waypoints, m.waypoints, atol=1e-3)


def test_geodesy_round_trip() -> None:
    lat, lon, _ = HOME.to_geodetic(100.0, -50.0)
    e, n, _ = HOME.to_enu(lat, lon)
    assert abs(e - 100.0) < 1e-6 and abs(n + 50.0) < 1e-6
    # 1e-5 deg of latitude is about 1.11 m
    assert abs(HOME.to_enu(HOME.lat_deg + 1e-5, HOME.lon_deg)[1] - 1.109) < 0.01


def test_corridor_from_file(tmp_path: Path) -> None:
    m = load_scenario("rover-s1").mission
    f = tmp_path / "r.waypoints"
    write_wpl(f, m, HOME)
    c = load_mission_file(f, HOME, corridor_width_m=6.0)
    assert c.kind == "corridor" and c.in_safe(c.waypoints).all()


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("QGC WPL 120\n", "unsupported header"),
        ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\n", "line 2: expected 12 columns"),
        ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\tabc\t149\t0\t1\n", "line 2: latitude is not a number"),
        ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t95\t149\t0\t1\n", "out of range"),
        ("QGC WPL 110\n", "no NAV_WAYPOINT"),
        ("{not json", "invalid JSON"),
        (json.dumps({"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem"}]}}), "mission.items[0]: only SimpleItem"),
        (json.dumps({"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 16, "params": [1]}]}}), "params must be 7"),
    ],
)
def test_bad_mission_files_name_what_is_wrong(tmp_path: Path, content: str, fragment: str) -> None:
    f = tmp_path / "bad.plan"
    f.write_text(content)
    with pytest.raises(ConfigError) as e:
        load_mission_file(f, HOME)
    assert fragment in str(e.value) and "bad.plan" in str(e.value)


def test_missing_mission_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="mission file not found"):
        load_mission_file(tmp_path / "none.plan", HOME)


# ------------------------------------------------------------------ infeasible missions are refused


def _refusal(waypoints, vehicle: str = "usv") -> str:
    from tvpomdp_hil.errors import ConfigError
    from tvpomdp_hil.missions import Mission
    from tvpomdp_hil.planning import MPSEPlanner
    from tvpomdp_hil.profiles import load_profile

    pl = MPSEPlanner()
    with pytest.raises(ConfigError) as e:
        pl.reset(Mission("track", np.asarray(waypoints, float), np.zeros(2)), load_profile(vehicle))
    return str(e.value)


def test_waypoint_within_the_radius_of_the_previous_is_refused() -> None:
    msg = _refusal([[0.0, 40.0], [1.0, 41.0], [40.0, 40.0]])
    assert "waypoint 2" in msg and "1.41 m from waypoint 1" in msg and "3 m reach radius" in msg


def test_first_waypoint_at_home_is_refused() -> None:
    msg = _refusal([[0.0, 0.0], [40.0, 0.0]])
    assert "waypoint 1" in msg and "from the start" in msg


def test_leg_beyond_the_planners_reach_is_refused() -> None:
    msg = _refusal([[10.0, 0.0], [10.0, 3000.0]], "turtlebot")  # rover: ~1.8 km at most
    assert "waypoint 2" in msg and "3000 m from waypoint 1" in msg and "add waypoints" in msg


def test_non_finite_waypoint_is_refused() -> None:
    msg = _refusal([[10.0, 0.0], [float("nan"), 5.0]])
    assert "waypoint 2" in msg and "not finite" in msg


def test_too_many_waypoints_are_refused() -> None:
    n = 10001
    msg = _refusal(np.column_stack([10.0 * np.arange(1, n + 1), np.zeros(n)]))
    assert "10001 waypoints" in msg and "10000" in msg


def test_every_leg_within_limits_is_accepted() -> None:
    from tvpomdp_hil.missions import Mission
    from tvpomdp_hil.planning import MPSEPlanner
    from tvpomdp_hil.profiles import load_profile

    pl = MPSEPlanner()
    pl.reset(Mission("track", np.array([[3.5, 0.0], [503.5, 0.0], [503.5, 3.5]]), np.zeros(2)), load_profile("usv"))
