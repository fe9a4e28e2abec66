"""One step-wise closed-loop simulator on the pure model: problem + solver + ``T_t`` schedule + Generator.

:func:`simulate` flies a mission with a :class:`~tvpomdp_hil.brain.MissionBrain` (the controller's
own evidence, estimator, track filter, belief, planner and scorer) in the loop, and returns the task
metrics scored on the true position and every decision step (:class:`SimResult`,
:class:`SimStep`). What it simulates:

- *Disturbance* as the SITL and :mod:`tvpomdp_hil.rollout` model it: per disturbance period
  (``period_s``, default the decision step) nominal with probability ``T(t_k)`` at the period's start,
  else the ground track rotated by ``θ ~ N(0, σ_d²)`` clipped to ``±clip`` for the whole period;
  the heading is not rotated.
- *Kinematics* at the GPS rate: the heading follows the commanded course through the autopilot's
  loop (:func:`~tvpomdp_hil.rollout.heading_response`), the speed a first-order lag.
- *Fixes*: true position + ``N(0, σ² I)`` at the GPS rate, one at ``t = 0`` and at every tick,
  handed to the brain as the controller hands accepted fixes; a decision falls at the first fix at
  or past each decision boundary, as on a vehicle. The oracle's estimator gets ``T(t)`` before each fix.
- *Scoring* as the run summary does on the SITL's truth: every tick's true position is observed by
  a :class:`~tvpomdp_hil.progress.MissionScorer`, and each decision charges its step cost at the
  latest true position. The run ends when the brain judges the goal reached (on its estimate) or at
  ``duration_s``.

How it differs from the SITL, which stays the measurement: no MAVLink, no autopilot (no guided-mode
timeouts, no setpoint rate, no arming, no boot or link effects), no SITL physics beyond the heading
loop and speed lag above (no thrust, drag or current model), fixes never lost, repeated or rejected
for timing, and one period grid of disturbances from ``t = 0``. It is a screening tool: it ranks task
geometries and planners in seconds, and a choice it suggests is then measured on the SITL. Its USV is
the rollout's (heading loop, speed lag), not the SITL's thrust, drag and engine-angle boat, and it
scatters more: on usv-s2 ``nominal`` reached 116–139 waypoints over seeds 0–5 (two runs hit the
900 s limit), where the SITL's planner means lie within 131.7–136.5 (issue 9); both find no
``oracle − nominal`` gap on the shipped tasks (``bench/bench_tasks.py``, 6 seeds: USV −3.2 ± 9.0
and −1.8 ± 14.6, rover 0; SITL, 10 seeds: USV −2.1 ± 4.2 and +2.9 ± 3.2, rover ≈ 0).

Randomness: the Generator passed in is split into a disturbance stream and a GPS noise stream
(:meth:`numpy.random.Generator.spawn`), so two planners run on the same seed meet the same
disturbance in every period (common random numbers: a paired comparison). Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .brain import BrainSettings, MissionBrain
from .evidence import DEFAULT_HEADING_GAIN
from .missions import Mission
from .profiles import VehicleProfile
from .progress import MissionScorer
from .rollout import heading_response
from .schedules import Schedule

__all__ = ["SimResult", "SimStep", "simulate"]


@dataclass(frozen=True)
class SimStep:
    """One decision of a simulated run: what was true, what the brain believed and did."""

    t_s: float
    T_true: float
    T_hat: float
    action_index: int
    course_rad: float  # ENU
    speed_mps: float
    east_m: float  # true position at the decision
    north_m: float
    next_waypoint: int  # the brain's target index (its progress on the estimate)
    belief_east_m: float = math.nan  # the belief's mean at the decision (after the step's fixes)
    belief_north_m: float = math.nan


@dataclass(frozen=True)
class SimResult:
    """A simulated run's figures, scored on the true position (the run summary's names and units)."""

    waypoints_reached: int
    waypoints_total: int
    goal_reached: bool
    cost: float
    reward: float
    unsafe_steps: int
    mae: float | None  # mean |T̂ − T| over decisions
    decisions: int
    duration_s: float
    goal_distance_m: float
    end_reason: str
    deviations_rad: tuple[float, ...]  # each disturbance period's ground-track rotation (0: nominal)
    steps: tuple[SimStep, ...]  # every decision, in order

    def metric(self, name: str) -> float:
        """A figure by its summary key (e.g. ``"waypoints_reached"``, ``"cost"``) as a float."""
        v = getattr(self, name)
        if v is None:
            raise ValueError(f"{name} is not defined for this run")
        return float(v)


def simulate(
    profile: VehicleProfile,
    mission: Mission,
    schedule: Schedule,
    settings: BrainSettings,
    rng: np.random.Generator,
    *,
    duration_s: float,
    gps_sigma_m: float | None = None,
    gps_rate_hz: float | None = None,
    period_s: float | None = None,
) -> SimResult:
    """Fly ``mission`` with the brain of ``settings`` under ``schedule`` (see the module docstring)."""
    sigma = float(profile.gps.sigma_m if gps_sigma_m is None else gps_sigma_m)
    rate = float(gps_rate_hz or profile.gps.rate_hz)
    step_s = float(profile.decision_step_s)
    period = float(period_s or step_s)
    if not (duration_s > 0.0 and rate > 0.0 and sigma >= 0.0 and period > 0.0):
        raise ValueError(
            f"bad simulation arguments: duration_s={duration_s}, gps rate={rate}, sigma={sigma}, period={period}"
        )
    dist_rng, noise_rng = rng.spawn(2)
    brain = MissionBrain(profile, mission, settings)
    truth = MissionScorer(mission, profile.reward)
    dyn, dist = profile.dynamics, profile.disturbance
    gain = DEFAULT_HEADING_GAIN.get(profile.frame, 1.0)
    dt = 1.0 / rate
    n_ticks = int(math.floor(duration_s * rate + 1e-9))

    thetas: dict[int, float] = {}

    def theta_at(t_s: float) -> float:
        """The period's ground-track rotation (rad), drawn when the period is first entered."""
        k = int(math.floor(t_s / period + 1e-9))
        while len(thetas) <= k:  # periods are drawn in order, whatever the ticks skip
            j = len(thetas)
            deviated = bool(dist_rng.random() >= schedule(j * period))
            th = float(np.clip(dist_rng.normal(0.0, dist.sigma_rad), -dist.clip_rad, dist.clip_rad))
            thetas[j] = th if deviated else 0.0
        return thetas[k]

    pos = np.asarray(mission.start, float).copy()
    heading = mission.leg_bearing(0)
    speed = 0.0
    course_cmd, speed_cmd, t_cmd, heading_at_cmd = heading, 0.0, 0.0, heading
    errors: list[float] = []
    steps: list[SimStep] = []
    end = f"time limit ({duration_s:g} s) reached"
    t = 0.0
    for tick in range(n_ticks + 1):
        t = tick * dt
        if tick > 0:
            # the heading loop since the last command, solved exactly; speed lag and track per tick
            heading = float(heading_response(heading_at_cmd, course_cmd, np.array([t - t_cmd]),
                                             dyn.yaw_rate_max_rad_s, gain)[0])
            speed = speed_cmd + (speed - speed_cmd) * math.exp(-dt / dyn.accel_time_constant_s)
            chi = heading + theta_at(t - dt)
            pos = pos + speed * dt * np.array([math.cos(chi), math.sin(chi)])
        truth.observe(float(pos[0]), float(pos[1]))
        T_true = float(schedule(t))
        brain.on_truth(t, T_true)
        fix = pos + noise_rng.normal(0.0, sigma, 2)
        out = brain.on_fix(t, float(fix[0]), float(fix[1]))
        if out.accepted and out.decision_due:
            out_step = brain.decide(t)
            rec, bel = out_step.decision, out_step.belief
            errors.append(abs(rec.T_hat - T_true))
            steps.append(SimStep(t, T_true, rec.T_hat, rec.action_index, rec.course_rad, rec.speed_mps,
                                 float(pos[0]), float(pos[1]), rec.next_waypoint, bel.mean_e_m, bel.mean_n_m))
            truth.step(float(pos[0]), float(pos[1]))
            course_cmd, speed_cmd, t_cmd, heading_at_cmd = rec.course_rad, rec.speed_mps, t, heading
        if brain.done:  # checked after the fix's decision, as the controller's loop does
            end = "controller judged the goal reached on its estimate"
            break
    pr = truth.progress
    goal = np.asarray(mission.waypoints[-1], float)
    return SimResult(
        waypoints_reached=pr.waypoints_reached,
        waypoints_total=truth.waypoints_total,
        goal_reached=pr.goal_reached,
        cost=pr.cost,
        reward=pr.reward,
        unsafe_steps=pr.unsafe_steps,
        mae=float(np.mean(errors)) if errors else None,
        decisions=len(errors),
        duration_s=t,
        goal_distance_m=float(np.hypot(*(pos - goal))),
        end_reason=end,
        deviations_rad=tuple(thetas[k] for k in range(len(thetas))),
        steps=tuple(steps),
    )
