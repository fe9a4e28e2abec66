"""The pure model rolled forward under a ``T_t`` schedule: ground truth plus per-step evidence.

What is simulated (SI units, ENU, ``t = 0`` at arming, decision step ``L`` seconds):

- *Guidance.* At the start of every step the vehicle commands a course toward the mission
  waypoint at least one step's travel ahead of its position (filtered, or true without the filter) (carrot chasing along the
  mission, beyond the goal along the last leg) plus an action's course offset, and an action's speed;
  both are held for the step, as an action of the TV-POMDP is.
- *Disturbance.* One outcome per step: nominal with probability ``T(t_k)`` (``t_k`` the step's
  start), otherwise the ground track is rotated by ``θ ~ N(0, σ_d²)`` clipped to ``±clip`` for the
  whole step. The heading is not rotated.
- *Kinematics* at the GPS rate: the heading follows the commanded course through an ArduPilot-like
  loop, turn rate ``= clip(k·e, ±yaw_rate_max)`` (``k`` from
  :data:`~tvpomdp_hil.evidence.DEFAULT_HEADING_GAIN`, solved exactly between fixes; ``k = None``:
  a pure slew), speed follows the command through a first-order lag (``accel_time_constant_s``),
  ground velocity = speed · R(θ) · (cos ψ, sin ψ).
- *Fixes:* true position + ``N(0, σ² I)``, fed to :class:`~tvpomdp_hil.evidence.CourseEvidence`.

Everything random comes from the ``numpy.random.Generator`` passed in, in a fixed order, so the
same seed gives bit-identical arrays.

Measured (``σ = 1.5 m`` at 10 Hz, ``T = 0.5``, 800 mission-following steps per row, turn
transients left out; ``η`` is the Fisher information
about ``T`` one step carries, as a fraction of a step whose outcome is seen directly,
:func:`step_information`):

=================  ======  ==============  =========  =====  =====================================
vehicle, speed     step    σ_χ rep./meas.  σ_χ free   η      note
=================  ======  ==============  =========  =====  =====================================
USV 2.50 m/s       10 s    1.07° / 1.14°   1.40°      0.65   σ_d = 10°, clip 10° (free: η 0.60)
USV 1.64 m/s       10 s    1.50° / 1.58°   2.05°      0.55
USV 0.94 m/s       10 s    2.53° / 2.61°   3.51°      0.38   slowest non-zero thrust (5 N)
rover 0.22 m/s     30 s    2.03° / 2.04°   2.67°      0.26   σ_d = 5°: half the slips < 3.4° (free 0.19)
rover 0.22 m/s     60 s    0.72° / 0.74°   0.93°      0.60   needs a 60 s disturbance period
=================  ======  ==============  =========  =====  =====================================

("rep./meas.": the anchored fit's reported σ_χ and the measured spread of its residuals; "free":
the fit without the anchor.) The USV's 10 s step carries useful evidence at every non-zero
thrust, while at the rover's 30 s step each step is worth a quarter of an observed outcome. A longer
step carries more per step but gives fewer outcomes to estimate from, and the MAE is set by both.
Best estimator's MAE on the bench (20 seeds; 95 % half-widths 0.01–0.04):

=========  =======  =======  =======  =======  =======
schedule   15 s     20 s     30 s     45 s     60 s
=========  =======  =======  =======  =======  =======
rover-s1   0.258    0.150    0.108    0.095    0.119
rover-s2   0.143    0.127    0.127    0.138    0.154
rover-s3   0.370    0.368    0.360    0.360    0.347
=========  =======  =======  =======  =======  =======

and USV-s2: 0.128 / 0.145 / 0.173 at 5 / 10 / 20 s. Below 20 s the rover's evidence vanishes
(η ≤ 0.1); above, the differences are within the intervals. So the shipped steps (USV 10 s, rover
30 s) stand; the USV's 5 s would leave little after a turn transient of the real autopilot (1–3 s).
The first table is re-measured by ``tests/test_rollout.py::test_physics_report`` (``pytest -m slow
-s``), the second by ``tvpomdp-hil estimate --schedule NAME --seeds 20 --step-s L``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .evidence import DEFAULT_HEADING_GAIN, CourseEvidence, EvidenceConfig, StepEvidence, wrap_angle
from .missions import Mission
from .profiles import VehicleProfile
from .schedules import Schedule

__all__ = ["Rollout", "default_steps", "heading_response", "rollout", "step_information"]


@dataclass(frozen=True)
class Rollout:
    """Per-decision-step arrays of one rollout (length ``K``)."""

    t: np.ndarray  # step start times, s
    likelihoods: np.ndarray  # (K, 2): ℓ_nom, ℓ_dev; (1, 1) where not usable
    z: np.ndarray  # nominal-evidence score; 0.5 where not usable
    true_T: np.ndarray  # T(t_k) the outcome was drawn with
    deviated: np.ndarray  # bool, the true outcome
    theta: np.ndarray  # rad, the true course rotation (0 when nominal)
    usable: np.ndarray  # bool, the step carried evidence
    residual: np.ndarray  # rad, fitted minus commanded course (NaN where not usable)
    sigma: np.ndarray  # rad, σ_χ (NaN where not usable)
    speed_cmd: np.ndarray  # m/s
    n_fixes: np.ndarray  # fixes used by each step's fit
    reasons: tuple[str, ...]  # why a step was not usable ("" where usable)
    final_position: np.ndarray  # (2,) true ENU position at the end, m

    def as_tuple(self) -> tuple[np.ndarray, ...]:
        """``(t, likelihoods, z, true_T, deviated, theta)``."""
        return self.t, self.likelihoods, self.z, self.true_T, self.deviated, self.theta


def default_steps(schedule: Schedule, step_s: float) -> int:
    """Decision steps that cover the schedule's span (at least 1)."""
    return max(1, int(math.ceil((schedule.end_s - max(schedule.start_s, 0.0)) / step_s - 1e-9)))


