"""The autopilot's own AUTO mode as a baseline: the SITL's path following and the controller-side runner.

The navigation tests drive the emulator's :class:`~sitl.autopilot.Autopilot` state machine with
hand-placed estimates (it is pure: no sockets); the mission tests start the real SITL as its own
process, upload a mission over loopback MAVLink, fly it in AUTO in lockstep and replay the log.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sitl.autopilot import Autopilot, Mode, NavEstimate, VehicleLimits
from sitl.params import make_param_store
from sitl.testing import SitlProcess
from tvpomdp_hil.automission import AUTO_PLANNER, MISSION_REACHED, MissionUploadError, run_auto_mission
from tvpomdp_hil.controller import BrainSettings
from tvpomdp_hil.mcaplog import topics
from tvpomdp_hil.mcaplog.reader import LogReader
from tvpomdp_hil.mcaplog.topics import AUTO_STEP
from tvpomdp_hil.missions import Mission
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.replay import replay_log
from tvpomdp_hil.scenarios import load_scenario
from tvpomdp_hil.session import RunOptions

BOAT = VehicleLimits(True, 2.5, math.radians(30.0), 30.0, 5.6, 35.0)


def est(north: float, east: float, yaw_deg: float = 0.0, speed: float = 2.0) -> NavEstimate:
    y = math.radians(yaw_deg)
    return NavEstimate(north, east, speed * math.cos(y), speed * math.sin(y), y, speed)


def booted_autopilot(wps: list[tuple[float, float]], **params: float) -> Autopilot:
    """A boat autopilot past its boot (fix, EKF origin, home) with ``wps`` (north, east) uploaded, in AUTO."""
    ap = Autopilot(make_param_store("boat", {"WP_SPEED": 2.5, **params}), BOAT)
    ap.gps_fix_ok = True
    t = 0.0
    while t < 6.0:
        t += 0.02
        ap.update(t, est(0.0, 0.0, speed=0.0))
    ap.set_mission(wps)
    assert ap.set_mode(Mode.AUTO)
    ap.events.clear()
    return ap


def reached(ap: Autopilot) -> list[int]:
    return [v for k, v in ap.events if k == "reached"]


def test_auto_advances_within_wp_radius_and_when_it_passes_a_waypoint() -> None:
    ap = booted_autopilot([(20.0, 0.0), (40.0, 0.0), (60.0, 0.0)], WP_RADIUS=2.0)
    ap.update(10.0, est(10.0, 0.0))
    assert reached(ap) == [] and ap.mission_seq == 1
    ap.update(10.1, est(18.5, 0.5))  # 1.6 m from item 1: inside WP_RADIUS
    assert reached(ap) == [1] and ap.mission_seq == 2
    ap.update(10.2, est(40.5, 6.0))  # 6 m off item 2 but past it along the leg: passed
    assert reached(ap) == [1, 2] and ap.mission_seq == 3
    assert ("mission_current", 3) in ap.events
    ap.update(10.3, est(59.0, 0.0))  # the last item
    assert reached(ap) == [1, 2, 3]
    assert ap.nav_target is None and (6, "Mission Complete") in ap.texts


def test_auto_corrects_cross_track_toward_the_leg_and_slows_for_the_last_item() -> None:
    ap = booted_autopilot([(100.0, 0.0)], PSC_POS_P=0.2, WP_RADIUS=1.0, ATC_ACCEL_MAX=1.0, ATC_DECEL_MAX=0.0)
    ap.update(10.0, est(10.0, 5.0))  # 5 m east (right) of a northbound leg
    heading_right = ap.demand_heading_rad
    assert heading_right is not None and -math.radians(40) < heading_right < -math.radians(5)  # steers back west
    speed_far = ap.demand_speed_mps
    ap.update(10.1, est(10.0, -5.0))  # mirrored: steers east by the same angle
    assert ap.demand_heading_rad == pytest.approx(-heading_right)
    ap.update(10.2, est(10.0, 0.0))  # on the line: straight along it at WP_SPEED
    assert ap.demand_heading_rad == pytest.approx(0.0, abs=1e-9)
    assert ap.demand_speed_mps == pytest.approx(2.5)
    assert speed_far <= 2.5
    ap.update(10.3, est(98.0, 0.0))  # 2 m before the last item: braking at 1 m/s² to stop there
    assert ap.demand_speed_mps == pytest.approx(math.sqrt(2.0 * 1.0 * 2.0))


def test_corner_speed_limits_a_sharp_turn_but_not_a_straight_through_waypoint() -> None:
    straight = booted_autopilot([(20.0, 0.0), (40.0, 0.0)], WP_RADIUS=2.0, ATC_ACCEL_MAX=1.0, ATC_DECEL_MAX=0.0)
    straight.update(10.0, est(17.5, 0.0))
    assert straight.demand_speed_mps == pytest.approx(2.5)  # carries cruise speed through item 1
    sharp = booted_autopilot([(20.0, 0.0), (0.0, 1.0)], WP_RADIUS=2.0, ATC_ACCEL_MAX=1.0, ATC_DECEL_MAX=0.0)
    sharp.update(10.0, est(17.5, 0.0))  # a U-turn at item 1, 2.5 m ahead
    turn = abs(math.atan2(1.0, -20.0))
    r = 2.0 / (1.0 - math.cos(turn))
    corner = min(2.5, math.sqrt(0.6 * 9.80665 * r), BOAT.yaw_rate_max_rad_s * r)
    assert sharp.demand_speed_mps == pytest.approx(math.sqrt(corner**2 + 2.0 * 1.0 * 2.5))
    assert sharp.demand_speed_mps < 2.4


@pytest.fixture(scope="module")
def usv() -> tuple:
    sc = load_scenario("usv-s2")
    return sc, load_profile(sc.vehicle)


def fly(sc, prof, mission: Mission, log: Path, duration_s: float = 120.0, seed: int = 0, sitl_extra: tuple = ()):
    with SitlProcess(["--vehicle", prof.source, "--scenario", sc.source, "--seed", str(seed), "--lockstep",
                      *sitl_extra]) as s:
        return run_auto_mission(prof, mission, RunOptions(
            connect_url=s.tcp_url, duration_s=duration_s, brain=BrainSettings(seed=seed), lockstep=True,
            log_path=log, scenario=sc.name))


@pytest.mark.slow
def test_auto_flies_an_uploaded_mission_reports_every_item_and_replays(usv, tmp_path: Path) -> None:
    sc, prof = usv
    wps = np.array([[20.0, 0.0], [40.0, 10.0], [60.0, 0.0]])  # east, north from home
    log = tmp_path / "auto.mcap"
    res = fly(sc, prof, Mission("track", wps, np.zeros(2)), log)
    assert res.end_reason.startswith("mission complete"), res.end_reason
    reached_seqs = [r.data["seq"] for r in LogReader(log, topics=[MISSION_REACHED]).read_all()]
    assert reached_seqs == [1, 2, 3]  # MISSION_ITEM_REACHED for each item, in order
    assert res.summary["mission_items_reached"] == 3
    assert res.summary["scored_on"] == "truth" and res.summary["mae"] is None
    # both intermediate waypoints truly within 3 m (the goal is scored on its own: AUTO stops on its
    # estimate at WP_RADIUS, so the truth may end just outside, 2.4 / 3.3 / 2.4 m on seeds 0-2)
    assert res.summary["waypoints_reached"] == 2 and res.summary["fixes"] > 100
    steps = LogReader(log, topics=[AUTO_STEP]).read_all()
    assert res.summary["decisions"] == len(steps) >= 2  # one step record per 10 s of mission time
    kinds = [r.data.get("kind") for r in LogReader(log, topics=[topics.EVENT]).read_all()]
    assert kinds.index("mission_uploaded") < kinds.index("auto") < kinds.index("mission_start")
    assert "hold" in kinds
    summary, series = replay_log(log)
    assert summary["matches_logged_summary"] is True
    assert summary["planner"] == AUTO_PLANNER
    for key in ("waypoints_reached", "cost", "decisions", "fixes", "goal_reached"):
        assert summary[key] == res.summary[key], key
    assert len(series.truth_xy) > 100
    end = np.array(series.truth_xy[-1])
    assert np.hypot(*(end - wps[-1])) < 6.0  # it stopped at the last item, not somewhere else


@pytest.mark.slow
def test_an_upload_the_autopilot_refuses_fails_before_arming(usv, tmp_path: Path) -> None:
    sc, prof = usv
    too_many = np.column_stack([np.arange(1, 702) * 1.0, np.zeros(701)])  # 702 items with home: over 700
    log = tmp_path / "refused.mcap"
    with pytest.raises(MissionUploadError, match="MAV_MISSION_NO_SPACE"):
        fly(sc, prof, Mission("track", too_many, np.zeros(2)), log)
    kinds = [r.data.get("kind") for r in LogReader(log, topics=[topics.EVENT]).read_all()]
    assert "mission_start" not in kinds and "auto" not in kinds


@pytest.mark.slow
def test_experiment_runs_autopilot_auto_rows_beside_a_planner(tmp_path: Path) -> None:
    from tvpomdp_hil.experiment import ExperimentConfig, run_experiment

    cfg = ExperimentConfig(table=None, scenario_files=["usv-s2"], planners=[AUTO_PLANNER, "nominal"], seeds=2,
                           duration_s=40.0, jobs=2, out_dir=tmp_path / "exp", plots=False)
    res = run_experiment(cfg, progress=False, note=lambda _m: None)
    assert not res.failed, [r["error"] for r in res.failed]
    auto = [r for r in res.rows if r["planner"] == AUTO_PLANNER]
    assert len(auto) == 2 and {r["estimator"] for r in auto} == {"none"}
    assert all(r["mae"] is None and r["decisions"] >= 4 and r["end_reason"].startswith("time limit") for r in auto)
    assert all(Path(r["log"]).exists() for r in auto)
    tables = res.tables_path.read_text(encoding="utf-8")
    assert "## Against the autopilot's own AUTO mode" in tables
    assert "| usv-s2 | waypoints followed |" in tables and "paired" in tables


@pytest.mark.slow
@pytest.mark.parametrize("habit", [("--gps-hz", "5", "--gps-repeat"), ("--gps-time-zero",)],
                         ids=["ardupilot-repeats", "px4-time-zero"])
def test_auto_run_judges_fixes_as_the_controller_does(usv, tmp_path: Path, habit: tuple) -> None:
    """A real autopilot's GPS habits (repeated readings at 5 Hz, time_usec 0) cost the AUTO baseline no fix."""
    sc, prof = usv
    wps = np.array([[20.0, 0.0], [40.0, 10.0], [60.0, 0.0]])
    res = fly(sc, prof, Mission("track", wps, np.zeros(2)), tmp_path / "auto.mcap", sitl_extra=habit)
    s = res.summary
    assert res.end_reason.startswith("mission complete"), res.end_reason
    assert s["fixes_rejected"] == 0 and s["fixes"] > 100
    if "--gps-repeat" in habit:
        assert s["fix_rate_hz"] == pytest.approx(5.0, abs=0.05) and abs(s["fixes_repeated"] - s["fixes"]) <= 2
    else:
        assert s["fix_rate_hz"] == pytest.approx(10.0, abs=0.1) and s["fixes_repeated"] == 0
