"""The ``skip_missed`` scoring rule: a waypoint whose station is crossed without reaching it is forfeited
(never turned back to), the same in the scorer, the planner's frame, the brain, the scenario file and
the log metadata; missions without it score as before."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import tvpomdp_hil
from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.brain import BrainSettings, MissionBrain
from tvpomdp_hil.config import Table
from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.geodesy import GeoOrigin
from tvpomdp_hil.mcaplog import topics
from tvpomdp_hil.mcaplog.reader import LogReader, decode_metadata_value
from tvpomdp_hil.mcaplog.writer import LogWriter
from tvpomdp_hil.metrics import RunMetrics, mission_from_metadata, mission_to_metadata
from tvpomdp_hil.missions import mission_from_table, track_mission
from tvpomdp_hil.model import TransitionModel
from tvpomdp_hil.planning import MPSEPlanner, reference_bearing
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.progress import MissionProgress, MissionScorer
from tvpomdp_hil.records import TruthPosition
from tvpomdp_hil.replay import REPLAY_TOPICS, log_records, replay_log

USV = load_profile("usv")


def _band_pass(scorer: MissionScorer) -> None:
    """4 m off a straight track (outside the 3 m radius) up to 1 m past waypoint 0's station (east 10 m),
    then onto it: inside the scorer's band past the station, where the old rule still waits for it."""
    for x in np.arange(0.0, 11.01, 0.25):
        scorer.observe(x, 4.0)
    scorer.observe(10.5, 0.0)


def test_a_crossed_station_forfeits_the_waypoint_only_under_skip_missed() -> None:
    old = MissionScorer(track_mission(5, 10.0, 0.0, 100.0), USV.reward)
    new = MissionScorer(track_mission(5, 10.0, 0.0, 100.0, skip_missed=True), USV.reward)
    _band_pass(old)
    _band_pass(new)
    assert old.progress.reached == [0] and old.progress.missed == []
    assert new.progress.missed == [0] and new.progress.reached == [] and new.progress.next_index == 1
    # later waypoints still count in order
    for x in np.arange(11.0, 70.0, 0.5):
        new.observe(x, 0.0)
    assert new.progress.reached == [1, 2, 3, 4, 5] and new.progress.goal_reached
    assert new.progress.reward == 4 * USV.reward.waypoint + USV.reward.goal


def test_the_goal_is_never_skipped() -> None:
    s = MissionScorer(track_mission(1, 10.0, 0.0, 100.0, skip_missed=True), USV.reward)
    for x in np.arange(0.0, 25.0, 0.5):  # past waypoint 0 (missed) and the goal at east 20 m, 4 m off
        s.observe(x, 4.0)
    assert s.progress.missed == [0] and not s.progress.goal_reached and s.progress.next_index == 1
    s.observe(20.0, 0.5)  # turned back to: it still counts
    assert s.progress.goal_reached


def test_the_frame_turns_back_in_the_band_only_without_skip_missed() -> None:
    pos = np.array([11.0, 4.0])  # 1 m past waypoint 0's station, 4 m off
    old = reference_bearing(track_mission(5, 10.0, 0.0, 100.0), MissionProgress(), pos, USV.reward.radius_m)
    new = reference_bearing(track_mission(5, 10.0, 0.0, 100.0, skip_missed=True), MissionProgress(), pos,
                            USV.reward.radius_m)
    assert old == pytest.approx(math.atan2(-4.0, -1.0))  # back toward the waypoint
    assert new == pytest.approx(0.0)  # the leg's bearing: the scorer has already moved on
    goal_pos = np.array([21.0, 1.0])  # past the goal's station
    goal_progress = MissionProgress(next_index=1)
    m = track_mission(1, 10.0, 0.0, 100.0, skip_missed=True)
    assert reference_bearing(m, goal_progress, goal_pos, USV.reward.radius_m) == pytest.approx(math.atan2(-1.0, -1.0))


def test_the_planner_does_not_turn_back_for_a_forfeited_waypoint() -> None:
    tm = TransitionModel.from_profile(USV)
    rng = np.random.default_rng(0)
    courses = {}
    for skip in (False, True):
        m = track_mission(40, 10.0, 0.0, 1000.0, skip_missed=skip)
        scorer = MissionScorer(m, USV.reward)
        for x in np.arange(0.0, 11.01, 0.25):  # 4 m off, now 1 m past waypoint 0's station
            scorer.observe(x, 4.0)
        assert scorer.progress.next_index == int(skip)
        pl = MPSEPlanner()
        pl.reset(m, USV)
        b = GridBelief.from_fix(tm, np.array([11.0, 4.0]), 0.3, USV.planner.extent_m, 0.0)
        d = pl.decide(b, 0.0, 1.0, scorer.progress, rng)
        courses[skip] = math.atan2(math.sin(d.course_rad), math.cos(d.course_rad))
    # measured: -74 deg (the frame points back at waypoint 0, 104 deg off the leg) and -10 deg (toward
    # waypoint 1, 24 deg right of the leg from here)
    assert abs(courses[False]) > math.radians(60)  # turns back for waypoint 0
    assert abs(courses[True]) < math.radians(35)  # carries on toward waypoint 1