def heading_response(
    heading_rad: float, command_rad: float, t_s: np.ndarray, yaw_rate_max_rad_s: float, gain_per_s: float | None
) -> np.ndarray:
    """Heading (rad) at times ``t_s`` after commanding ``command_rad``: exact solution of
    ``ψ' = clip(k·wrap(cmd − ψ), ±ω)`` (a pure slew at ``ω`` when ``gain_per_s`` is None)."""
    err0 = wrap_angle(command_rad - heading_rad)
    a, sign, w = abs(err0), math.copysign(1.0, err0), yaw_rate_max_rad_s
    t = np.asarray(t_s, dtype=float)
    if gain_per_s is None:
        err = np.maximum(a - w * t, 0.0)
    else:
        knee = w / gain_per_s
        t1 = max(0.0, a - knee) / w
        start = min(a, knee)
        err = np.where(t <= t1, a - w * t, start * np.exp(-gain_per_s * np.maximum(t - t1, 0.0)))
    return command_rad - sign * err


def _path(mission: Mission) -> np.ndarray:
    """Waypoints with a far point appended along the last leg, so guidance runs on past the goal."""
    wps = np.asarray(mission.waypoints, dtype=float)
    prev = mission.start if len(wps) < 2 else wps[-2]
    d = wps[-1] - prev
    norm = float(np.hypot(*d)) or 1.0
    return np.vstack([wps, wps[-1] + d / norm * 1e6])


