"""Every planner's decisions are those recorded before planning was split into problem and solvers.

``tests/data/planner_decisions.json`` holds, for seeded closed loops of both vehicles (a USV track
with a turn, a rover corridor and a rover square), every planner's (action, value) at each decision,
recorded with the code as it was before the split. The loop here is fixed and self-contained (its
own move model and GPS noise), so a change in the planners' decisions — not in a simulator — is what
makes it fail. Regenerate only on purpose: ``.venv/bin/python tests/test_planning_split.py --write``.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.missions import Mission, corridor_mission, track_mission
from tvpomdp_hil.model import TransitionModel
from tvpomdp_hil.planning import make_planner
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.progress import MissionScorer

FIXTURE = Path(__file__).parent / "data" / "planner_decisions.json"
STEPS = 6
PLANNERS: dict[str, dict] = {
    "mpse": {},
    "oracle": {},
    "nominal": {},
    "dt-pomdp": {},
    "ta-pbvi": {},
    "ta-despot": {"max_trials": 30},
}


def _situations() -> dict[str, tuple[str, Mission, float]]:
    """Name → (vehicle, mission, seed-independent T slope per step)."""
    square = Mission("square", np.array([[30.0, 0.0], [30.0, 30.0], [0.0, 30.0]]), np.zeros(2))
    return {
        "usv-track": ("usv", track_mission(12, 10.0, 8.0, 80.0), -0.05),
        "usv-square": ("usv", Mission("square", np.array([[40.0, 0.0], [40.0, 40.0], [0.0, 40.0]]), np.zeros(2)), 0.0),
        "rover-corridor": ("turtlebot", corridor_mission(20.0, 6.0, 2.0, 4.0), -0.02),
        "rover-square": ("turtlebot", square, 0.02),
    }


def closed_loop(situation: str, planner_name: str, seed: int) -> list[tuple[int, float]]:
    """(action, value) of ``STEPS`` decisions of a seeded loop: T_t = 0.8 + slope·k, deviated moves
    rotated by a clipped normal, 5 fixes of the profile's σ per step; ``T̂`` is the truth for the
    oracle, the prior 0.5 for nominal, the truth plus noise otherwise."""
    vehicle, mission, slope = _situations()[situation]
    profile = load_profile(vehicle)
    rng = np.random.default_rng(seed)
    planner = make_planner(planner_name, **PLANNERS[planner_name])
    planner.reset(mission, profile)
    tm = TransitionModel.from_profile(profile)
    sigma = profile.gps.sigma_m
    step = profile.decision_step_s
    dist = profile.disturbance
    scorer = MissionScorer(mission, profile.reward)
    pos = np.array(mission.start, float)
    belief = GridBelief.from_fix(tm, pos, sigma, profile.planner.extent_m, mission.leg_bearing(0))
    out: list[tuple[int, float]] = []
    for k in range(STEPS):
        t_s = k * step
        T_true = float(np.clip(0.8 + slope * k, 0.0, 1.0))
        if planner_name == "oracle":
            T_hat = T_true
        elif planner_name == "nominal":
            T_hat = 0.5
        else:
            T_hat = float(np.clip(T_true + rng.normal(0, 0.05), 0.0, 1.0))
        d = planner.decide(belief, t_s, T_hat, scorer.progress, rng)
        out.append((int(d.action_index), float(d.value)))
        theta = 0.0
        if rng.random() >= T_true:
            theta = float(np.clip(rng.normal(0.0, dist.sigma_rad), -dist.clip_rad, dist.clip_rad))
        course = d.course_rad + theta
        new = pos + d.speed_mps * step * np.array([math.cos(course), math.sin(course)])
        for f in np.linspace(0.0, 1.0, 25):
            scorer.observe(*(pos + f * (new - pos)))
        scorer.step(*new)
        pos = new
        belief.predict(d.action_index, T_hat, d.reference_bearing_rad)
        for _ in range(5):
            belief.update(pos + rng.normal(0.0, sigma, 2), sigma)
    return out


CASES = [(s, p, seed) for s in _situations() for p in PLANNERS for seed in (0, 1)]


def _key(situation: str, planner: str, seed: int) -> str:
    return f"{situation}/{planner}/{seed}"


@pytest.fixture(scope="module")
def recorded() -> dict:
    return json.loads(FIXTURE.read_text())


@pytest.mark.parametrize(("situation", "planner", "seed"), CASES)
def test_decisions_match_the_recording(recorded: dict, situation: str, planner: str, seed: int) -> None:
    want = recorded[_key(situation, planner, seed)]
    got = closed_loop(situation, planner, seed)
    assert [a for a, _ in got] == [a for a, _ in want]
    np.testing.assert_allclose([v for _, v in got], [v for _, v in want], rtol=1e-9, atol=1e-9)


def test_the_recording_covers_every_case_and_moves(recorded: dict) -> None:
    assert set(recorded) == {_key(*c) for c in CASES}
    # the loops are not degenerate: every situation's planners take more than one distinct action
    for s in _situations():
        actions = {a for p in PLANNERS for seed in (0, 1) for a, _ in recorded[_key(s, p, seed)]}
        assert len(actions) > 1, s


if __name__ == "__main__" and "--write" in sys.argv:
    FIXTURE.write_text(json.dumps({_key(*c): closed_loop(*c) for c in CASES}, indent=0) + "\n")
    print(f"wrote {FIXTURE}")