def test_the_brain_moves_on_at_the_station() -> None:
    brains = {}
    for skip in (False, True):
        b = MissionBrain(USV, track_mission(40, 10.0, 0.0, 1000.0, skip_missed=skip), BrainSettings(prior_T=0.9))
        for k, x in enumerate(np.arange(0.0, 10.8, 0.2)):  # 2 m/s, 4.5 m off the track
            b.on_fix(0.1 * k, float(x), 4.5)
        brains[skip] = b.scorer.progress
    assert brains[True].missed == [0] and brains[True].next_index == 1
    assert brains[False].missed == [] and brains[False].next_index == 0


def test_scenario_table_reads_the_option_and_names_a_bad_value() -> None:
    base = 'kind = "track"\nwaypoints = 5\nspacing_m = 10.0\n'
    assert mission_from_table(Table(tomllib.loads(base), "mission")).skip_missed is False
    assert mission_from_table(Table(tomllib.loads(base + "skip_missed = true\n"), "mission")).skip_missed is True
    with pytest.raises(ConfigError, match="skip_missed"):
        mission_from_table(Table(tomllib.loads(base + 'skip_missed = "yes"\n'), "mission"))


def test_metadata_round_trip_keeps_the_rule_and_old_logs_score_as_before() -> None:
    m = track_mission(5, 10.0, 0.0, 100.0, skip_missed=True)
    # as the log writer stores it: every non-string value as JSON text
    stored = {k: v if isinstance(v, str) else json.dumps(v) for k, v in mission_to_metadata(m).items()}
    back = mission_from_metadata(stored)
    assert back.skip_missed is True and np.array_equal(back.waypoints, m.waypoints)
    old = {k: v for k, v in stored.items() if k != "skip_missed"}  # a log from before the option
    assert mission_from_metadata(old).skip_missed is False
    with pytest.raises(ValueError, match="skip_missed"):
        mission_from_metadata({**stored, "skip_missed": json.dumps("yes")})


def test_run_metrics_score_truth_by_the_missions_rule() -> None:
    figures = {}
    for skip in (False, True):
        rm = RunMetrics(track_mission(5, 10.0, 0.0, 100.0, skip_missed=skip), USV.reward)
        for x in np.arange(0.0, 11.01, 0.25):
            rm.on_truth_position(0.0, float(x), 4.0)
        rm.on_truth_position(0.0, 10.5, 0.0)
        figures[skip] = rm.summary()["waypoints_reached"]
    assert figures == {False: 1, True: 0}


SKIP_SCENARIO = Path(__file__).parent / "data" / "usv-skip-missed.toml"


@pytest.mark.slow
def test_a_log_flown_under_skip_missed_replays_by_that_rule(tmp_path: Path, cli_json: Callable[..., dict]) -> None:
    """A lockstep SITL mission flown under the rule, its MCAP log replayed: the replayer reads the rule
    from the log and scores the truth by it. Seed 6 is one whose truth the old rule scores differently
    (it reaches one forfeited waypoint inside the band past its station), so a replayer that dropped
    the rule would not match."""
    log = tmp_path / "skip.mcap"
    s = cli_json("demo", "--scenario", str(SKIP_SCENARIO), "--transport", "inproc", "--seed", "6",
                 "--log", str(log), "--json", "--no-progress")
    r = cli_json("replay", str(log), "--json")
    assert r["matches_logged_summary"] is True and r["waypoints_reached"] == s["waypoints_reached"]
    reader = LogReader(log, topics=REPLAY_TOPICS)
    records = reader.read_all()
    meta = {k: decode_metadata_value(v) for k, v in reader.metadata["mission"].items()}
    mission = mission_from_metadata(meta)
    assert mission.skip_missed is True
    o = {k: decode_metadata_value(v) for k, v in reader.metadata["origin"].items()}
    origin = GeoOrigin(float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_m"]))
    rescored = {}
    for skip in (False, True):
        rm = RunMetrics(dataclasses.replace(mission, skip_missed=skip), USV.reward, origin)
        for rec in log_records(records, str(log)):
            rm.on(rec)
        rescored[skip] = rm.summary()["waypoints_reached"]
    assert rescored[True] == s["waypoints_reached"]
    assert rescored[False] != rescored[True]  # measured 15 and 14 (a change of decisions may need a new seed)


@pytest.mark.parametrize("skip", [False, True])
def test_replay_scores_a_written_log_by_its_missions_rule(tmp_path: Path, skip: bool) -> None:
    """A real MCAP log written by the log writer with the band pass of :func:`_band_pass` as the truth:
    the replayer scores it by the logged mission's rule, independently of any planner."""
    origin = GeoOrigin(-35.363261, 149.165230, 584.0)
    mission = track_mission(5, 10.0, 0.0, 100.0, skip_missed=skip)
    path = tmp_path / "band.mcap"
    w = LogWriter(path)
    w.add_metadata("run", {"profile_toml": (Path(tvpomdp_hil.__file__).parent / "data/vehicles/usv.toml").read_text()})
    w.add_metadata("mission", mission_to_metadata(mission))
    w.add_metadata("origin", {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg, "alt_m": origin.alt_m})
    path_enu = [(float(x), 4.0) for x in np.arange(0.0, 11.01, 0.25)] + [(10.5, 0.0)]
    for k, (e, n) in enumerate(path_enu):
        lat, lon, _ = origin.to_geodetic(e, n)
        t_ns = (k + 1) * 100_000_000
        w.write(topics.TRUTH_POSITION, TruthPosition(t_ns, lat, lon).to_log(), t_ns)
    w.close()
    summary, series = replay_log(path)
    assert summary["scored_on"] == "truth"
    assert (summary["waypoints_reached"], series.missed) == ((0, [0]) if skip else (1, []))
