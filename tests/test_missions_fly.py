"""Missions a user draws fly: QGC ``.plan`` and WPL ``.waypoints`` files, loaded by the same loader as
``tvpomdp-hil run --mission``, flown by the installed console script against the bundled SITL as its
own process, in lockstep, on the scenarios with ``T`` constant (usv-s1 / rover-s1: geometry, not
estimation). Every waypoint must be reached, scored on the SITL's ground truth.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tvpomdp_hil.geodesy import GeoOrigin
from tvpomdp_hil.missionfiles import load_mission_file, write_plan, write_wpl
from tvpomdp_hil.missions import Mission, random_track

HOME = {"usv": (-35.363261, 149.165230, "usv-s1"), "turtlebot": (40.11, -88.227, "rover-s1")}

# the real-ArduPilot motorboat's plans (metres east, north of home)
REAL_SHAPES = {
    "square20_north": [(0, 20), (20, 20), (20, 0), (0, 0)],
    "square40_nes_home": [(0, 40), (40, 40), (40, 0), (0, 0)],
    "east150": [(150, 0)],
    "out_and_back60": [(60, 0), (0, 0)],
}


def _write(mission: Mission, vehicle: str, path: Path) -> Path:
    lat, lon, _ = HOME[vehicle]
    origin = GeoOrigin(lat, lon, 0.0)
    (write_plan if path.suffix == ".plan" else write_wpl)(path, mission, origin)
    back = load_mission_file(path, origin)  # the user's loader: the file says what we meant
    np.testing.assert_allclose(back.waypoints, mission.waypoints, atol=0.05)
    return path


def _time_limit(mission: Mission, speed_mps: float) -> float:
    pts = np.vstack([mission.start, mission.waypoints])
    length = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
    return math.ceil(2.0 * length / speed_mps + 60.0 * len(mission.waypoints) + 60.0)


def fly(cli_json, start_sitl, vehicle: str, mission: Mission, path: Path, speed_mps: float) -> dict:
    _, _, scenario = HOME[vehicle]
    sitl = start_sitl(["--vehicle", vehicle, "--scenario", scenario, "--lockstep"])
    return cli_json(
        "run", "--connect", sitl.tcp_url, "--vehicle", vehicle, "--scenario", scenario,
        "--mission", str(_write(mission, vehicle, path)), "--lockstep", "--yes", "--json",
        "--duration", str(_time_limit(mission, speed_mps)), "--log", str(path.with_suffix(".mcap")),
        timeout=900,
    )


def _assert_flown(s: dict, mission: Mission) -> None:
    n = len(mission.waypoints)
    assert s["scored_on"] == "truth", s
    assert s["waypoints_total"] == n - 1
    assert s["waypoints_reached"] == n - 1 and s["goal_reached"], s


@pytest.mark.slow
@pytest.mark.parametrize("shape", sorted(REAL_SHAPES))
def test_real_ardupilot_plan_shapes_fly_on_the_usv(shape, cli_json, start_sitl, tmp_path) -> None:
    m = Mission("track", np.array(REAL_SHAPES[shape], float), np.zeros(2))
    s = fly(cli_json, start_sitl, "usv", m, tmp_path / f"{shape}.plan", 2.5)
    _assert_flown(s, m)


# seeded random missions: turns up to 180°, long and short legs, first leg in any direction
RANDOM = [
    ("usv", 11, 3, (5.0, 60.0), ".plan"),
    ("usv", 12, 3, (40.0, 120.0), ".waypoints"),
    ("usv", 13, 4, (5.0, 30.0), ".waypoints"),
    ("turtlebot", 21, 3, (5.0, 12.0), ".plan"),
    ("turtlebot", 22, 2, (8.0, 15.0), ".waypoints"),
]


@pytest.mark.slow
@pytest.mark.parametrize(("vehicle", "seed", "legs", "leg_m", "ext"), RANDOM)
def test_random_missions_fly(vehicle, seed, legs, leg_m, ext, cli_json, start_sitl, tmp_path) -> None:
    m = random_track(np.random.default_rng(seed), legs, leg_m)
    speed = 2.5 if vehicle == "usv" else 0.22
    s = fly(cli_json, start_sitl, vehicle, m, tmp_path / f"{vehicle}-{seed}{ext}", speed)
    _assert_flown(s, m)


@pytest.mark.slow
def test_infeasible_mission_file_is_refused_before_arming(cli, start_sitl, tmp_path) -> None:
    from tvpomdp_hil.mcaplog import topics
    from tvpomdp_hil.mcaplog.reader import LogReader

    m = Mission("track", np.array([[0.0, 40.0], [0.5, 40.5], [40.0, 40.0]]), np.zeros(2))
    lat, lon, scenario = HOME["usv"]
    path = tmp_path / "close.plan"
    write_plan(path, m, GeoOrigin(lat, lon, 0.0))
    sitl = start_sitl(["--vehicle", "usv", "--scenario", scenario, "--lockstep"])
    log = tmp_path / "refused.mcap"
    out = cli("run", "--connect", sitl.tcp_url, "--vehicle", "usv", "--scenario", scenario, "--mission", str(path),
              "--lockstep", "--yes", "--json", "--duration", "60", "--log", str(log), timeout=120)
    assert out.returncode != 0
    assert "waypoint 2" in out.stderr and "reach radius" in out.stderr, out.stderr[-2000:]
    if log.exists():
        kinds = [r.data.get("kind") for r in LogReader(log, topics=[topics.EVENT]).read_all()]
        assert "armed" not in kinds and "mission_start" not in kinds, kinds
