"""Synthetic evidence for the estimators: the paper's schedules, deviations and a course-residual sensor.

Pure: every random draw comes from the ``numpy.random.Generator`` argument. Angles are in rad.

Model of one decision step ``i`` at time ``t_i``: the step is nominal with probability ``T(t_i)``;
otherwise the course deviates by ``theta ~ N(0, sigma_dev^2)`` truncated to ``[-clip, clip]`` (the
model's kernel uses the truncated Gaussian too). The sensor reports the course residual
``delta_i = theta * 1{deviated} + N(0, sigma_obs^2)`` (e.g. a filtered GPS course minus the commanded
one). The evidence handed to an estimator is

* ``l_i0 = N(delta_i; 0, sigma_obs^2)`` (nominal),
* ``l_i1 = int N(delta_i; theta, sigma_obs^2) p(theta) dtheta`` (deviated), in closed form:
  the product of the two Gaussians is ``N(delta; 0, s_o^2 + s_d^2) N(theta; mu, s^2)`` so the
  integral over the truncated range is a difference of normal CDFs (:func:`deviation_likelihood`);
* ``z_i = l_i0 / (l_i0 + l_i1)``.

These are the paper's five scenarios as plain functions for benches and tests; the TOML-defined
schedules of the model live in :mod:`tvpomdp_hil.schedules`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from tvpomdp_hil.estimation.base import Estimator
from tvpomdp_hil.estimation.errors import EstimationInputError

__all__ = [
    "Scenario",
    "SCENARIOS",
    "CONTROL_SCENARIOS",
    "SyntheticEvidence",
    "deviation_likelihood",
    "nominal_likelihood",
    "generate_evidence",
    "run_estimator",
    "mae",
]

Schedule = Callable[[np.ndarray], np.ndarray]


def _rover_s3(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    return np.where(t <= 10.0, 1.0 / (1.0 + np.exp(-(t - 5.0))), np.exp(-((t - 10.0) ** 2) / 2.0))


@dataclass(frozen=True)
class Scenario:
    """A paper scenario: schedule ``T(t)`` on ``[0, t_end]`` s, deviation spread, prior rate bound."""

    name: str
    schedule: Schedule
    sigma_dev: float  # rad
    clip: float  # rad
    delta_max: float  # per decision step
    t_end: float = 20.0


_DEG = math.pi / 180.0

#: The paper's scenarios (USV: sigma_dev 10 deg; rover: 5 deg; both clipped at 10 deg). The paper gives
#: ``delta_max = 0.02`` for the drifting scenarios and 0.03 for the rover's abrupt switch; the constant
#: ones reuse 0.02 (their vehicle's prior bound).
SCENARIOS: dict[str, Scenario] = {
    "usv_s1": Scenario("usv_s1", lambda t: np.full(np.shape(t), 0.7), 10 * _DEG, 10 * _DEG, 0.02),
    "usv_s2": Scenario("usv_s2", lambda t: 1.0 - np.asarray(t) / 20.0, 10 * _DEG, 10 * _DEG, 0.02),
    "rover_s1": Scenario("rover_s1", lambda t: np.full(np.shape(t), 0.9), 5 * _DEG, 10 * _DEG, 0.02),
    "rover_s2": Scenario("rover_s2", lambda t: 0.9 * np.exp(-0.05 * np.asarray(t)), 5 * _DEG, 10 * _DEG, 0.02),
    "rover_s3": Scenario("rover_s3", _rover_s3, 5 * _DEG, 10 * _DEG, 0.03),
}


#: Control schedules nobody tuned for (used to check that a setting does not just suit the paper's
#: mostly-decreasing schedules): the USV drift mirrored in time, and a slow sinusoid.
CONTROL_SCENARIOS: dict[str, Scenario] = {
    "usv_rising": Scenario("usv_rising", lambda t: np.asarray(t) / 20.0, 10 * _DEG, 10 * _DEG, 0.02),
    "rover_sine": Scenario(
        "rover_sine", lambda t: 0.6 + 0.3 * np.sin(2 * np.pi * np.asarray(t) / 20.0), 5 * _DEG, 10 * _DEG, 0.02
    ),
}


def nominal_likelihood(residual: np.ndarray, sigma_obs: float) -> np.ndarray:
    """``N(residual; 0, sigma_obs^2)`` (rad^-1)."""
    r = np.asarray(residual, dtype=float)
    return np.exp(-0.5 * (r / sigma_obs) ** 2) / (sigma_obs * math.sqrt(2.0 * math.pi))


def deviation_likelihood(residual: np.ndarray, sigma_obs: float, sigma_dev: float, clip: float) -> np.ndarray:
    """``int N(residual; theta, sigma_obs^2) TN(theta; 0, sigma_dev^2, [-clip, clip]) dtheta`` (rad^-1)."""
    r = np.asarray(residual, dtype=float)
    v = sigma_obs**2 + sigma_dev**2
    mu = r * sigma_dev**2 / v
    s = sigma_obs * sigma_dev / math.sqrt(v)
    mass = ndtr((clip - mu) / s) - ndtr((-clip - mu) / s)
    z_trunc = ndtr(clip / sigma_dev) - ndtr(-clip / sigma_dev)
    return np.exp(-0.5 * r**2 / v) / math.sqrt(2.0 * math.pi * v) * mass / z_trunc


@dataclass(frozen=True)
class SyntheticEvidence:
    """One synthetic run: times (s), true ``T``, outcomes, residuals (rad), likelihoods ``(n, 2)``, ``z``."""

    t: np.ndarray
    T: np.ndarray
    deviated: np.ndarray
    residual: np.ndarray
    likelihood: np.ndarray
    z: np.ndarray


def _truncated_normal(rng: np.random.Generator, n: int, sigma: float, clip: float) -> np.ndarray:
    """Inverse-CDF draws of ``N(0, sigma^2)`` truncated to ``[-clip, clip]``."""
    from scipy.special import ndtri

    lo, hi = ndtr(-clip / sigma), ndtr(clip / sigma)
    u = rng.uniform(lo, hi, size=n)
    return sigma * ndtri(u)


def generate_evidence(
    scenario: Scenario | str,
    rng: np.random.Generator,
    *,
    n_steps: int = 75,
    sigma_obs: float = 2 * _DEG,
) -> SyntheticEvidence:
    """Draw one run of ``n_steps`` decision steps evenly spaced on ``[0, t_end]`` s."""
    if isinstance(scenario, str):
        known = {**SCENARIOS, **CONTROL_SCENARIOS}
        if scenario not in known:
            raise EstimationInputError(f"scenario must be one of {sorted(known)}, got {scenario!r}")
        scenario = known[scenario]
    if not (isinstance(n_steps, int) and n_steps >= 2):
        raise EstimationInputError(f"n_steps must be an integer >= 2, got {n_steps!r}")
    if not (math.isfinite(sigma_obs) and sigma_obs > 0):
        raise EstimationInputError(f"sigma_obs must be a positive number of rad, got {sigma_obs!r}")
    t = np.linspace(0.0, scenario.t_end, n_steps)
    T = np.clip(scenario.schedule(t), 0.0, 1.0)
    deviated = rng.random(n_steps) >= T
    theta = _truncated_normal(rng, n_steps, scenario.sigma_dev, scenario.clip)
    residual = np.where(deviated, theta, 0.0) + rng.normal(0.0, sigma_obs, n_steps)
    l0 = nominal_likelihood(residual, sigma_obs)
    l1 = deviation_likelihood(residual, sigma_obs, scenario.sigma_dev, scenario.clip)
    ell = np.column_stack((l0, l1))
    z = l0 / (l0 + l1)
    return SyntheticEvidence(t, T, deviated, residual, ell, z)


def run_estimator(estimator: Estimator, evidence: SyntheticEvidence, prior: object = (0.5, 0.5)) -> np.ndarray:
    """Reset ``estimator`` to ``prior`` and feed every step; return the estimates ``(n, k)``."""
    estimator.reset(prior)
    out = np.empty((evidence.t.size, estimator.k))
    for i in range(evidence.t.size):
        out[i] = estimator.update(float(evidence.t[i]), evidence.likelihood[i], float(evidence.z[i]))
    return out


def mae(estimates: np.ndarray, truth: np.ndarray) -> float:
    """Mean over decision steps of ``|T_hat_t - T_t|`` (``estimates[:, 0]`` against ``truth``)."""
    return float(np.mean(np.abs(np.asarray(estimates)[:, 0] - np.asarray(truth))))
