"""Vehicle physics as pure functions of (state, actuation, environment, parameters, dt).

Frames: position in metres north/east of the simulation origin; yaw in radians, compass convention
(0 = north, positive clockwise); velocities in m/s over ground. No clocks, no randomness: the
environment (the disturbance θ, tide) is an argument, so a trajectory is a pure fold over inputs.

*USV* (single-engine vessel): the engine swivels ±90° relative to the hull; thrust ``F`` in 0..F_max
pushes the hull forward with ``F cos δ`` against quadratic hull drag ``c u|u|``; the keel keeps the
water-relative velocity along the hull; the yaw rate follows the steering demand (≤ yaw_rate_max)
with a first-order lag. The wave/current drift field of a disturbed period acts on the hull as a
lateral drift that rotates the ground track by θ without turning the hull: ground velocity
``= R(θ) · u (cos ψ, sin ψ) + tide``. Heading and compass are unaffected; only GPS sees it.

*Rover* (differential drive): speed follows ``throttle × v_max`` with the accel time constant and
the yaw rate follows ``steering × yaw_rate_max``; the adversarial wheel-torque controller modulates
the left/right wheel torques so that the wheels slip sideways on the ground and the chassis crabs at
the slip angle ζ = θ while the heading loop keeps the yaw: ground velocity ``= u (cos(ψ+ζ), sin(ψ+ζ))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

HALF_PI = 0.5 * math.pi
TWO_PI = 2.0 * math.pi


def wrap_2pi(a: float) -> float:
    """Angle wrapped to [0, 2π) (``%`` alone returns 2π for tiny negative angles)."""
    r = a % TWO_PI
    return 0.0 if r >= TWO_PI else r


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-π, π)."""
    return wrap_2pi(a + math.pi) - math.pi


# The per-tick values (state, actuation, environment) are NamedTuples: immutable like a frozen
# dataclass, and built ~4x faster (a frozen dataclass sets each field through object.__setattr__);
# the SITL builds several per 20 ms tick.
class VehicleState(NamedTuple):
    """True vehicle state: position (m), yaw (rad), yaw rate (rad/s), surge speed through the water
    or along the heading (m/s), ground velocity north/east (m/s) and the applied thrust (N)."""

    north_m: float = 0.0
    east_m: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    speed_mps: float = 0.0
    vn_mps: float = 0.0
    ve_mps: float = 0.0
    thrust_n: float = 0.0

    @property
    def ground_speed_mps(self) -> float:
        return math.hypot(self.vn_mps, self.ve_mps)

    @property
    def course_rad(self) -> float:
        return math.atan2(self.ve_mps, self.vn_mps)


class Actuation(NamedTuple):
    """Autopilot outputs: throttle in [-1, 1] (boat: fraction of max thrust, forward only) and
    steering in [-1, 1] (boat: engine angle ``steering × 90°``; rover: yaw-rate demand fraction)."""

    throttle: float = 0.0
    steering: float = 0.0


class Environment(NamedTuple):
    """What the world does to the vehicle this step: course deviation θ (rad) and tide (m/s)."""

    deviation_rad: float = 0.0
    tide_n_mps: float = 0.0
    tide_e_mps: float = 0.0


@dataclass(frozen=True, slots=True)
class BoatParams:
    mass_kg: float
    drag_n_s2_per_m2: float
    max_thrust_n: float
    yaw_rate_max_rad_s: float
    yaw_time_constant_s: float = 0.5


@dataclass(frozen=True, slots=True)
class RoverParams:
    max_speed_mps: float
    yaw_rate_max_rad_s: float
    accel_time_constant_s: float
    yaw_time_constant_s: float = 0.1


def _lag(x: float, target: float, dt: float, tc: float) -> float:
    """Exact first-order lag step towards ``target`` with time constant ``tc``."""
    return target + (x - target) * math.exp(-dt / tc) if tc > 0 else target


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def boat_step(s: VehicleState, a: Actuation, env: Environment, p: BoatParams, dt: float) -> VehicleState:
    """Advance the USV by ``dt`` seconds."""
    thrust = _clip(a.throttle, 0.0, 1.0) * p.max_thrust_n
    steer = _clip(a.steering, -1.0, 1.0)
    engine_angle = steer * HALF_PI
    surge_force = thrust * math.cos(engine_angle)
    # semi-implicit drag: stable for any dt, exact steady state F = c u²
    u = s.speed_mps
    u = (u + dt * surge_force / p.mass_kg) / (1.0 + dt * p.drag_n_s2_per_m2 * abs(u) / p.mass_kg)
    r = _lag(s.yaw_rate_rad_s, steer * p.yaw_rate_max_rad_s, dt, p.yaw_time_constant_s)
    yaw = wrap_2pi(s.yaw_rad + r * dt)
    course = yaw + env.deviation_rad
    vn = u * math.cos(course) + env.tide_n_mps
    ve = u * math.sin(course) + env.tide_e_mps
    return VehicleState(s.north_m + vn * dt, s.east_m + ve * dt, yaw, r, u, vn, ve, thrust)


def rover_step(s: VehicleState, a: Actuation, env: Environment, p: RoverParams, dt: float) -> VehicleState:
    """Advance the differential-drive rover by ``dt`` seconds."""
    u = _lag(s.speed_mps, _clip(a.throttle, -1.0, 1.0) * p.max_speed_mps, dt, p.accel_time_constant_s)
    r = _lag(s.yaw_rate_rad_s, _clip(a.steering, -1.0, 1.0) * p.yaw_rate_max_rad_s, dt, p.yaw_time_constant_s)
    yaw = wrap_2pi(s.yaw_rad + r * dt)
    course = yaw + env.deviation_rad
    vn = u * math.cos(course)
    ve = u * math.sin(course)
    return VehicleState(s.north_m + vn * dt, s.east_m + ve * dt, yaw, r, u, vn, ve, 0.0)


def wave_attitude(t_s: float, yaw_rad: float, amp_m: float, length_m: float, dir_rad: float) -> tuple[float, float, float]:
    """Roll, pitch (rad) and heave (m) a hull sees from a regular deep-water wave (no horizontal
    effect, as in ArduPilot's SITL): slope amplitude ``k a`` resolved along and across the hull."""
    if amp_m <= 0.0 or length_m <= 0.0:
        return 0.0, 0.0, 0.0
    k = TWO_PI / length_m
    omega = math.sqrt(9.80665 * k)
    phase = omega * t_s
    slope = math.atan(k * amp_m) * math.cos(phase)
    rel = dir_rad - yaw_rad
    return slope * math.sin(rel), slope * math.cos(rel), amp_m * math.sin(phase)
