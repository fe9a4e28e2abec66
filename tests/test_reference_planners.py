"""The reference rows: ``oracle`` (the MPSE planner on the SITL's true T_t) and ``nominal`` (T̂ = prior).

Estimator and brain tests are pure; the mission tests fly the real SITL (its own process, lockstep,
loopback MAVLink), and the refusal test talks to the scripted ArduPilot peer, which like a real
autopilot sends no ground truth.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sitl.testing import SitlProcess
from tvpomdp_hil.controller import BrainSettings, MissionBrain, MissionController
from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.estimation import EstimationInputError, make_estimator
from tvpomdp_hil.estimation.reference import NominalEstimator, OracleEstimator
from tvpomdp_hil.experiment.report import paired_difference
from tvpomdp_hil.mav.dialect import mavlink
from tvpomdp_hil.mav.link import connect
from tvpomdp_hil.mav.testing import ScriptedAutopilot
from tvpomdp_hil.mav.vehicle import Vehicle
from tvpomdp_hil.mcaplog import topics
from tvpomdp_hil.mcaplog.reader import LogReader
from tvpomdp_hil.mcaplog.writer import LogWriter
from tvpomdp_hil.planning import ESTIMATOR_FOR, MPSEPlanner, make_planner
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.scenarios import load_scenario
from tvpomdp_hil.session import RunOptions, run_mission

DEVIATED = np.array([1e-6, 1.0])  # a step's evidence that says "deviated" as loudly as it can


def test_nominal_never_learns() -> None:
    est = make_estimator("nominal", 0.02, (0.7, 0.3))
    assert isinstance(est, NominalEstimator)
    for i in range(30):
        p = est.update(10.0 * i, DEVIATED, 0.0)
    assert p.tolist() == pytest.approx([0.7, 0.3])
    mpse = make_estimator("mpse", 0.02, (0.7, 0.3), step_dt=10.0)
    for i in range(30):
        q = mpse.update(10.0 * i, DEVIATED, 0.0)
    assert q[0] < 0.6  # the same evidence moves a learning estimator


def test_oracle_reports_the_truth_it_is_given_and_refuses_without_it() -> None:
    est = make_estimator("oracle", 0.02, (0.5, 0.5))
    assert isinstance(est, OracleEstimator) and est.needs_truth
    with pytest.raises(EstimationInputError, match="no ground-truth T_t"):
        est.update(0.0, DEVIATED, 0.0)
    assert est.observe_truth(3.0, 0.8).tolist() == pytest.approx([0.8, 0.2])
    assert est.update(10.0, DEVIATED, 0.0).tolist() == pytest.approx([0.8, 0.2])  # evidence is ignored
    for bad in (1.5, -0.1, float("nan"), "x"):
        with pytest.raises(EstimationInputError, match="true_T"):
            est.observe_truth(4.0, bad)  # type: ignore[arg-type]
    assert est.estimate[0] == pytest.approx(0.8)


def test_reference_planners_are_the_mpse_planner_with_their_estimators() -> None:
    for name in ("oracle", "nominal"):
        assert isinstance(make_planner(name), MPSEPlanner)
        assert ESTIMATOR_FOR[name] == name


def test_brain_forwards_truth_only_to_an_estimator_that_takes_it() -> None:
    sc = load_scenario("usv-s2")
    prof = load_profile(sc.vehicle)
    oracle = MissionBrain(prof, sc.mission, BrainSettings(planner="oracle"))
    assert oracle.needs_truth and not oracle.truth_seen
    oracle.on_truth(0.0, 0.83)
    assert oracle.truth_seen and oracle.T_hat == pytest.approx(0.83)
    mpse = MissionBrain(prof, sc.mission, BrainSettings(planner="mpse"))
    mpse.on_truth(0.0, 0.83)
    assert not mpse.needs_truth and mpse.T_hat == pytest.approx(0.5)  # the prior: truth is not its input


def test_paired_difference_pairs_by_seed_and_falls_back_to_welch() -> None:
    a = {0: 10.0, 1: 12.0, 2: 14.0}
    b = {0: 9.0, 1: 11.0, 2: 13.5}
    mean, half, n, method = paired_difference(a, b)
    assert method == "paired" and n == 3 and mean == pytest.approx(5.0 / 6.0)
    assert half == pytest.approx(4.303 * np.std([1.0, 1.0, 0.5], ddof=1) / np.sqrt(3), rel=1e-3)
    mean, half, n, method = paired_difference({0: 10.0, 1: 12.0}, {5: 9.0, 6: 13.0, 7: 11.0})
    assert method == "welch" and mean == pytest.approx(0.0) and half is not None and half > 0


def test_oracle_refuses_to_arm_on_an_autopilot_that_sends_no_truth(tmp_path: Path) -> None:
    sc = load_scenario("usv-s2")
    prof = load_profile(sc.vehicle)
    link = connect("udpin:127.0.0.1:0")
    peer = ScriptedAutopilot(f"udpout:127.0.0.1:{link.local_address[1]}", boat=True, max_lifetime_s=30.0).start()
    vehicle = Vehicle(link, link_timeout_s=2.0)
    log = LogWriter(tmp_path / "oracle-real.mcap", metadata={"vehicle": prof.name})
    brain = MissionBrain(prof, sc.mission, BrainSettings(planner="oracle"))
    ctl = MissionController(vehicle, brain, log, duration_s=30.0, wait_timeout_s=5.0)
    try:
        with pytest.raises(ConfigError, match="ground truth.*not arming"):
            ctl.run()
    finally:
        peer.stop()
        vehicle.close()
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in [c for c, _ in peer.log.commands]
    assert not peer.armed


@pytest.mark.slow
@pytest.mark.parametrize("planner", ["oracle", "nominal"])
def test_reference_rows_fly_the_sitl(planner: str, tmp_path: Path) -> None:
    sc = load_scenario("usv-s2")
    prof = load_profile(sc.vehicle)
    log = tmp_path / f"{planner}.mcap"
    with SitlProcess(["--vehicle", prof.source, "--scenario", sc.source, "--seed", "1", "--lockstep"]) as s:
        res = run_mission(prof, sc.mission, RunOptions(connect_url=s.tcp_url, duration_s=80.0, lockstep=True,
                                                       brain=BrainSettings(planner=planner, seed=1), log_path=log))
    decisions = [r.data for r in LogReader(log, topics=[topics.DECISION]).read_all()]
    assert len(decisions) >= 7 and {d["planner"] for d in decisions} == {planner}
    if planner == "oracle":
        assert res.summary["mae"] == pytest.approx(0.0, abs=1e-9)  # T̂ is the truth at every decision
        assert min(d["T_hat"] for d in decisions) < 1.0  # and the truth drifts (usv-s2: 1 − t/20)
    else:
        assert {d["T_hat"] for d in decisions} == {0.5} and res.summary["mae"] > 0.3
    assert res.summary["waypoints_reached"] >= 5