def rollout(
    profile: VehicleProfile,
    schedule: Schedule,
    mission: Mission,
    rng: np.random.Generator,
    *,
    steps: int | None = None,
    step_s: float | None = None,
    speed_mps: float | None = None,
    course_offsets_rad: Sequence[float] = (0.0,),
    gps_sigma_m: float | None = None,
    gps_rate_hz: float | None = None,
    evidence_config: EvidenceConfig | None = None,
    heading_model: str = "p-loop",
    track_filter: bool = False,
) -> Rollout:
    """Roll the pure model forward ``steps`` decision steps of ``step_s`` seconds (see module doc).

    ``speed_mps`` defaults to the profile's fastest action; each step's course offset is drawn
    uniformly from ``course_offsets_rad`` (default: none, follow the mission). ``step_s`` defaults to
    the profile's decision step, ``steps`` to the schedule's span, GPS σ/rate to the profile's.
    ``heading_model``: ``"p-loop"`` (the autopilot's heading loop) or ``"slew"`` (turn at the rate
    limit, then hold). The evidence config defaults to the profile's, with the same heading model.
    ``track_filter``: run the Kalman track filter on every fix and steer from its estimate, as the
    controller does (3× slower; the evidence is the same either way); otherwise steer from the true
    position.
    """
    step_s = float(step_s or profile.decision_step_s)
    sigma = float(profile.gps.sigma_m if gps_sigma_m is None else gps_sigma_m)
    rate = float(gps_rate_hz or profile.gps.rate_hz)
    steps = default_steps(schedule, step_s) if steps is None else int(steps)
    speed_cmd = float(profile.speeds.max() if speed_mps is None else speed_mps)
    offsets = np.asarray(course_offsets_rad, dtype=float)
    if steps < 1 or step_s <= 0.0 or rate <= 0.0 or sigma < 0.0 or speed_cmd < 0.0 or offsets.size == 0:
        raise ValueError(
            f"bad rollout arguments: steps={steps}, step_s={step_s}, gps rate={rate}, sigma={sigma}, "
            f"speed={speed_cmd}, offsets={offsets.size}"
        )
    if heading_model not in ("p-loop", "slew"):
        raise ValueError(f"heading_model must be 'p-loop' or 'slew', got {heading_model!r}")
    gain = DEFAULT_HEADING_GAIN.get(profile.frame, 1.0) if heading_model == "p-loop" else None
    cfg = evidence_config or EvidenceConfig.from_profile(
        profile, gps_sigma_m=max(sigma, 1e-6), gps_rate_hz=rate, heading_gain_per_s=gain
    )
    dist = profile.disturbance
    dyn = profile.dynamics
    ticks = max(1, int(round(step_s * rate)))
    dt = step_s / ticks
    j = np.arange(1, ticks + 1, dtype=float)
    lag = np.exp(-j * dt / dyn.accel_time_constant_s)

    path = _path(mission)
    wp = 0
    lookahead = max(speed_cmd * step_s, 1.0)
    pos = np.asarray(mission.start, dtype=float).copy()
    heading = math.nan
    speed = 0.0
    ev = CourseEvidence(cfg, track_filter=track_filter)

    t_k = np.arange(steps) * step_s
    true_t = schedule.values(t_k)
    out_lk = np.ones((steps, 2))
    out_z = np.full(steps, 0.5)
    out_dev = np.zeros(steps, dtype=bool)
    out_theta = np.zeros(steps)
    out_use = np.zeros(steps, dtype=bool)
    out_res = np.full(steps, np.nan)
    out_sig = np.full(steps, np.nan)
    out_n = np.zeros(steps, dtype=int)
    reasons: list[str] = []

    for k in range(steps):
        # fixed draw order per step: outcome, angle, offset, fix noise
        deviated = bool(rng.random() >= true_t[k])
        theta = float(np.clip(rng.normal(0.0, dist.sigma_rad), -dist.clip_rad, dist.clip_rad)) if deviated else 0.0
        offset = float(offsets[rng.integers(offsets.size)]) if offsets.size > 1 else float(offsets[0])
        noise = rng.normal(0.0, sigma, size=(ticks, 2))

        est = ev.estimate(float(t_k[k]))
        here = pos if est is None else np.array([est.east_m, est.north_m])
        while wp < len(path) - 1 and float(np.hypot(*(path[wp] - here))) < lookahead:
            wp += 1
        to = path[wp] - here
        course = wrap_angle(math.atan2(to[1], to[0]) + offset)
        if math.isnan(heading):
            heading = course
        ev.start_step(float(t_k[k]), course, speed_cmd)

        psi = heading_response(heading, course, j * dt, dyn.yaw_rate_max_rad_s, gain)
        spd = speed_cmd + (speed - speed_cmd) * lag
        chi = psi + theta
        vel = spd[:, None] * np.column_stack([np.cos(chi), np.sin(chi)])
        track = pos + np.cumsum(vel * dt, axis=0)
        fixes = track + noise
        times = t_k[k] + j * dt
        for i in range(ticks):
            ev.add_fix(float(times[i]), float(fixes[i, 0]), float(fixes[i, 1]))
        pos, heading, speed = track[-1].copy(), float(psi[-1]), float(spd[-1])

        se: StepEvidence = ev.finish_step(float(t_k[k] + step_s))
        out_dev[k], out_theta[k], out_use[k], out_n[k] = deviated, theta, se.usable, se.n_fixes
        if se.usable:
            out_lk[k] = se.likelihood
            out_z[k] = se.z
            out_res[k], out_sig[k] = se.residual_rad, se.sigma_rad
        reasons.append(se.reason)

    return Rollout(
        t=t_k, likelihoods=out_lk, z=out_z, true_T=true_t, deviated=out_dev, theta=out_theta,
        usable=out_use, residual=out_res, sigma=out_sig, speed_cmd=np.full(steps, speed_cmd),
        n_fixes=out_n, reasons=tuple(reasons), final_position=pos,
    )  # fmt: skip


def step_information(likelihoods: np.ndarray, prior_nominal: float | np.ndarray = 0.5) -> float:
    """Fisher information about ``T`` per step, as a fraction of ``1/(T(1−T))`` (outcome seen directly).

    ``likelihoods`` are ``(ℓ_nom, ℓ_dev)`` pairs of steps drawn at ``T = prior_nominal`` (a number,
    or one value per step); the per-step information is ``E[(ℓ_nom − ℓ_dev)² / (T ℓ_nom + (1−T) ℓ_dev)²]``.
    Steps at ``T`` of 0 or 1 (where the fraction is undefined) are left out.
    """
    lk = np.asarray(likelihoods, dtype=float).reshape(-1, 2)
    t = np.broadcast_to(np.asarray(prior_nominal, dtype=float), lk[:, 0].shape)
    keep = (t > 0.0) & (t < 1.0)
    if not keep.any():
        return float("nan")
    lk, t = lk[keep], t[keep]
    score = (lk[:, 0] - lk[:, 1]) / (t * lk[:, 0] + (1.0 - t) * lk[:, 1])
    return float(np.mean(score**2 * t * (1.0 - t)))
